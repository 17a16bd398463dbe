"""The long-step options of the planner (II-E heel-strike / toe push-off, Section VI's COM arc) and the
--set overrides (services/common/overrides.py) of their settings."""

import numpy as np
import pytest

from services.common.constants import GRAVITY_MPS2
from services.common.overrides import ConfigError, merge, parse_sets, set_args
from services.common.status import SUPPORT_DOUBLE
from services.controller.config import load_config
from services.planner.config import CostWeights, PlannerConfig
from services.planner.core import Planner
from services.planner.demo import straight_walk
from services.planner.gait import GaitRules


def _plan(**kw):
    """A 0.8 m walk planned with exactly these options: the gait rules (which give 0.8 m footsteps
    their own settings, tests/planner/test_gait.py) off."""
    fplan, state = straight_walk(4, 0.8, heel_toe=True, double_support=0.1)
    return Planner(PlannerConfig(gait=GaitRules(enabled=False), **kw)).plan(fplan, 0, state, True)


def test_default_options_leave_the_plan_unchanged():
    a = _plan()
    b = _plan(swing_apex_fraction=0.5, swing_descent_fraction=0.5, com_height_double_support_m=None,
              heel_toe_cop_reference=False)  # fmt: skip
    np.testing.assert_array_equal(a.plan.com_state, b.plan.com_state)
    assert len(a.plan.phases) == len(b.plan.phases)


def test_swing_holds_its_apex_and_lands_on_the_heel_last():
    r = _plan(swing_apex_fraction=0.5, swing_descent_fraction=0.8)
    p = r.plan
    step0 = [ph for ph in p.phases if ph.swing_foot >= 0 and ph.step_index == 0]
    assert len(step0) == 3  # lift, hold, descent
    lift, hold, down = step0
    T = down.t_end_s - lift.t_start_s
    assert hold.t_start_s - lift.t_start_s == pytest.approx(0.5 * T)
    assert down.t_start_s - lift.t_start_s == pytest.approx(0.8 * T)
    for t in np.linspace(hold.t_start_s, hold.t_end_s, 5):
        assert p.swing_reference(t).p[2] == pytest.approx(hold.p_world_foot[hold.swing_foot][2])
    assert [ph.heel_strike for ph in step0] == [False, False, True]
    cfg = PlannerConfig()  # the stance foot's CoP cue is at its toe (the margin inside the toe edge)
    toe_x = 0.5 * cfg.foot_length_m - cfg.heel_toe_margin_m
    assert down.cop_foot[down.stance_foot][0] == pytest.approx(toe_x)


def test_com_height_arc_and_its_vertical_force():
    cfg = dict(com_height_m=0.86, com_height_double_support_m=0.74)
    r = _plan(**cfg)
    X, u, pz = r.problem.Xref, r.problem.uref, r.problem.pz
    t = np.arange(X.shape[0]) * r.plan.dt
    for ph in r.plan.phases:
        k = (t >= ph.t_start_s + 1e-6) & (t < ph.t_end_s - 1e-6)
        if ph.support == SUPPORT_DOUBLE and ph.t_start_s > 0:
            np.testing.assert_allclose((X[:, 2] - pz)[k], 0.74, atol=1e-9)
    h = X[:, 2] - pz
    assert h.max() == pytest.approx(0.86, abs=2e-3)  # mid single support
    # u*'s Fz is the force of the height reference, m (g + h''): h'' by finite differences
    planner = Planner(PlannerConfig(gait=GaitRules(enabled=False), **cfg))
    hh, hd, hdd = planner._com_height(r.plan.phases, t)
    np.testing.assert_allclose(hh, h, atol=1e-12)
    dt = r.plan.dt
    fd = (hh[2:] - 2 * hh[1:-1] + hh[:-2]) / dt**2
    smooth = np.abs(fd - hdd[1:-1]) < 1.0  # away from the phase boundaries (kinks of the knot grid)
    assert smooth.mean() > 0.9
    np.testing.assert_allclose(fd[smooth], hdd[1:-1][smooth], atol=0.2)
    np.testing.assert_allclose(u[:, 2], r.plan.mass_kg * (GRAVITY_MPS2 + hdd[: len(u)]))


def test_heel_toe_cop_reference_follows_the_cues():
    r = _plan(heel_toe_cop_reference=True)
    flat = _plan()
    assert not np.allclose(r.problem.uref[:, :2], flat.problem.uref[:, :2])


def test_invalid_swing_fractions_are_refused():
    with pytest.raises(ValueError):
        PlannerConfig(swing_apex_fraction=0.8, swing_descent_fraction=0.5)


def test_set_overrides():
    got = parse_sets(["horizon_steps=5", "heel_toe_cop_reference=true", "foot_pitch_source=terrain"])
    assert got == {"horizon_steps": 5, "heel_toe_cop_reference": True, "foot_pitch_source": "terrain"}
    with pytest.raises(ConfigError, match="no_such_field.*known: mass_kg"):
        merge(PlannerConfig(), parse_sets(["no_such_field=1"]))
    # nested sections: SECTION.FIELD=VALUE, applied over a config's own section values
    got = parse_sets(["weights.r_cop=2000", "solver.max_iterations=7", "com_height_m=0.8"])
    assert got == {"weights": {"r_cop": 2000}, "solver": {"max_iterations": 7}, "com_height_m": 0.8}
    base = PlannerConfig(weights=CostWeights(q_z=5.0))
    cfg = merge(base, got)
    got = (cfg.weights.r_cop, cfg.weights.q_z, cfg.solver.max_iterations, cfg.com_height_m)
    assert got == (2000, 5.0, 7, 0.8)
    assert isinstance(cfg.weights.r_cop, float)  # typed: an integer given for a float field
    for bad in (["weights.nope=1"], ["nope.r_cop=1"], ["weights=1"], ["horizon_steps=1.5"]):
        with pytest.raises(ConfigError):
            merge(PlannerConfig(), parse_sets(bad))
    cfg = load_config(**parse_sets(["contact.toe_off_free_pitch=true", "contact.toe_support_length_m=0.03"]))
    assert cfg.contact.toe_off_free_pitch and cfg.contact.toe_support_length_m == 0.03
    with pytest.raises(ConfigError):
        load_config(**parse_sets(["contact.nope=1"]))


def test_controller_options_round_trip_the_command_line():
    options = {"contact": {"toe_off_free_pitch": True, "toe_support_length_m": 0.03},
               "gains": {"liftoff_blend_s": 0.35}}
    load_config(**options)
    args = set_args(options)
    assert args[:2] == ["--set", "contact.toe_off_free_pitch=true"]
    assert parse_sets(args[1::2]) == options


def test_soft_landing_approaches_the_foothold_at_constant_speed():
    """swing_landing_speed_mps: the descent hands over, with a continuous position and velocity, to
    an approach at that speed over the last swing_landing_height_m, which ends on the landing point
    at the touchdown time; the heel-strike flag covers the descent and the approach; off (0), the
    swing is the rest-to-rest one."""
    v, h = 0.3, 0.02
    soft = _plan(swing_apex_fraction=0.5, swing_descent_fraction=0.8, swing_landing_speed_mps=v,
                 swing_landing_height_m=h).plan
    rest = _plan(swing_apex_fraction=0.5, swing_descent_fraction=0.8).plan
    step = [ph for ph in soft.phases if ph.swing_foot >= 0 and ph.step_index == 1]
    old = [ph for ph in rest.phases if ph.swing_foot >= 0 and ph.step_index == 1]
    assert len(step) == len(old) + 1
    down, approach = step[-2:]
    f = approach.swing_foot
    target = approach.p_world_foot_end[f]
    np.testing.assert_allclose(target, old[-1].p_world_foot_end[f], atol=1e-12)
    assert approach.t_end_s == pytest.approx(old[-1].t_end_s)
    assert approach.t_end_s - approach.t_start_s == pytest.approx(h / v)
    for t in np.linspace(approach.t_start_s + 1e-4, approach.t_end_s - 1e-4, 7):
        s = soft.swing_reference(t)
        assert s.v[2] == pytest.approx(-v)
        assert s.p[2] == pytest.approx(target[2] + v * (approach.t_end_s - t))
    eps = 1e-6  # the join: position and velocity continuous
    a, b = soft.swing_reference(approach.t_start_s - eps), soft.swing_reference(approach.t_start_s + eps)
    np.testing.assert_allclose(a.p, b.p, atol=1e-5)
    np.testing.assert_allclose(a.v, b.v, atol=1e-3)
    assert a.p[2] == pytest.approx(target[2] + h, abs=1e-5)
    end = soft.swing_reference(approach.t_end_s - 1e-9)
    np.testing.assert_allclose(end.p, target, atol=1e-6)
    assert down.heel_strike and approach.heel_strike and not step[0].heel_strike
    # the descent's own speed peak is higher than the rest-to-rest one (it covers less height in less
    # time): the approach is what the foot meets the ground with
    def fastest(plan, ph):
        return min(plan.swing_reference(t).v[2] for t in np.linspace(ph.t_start_s, ph.t_end_s - 1e-6, 200))

    assert fastest(soft, down) < fastest(rest, old[-1]) < -v
