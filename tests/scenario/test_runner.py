"""Run folders: every run gets its own, even when several start within the same second."""

from services.scenario.runner import new_run_dir


def test_run_dirs_never_collide(tmp_path):
    dirs = [new_run_dir("walk", tmp_path) for _ in range(4)]
    assert len(set(dirs)) == 4 and all(d.is_dir() for d in dirs)


def test_apply_sched_places_a_process_or_says_why_not():
    import os
    import subprocess
    import sys

    from services.scenario.runner import apply_sched

    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
    try:
        assert apply_sched("unknown", p.pid) == "sched: unknown left as started"
        assert apply_sched("sim", p.pid, enabled=False) == "sched: sim left as started"
        line = apply_sched("monitor", p.pid)  # SCHED_BATCH and raising nice are always allowed
        assert line == "sched: monitor SCHED_BATCH, nice 5" and os.getpriority(os.PRIO_PROCESS, p.pid) == 5
        assert os.sched_getscheduler(p.pid) == os.SCHED_BATCH
        line = apply_sched("controller", p.pid)
        if len(os.sched_getaffinity(0)) >= 2:
            assert "cpu 1" in line and os.sched_getaffinity(p.pid) == {1}
        lowered = os.getpriority(os.PRIO_PROCESS, p.pid) == -10  # needs root or CAP_SYS_NICE
        assert lowered == ("nice -10" in line and "NOT set" not in line)
        assert lowered or "NOT set: nice -10" in line
    finally:
        p.kill()
        p.wait()


def test_cpu_placement_can_be_overridden_for_experiments(monkeypatch):
    import os
    import subprocess
    import sys

    from services.scenario.runner import apply_sched

    if len(os.sched_getaffinity(0)) < 2:
        return
    monkeypatch.setenv("ATLAS_SCHED_CPUS", "estimator=1, planner=0,sim=none")
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
    try:
        assert "cpu 1" in apply_sched("estimator", p.pid) and os.sched_getaffinity(p.pid) == {1}
        assert "cpu 0" in apply_sched("planner", p.pid) and os.sched_getaffinity(p.pid) == {0}
        assert "cpu" not in apply_sched("sim", p.pid)
    finally:
        p.kill()
        p.wait()


def test_off_chain_policy_can_be_overridden_for_experiments(monkeypatch):
    import os
    import subprocess
    import sys

    import pytest

    from services.scenario.runner import apply_sched

    monkeypatch.setenv("ATLAS_SCHED_POLICY", "planner=idle,monitor=other")
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
    try:
        line = apply_sched("planner", p.pid)
        assert "SCHED_IDLE" in line and "nice" not in line and os.sched_getscheduler(p.pid) == os.SCHED_IDLE
        line = apply_sched("monitor", p.pid)
        assert line == "sched: monitor SCHED_OTHER, nice 5" and os.sched_getscheduler(p.pid) == os.SCHED_OTHER
        monkeypatch.setenv("ATLAS_SCHED_POLICY", "planner=fifo")
        with pytest.raises(ValueError, match="planner=fifo"):
            apply_sched("planner", p.pid)
    finally:
        p.kill()
        p.wait()


def test_a_service_that_ends_during_the_run_is_reported(tmp_path):
    """A service killed (SIGTERM) before the sim finished used to read like the normal stop."""
    from services.common import lcm_util
    from services.scenario.runner import ProcSpec, run_stack

    procs = [ProcSpec("planner", ["tests.scenario.fake_proc", "0.5", "term"]),
             ProcSpec("estimator", ["tests.scenario.fake_proc", "10"]),
             ProcSpec("sim", ["tests.scenario.fake_proc", "2.0"], is_sim=True)]
    res = run_stack(procs, tmp_path, lcm_util.unique_test_url(), 2.0, 30.0, progress=False, sched=False)
    assert set(res.exited_early) == {"planner"}
    code, wall_s = res.exited_early["planner"]
    assert code == -15 and 0.4 < wall_s < 2.5
    assert res.returncodes["estimator"] == -15  # stopped by the runner after the sim: not "early"
