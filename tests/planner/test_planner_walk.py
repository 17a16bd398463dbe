"""The planner on whole walks: CoP inside the support polygon, a 0.2 m step up, refused footsteps,
the contact schedule and the swing / orientation outputs (Section II, II-E, IV-A)."""

import math

import numpy as np
import pytest
from scipy.spatial import Delaunay

from services.common.constants import GRAVITY_MPS2
from services.common.support import convex_hull, halfplanes
from services.common.walking_plan import quat_from_rpy, quat_to_matrix
from services.planner.config import CostWeights, PlannerConfig
from services.planner.core import ComFeetState, Footstep, FootstepPlan, Planner
from services.planner.demo import straight_walk
from services.planner.gait import GaitRules

try:
    from services.common.atlas_model import FOOT_SOLE

    FOOT_LENGTH_M, FOOT_WIDTH_M = FOOT_SOLE.length, FOOT_SOLE.width
except ImportError:  # fallback sole size if the model module is missing
    FOOT_LENGTH_M, FOOT_WIDTH_M = 0.26, 0.13


def sole_corners(p, quat):
    """(4, 2) xy corners of a sole centred at p with orientation quat."""
    R = quat_to_matrix(quat)
    hl, hw = 0.5 * FOOT_LENGTH_M, 0.5 * FOOT_WIDTH_M
    return np.array(
        [(p + R @ np.array([sx * hl, sy * hw, 0.0]))[:2] for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    )


def support_polygon(phase, t):
    """xy points whose convex hull is the support polygon at time t of a phase."""
    feet = [f for f in (0, 1) if phase.swing_foot != f]
    pts = [sole_corners(phase.p_world_foot_end[f], phase.quat_world_foot_end[f]) for f in feet]
    return np.vstack(pts)


def _distance_outside(plan) -> float:
    """The largest distance [m] of the plan's CoP u* outside its knot's support polygon (< 0: inside)."""
    worst = -math.inf
    for k in range(plan.num_knots - 1):
        ph = plan.phase_at(k * plan.dt)
        A, b = halfplanes(convex_hull(support_polygon(ph, k * plan.dt)))
        worst = max(worst, float((A @ plan.com_control[k, :2] - b).max()))
    return worst


@pytest.mark.parametrize("w_cop_bound", [0.0, 1e6])
def test_cop_bounds_hold_a_lagging_com_plan_inside_the_feet(w_cop_bound):
    """The replan at a touchdown where the COM is 5 cm behind its plan and 0.2 m/s slower: the DDP's
    CoP that catches up goes 6 cm behind the trailing heel without the CoP bounds (their weight 0);
    with them (weight 1e6) it stays within 2 mm of the support polygon (ddp.CopBounds)."""
    cfg = PlannerConfig(weights=CostWeights(w_cop_bound=w_cop_bound))
    fplan, state = straight_walk(6, 0.45)
    planner = Planner(cfg)
    first = planner.plan(fplan, 0, state).plan
    t_td = max(p.t_end_s for p in first.phases if p.swing_foot >= 0 and p.step_index == 0)
    i_ds = next(i for i, p in enumerate(first.phases) if p.t_start_s >= t_td - 1e-9)
    X = first.com_reference(t_td).copy()
    X[0] -= 0.05
    X[3] -= 0.2
    st = ComFeetState(first.t0_utime + int(round(t_td * 1e6)), X, first.phases[i_ds].p_world_foot_end,
                      first.phases[i_ds].quat_world_foot_end)
    res = planner.plan(fplan, 1, st, from_standing=False, previous=first)
    assert res.plan.status == 0 and res.solution.converged
    if w_cop_bound > 0:
        assert _distance_outside(res.plan) <= 0.002
    else:
        assert _distance_outside(res.plan) > 0.03


@pytest.mark.parametrize("step_length", [0.3, 0.5])
def test_planned_cop_stays_inside_the_support_polygon(step_length):
    fplan, state = straight_walk(6, step_length)  # flat-foot CoP references: the gait rules off
    planner = Planner(PlannerConfig(horizon_steps=6, gait=GaitRules(enabled=False)))
    res = planner.plan(fplan, 0, state)
    plan = res.plan
    assert plan.status == 0
    outside = []
    for k in range(plan.num_knots - 1):
        t = k * plan.dt
        ph = plan.phase_at(t)
        hull = Delaunay(support_polygon(ph, t))
        cop = plan.com_control[k, :2]
        if hull.find_simplex(cop) < 0:
            outside.append((t, cop))
    assert not outside, outside[:5]
    # and the CoP deviation from the foot centre (the ankle torque) stays small in single support
    dev = [
        np.linalg.norm(plan.com_control[k, :2] - ph.p_world_foot[ph.stance_foot][:2])
        for k in range(plan.num_knots - 1)
        if (ph := plan.phase_at(k * plan.dt)).stance_foot >= 0
    ]
    assert max(dev) < 0.25 * FOOT_WIDTH_M


def step_up_plan(height=0.2):
    """Two steps onto a block of `height` [m] 0.4 m ahead, then one more on top."""
    w = 0.125
    steps = (
        Footstep(0, (0.4, w, height), 0.0),
        Footstep(1, (0.8, -w, height), 0.0),
        Footstep(0, (0.8, w, height), 0.0),
    )
    fplan = FootstepPlan(steps, 0.8, 0.15, plan_id=3)
    state = ComFeetState(
        0,
        np.array([0, 0, PlannerConfig().com_height_m, 0, 0, 0]),
        np.array([[0, w, 0.0], [0, -w, 0.0]]),
        np.array([[0, 0, 0, 1.0]] * 2),
    )
    return fplan, state


def test_step_up_gives_a_smooth_rise_in_com_height():
    fplan, state = step_up_plan(0.2)
    res = Planner(PlannerConfig(), height_fn=lambda x, y: 0.2 if x > 0.2 else 0.0).plan(fplan, 0, state)
    plan, sol = res.plan, res.solution
    assert plan.status == 0 and sol.converged
    z = plan.com_state[:, 2]
    zd = plan.com_state[:, 5]
    zdd = np.diff(zd) / plan.dt
    h = PlannerConfig().com_height_m
    assert z[0] == pytest.approx(h)
    assert z[-1] == pytest.approx(h + 0.2, abs=0.01)  # ends at the nominal height above the block
    assert np.all(np.diff(z) > -1e-3)  # rises without dipping
    assert np.max(np.abs(zdd)) < 0.2 * GRAVITY_MPS2  # smooth: bounded vertical acceleration
    assert np.max(np.abs(np.diff(zdd))) * plan.dt < 0.05 * GRAVITY_MPS2  # no jumps
    Fz = plan.com_control[:, 2] / (plan.mass_kg * GRAVITY_MPS2)
    assert 0.8 < Fz.min() and Fz.max() < 1.2
    # the rise happens while stepping up, not before the first step or after the end
    t_first_lift = plan.phases[1].t_start_s
    assert np.ptp(z[: int(t_first_lift / plan.dt) // 2]) < 0.01
    # the first swing clears the block: apex above the block top plus the clearance
    apex = plan.phases[1].p_world_foot_end[0][2]
    assert apex == pytest.approx(0.2 + PlannerConfig().swing_clearance_m)


def _walk(**overrides):
    fplan, state = straight_walk(4, 0.3)
    steps = list(fplan.steps)
    for i, s in overrides.get("steps", {}).items():
        steps[i] = s
    fplan = FootstepPlan(tuple(steps), overrides.get("period", 0.8), overrides.get("ds", 0.15), plan_id=5)
    return fplan, state


@pytest.mark.parametrize(
    "case, keyword",
    [
        ({"steps": {1: Footstep(1, (1.3, -0.125, 0.0), 0.0)}}, "too long"),
        ({"steps": {0: Footstep(0, (0.3, 0.125, 0.35), 0.0)}}, "too high"),
        ({"steps": {1: Footstep(0, (0.6, 0.125, 0.0), 0.0)}}, "out of order"),
        ({"steps": {2: Footstep(0, (float("nan"), 0.125, 0.0), 0.0)}}, "non-finite"),
        ({"steps": {1: Footstep(1, (0.6, 0.3, 0.0), 0.0)}}, "crosses"),
        ({"steps": {1: Footstep(2, (0.6, -0.125, 0.0), 0.0)}}, "foot 2"),
        ({"period": float("nan")}, "non-finite timing"),
        ({"ds": 0.9}, "double support"),
    ],
)
def test_bad_footsteps_are_refused_with_a_reason(case, keyword):
    fplan, state = _walk(**case)
    plan = Planner().plan(fplan, 0, state).plan
    assert plan.status == 1
    assert keyword in plan.status_reason
    assert plan.num_knots == 0 and plan.plan_id == 5


def test_first_step_too_far_from_the_current_stance_foot_is_refused():
    fplan, state = straight_walk(3, 0.3)
    state.p_world_foot[1] = [-0.8, -0.125, 0.0]  # right (stance) foot far behind
    plan = Planner().plan(fplan, 0, state).plan
    assert plan.status == 1 and "too long" in plan.status_reason


def test_schedule_timing_and_phases():
    """Uniform timing (II): initial weight shift, then per step two single-support halves and a
    double support; the last step ends in the final double support; 3 steps per replan (IV-A)."""
    cfg = PlannerConfig()
    fplan, state = straight_walk(5, 0.3, period=0.8, double_support=0.2)
    plan = Planner(cfg).plan(fplan, 0, state).plan
    ph = plan.phases
    assert [p.support for p in ph] == [0, 2, 2, 0, 1, 1, 0, 2, 2, 0]  # ends after the 3rd step
    assert [p.swing_foot for p in ph] == [-1, 0, 0, -1, 1, 1, -1, 0, 0, -1]
    assert ph[0].duration == pytest.approx(cfg.first_double_support_s)
    for i in (1, 4, 7):
        assert ph[i].duration + ph[i + 1].duration == pytest.approx(0.6)
        assert ph[i + 2].duration == pytest.approx(0.2)
    for a, b in zip(ph[:-1], ph[1:], strict=True):
        assert a.t_end_s == pytest.approx(b.t_start_s)
    assert plan.num_knots == int(round(ph[-1].t_end_s / plan.dt)) + 1
    assert plan.num_steps_remaining == 4
    # the last footstep of the plan is inside the window: final double support to rest
    res = Planner(cfg).plan(
        fplan,
        3,
        ComFeetState(0, state.X, np.array([[0.9, 0.125, 0], [0.6, -0.125, 0]]), state.quat_world_foot),
        from_standing=False,
    )
    p2 = res.plan
    assert p2.status == 0, p2.status_reason
    assert p2.phases[-1].t_end_s - p2.phases[-3].t_end_s == pytest.approx(cfg.final_double_support_s)
    assert p2.phases[-1].support == p2.phases[-2].support == 0
    assert p2.is_final and p2.num_steps_remaining == 1 and not plan.is_final
    X_end = p2.com_state[-1]
    mid = 0.5 * (p2.phases[-1].p_world_foot_end[0] + p2.phases[-1].p_world_foot_end[1])
    assert np.linalg.norm(X_end[:2] - mid[:2]) < 0.03  # comes to rest between the feet
    assert np.linalg.norm(X_end[3:]) < 0.05


def test_swing_splines_hit_the_footholds_with_zero_velocity_and_acceleration():
    fplan, state = straight_walk(4, 0.4)
    plan = Planner().plan(fplan, 0, state).plan
    for i in range(3):
        step = fplan.steps[i]
        halves = [p for p in plan.phases if p.swing_foot >= 0 and p.step_index == i]
        assert len(halves) == 2
        lift, land = halves
        start = lift.p_world_foot[step.foot]
        for t, target in ((lift.t_start_s, start), (land.t_end_s, step.p)):
            ref = plan.swing_reference(t - 1e-12 if t == land.t_end_s else t)
            np.testing.assert_allclose(ref.p, target, atol=1e-9)
            np.testing.assert_allclose(ref.v, 0.0, atol=1e-6)
            np.testing.assert_allclose(ref.a, 0.0, atol=1e-4)
        # continuous through the apex, which is the clearance above the footholds
        a = plan.swing_reference(lift.t_end_s - 1e-9)
        b = plan.swing_reference(land.t_start_s + 1e-9)
        np.testing.assert_allclose(a.p, b.p, atol=1e-6)
        np.testing.assert_allclose(a.v, b.v, atol=1e-5)
        assert a.p[2] == pytest.approx(max(start[2], step.p[2]) + PlannerConfig().swing_clearance_m)


def test_orientations_follow_yaw_and_torso_averages_the_feet():
    """Section II: foot orientation from the footstep yaw; torso yaw the mean of consecutive footsteps'."""
    w = 0.125
    steps = (Footstep(0, (0.3, w, 0.0), 0.3), Footstep(1, (0.5, -w + 0.05, 0.0), 0.3))
    fplan = FootstepPlan(steps, 0.8, 0.15, torso_pitch=0.1)
    state = ComFeetState(
        0,
        np.array([0, 0, 1.0, 0, 0, 0]),
        np.array([[0, w, 0.0], [0, -w, 0.0]]),
        np.array([[0, 0, 0, 1.0]] * 2),
    )
    plan = Planner().plan(fplan, 0, state).plan
    land = [p for p in plan.phases if p.swing_foot == 0][-1]
    q, w_, a = plan.foot_orientation(land.t_end_s, 0)
    R = quat_to_matrix(q)
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(0.3)
    np.testing.assert_allclose(w_, 0, atol=1e-9)
    qt, _, _ = plan.torso_orientation(land.t_end_s)
    Rt = quat_to_matrix(qt)
    assert math.atan2(Rt[1, 0], Rt[0, 0]) == pytest.approx(0.15)  # mean of 0.3 and 0
    assert math.asin(-Rt[2, 0]) == pytest.approx(0.1)  # the task pitch
    qt2, _, _ = plan.torso_orientation(plan.duration)
    assert math.atan2(quat_to_matrix(qt2)[1, 0], quat_to_matrix(qt2)[0, 0]) == pytest.approx(0.3)


def test_heel_strike_and_toe_off_cues():
    fplan, state = straight_walk(4, 0.6, heel_toe=True)  # 0.6 m ahead, three times; then feet together
    planner = Planner()
    plan = planner.plan(fplan, 0, state).plan
    cfg = planner.config  # the long strides' settings (services/planner/gait.py)
    assert cfg.heel_strike_pitch_rad == PlannerConfig().gait.long_stride.heel_strike_pitch_rad
    land = [p for p in plan.phases if p.heel_strike]
    assert len(land) == 3 and {p.step_index for p in land} == {0, 1, 2}
    for ph in land:
        f = ph.swing_foot
        R = quat_to_matrix(ph.quat_world_foot_end[f])
        assert math.asin(-R[2, 0]) == pytest.approx(-cfg.heel_strike_pitch_rad)  # toe up
        heel = ph.p_world_foot_end[f] + R @ np.array([-0.5 * cfg.foot_length_m, 0, 0])
        assert heel[2] == pytest.approx(fplan.steps[ph.step_index].p[2], abs=1e-9)  # heel on the ground
        i = plan.phases.index(ph)
        ds = plan.phases[i + 1]
        assert ds.support == 0 and ds.cop_foot[f][0] < 0  # CoP on the heel ...
        t_mid = 0.5 * (ds.t_start_s + ds.t_end_s)
        nxt = plan.phases[i + 2] if i + 2 < len(plan.phases) else None
        if nxt is not None:
            assert ds.toe_off and ds.cop_foot[1 - f][0] > 0  # trailing foot on its toe
            assert ds.cop_foot[f][0] < plan.cop_foot_at(t_mid, f)[0] < 0  # ... moving to the middle


def test_a_footstep_shorter_than_the_heel_strike_advance_lands_flat():
    """II-E 1 applies to long steps: footsteps landing less than heel_strike_min_advance_m ahead of
    the stance foot land flat, with the CoP cue in the middle, also in a heel_toe plan."""
    cfg = PlannerConfig()
    fplan, state = straight_walk(4, cfg.heel_strike_min_advance_m - 0.05, heel_toe=True)
    plan = Planner(cfg).plan(fplan, 0, state).plan
    assert not any(p.heel_strike for p in plan.phases)
    for ph in plan.phases:
        if ph.swing_foot >= 0:
            R = quat_to_matrix(ph.quat_world_foot_end[ph.swing_foot])
            assert math.asin(-R[2, 0]) == pytest.approx(0.0, abs=1e-12)
    assert any(p.toe_off for p in plan.phases)  # the trailing foot still pushes off from its toe


def _ramp_walk(x0: float, angle: float, ramp_from: float = -math.inf, ramp_to: float = math.inf):
    """Footsteps 0.35 m apart from x0 over z = h(x): flat, a ramp of `angle` [rad] (toe-up pitch
    -angle) between ramp_from and ramp_to, flat again."""

    def h(x):
        return math.tan(angle) * (min(max(x, ramp_from), ramp_to) - max(ramp_from, 0.0))

    def pitch(x):
        return -angle if ramp_from < x < ramp_to else 0.0

    w = 0.1
    xs = [x0 + 0.35 * (i + 1) for i in range(4)]
    steps = tuple(Footstep(i % 2, (x, -w if i % 2 else w, h(x)), 0.0, pitch(x)) for i, x in enumerate(xs))
    q = quat_from_rpy(0.0, pitch(x0), 0.0)
    state = ComFeetState(0, np.array([x0, 0, h(x0) + 0.78, 0, 0, 0]),
                         np.array([[x0, w, h(x0)], [x0, -w, h(x0)]]), np.array([q, q]))  # fmt: skip
    return FootstepPlan(steps, 0.8, 0.15), state, h


# plain ramps up and down; the convex edges at the top of a ramp up and the start of a ramp down;
# the concave edges at the start of a ramp up and the bottom of a ramp down
@pytest.mark.parametrize("angle, ramp_from, ramp_to", [
    (0.4, -math.inf, math.inf), (-0.4, -math.inf, math.inf), (0.4, -math.inf, 1.9), (-0.4, 1.5, math.inf),
    (0.4, 1.5, math.inf), (-0.4, -math.inf, 1.9)])  # fmt: skip
def test_chord_swing_stays_above_the_ramp_and_ends_below_the_foothold(angle, ramp_from, ramp_to):
    """swing_height_profile "chord": on a 0.4 rad ramp the swing sole centre rises no higher than
    the clearance above the ramp (the "apex" profile lifts it a stride's rise above the lower
    foothold), clears the ground by the clearance at mid-swing, also across a ramp's edge, and ends
    swing_land_depth_m below its foothold with zero velocity."""
    # exactly this profile and clearance: the gait rules (which may call an edge's footholds uneven) off
    cfg = PlannerConfig(swing_height_profile="chord", horizon_steps=4, gait=GaitRules(enabled=False))
    fplan, state, h = _ramp_walk(1.0, angle, ramp_from, ramp_to)
    plan = Planner(cfg).plan(fplan, 0, state).plan
    assert plan.status == 0
    for i, step in enumerate(fplan.steps):
        lift, land = [p for p in plan.phases if p.swing_foot >= 0 and p.step_index == i]
        gaps = []
        for t in np.linspace(lift.t_start_s, land.t_end_s - 1e-9, 60):
            ref = plan.swing_reference(t)
            gaps.append(ref.p[2] - h(ref.p[0]))
        gaps = np.array(gaps)
        assert gaps.min() > -cfg.swing_land_depth_m - 1e-6, (i, gaps.min())
        mid = plan.swing_reference(lift.t_end_s)
        assert mid.p[2] - h(mid.p[0]) >= cfg.swing_clearance_m - 0.01
        if math.isinf(ramp_from) and math.isinf(ramp_to):  # a plain ramp: the clearance above it, no more
            assert gaps.max() <= cfg.swing_clearance_m + 1e-6
        else:  # across an edge the footholds' planes meet there, not far above it
            assert gaps.max() <= 2 * cfg.swing_clearance_m
        end = plan.swing_reference(land.t_end_s - 1e-12)
        assert end.p[2] == pytest.approx(step.p[2] - cfg.swing_land_depth_m, abs=1e-9)
        np.testing.assert_allclose(end.v, 0.0, atol=1e-6)


def test_feet_yawed_beyond_the_hip_yaw_range_are_refused():
    """Toe-in is limited by the two hip-yaw joints' inward limits (2 x 0.174 rad), toe-out by the
    outward ones; within the range the same footsteps are accepted."""
    cfg = PlannerConfig()
    lo, hi = cfg.limits.feet_relative_yaw_range_rad
    assert lo == pytest.approx(-0.348716) and hi == pytest.approx(1.573588)
    _, state = straight_walk(2, 0.3)
    for yaw, ok in ((0.3, True), (-0.3, True), (-0.4, False), (0.4, True)):
        # the left foot lands with `yaw` relative to the right (stance) foot: negative is toe-in
        fplan = FootstepPlan((Footstep(0, (0.3, 0.125, 0.0), yaw), Footstep(1, (0.3, -0.125, 0.0), yaw)),
                             0.8, 0.15, plan_id=2)
        plan = Planner().plan(fplan, 0, state).plan
        if ok:
            assert plan.status == 0, (yaw, plan.status_reason)
        else:
            assert plan.status == 1 and "toe-in" in plan.status_reason and "hip yaw" in plan.status_reason


def test_a_footstep_faster_than_walking_allows_is_refused():
    """The Froude bound v <= sqrt(g h) (2.77 m/s at the 0.78 m COM height): a swing foot that travels
    1.7 m in a 0.3 s step (0.85 m steps) moves the COM 2.83 m/s; 0.8 m steps (1.6 m, 2.67 m/s) pass."""
    from services.footsteps.core import straight
    from services.planner.core import FootstepError, validate_footsteps

    cfg = PlannerConfig()
    feet = np.array([[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]])

    def plan(length):
        return FootstepPlan(tuple(Footstep(s.foot, (s.x, s.y, 0.0), 0.0) for s in straight(4, length, 0.22)),
                            0.3, 0.05)

    validate_footsteps(plan(0.8), 0, feet, cfg)
    with pytest.raises(FootstepError, match="footstep 2: too fast, mean COM speed 2.83 m/s"):
        validate_footsteps(plan(0.85), 0, feet, cfg)


def test_a_step_down_holds_the_swing_apex_longer_and_lowers_the_com_during_the_swing():
    """A footstep 0.2 m down from a level tread (the stairs gait rules' step-down settings): the swing
    holds its apex to 80 % of the single support, and the COM reference comes down by the whole drop
    during that single support (Planner._step_down_offset), with its rate and acceleration the
    derivatives of the offset."""
    w, top = 0.11, 0.2
    steps = (Footstep(0, (0.3, w, 0.0), 0.0), Footstep(1, (0.3, -w, 0.0), 0.0))
    fplan = FootstepPlan(steps, 0.8, 0.25, plan_id=4)
    h = PlannerConfig().com_height_m
    state = ComFeetState(0, np.array([0.0, 0.0, top + h, 0, 0, 0]), np.array([[0, w, top], [0, -w, top]]),
                         np.array([[0, 0, 0, 1.0]] * 2))
    cfg = PlannerConfig(swing_step_down_descent_fraction=0.8, com_step_down_share=1.0,
                        gait=GaitRules(enabled=False))
    planner = Planner(cfg)
    plan = planner.plan(fplan, 0, state).plan
    assert plan.status == 0
    ss = [ph for ph in plan.phases if ph.swing_foot == 0 and ph.step_index == 0]
    t0, t1 = ss[0].t_start_s, ss[-1].t_end_s
    assert ss[-1].t_start_s == pytest.approx(t0 + 0.8 * (t1 - t0))  # the descent starts at 80 %
    # the reference: down by the drop over the single support, the height above the lower tread at
    # the touchdown
    t = np.arange(plan.num_knots) * plan.dt
    Xref, *_ = planner.references(list(plan.phases), plan.num_knots - 1, True)
    k0, k1 = int(round(t0 / plan.dt)), int(round(t1 / plan.dt))
    assert Xref[k0, 2] == pytest.approx(top + h, abs=1e-6)
    assert Xref[k1 - 1, 2] == pytest.approx(h, abs=0.005)
    assert plan.com_state[k1, 2] < top + h - 0.1  # the planned COM follows it down
    # the offset's rate and acceleration are its derivatives (central differences)
    o, od, odd = planner._step_down_offset(list(plan.phases), t)
    sel = slice(k0 + 2, k1 - 2)
    assert np.allclose(np.gradient(o, plan.dt)[sel], od[sel], atol=2e-3)
    assert np.allclose(np.gradient(od, plan.dt)[sel], odd[sel], atol=5e-2)
    assert o.min() == pytest.approx(-top, abs=1e-3) and np.all(o <= 0.0)
    # without the settings (the planner's defaults) neither happens
    plain = Planner(PlannerConfig(gait=GaitRules(enabled=False))).plan(fplan, 0, state).plan
    ss0 = [ph for ph in plain.phases if ph.swing_foot == 0 and ph.step_index == 0]
    assert ss0[-1].t_start_s == pytest.approx(t0 + 0.5 * (t1 - t0))


def test_a_step_up_lifts_the_foot_straight_up_before_it_moves_forward():
    """swing_step_up_lift_fraction (the stairs gait's): over the first 12 % of a footstep up the swing
    foot rises with x and y held, then the rest of the swing continues smoothly from there."""
    fplan, state = step_up_plan(0.2)
    cfg = PlannerConfig(swing_step_up_lift_fraction=0.12, gait=GaitRules(enabled=False))
    plan = Planner(cfg, height_fn=lambda x, y: 0.2 if x > 0.2 else 0.0).plan(fplan, 0, state).plan
    assert plan.status == 0
    ss = [ph for ph in plan.phases if ph.swing_foot == 0 and ph.step_index == 0]
    T = ss[-1].t_end_s - ss[0].t_start_s
    lift = ss[0]
    assert lift.duration == pytest.approx(0.12 * T)
    cx, cy, cz = lift.swing_coeffs
    assert np.all(cx[1:] == 0.0) and np.all(cy[1:] == 0.0) and cz[3] > 0.0  # held in x, y; rising
    # continuous in position across the boundary, and the foot still rising after it
    nxt = ss[1]
    assert np.allclose(lift.p_world_foot_end[0], nxt.p_world_foot[0])
    assert nxt.p_world_foot_end[0][0] > nxt.p_world_foot[0][0]
    assert nxt.p_world_foot_end[0][2] > lift.p_world_foot_end[0][2]
