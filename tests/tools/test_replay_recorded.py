"""A scenario run records every process's command line (services.json and RUN_CONFIG in its log);
replay-check takes it from there and reproduces the controller, the estimator and the planner of a
lockstep walk bit for bit -- and a changed command line does not reproduce."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.common import lcm_util
from services.monitor.core import peek_utime
from services.scenario import run_config
from services.tools import lcmlog, registry
from services.tools.lcmlog import Event, read_events
from services.tools.replay_check import CheckResult, check_recorded, main, send_order

REPO = Path(__file__).resolve().parents[2]
WALK_S = 3.5  # ci_walk cut after its first touchdowns: the walk's start and two replans


# ---- fast: no stack

def _cfg(**over):
    cfg = {"format": run_config.FORMAT, "mode": "lockstep", "env": {}, "code": {}, "services": [
        {"name": "controller", "argv": ["/py", "-m", "services.controller", "--state", "estimated",
                                        "--lcm-url", "udpm://x", "--mode", "walk", "--lockstep-plan",
                                        "--state-timeout-s", "0.25"], "launch_prefix": [], "is_sim": False}]}
    cfg.update(over)
    return cfg


def test_the_command_line_gives_the_channels_the_service_reads():
    argv = run_config.module_argv(_cfg()["services"][0]["argv"])
    assert argv == ["services.controller", "--state", "estimated", "--mode", "walk", "--lockstep-plan",
                    "--state-timeout-s", "0.25"]
    spec = registry.from_command("controller", argv)
    assert spec.inputs == (lcm_util.STATE, lcm_util.WALKING_PLAN, lcm_util.FOOTSTEP_PLAN, lcm_util.SENSORS)
    assert spec.answered_inputs == (lcm_util.STATE,) and spec.idle_timer_s == 0.25
    bal = registry.from_command("controller", ["services.controller", "--state", "ground_truth", "--mode",
                                               "balance"])
    assert bal.inputs == (lcm_util.GROUND_TRUTH,) and bal.idle_timer_s is None
    plan = registry.from_command("planner", ["services.planner", "--state", "estimated", "--lockstep"])
    assert set(plan.inputs) == {lcm_util.FOOTSTEP_PLAN, lcm_util.STATE, lcm_util.CONTROLLER_STATUS}
    est = registry.from_command("estimator", ["services.estimator", "--anchor-at-cop"])
    assert est.inputs == (lcm_util.SENSORS,) and est.masked == {lcm_util.ESTIMATOR_STATUS: ("compute_us",)}
    with pytest.raises(SystemExit):  # an option the service does not have: its own parser refuses it
        registry.from_command("estimator", ["services.estimator", "--no-such-option"])


def test_a_replay_writes_nothing_into_the_run_folder(tmp_path):
    run = tmp_path / "run"
    cfg = _cfg(env={"ATLAS_COUNTERS_DIR": str(run / "counters"), "LCM_DEFAULT_URL": "udpm://run",
                    "ATLAS_PLANNER_CHECKPOINT": str(run / "planner_checkpoint.json"),
                    "ATLAS_LINK_FAULTS": "[]", "NUMBA_NUM_THREADS": "1"})
    env = run_config.replay_env(cfg, tmp_path / "scratch")
    assert env["ATLAS_PLANNER_CHECKPOINT"] == str(tmp_path / "scratch" / "planner_checkpoint.json")
    assert env["ATLAS_COUNTERS_DIR"] == str(tmp_path / "scratch" / "counters")
    assert not (tmp_path / "scratch" / "planner_checkpoint.json").exists()  # no checkpoint to resume from
    assert env["ATLAS_LINK_FAULTS"] == "[]" and env["NUMBA_NUM_THREADS"] == "1"
    assert "LCM_DEFAULT_URL" not in env  # the replay's own URL


def test_the_record_is_read_from_the_log_else_from_the_folder(tmp_path):
    cfg = _cfg()
    log = tmp_path / "lcm.log"
    lcmlog.write_events(log, [(1, lcm_util.RUN_CONFIG, run_config.to_lcm(cfg))])
    assert run_config.load(log)[0] == json.loads(json.dumps(cfg))
    lcmlog.write_events(log, [(1, lcm_util.SENSORS, b"x" * 20)])
    with pytest.raises(run_config.RunConfigError, match="no RUN_CONFIG"):
        run_config.load(log)
    run_config.write(tmp_path, cfg)
    assert run_config.load(log)[1].endswith("services.json")
    with pytest.raises(run_config.RunConfigError, match="started no 'planner'"):
        run_config.service(cfg, "planner")


def test_events_are_replayed_in_the_order_they_were_sent():
    """The logger may read an answer before its cause; their kernel stamps give the order sent."""
    ev = [Event(0, i, t, ch, b"") for i, (t, ch) in enumerate(
        [(10, "S"), (30, "STATE"), (25, "S2"), (40, "CMD"), (40, "CMD2")])]
    res = CheckResult("x", "log")
    assert [e.channel for e in send_order(ev, res)] == ["S", "S2", "STATE", "CMD", "CMD2"]
    assert "2 events replayed in send order" in res.notes[0]


# ---- the stack: one short lockstep walk, replayed

@pytest.fixture(scope="module")
def walk_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("walk") / "r.json"
    proc = subprocess.run([sys.executable, "-m", "services.scenario", "ci_walk", "--duration", str(WALK_S),
                           "--quiet", "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert out.exists(), proc.stdout + proc.stderr
    r = json.loads(out.read_text())
    assert r["fell"] is False and r["steps_completed"] >= 1, proc.stdout + proc.stderr
    return Path(r["lcm_log"])


@pytest.mark.slow
def test_the_run_records_every_command_line_in_its_folder_and_its_log(walk_log):
    from atlas_lcm import service_status_t

    side = json.loads((walk_log.parent / "services.json").read_text())
    first = next(e for e in read_events(walk_log) if e.channel != "LCM_SELF_TEST")
    assert first.channel == lcm_util.RUN_CONFIG  # published before anything started
    assert json.loads(service_status_t.decode(first.data).message) == side
    names = {s["name"]: s for s in side["services"]}
    assert set(names) == {"sim", "monitor", "estimator", "planner", "controller"}
    ctrl = names["controller"]["argv"]
    assert ctrl[:3] == [sys.executable, "-m", "services.controller"] and "--lockstep-plan" in ctrl
    assert side["mode"] == "lockstep" and side["env"]["ATLAS_COUNTERS_DIR"].startswith(str(walk_log.parent))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["controller", "estimator", "planner"])
def test_replay_check_reproduces_each_service_of_a_walk_bit_for_bit(walk_log, name):
    res = check_recorded(walk_log, name)
    d = res.to_dict()
    assert res.ok, {k: v for k, v in d.items() if k != "command"}
    assert res.identical == res.expected
    if name == "planner":  # the walk's start and its replans, each from the tick named in its utime
        plans = sum(1 for e in read_events(walk_log) if e.channel == lcm_util.WALKING_PLAN)
        assert plans >= 3 and res.expected > plans
    else:
        assert res.expected >= 1000 * WALK_S


@pytest.mark.slow
def test_a_changed_command_line_does_not_reproduce(walk_log, tmp_path, capsys):
    """The same log with the controller's --lockstep-plan taken out of its record: replay-check
    starts it so, and the commands differ from the walk's start on. Without the option the
    controller answers the state after the start tick with or without the plan, whichever came
    first; the start's plan is therefore moved after that state (where a planner slower than the
    sim + estimator puts it; the log's own order depends on the machine's load)."""
    cfg = json.loads((walk_log.parent / "services.json").read_text())
    for s in cfg["services"]:
        if s["name"] == "controller":
            s["argv"].remove("--lockstep-plan")
    events = [[e.timestamp_us, e.channel, run_config.to_lcm(cfg) if e.channel == lcm_util.RUN_CONFIG
               else e.data] for e in read_events(walk_log)]  # fmt: skip
    plan = next(e for e in events if e[1] == lcm_util.WALKING_PLAN)
    after = next(e for e in events if e[1] == lcm_util.STATE and peek_utime(e[2]) > peek_utime(plan[2]))
    plan[0] = max(plan[0], after[0] + 1)
    log = tmp_path / "lcm.log"
    lcmlog.write_events(log, sorted(events, key=lambda e: e[0]))
    assert main([str(log), "--service", "controller", "--max-inputs", "1200", "--timeout-s", "0.5"]) == 1
    out = capsys.readouterr().out
    assert "--lockstep-plan" not in out and "MISMATCH ATLAS_COMMAND utime 50" in out
