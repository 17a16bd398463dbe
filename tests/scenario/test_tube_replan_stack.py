"""Issue 17 item 2 in the multi-process stack (lockstep, estimated state): a backward push that the
walk with fixed footsteps does not survive (80 N s at mid single support: it falls, measured in the
README's push section), with the footstep adjustment and the controller's tube replan requests the
planner answers in single support."""

import json
import subprocess
import sys

import pytest

from services.tools.lcmlog import read_events


@pytest.mark.slow
def test_a_push_is_survived_with_replans_in_single_support(tmp_path):
    out = tmp_path / "r.json"
    proc = subprocess.run(
        [sys.executable, "-m", "services.scenario", "flat", "--out", str(out), "--quiet",
         "--push", "4.85:-800,0,0:0.1", "--planner-set", "step_adjust.enabled=true",
         "--controller-set", "tube_replan.enabled=true"],
        capture_output=True, text=True, timeout=900)
    assert out.exists(), proc.stdout + proc.stderr
    r = json.loads(out.read_text())
    assert r["fell"] is False, proc.stdout
    assert r["steps_completed"] == r["steps_planned"] == 10, proc.stdout  # on the moved footholds
    assert r["gait_quality"]["stances"] == 12  # the two standing feet and a touchdown per footstep
    from atlas_lcm import service_status_t

    counters = {}
    for ev in read_events(r["lcm_log"]):
        if ev.channel == "PLANNER_STATUS":
            st = service_status_t.decode(ev.data)
            counters = dict(zip(st.counter_name, st.counter_value, strict=False))
    assert counters.get("swing_replans", 0) >= 1, counters
    assert r["sim_counters"]["lockstep_timeouts"] == 0
