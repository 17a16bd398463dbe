"""Pushes survived by stepping, in the multi-process stack (lockstep, estimated state; issue 17):
walking, a backward push that the walk with fixed footsteps does not survive (70 N s at mid single
support: it falls after 6 of 10 footsteps), with the footstep adjustment
and the controller's tube replan requests the planner answers in single support (item 2); standing,
a forward push that the standing robot does not absorb in place (120 N s), with a recovery step
(item 4)."""

import json
import subprocess
import sys

import pytest

from services.tools.lcmlog import read_events


def _planner_counters(log):
    from atlas_lcm import service_status_t

    counters = {}
    for ev in read_events(log):
        if ev.channel == "PLANNER_STATUS":
            st = service_status_t.decode(ev.data)
            counters = dict(zip(st.counter_name, st.counter_value, strict=False))
    return counters


@pytest.mark.slow
def test_a_push_is_survived_with_replans_in_single_support(tmp_path):
    out = tmp_path / "r.json"
    proc = subprocess.run(
        [sys.executable, "-m", "services.scenario", "flat", "--out", str(out), "--quiet",
         "--push", "4.85:-700,0,0:0.1", "--planner-set", "step_adjust.enabled=true",
         "--controller-set", "tube_replan.enabled=true"],
        capture_output=True, text=True, timeout=900)
    assert out.exists(), proc.stdout + proc.stderr
    r = json.loads(out.read_text())
    assert r["fell"] is False, proc.stdout
    assert r["steps_completed"] == r["steps_planned"] == 10, proc.stdout  # on the moved footholds
    assert r["gait_quality"]["stances"] >= 12  # the two standing feet and a touchdown per footstep
    counters = _planner_counters(r["lcm_log"])
    assert counters.get("swing_replans", 0) >= 1, counters
    assert r["sim_counters"]["lockstep_timeouts"] == 0


@pytest.mark.slow
def test_a_standing_robot_pushed_beyond_its_feet_takes_a_recovery_step_and_stands(tmp_path):
    out = tmp_path / "r.json"
    proc = subprocess.run(
        [sys.executable, "-m", "services.scenario", "stand", "--recovery-step", "--duration", "5",
         "--push", "1.5:1200,0,0:0.1", "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=900)
    assert out.exists(), proc.stdout + proc.stderr
    r = json.loads(out.read_text())
    assert r["fell"] is False, proc.stdout
    assert r["steps_planned"] == r["steps_completed"] == 2  # the step and the closing one
    assert r["pelvis_max_deviation_m"] > 0.3  # it did step forward, and stands there
    assert _planner_counters(r["lcm_log"]).get("recovery_steps") == 1
    assert r["sim_counters"]["lockstep_timeouts"] == 0
