"""The CI-sized walk of issue 5 over LCM (sim + planner + controller as processes, lockstep):
flat steps, then up two 0.2 m risers one foot per tread; and the whole stack's lockstep determinism."""

import json
import subprocess
import sys

import numpy as np
import pytest

from services.tools.lcmlog import read_events


def _run(name, out, *args):
    proc = subprocess.run(
        [sys.executable, "-m", "services.scenario", name, "--out", str(out), "--quiet", *args],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.exists(), proc.stdout + proc.stderr
    return json.loads(out.read_text()), proc


@pytest.mark.slow
def test_ci_walk_climbs_stairs_without_falling(tmp_path):
    r, proc = _run("ci_walk", tmp_path / "r.json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert r["fell"] is False
    assert r["steps_planned"] >= 4
    assert r["steps_completed"] == r["steps_planned"]  # every touchdown within 5 cm of its foothold
    assert r["distance_m"] > 1.0
    assert r["sim_counters"]["lockstep_timeouts"] == 0
    # the walk ends with one foot on each tread (0.2 m and 0.4 m): the feet from the ground truth log
    from atlas_lcm import ground_truth_t

    last = None
    for ev in read_events(r["lcm_log"]):
        if ev.channel == "ATLAS_GROUND_TRUTH":
            last = ev.data
    gt = ground_truth_t.decode(last)
    feet = np.asarray(gt.p_world_foot)
    assert sorted(np.round(feet[:, 2], 2)) == [0.2, 0.4], feet
    assert all(gt.foot_contact)


@pytest.mark.slow
def test_walking_stack_is_deterministic_in_lockstep(tmp_path):
    """Two lockstep runs with the same seed give bit-identical ground truth (the planner replans
    from the touchdown tick and the controller waits for that plan, docs/CONTRACTS.md); and the
    flat walk's stance feet hold (slip and yaw drift within issue 15's limits)."""
    logs = []
    for i in range(2):
        r, proc = _run("flat", tmp_path / f"r{i}.json", "--steps", "3", "--duration", "3.5", "--seed", "4")
        assert r["fell"] is False, proc.stdout + proc.stderr
        # on the real sole (issue 15 item 5, flat ground): no stance foot slips more than 1 cm or turns
        # more than 2 deg after landing (ground truth, the report's gait_quality)
        g = r["gait_quality"]
        assert g["stances"] >= 4 and g["stances_over_slip_limit"] == 0 and g["stances_over_yaw_limit"] == 0, g
        assert g["limits"]["slip_m"] == 0.01 and g["limits"]["yaw_drift_deg"] == 2.0
        gts = [ev.data for ev in read_events(r["lcm_log"]) if ev.channel == "ATLAS_GROUND_TRUTH"]
        logs.append(gts)
    n = min(len(logs[0]), len(logs[1]))
    assert n > 3000
    # tick 0 may be republished a different number of times while the stack starts: compare by tick
    from atlas_lcm import ground_truth_t

    def by_tick(gts):
        out = {}
        for data in gts:
            out.setdefault(ground_truth_t.decode(data).tick, data)
        return out

    a, b = by_tick(logs[0]), by_tick(logs[1])
    common = sorted(set(a) & set(b))
    assert len(common) > 3000
    assert all(a[t] == b[t] for t in common)
