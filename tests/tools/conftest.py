"""Fixtures of the log tools' tests: a synthetic lockstep log with known timing, and a real
1 s log of the simulator answered by stand_pd (skipped while the simulator is missing)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from services.common import lcm_util
from services.tools import lcmlog, synthlog

REPO = Path(__file__).resolve().parents[2]
SIM_SECONDS = 1.0


@pytest.fixture
def synth_log(tmp_path) -> Path:
    path = tmp_path / "run" / "lcm.log"
    path.parent.mkdir()
    lcmlog.write_events(path, synthlog.lockstep_events(300, sway_m=0.02))
    return path


@pytest.fixture(scope="session")
def sim_log(tmp_path_factory) -> Path:
    """lcm.log of `python -m sim` + `python -m services.stand_pd` + the monitor, ~1 s of sim time,
    recorded by the scenario runner's process stack (its logger included)."""
    if not (REPO / "sim" / "__main__.py").exists() or importlib.util.find_spec("pybullet") is None:
        pytest.skip("the simulator (python -m sim) is not there yet")
    from services.scenario.runner import ProcSpec, run_stack

    d = tmp_path_factory.mktemp("sim_run")
    procs = [
        ProcSpec("stand_pd", ["services.stand_pd", "--state", "ground_truth"]),
        ProcSpec("monitor", ["services.monitor", "--out", str(d / "timing.json"), "--period-s", "0.5"]),
        ProcSpec("sim", ["sim", "--duration", str(SIM_SECONDS)], is_sim=True),
    ]
    res = run_stack(procs, d, lcm_util.unique_test_url(), SIM_SECONDS, timeout_s=60, progress=False,
                    wait_ready=True)
    assert res.sim_exit_ok, f"sim failed: see {d}/sim.log:\n" + (d / "sim.log").read_text()[-2000:]
    assert res.lcm_log.exists() and res.lcm_log.stat().st_size > 0
    return res.lcm_log
