"""The 1 kHz assembly (Controller._assemble + formulation.ReducedForm) against the slow, plain reference
(Controller._assemble_reference + IdProblem.reduced / full): the same QP and the same torques.

The numpy fast path does the same floating-point operations in the same order as the reference, so
they agree to rounding (in practice bit for bit); the compiled kernel (kernels.build_reduced) and the
equality-only KKT solve order their operations differently and agree to ~1e-10 N m. The tolerances
below are far tighter than anything a wrong row, weight or sign gives.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.common.state import RobotState
from services.controller.contact import FREE_PITCH, HOLD, TOE, TRACK, FootDecision
from services.controller.references import BalanceTarget, SwingSample

from .conftest import make_controller, nominal_state

TAU_TOL = 1e-9  # [N m]


def _assert_same_qp(a, b, rel=1e-12):
    for name in ("H", "g", "A", "l", "u", "lb", "ub"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        fin = np.isfinite(y)
        assert np.array_equal(fin, np.isfinite(x)), name
        assert np.array_equal(x[~fin], y[~fin]), name
        scale = max(1.0, float(np.max(np.abs(y[fin]), initial=0.0)))
        assert np.max(np.abs(x[fin] - y[fin]), initial=0.0) <= rel * scale, name
    assert a.n_eq == b.n_eq and a.key == b.key


def _assert_same_problem(p, r):
    for f in dataclasses.fields(r):
        x, y = getattr(p, f.name), getattr(r, f.name)
        if isinstance(y, np.ndarray):
            assert x.shape == y.shape, f.name
            assert np.allclose(x, y, rtol=1e-13, atol=1e-13), f.name
        else:
            assert x == y, f.name


def test_closed_loop_fast_path_matches_reference(robot):
    """Weight shift, lift-off, single support, touchdown with the landing ramp, back to double support:
    the fast controller drives PyBullet, a reference-assembly twin answers every same state."""
    sim_core = pytest.importorskip("sim.core")
    target = BalanceTarget(one_foot=0, lift_height_m=0.03, shift_s=0.6, lift_s=0.25, hold_s=0.2)
    fast = make_controller(robot)
    slow = make_controller(robot)
    slow.use_reference_assembly = True
    sim = sim_core.AtlasSim(sim_core.SimConfig(noise=sim_core.NoiseConfig.off()))
    sim.reset()
    supports, touchdowns, fell = set(), 0, False
    try:
        for _ in range(1500):
            gt = sim.ground_truth()
            st = RobotState(gt.utime, gt.tick, gt.q, gt.v, gt.foot_contact, gt.wrench_world_foot[:, 2],
                            "ground_truth")
            cmd, s_fast = fast.step(st, target)
            ref_cmd, s_slow = slow.step(st, target)
            assert s_fast.qp_status == 0, s_fast.qp_status_text
            assert s_slow.qp_status == 0, s_slow.qp_status_text
            # The compiled QP equals the plain one of the same problem; the two controllers' problems
            # differ only by the rounding of their own last solutions (F*, tau* come from them).
            _assert_same_qp(fast._compiled_form.build(fast.last_problem), fast.last_problem.reduced())
            _assert_same_qp(fast._reduced_form.build(fast.last_problem), slow.last_problem.reduced(), 1e-9)
            assert np.max(np.abs(cmd.tau - ref_cmd.tau)) <= TAU_TOL
            assert np.max(np.abs(cmd.v_d - ref_cmd.v_d)) <= 1e-9
            assert np.array_equal(cmd.kd, ref_cmd.kd) and s_fast.support == s_slow.support
            assert s_fast.eom_residual == pytest.approx(s_slow.eom_residual, rel=1e-6, abs=1e-15)
            supports.add(s_fast.support)
            touchdowns += s_fast.touchdown_foot >= 0
            sim.set_command(sim_core.JointCommand(cmd.tau, cmd.kp, cmd.kd, cmd.q_d, cmd.v_d, cmd.sensor_tick,
                                                  "controller"))
            sim.step()
            if gt.fell:
                fell = True
                break
    finally:
        sim.close()
    assert not fell
    assert supports == {0, 1}  # double and left-only support both exercised
    assert touchdowns >= 1  # the right foot came down again (landing ramp, TRACK rows)


def _moving_state(robot, seed: int, near_limit: bool = False) -> RobotState:
    rng = np.random.default_rng(seed)
    st = nominal_state(robot, dq=0.05 * rng.standard_normal(30), v=0.3 * rng.standard_normal(36))
    if near_limit:  # one joint within the push-back margin (IV-F)
        j = 3
        st.q[7 + j] = robot.q_lower[j] + 0.01 * (robot.q_upper[j] - robot.q_lower[j])
    return st


def _decision(kind: str, fz_max: float) -> FootDecision:
    cop = np.array([0.02, -0.01])
    if kind == "swing":
        return FootDecision(in_contact=False)
    if kind == "late":
        return FootDecision(in_contact=False, late=True)
    if kind == "flight":
        return FootDecision(in_contact=False)
    angular, ref_x = {"hold": (HOLD, 0.0), "toe": (TOE, 0.09), "toe_mid": (TOE, 0.0), "track": (TRACK, 0.0),
                      "free_pitch": (FREE_PITCH, -0.08), "free_pitch_mid": (FREE_PITCH, 0.0),
                      "hold_heel": (HOLD, -0.1)}[kind]
    return FootDecision(in_contact=True, fz_max=fz_max, angular=angular, ref_x=ref_x, cop=cop,
                        track_blend=0.4)


KINDS = ["hold", "toe", "toe_mid", "track", "free_pitch", "free_pitch_mid", "hold_heel", "swing", "late",
         "flight"]
PAIRS = [("hold", "hold"), ("hold", "swing"), ("swing", "hold"), ("track", "toe_mid"), ("toe", "hold"),
         ("free_pitch", "hold_heel"), ("hold", "late"), ("free_pitch_mid", "swing"), ("flight", "hold"),
         ("flight", "flight"), ("swing", "late"), ("track", "track")]


@pytest.mark.parametrize("pair", PAIRS, ids=["-".join(p) for p in PAIRS])
@pytest.mark.parametrize("seed,near_limit", [(1, False), (2, True)])
def test_every_foot_task_kind_matches_reference(robot, pair, seed, near_limit):
    """Stance (hold, toe-off, landing track, free pitch, reference point off the sole centre), swing,
    late swing and no task, in single, double and no support, with and without a joint near a limit."""
    st = _moving_state(robot, seed, near_limit)
    fast, slow = make_controller(robot), make_controller(robot)
    slow.use_reference_assembly = True
    for c in (fast, slow):
        c.step(st)  # kinematics, tau_prev and F_prev of a solved tick
        c.F_prev[:] = np.arange(12.0).reshape(2, 6) + 1.0
        c.R_landing = [np.eye(3), c.kin.R_W_foot[1].copy()]
    slow.tau_prev = fast.tau_prev.copy()  # the same history (their solvers round differently)
    ref = fast._reference(None, st.utime * 1e-6)
    swing = [SwingSample(fast.kin.p_W_foot[i] + [0.01, 0.0, 0.03], np.array([0.1, 0.0, 0.2]),
                         np.array([0.0, 0.5, -1.0]), np.eye(3), np.array([0.0, 0.1, 0.0]), np.zeros(3))
             if pair[i] in ("swing", "late") else None for i in range(2)]
    weight_left = 0.3 if pair == ("hold", "hold") else ref.weight_left
    ref = dataclasses.replace(ref, swing=swing, weight_left=weight_left)
    dec = [_decision(k, 400.0 + 100.0 * i) for i, k in enumerate(pair)]
    q, v = st.q, st.v
    p_fast = fast._assemble(q, v, ref, dec)
    p_slow = slow._assemble_reference(q, v, ref, [dataclasses.replace(d) for d in dec])
    _assert_same_problem(p_fast, p_slow)
    _assert_same_qp(fast._reduced_form.build(p_fast), p_slow.reduced())
    _assert_same_qp(fast._compiled_form.build(p_fast), p_slow.reduced())
    _assert_same_qp(p_fast.full(), p_slow.full())
    assert p_fast.contacts == tuple(i for i in range(2) if dec[i].in_contact)
    if near_limit:
        assert not np.array_equal(p_fast.wq_diag, fast._wq_diag)  # push-back rows were added


def test_every_kind_is_covered():
    assert {k for p in PAIRS for k in p} == set(KINDS)


@pytest.mark.parametrize("pair", [("free_pitch", "swing"), ("swing", "hold"), ("hold_heel", "late")],
                         ids=lambda p: "-".join(p))
def test_long_step_options_match_reference(robot, pair):
    """The long-step options on: the swing foot's angular weight ramp (early in a swing) and the
    heel-strike CoP upper bound, in the fast assembly as in the reference."""
    st = _moving_state(robot, 3)
    opts = {"gains": {"swing_orientation_ramp": 0.5}}
    fast, slow = make_controller(robot, **opts), make_controller(robot, **opts)
    slow.use_reference_assembly = True
    for c in (fast, slow):
        c.step(st)
    slow.tau_prev, slow.F_prev[:] = fast.tau_prev.copy(), fast.F_prev  # the same history
    ref = fast._reference(None, st.utime * 1e-6)
    swing = [SwingSample(fast.kin.p_W_foot[i] + [0.01, 0.0, 0.03], np.array([0.1, 0.0, 0.2]),
                         np.zeros(3), np.eye(3)) if pair[i] in ("swing", "late") else None for i in range(2)]
    ref = dataclasses.replace(ref, swing=swing, swing_progress=np.array([0.2, 0.2]))
    dec = [_decision(k, 500.0) for k in pair]
    for d in dec:
        if d.in_contact:
            d.cop_x_max = -0.09  # heel strip
    p_fast = fast._assemble(st.q, st.v, ref, dec)
    p_slow = slow._assemble_reference(st.q, st.v, ref, [dataclasses.replace(d) for d in dec])
    _assert_same_problem(p_fast, p_slow)
    _assert_same_qp(fast._reduced_form.build(p_fast), p_slow.reduced())
    k = p_fast.contacts.index(next(i for i in range(2) if dec[i].in_contact))
    r1 = fast._C1.shape[0]
    assert p_fast.C_F[r1 * k + 5, 6 * k + 2] == -0.09  # CoP x <= the heel strip's front edge
    i_sw = next(i for i in range(2) if pair[i] == "swing") if "swing" in pair else None
    if i_sw is not None:
        assert np.any(p_fast.w_q < fast.w2.w_footdd) and np.any(p_fast.w_q == fast.w2.w_footdd)
