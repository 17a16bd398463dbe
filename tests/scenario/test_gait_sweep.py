"""The gait sweep (`make gait-sweep`, services/scenario/gait_sweep.py): its CI-sized slice over the
whole stack, and how a report becomes a cell's result."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import pytest

from services.scenario import gait_sweep as gs


def test_the_grid_and_the_extra_cells():
    names = [c.name for c in gs.cells()]
    assert len(names) == 25 and len(set(names)) == 25
    assert sum(c.kind == "grid" for c in gs.cells()) == 20
    assert set(gs.CI_CELLS) <= set(names)


@pytest.mark.parametrize("report, result", [
    ({"fell": False, "steps_planned": 12, "steps_completed": 12}, "completed"),
    ({"fell": False, "steps_planned": 12, "steps_completed": 11}, "incomplete"),
    ({"fell": True, "steps_planned": 12, "steps_completed": 12}, "fell"),
    ({"fell": False, "steps_planned": 12, "steps_completed": 12,
      "services_exited_early": {"planner": {}}}, "error"),
    # a refusal in the run (replanned from feet that landed off their footholds) is a walk that did
    # not complete; only a refusal up front counts apart
    ({"fell": False, "steps_planned": 12, "steps_completed": 4,
      "plans_refused": [{"plan_id": 1, "reason": "footstep 7: too long"}]}, "incomplete"),
    ({"fell": True, "steps_planned": 12, "steps_completed": 4,
      "plans_refused": [{"plan_id": 1, "reason": "footstep 7: too long"}]}, "fell"),
    ({"fell": None, "error": "boom"}, "error"),
])  # fmt: skip
def test_a_cell_completes_only_by_the_reports_definitions(report, result):
    assert gs.classify(report)[0] == result


def test_the_pass_rate_leaves_refused_cells_out():
    rs = [{"result": "completed"}] * 19 + [{"result": "fell"}] + [{"result": "refused"}] * 5
    s = gs.summarize(rs)
    assert s["walked"] == 20 and s["pass_rate"] == pytest.approx(0.95) and s["target_met"]


def test_a_cell_beyond_the_robot_s_reach_is_refused_up_front_with_its_reason():
    cell = gs.Cell("L1.60_T0.80", "grid", ("--step-length", "1.6", "--period", "0.8"), 1.6, 0.8)
    r = gs.run_cell(cell, gs.CI_STEPS, seed=1)
    assert r["result"] == "refused" and r["refused_up_front"]
    assert "the planner refuses this footstep plan" in r["reason"] and "too long" in r["reason"]


@pytest.mark.slow
def test_ci_slice_walks_its_cells_to_the_last_footstep(tmp_path):
    """Four cells of the sweep, 4 footsteps each, two stacks at once (as `make gait-sweep`); 0.7 m
    steps walk with the long strides' gait the planner's rules give them (services/planner/gait.py)."""
    todo = [c for c in gs.cells() if c.name in gs.CI_CELLS]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda c: gs.run_cell(c, gs.CI_STEPS, seed=1, timeout_s=600), todo))
    by = {r["cell"]: r for r in results}
    for name in ("L0.35_T0.80", "L0.70_T0.80", "side0.20", "turn0.40"):
        r = by[name]
        assert r["result"] == "completed", json.dumps(r, indent=1)
        assert r["steps_completed"] == r["steps_planned"] == gs.CI_STEPS
    png = gs.write_png(results, tmp_path / "map.png")
    assert png.stat().st_size > 1000
    assert "4 of 4 cells walked completed" in gs.table(results)
