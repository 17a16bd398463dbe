"""The simulator node over LCM: in process on memq:// (the commander is a subscriber on the same
LCM object) and as a subprocess over udpm (how it runs for real)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import lcm
import numpy as np
import pytest
from atlas_lcm import ground_truth_t, sensors_t, service_status_t
from sim_helpers import StandCommander

from services.common import atlas_model as am
from services.common import lcm_util
from sim.core import AtlasSim, NoiseConfig, SimConfig
from sim.node import NodeOptions, SimNode

REPO = Path(__file__).resolve().parents[2]


class StatusLog:
    def __init__(self, lc):
        self.messages: list[service_status_t] = []
        lc.subscribe(
            lcm_util.SIM_STATUS, lambda ch, data: self.messages.append(service_status_t.decode(data))
        )

    @property
    def last(self) -> dict[str, int]:
        m = self.messages[-1]
        return dict(zip(m.counter_name, m.counter_value, strict=True))


def run_in_process(ticks: int, faults=None, stop_after=None, config: SimConfig | None = None, **options):
    lc = lcm.LCM("memq://")
    sim = AtlasSim(config or SimConfig(seed=3))
    node = SimNode(sim, lc, NodeOptions(duration_s=ticks * 1e-3, startup_timeout_s=5.0, **options))
    commander = StandCommander(lc, faults=faults, stop_after=stop_after)
    status = StatusLog(lc)
    sensors = []
    lc.subscribe(lcm_util.SENSORS, lambda ch, data: sensors.append(data))
    assert node.run() == 0
    while lc.handle_timeout(0):  # deliver what the node published last
        pass
    sim.close()
    return commander, status, node, sensors


FAULTS = {10: "nan", 20: "inf", 30: "wrong_size", 40: "stale", 50: "future", 60: "malformed", 70: "nan"}


def test_bad_commands_are_rejected_counted_and_never_applied():
    clean, clean_status, _, _ = run_in_process(120)
    faulty, status, _, _ = run_in_process(120, faults=FAULTS)
    c = status.last
    assert c["rejected_nonfinite"] == 3
    for reason in ("wrong_size", "stale", "future", "malformed"):
        assert c[f"rejected_{reason}"] == 1, reason
    assert c["commands_applied"] == 120 and c["ticks"] == 120 and c["lockstep_timeouts"] == 0
    assert clean_status.last["rejected_nonfinite"] == 0
    # Never applied: the whole ground-truth log is bit-identical to the run without bad commands.
    assert len(faulty.ground_truth) == len(clean.ground_truth) == 121
    assert faulty.ground_truth == clean.ground_truth
    assert status.messages[-1].status == 0 and any(m.status == 1 for m in status.messages)
    assert "nonfinite" in " ".join(m.message for m in status.messages)


def test_no_command_holds_then_damps_and_counts():
    commander, status, node, sensors = run_in_process(
        300, stop_after=99, lockstep_timeout_s=0.002, config=SimConfig(seed=3, noise=NoiseConfig.off())
    )
    c = status.last
    assert c["commands_applied"] == 100
    assert c["lockstep_timeouts"] == 200
    assert c["hold_ticks"] == 50 and c["damping_ticks"] == 150
    # During damping the applied torque is -kd_damp v of the state it was computed from.
    lim = am.effort_limits()
    kd = node.sim.damping_gains
    for k in (160, 250):
        gt = ground_truth_t.decode(commander.ground_truth[k])
        tau_next = np.asarray(sensors_t.decode(sensors[k + 1]).tau_measured)
        np.testing.assert_allclose(tau_next, np.clip(-kd * np.asarray(gt.state.v[6:]), -lim, lim), atol=1e-9)
    # Status messages at 10 Hz of sim time, plus the first and the final one.
    assert len(status.messages) == 300 // 100 + 2
    assert [m.utime for m in status.messages][-2:] == [300_000, 300_000]


def test_realtime_mode_steps_and_reports():
    commander, status, node, _ = run_in_process(200, realtime=True)
    c = status.last
    assert c["ticks"] == 200
    assert c["commands_applied"] + c["hold_ticks"] + c["damping_ticks"] == 200
    assert c["commands_applied"] > 0
    assert "realtime_factor_permille" in c and c["realtime_factor_permille"] > 0
    assert status.messages[-1].message.startswith("rtf ")
    gt = ground_truth_t.decode(commander.ground_truth[-1])
    assert gt.tick == 200 and not gt.non_foot_contact


def _subprocess_run(url: str, seed: int, ticks: int, extra=()) -> tuple[list[bytes], dict, int]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [
        sys.executable,
        "-m",
        "sim",
        "--lcm-url",
        url,
        "--duration",
        str(ticks * 1e-3),
        "--seed",
        str(seed),
        "--startup-timeout",
        "30",
        "--lockstep-timeout",
        "5",
        *extra,
    ]
    lc = lcm.LCM(url)
    commander = StandCommander(lc)
    status = StatusLog(lc)
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            lc.handle_timeout(50)
            if status.messages and status.last["ticks"] == ticks and proc.poll() is not None:
                break
        while lc.handle_timeout(50):
            pass
        rc = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0, proc.stderr.read().decode()[-2000:]
    return commander.ground_truth, status.last, rc


@pytest.mark.slow
def test_subprocess_lockstep_is_deterministic():
    """Two runs of `python -m sim` with the same seed give bit-identical ATLAS_GROUND_TRUTH logs."""
    logs = []
    for _ in range(2):
        gt, counters, _ = _subprocess_run(
            lcm_util.unique_test_url(), seed=11, ticks=250, extra=("--push", "0.1:150,0,0:0.1")
        )
        assert counters["commands_applied"] == 250 and counters["lockstep_timeouts"] == 0
        logs.append(gt)
    assert len(logs[0]) == 251
    assert logs[0] == logs[1]
    mid = ground_truth_t.decode(logs[0][150])
    assert mid.external_force_world[0] == 150.0
    assert not ground_truth_t.decode(logs[0][-1]).non_foot_contact


def _cmd(tick: int):
    from sim.core import JointCommand

    c = JointCommand.zeros()
    c.sensor_tick = tick
    return c


def test_realtime_inbox_gives_each_step_the_answer_to_tick_k_minus_delay(monkeypatch):
    """Real time with a one-tick delay: the step of tick k takes the command answering k - 1 even
    when the answer to k is already queued; older queued answers are dropped with it."""
    from sim import node as sim_node

    inbox = sim_node.CommandInbox(realtime=True, hold_ticks=50)
    monkeypatch.setattr(sim_node, "decode_command", lambda data: data)
    for k in (3, 4, 5):
        inbox.tick = k
        inbox.published(k, 0.0)
        inbox.on_message("ATLAS_COMMAND", _cmd(k))
    assert inbox.take_for(4).sensor_tick == 4  # 3 dropped with it, 5 kept for the next step
    assert [c.sensor_tick for c in inbox.queue] == [5]
    assert inbox.take_for(4) is None
    assert inbox.take_for(6).sensor_tick == 5
    inbox.on_message("ATLAS_COMMAND", _cmd(5))  # a second answer to 5
    assert inbox.rejects.counts["duplicate"] == 1
    assert inbox.latency.n == 3


def test_latency_histogram_percentiles():
    from sim.node import LatencyHistogram

    h = LatencyHistogram()
    for us in range(1, 101):  # 1 .. 100 us
        h.add(us * 1e-6 - 1e-9)
    assert h.percentile_us(50) == 50 and h.percentile_us(99) == 100
    assert abs(h.max_s - 100e-6) < 1e-8
    h.add(1.0)  # beyond the last bin: counted there, max exact
    assert h.percentile_us(100) == 50_010 and h.max_s == 1.0
