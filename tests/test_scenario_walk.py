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
    # on the real sole, up the risers too (issue 15 item 5): no stance foot slips more than 1 cm or
    # turns more than 2 deg after it lands
    g = r["gait_quality"]
    assert g["stances"] >= 5 and g["stances_over_slip_limit"] == 0 and g["stances_over_yaw_limit"] == 0, g
    assert g["limits"]["slip_m"] == 0.01 and g["limits"]["yaw_drift_deg"] == 2.0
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


@pytest.fixture(scope="module")
def flat_runs(tmp_path_factory):
    """Two lockstep stack runs of a short flat walk with one seed: (report, ground-truth messages)."""
    out = tmp_path_factory.mktemp("flat_runs")
    runs = []
    for i in range(2):
        r, proc = _run("flat", out / f"r{i}.json", "--steps", "3", "--duration", "3.5", "--seed", "4")
        assert r["fell"] is False, proc.stdout + proc.stderr
        gts = [ev.data for ev in read_events(r["lcm_log"]) if ev.channel == "ATLAS_GROUND_TRUTH"]
        runs.append((r, gts))
    return runs


def _by_tick(gts):
    """Ground-truth messages by tick (tick 0 may be republished a different number of times while the
    stack starts: the first copy)."""
    from atlas_lcm import ground_truth_t

    out = {}
    for data in gts:
        out.setdefault(ground_truth_t.decode(data).tick, data)
    return out


@pytest.mark.slow
def test_walking_stack_is_deterministic_in_lockstep(flat_runs):
    """Two lockstep runs with the same seed give bit-identical ground truth (the planner replans
    from the touchdown tick and the controller waits for that plan, docs/CONTRACTS.md); and the
    flat walk's stance feet hold (slip and yaw drift within issue 15's limits)."""
    for r, _ in flat_runs:
        # on the real sole (issue 15 item 5, flat ground): no stance foot slips more than 1 cm or turns
        # more than 2 deg after landing (ground truth, the report's gait_quality)
        g = r["gait_quality"]
        assert g["stances"] >= 4 and g["stances_over_slip_limit"] == 0 and g["stances_over_yaw_limit"] == 0, g
        assert g["limits"]["slip_m"] == 0.01 and g["limits"]["yaw_drift_deg"] == 2.0
    a, b = (_by_tick(gts) for _, gts in flat_runs)
    common = sorted(set(a) & set(b))
    assert len(common) > 3000
    assert all(a[t] == b[t] for t in common)


@pytest.mark.slow
def test_inproc_twin_walks_the_stack_walk_bit_for_bit(flat_runs):
    """The in-process harness (services/scenario/inproc.py) is the stack's twin: given the footsteps
    the stack walked (its logged FOOTSTEP_PLAN), the same seed and estimated state, every tick's
    ground-truth q and v equal the stack's to the last bit, so what it measures holds in the stack."""
    from atlas_lcm import footstep_plan_t, ground_truth_t

    from services.footsteps.core import Footstep
    from services.scenario.inproc import InprocWalk, run_walk

    r, gts = flat_runs[0]
    fp = next(footstep_plan_t.decode(ev.data) for ev in read_events(r["lcm_log"])
              if ev.channel == "FOOTSTEP_PLAN")
    steps = [Footstep(s.foot, *s.p_world_sole, s.yaw, s.pitch, s.roll) for s in fp.steps]
    stack = {t: ground_truth_t.decode(d) for t, d in _by_tick(gts).items()}
    twin = {}

    def record(_sensors, gt):
        twin[gt.tick] = (gt.q.copy(), gt.v.copy())

    res = run_walk(InprocWalk(steps, fp.step_period_s, fp.double_support_s, fp.heel_toe, fp.torso_pitch,
                              start_s=fp.utime * 1e-6, duration_s=3.5, seed=4, noise=True,
                              state_source="estimated"), record=record)
    assert not res.fell and len(res.touchdowns) >= 2
    common = sorted(set(stack) & set(twin))
    assert len(common) >= 3000
    for t in common:
        q, v = twin[t]
        assert np.array_equal(q, stack[t].state.q) and np.array_equal(v, stack[t].state.v), f"tick {t}"
