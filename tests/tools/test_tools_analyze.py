"""`analyze` writes its plots and summary table (markdown + JSON) next to the log, with the
numbers the synthetic log was built with; CoP against the support polygon on known wrenches."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from services.tools import analyze


def test_analyze_writes_plots_and_summary(synth_log):
    s = analyze.analyze(synth_log)
    d = synth_log.parent
    for name in ("tracking", "timing", "forces", "cop"):
        p = d / f"analysis_{name}.png"
        assert p.exists() and p.stat().st_size > 10_000, p
    j = json.loads((d / "analysis_summary.json").read_text())
    assert j["timing"]["latency_ms"]["p50"] == pytest.approx(0.3, abs=1e-3)
    assert j["timing"]["real_time_factor"] == pytest.approx(2.0, rel=1e-2)
    assert j["timing"]["unknown_channels"] == ["SOMEONE_ELSES"]
    assert j["scenario"]["fell"] is False
    assert j["scenario"]["com_rmse_m"] > 0  # the synthetic COM sways, the desired one does not
    assert j["cop"]["outside"] == 0 and j["cop"]["samples"] == 300
    md = (d / "analysis_summary.md").read_text()
    assert "| ATLAS_SENSORS | sensors_t | 300 |" in md
    assert "| controller tick | 300 |" in md
    assert "SOMEONE_ELSES" in md
    assert s["plots"] == [str(d / f"analysis_{n}.png") for n in ("tracking", "forces", "cop", "timing")]


def test_cop_and_support_polygon_geometry():
    sq = analyze.sole_corners([1.0, 2.0, 0.0], 0.0)
    L, W = analyze.FOOT_SOLE.length, analyze.FOOT_SOLE.width
    assert np.allclose(sq.min(axis=0), [1 - L / 2, 2 - W / 2])
    assert np.allclose(sq.max(axis=0), [1 + L / 2, 2 + W / 2])
    rot = analyze.sole_corners([0.0, 0.0, 0.0], math.pi / 2)
    assert np.allclose(np.abs(rot).max(axis=0), [W / 2, L / 2])
    soles = [analyze.sole_corners([0, y, 0], 0) for y in (0.15, -0.15)]
    hull = analyze.convex_hull(np.vstack(soles))
    assert len(hull) == 4
    assert analyze.polygon_margin([0.0, 0.0], hull) == pytest.approx(L / 2)
    assert analyze.polygon_margin([L / 2 + 0.01, 0.0], hull) == pytest.approx(-0.01)

    s = analyze._Series()
    # one foot in contact at the origin, CoP 5 cm in front of the sole centre, then 20 cm (outside)
    for x in (0.05, 0.20):
        s.gt_t.append(len(s.gt_t) * 1e-3)
        s.feet.append([[0.0, 0.0, 0.0], [0.0, -0.3, 0.0]])
        s.yaw_feet.append([0.0, 0.0])
        s.wrench.append([[0.0, 0.0, 500.0, 0.0, -x * 500.0, 0.0], [0.0] * 6])
        s.contact.append([True, False])
    t, cop, margin, _ = analyze.cop_series(s)
    assert np.allclose(cop, [[0.05, 0.0], [0.20, 0.0]])
    # inside: the distance to the nearest edge (on the 0.13 m wide sole a side edge, not the toe)
    assert margin[0] == pytest.approx(min(L / 2 - 0.05, W / 2)) and margin[1] == pytest.approx(L / 2 - 0.20)
    assert margin[1] < 0


@pytest.mark.slow
def test_analyze_a_recorded_sim_log(sim_log, tmp_path):
    s = analyze.analyze(sim_log, tmp_path)
    assert (tmp_path / "analysis_summary.md").exists()
    assert s["timing"]["latency_ms"]["count"] >= 900
    assert s["scenario"]["fell"] is False  # stand_pd holds the robot for 1 s
    assert s["cop"]["samples"] >= 900
