"""The in-process harness's model of real time: the state-to-command latency as a seeded random
process (LatencyModel) and late plans; a walk under it with the controller's delay compensation."""

from __future__ import annotations

import numpy as np
import pytest

from services.scenario.inproc import InprocWalk, LatencyModel, run_walk


def test_latency_model_is_seeded_and_shaped_as_measured():
    m = LatencyModel()
    a, b = m.ticks(20000), m.ticks(20000)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, LatencyModel(seed=1).ticks(20000))
    assert a.min() >= 1
    assert np.median(a) == 2  # median 1.65 ms: applied two ticks after its sample
    assert 0.1 < np.mean(a >= 3) < 0.4  # measured: 22-30 % of the latencies over 2 ms
    assert np.corrcoef(a[:-1], a[1:])[0, 1] > 0.3  # slow ticks come in runs


def test_latency_model_parse():
    assert LatencyModel.parse("rt") == LatencyModel()
    assert LatencyModel.parse("2.5,0.2") == LatencyModel(median_ms=2.5, sigma=0.2)
    assert LatencyModel.parse("2,0.3,0.5,7").seed == 7
    with pytest.raises(ValueError):
        LatencyModel.parse("1,2,3,4,5")


@pytest.mark.slow
def test_flat_walk_under_real_time_latency_and_late_plans():
    """10 footsteps of 0.45 m, estimated state, sensor noise; every command applied as late as the
    real-time stack's latency process makes it, every plan 50 ms after its touchdown (as measured in
    `fast --realtime`): the robot must not fall and must take every footstep."""
    from services.common.pin_model import nominal_sole_xy
    from services.footsteps.core import straight

    left, _ = nominal_sole_xy()
    steps = straight(10, 0.45, 0.22, start_x=left[0])
    walk = InprocWalk(steps, 0.8, 0.15, state_source="estimated", noise=True, seed=1,
                      command_delay_ticks=1, command_latency=LatencyModel(seed=1), plan_latency_s=0.05)
    res = run_walk(walk)
    assert not res.fell, f"fell at {res.fell_t} s after {len(res.touchdowns)} touchdowns"
    assert len(res.touchdowns) == len(steps)
    for (_, foot, p), s in zip(res.touchdowns, steps, strict=True):
        assert foot == s.foot
        assert np.hypot(p[0] - s.x, p[1] - s.y) < 0.05
