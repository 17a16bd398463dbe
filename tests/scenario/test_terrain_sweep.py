"""The terrain sweep (`make terrain-sweep`, services/scenario/terrain_sweep.py): its cells, a cell the
A* cannot plan refused up front with its reason, and the table and map from results."""

from __future__ import annotations

import pytest

from services.scenario import terrain_sweep as ts


def test_the_cells_cover_stairs_slopes_and_rough_seeds():
    cs = ts.cells()
    names = [c.name for c in cs]
    assert len(names) == len(set(names)) == 9 + 4 + 10
    stairs = [c for c in cs if c.kind == "stairs"]
    assert all("--stair-descend" in c.argv for c in stairs)  # up and down
    assert {c.value for c in stairs} == {(h, t) for h in ts.RISES_M for t in ts.TREADS_M}


def test_a_stair_the_a_star_cannot_climb_is_refused_up_front_with_its_reason():
    argv = ("stairs", "--stair-height", "0.3", "--stair-run", "0.4", "--stair-count", "2", "--stair-descend")
    cell = ts.Cell("stairs0.30x0.40", "stairs", argv, "0.3 m risers", (0.3, 0.4))
    r = ts.run_cell(cell)
    assert r["result"] == "refused" and r["refused_up_front"]
    assert "footstep planning failed" in r["reason"] and "A*" in r["reason"]


def test_the_pass_rate_counts_plannable_cells_and_the_map_is_written(tmp_path):
    rs = [{"cell": c.name, "kind": c.kind, "label": c.label, "result": "completed", "steps_planned": 10,
           "steps_completed": 10} for c in ts.cells()]
    rs[0] = rs[0] | {"result": "refused", "steps_planned": None, "reason": "A*: no path"}
    rs[1] = rs[1] | {"result": "fell", "steps_completed": 4}
    s = ts.summarize(rs)
    assert s["walked"] == 22 and s["completed"] == 21 and s["pass_rate"] == pytest.approx(21 / 22)
    assert s["target_met"]
    md = ts.table(rs)
    assert "21 of 22 plannable cells completed" in md and "A*: no path" in md
    png = ts.write_png(rs, tmp_path / "map.png")
    assert png.stat().st_size > 10_000
