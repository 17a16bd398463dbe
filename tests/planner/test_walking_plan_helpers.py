"""WalkingPlan (services/common/walking_plan.py): LCM round trip and the controller's helpers."""

import math

import numpy as np
import pytest

from services.common.walking_plan import (
    WalkingPlan,
    decode_plan,
    encode_plan,
    plan_is_finite,
    point_mass_acceleration,
    quat_from_rpy,
    quat_to_matrix,
    quintic_eval,
    quintic_rest_to_rest,
    quintic_shift,
    slerp,
    slerp_motion,
)
from services.planner.core import Planner
from services.planner.demo import straight_walk


@pytest.fixture(scope="module")
def plan():
    fplan, state = straight_walk(4, 0.4, heel_toe=True)
    p = Planner().plan(fplan, 0, state).plan
    assert p.status == 0
    return p


def _same(a, b, where=""):
    import dataclasses

    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "phases":
            assert len(x) == len(y)
            for i, (p, r) in enumerate(zip(x, y, strict=True)):
                _same(p, r, f"phase {i} ")
            continue
        assert type(x) is type(y), f"{where}{f.name}: {type(x)} vs {type(y)}"
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f"{where}{f.name}"
        assert np.array_equal(x, y), f"{where}{f.name}"


def test_fast_decode_equals_the_generated_decode(plan):
    """decode_plan (struct + numpy views) gives what WalkingPlan.from_lcm(walking_plan_t.decode()) gives:
    the same fields, types, dtypes, shapes and values, and the finite flag of plan_is_finite."""
    import copy

    from atlas_lcm import walking_plan_t

    plan = copy.deepcopy(plan)
    plan.status_reason = "footstep 3: unicode \u00b0 kept"
    plan.adjusted_step_index, plan.p_world_sole_adjusted = 1, np.array([1.0, -0.1, 0.02])
    data = plan.encode()
    ref = WalkingPlan.from_lcm(walking_plan_t.decode(data))
    fast, finite = decode_plan(data)
    _same(ref, fast)
    assert finite and plan_is_finite(ref)
    assert fast._Xl == ref._Xl and fast._Kl == ref._Kl and fast._ul == ref._ul
    empty = WalkingPlan(status=1, status_reason="refused")
    _same(WalkingPlan.from_lcm(walking_plan_t.decode(empty.encode())), decode_plan(empty.encode())[0])


def test_fast_encode_gives_the_generated_bytes(plan):
    """encode_plan (WalkingPlan.encode) packs exactly the bytes of the lcm-gen class's encode."""
    import copy

    p = copy.deepcopy(plan)
    p.status_reason = "refused: footstep 2 \u00b0"
    p.adjusted_step_index, p.p_world_sole_adjusted = 2, np.array([0.9, 0.1, -0.01])
    p.phases[1].heel_strike = True
    assert encode_plan(p) == p.to_lcm().encode() == p.encode()
    empty = WalkingPlan(status=2, status_reason="")
    assert encode_plan(empty) == empty.to_lcm().encode()


@pytest.mark.parametrize("where", ["knot", "phase", "sole"])
def test_fast_decode_flags_a_non_finite_number(plan, where):
    import copy

    bad = copy.deepcopy(plan)
    if where == "knot":
        bad.com_gain[3, 1, 2] = np.nan
    elif where == "phase":
        bad.phases[2].swing_coeffs[1, 4] = np.inf
    else:
        bad.p_world_sole_nominal = np.array([0.0, np.nan, 0.0])
    bad._prepare()
    got, finite = decode_plan(bad.encode())
    assert not finite and not plan_is_finite(got)


def test_fast_decode_refuses_bytes_that_are_not_a_plan(plan):
    data = plan.encode()
    for junk, reason in ((data[:-5], "truncated|bytes"), (data + b"\0", "bytes"),
                         (b"\1" * 8 + data[8:], "fingerprint"), (b"", "truncated")):
        with pytest.raises(ValueError, match=reason):
            decode_plan(junk)


def test_lcm_round_trip_is_exact(plan):
    from atlas_lcm import walking_plan_t

    msg = walking_plan_t.decode(plan.encode())
    back = WalkingPlan.from_lcm(msg)
    assert back.num_knots == plan.num_knots and back.num_phases == plan.num_phases
    np.testing.assert_array_equal(back.com_state, plan.com_state)
    np.testing.assert_array_equal(back.com_control, plan.com_control)
    np.testing.assert_array_equal(back.com_gain, plan.com_gain)
    for a, b in zip(back.phases, plan.phases, strict=True):
        for name in ("t_start_s", "t_end_s", "support", "swing_foot", "step_index", "heel_strike", "toe_off"):
            assert getattr(a, name) == getattr(b, name)
        for name in ("p_world_foot", "quat_world_foot", "p_world_foot_end", "quat_world_foot_end",
                     "swing_coeffs", "quat_world_torso_start", "quat_world_torso_end", "cop_foot"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # K is row-major 3 x 6 in the message
    np.testing.assert_array_equal(np.asarray(msg.com_gain[5]).reshape(3, 6), plan.com_gain[5])
    assert WalkingPlan.from_lcm(plan.encode()).num_knots == plan.num_knots  # bytes accepted too


def test_com_policy_is_the_local_linear_policy(plan):
    """u = u0 - K (X - Xp) (II-A) and the point-mass acceleration under it (IV-B)."""
    k = 57
    t = k * plan.dt
    Xp = plan.com_reference(t)
    np.testing.assert_allclose(Xp, plan.com_state[k])
    u, a = plan.com_policy(t, Xp)
    np.testing.assert_allclose(u, plan.com_control[k])
    dX = np.array([0.01, -0.02, 0.005, 0.1, 0.0, -0.05])
    u2, a2 = plan.com_policy(t, Xp + dX)
    np.testing.assert_allclose(u2, plan.com_control[k] - plan.com_gain[k] @ dX)
    np.testing.assert_allclose(a2, point_mass_acceleration(Xp + dX, u2, plan.support_height(t), plan.mass_kg))
    # the planned knots follow the planned accelerations (symplectic Euler of the planner)
    v_next = plan.com_state[k, 3:] + a * plan.dt
    np.testing.assert_allclose(v_next, plan.com_state[k + 1, 3:], atol=1e-9)
    # between knots: linear interpolation; after the horizon: the last knot
    um, _ = plan.com_policy(t + 0.5 * plan.dt, plan.com_reference(t + 0.5 * plan.dt))
    np.testing.assert_allclose(um, 0.5 * (plan.com_control[k] + plan.com_control[k + 1]), atol=1e-9)
    np.testing.assert_allclose(plan.com_reference(plan.duration + 5.0), plan.com_state[-1])


def test_phase_lookup_and_finish(plan):
    assert plan.phase_at(-1.0) is plan.phases[0]
    assert plan.phase_at(0.0) is plan.phases[0]
    ph = plan.phases[3]
    assert plan.phase_at(ph.t_start_s) is ph
    assert plan.phase_at(0.5 * (ph.t_start_s + ph.t_end_s)) is ph
    assert not plan.is_finished(plan.duration - 1e-3)
    assert plan.is_finished(plan.duration)
    assert plan.rel_time(plan.t0_utime + 1_500_000) == pytest.approx(1.5)


def test_support_height_is_what_the_planner_used():
    from services.planner.demo import stairs_height_fn

    fplan, state = straight_walk(4, 0.4, stair_height=0.15, stair_run=0.4)
    res = Planner(height_fn=stairs_height_fn(0.15, 0.4)).plan(fplan, 0, state)
    p = res.plan
    pz = np.array([p.support_height(k * p.dt) for k in range(p.num_knots)])
    np.testing.assert_allclose(pz, res.problem.pz, atol=1e-12)
    assert pz.max() > 0.3  # climbs (the truncated window ends between the 0.3 and 0.45 m stairs)


def test_quintic_endpoints_and_shift():
    c = quintic_rest_to_rest(0.2, 1.1, 0.6)
    for s, p in ((0.0, 0.2), (0.6, 1.1)):
        pv = quintic_eval(c, s)
        assert pv[0] == pytest.approx(p) and pv[1] == pytest.approx(0, abs=1e-12)
        assert pv[2] == pytest.approx(0, abs=1e-9)
    d = quintic_shift(c, 0.25)
    for s in (0.0, 0.1, 0.35):
        np.testing.assert_allclose(quintic_eval(d, s), quintic_eval(c, s + 0.25), atol=1e-12)


def test_quintic_shift_gives_the_bits_of_the_array_form():
    """The float form against the numpy loop it replaced (the same operations in the same order)."""
    import math

    def reference(c, s0):
        c = np.asarray(c, dtype=float)
        out = np.zeros_like(c)
        for k in range(len(c)):
            acc = 0.0
            for j in range(k, len(c)):
                acc += c[j] * math.comb(j, k) * s0 ** (j - k)
            out[k] = acc
        return out

    rng = np.random.default_rng(5)
    for _ in range(200):
        c = rng.normal(0, 10, 6)
        s0 = np.float64(rng.uniform(0, 1))
        assert np.array_equal(quintic_shift(c, s0), reference(c, s0))
        assert np.array_equal(quintic_shift(c, float(s0)), reference(c, s0))


def test_slerp_endpoints_and_rates():
    q0 = quat_from_rpy(0.0, 0.0, 0.2)
    q1 = quat_from_rpy(0.0, -0.1, 0.9)
    np.testing.assert_allclose(slerp(q0, q1, 0.0), q0, atol=1e-12)
    np.testing.assert_allclose(slerp(q0, q1, 1.0), q1, atol=1e-12)
    for t in (1.0, 1.8):
        q, w, a = slerp_motion(q0, q1, t, 1.0, 1.8)
        np.testing.assert_allclose(q, q0 if t == 1.0 else q1, atol=1e-12)
        np.testing.assert_allclose(w, 0.0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, atol=1e-9)
    # mid-way the angular velocity is the finite difference of the orientation (world frame)
    t, h = 1.3, 1e-6
    qa, w, _ = slerp_motion(q0, q1, t - h, 1.0, 1.8)
    qb, _, _ = slerp_motion(q0, q1, t + h, 1.0, 1.8)
    _, w, alpha = slerp_motion(q0, q1, t, 1.0, 1.8)
    dR = quat_to_matrix(qb) @ quat_to_matrix(qa).T
    w_fd = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2 / (2 * h)
    np.testing.assert_allclose(w, w_fd, atol=1e-6)
    _, wa, _ = slerp_motion(q0, q1, t - h, 1.0, 1.8)
    _, wb, _ = slerp_motion(q0, q1, t + h, 1.0, 1.8)
    np.testing.assert_allclose(alpha, (wb - wa) / (2 * h), atol=1e-5)


def test_foot_and_torso_orientation_at_phase_ends(plan):
    for ph in plan.phases:
        for foot in (0, 1):
            q0, w0, _ = plan.foot_orientation(ph.t_start_s, foot)
            assert abs(abs(float(q0 @ ph.quat_world_foot[foot])) - 1.0) < 1e-9
            np.testing.assert_allclose(w0, 0.0, atol=1e-9)
        qt, _, _ = plan.torso_orientation(ph.t_start_s)
        assert abs(abs(float(qt @ ph.quat_world_torso_start)) - 1.0) < 1e-9
    # orientation is continuous across phase boundaries
    for a, b in zip(plan.phases[:-1], plan.phases[1:], strict=True):
        for foot in (0, 1):
            assert abs(abs(float(a.quat_world_foot_end[foot] @ b.quat_world_foot[foot])) - 1.0) < 1e-9
        assert abs(abs(float(a.quat_world_torso_end @ b.quat_world_torso_start)) - 1.0) < 1e-9


def test_swing_reference_outside_single_support_is_none(plan):
    assert plan.swing_reference(0.0) is None
    ss = next(p for p in plan.phases if p.swing_foot >= 0)
    ref = plan.swing_reference(0.5 * (ss.t_start_s + ss.t_end_s))
    assert ref is not None and ref.foot == ss.swing_foot
    assert math.isfinite(ref.p[2]) and ref.p[2] > ss.p_world_foot[ss.swing_foot][2]


def test_next_touchdown_is_the_end_of_the_whole_swing_not_its_apex():
    """A swing is two phases (lift-off to apex, apex to touchdown): the stance at the next touchdown
    stands the swing foot on its footstep, from the double support before it and from either half."""
    from services.planner.core import Planner
    from services.planner.demo import straight_walk

    fplan, state = straight_walk(4, 0.45)
    plan = Planner().plan(fplan, 0, state).plan
    swings = [p for p in plan.phases if p.swing_foot >= 0 and p.step_index == 0]
    assert len(swings) == 2
    first = fplan.steps[0]
    for t in (0.0, swings[0].t_start_s + 0.01, swings[1].t_start_s + 0.01):
        p, q, foot = plan.next_touchdown(t)
        assert foot == first.foot
        np.testing.assert_allclose(p[first.foot], first.p, atol=1e-9)
    assert plan.next_touchdown(plan.duration + 1.0) is None
