"""The QP's task list (assembly.py) and the 1 kHz formulation (compiled kernel, numpy ReducedForm)
against plain references: each task's rows as Section III-B gives them (written out here with
tasks.py's functions and pinocchio's log3), and the compiled / buffered reduced form against the plain
IdProblem.reduced (and full) of the same problem, in closed loop and for every kind of foot task.

The compiled kernel (kernels.build_reduced) and the equality-only KKT solve order their operations
differently from numpy and agree to ~1e-10 N m. The tolerances below are far tighter than anything
a wrong row, weight or sign gives.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.common.state import RobotState
from services.controller import tasks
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
    slow.use_plain_formulation = True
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


def _expected_foot_rows(c, ref, d, i):
    """A foot's acceleration rows written out from Section III-B.1 / IV-B..D and tasks.py's functions
    (numpy and pinocchio's log3: the plain forms), for the task list's FootMotion to equal."""
    kin, g, w2 = c.kin, c.cfg.gains, c.w2
    J6, b6, v6, R = kin.J_W_foot[i], kin.a_bias_W_foot[i], kin.v_W_foot[i], kin.R_W_foot[i]
    z = np.zeros(3)
    if d.in_contact:
        r_W = R[:, 0] * d.ref_x
        Jp, bp = tasks.point_rows(J6, b6, v6[3:], r_W)
        v_point = v6[:3] + np.cross(v6[3:], r_W)
        w_foot = v6[3:]
        if g.stance_foot_damping == "slip":  # the sole-frame components: x, y sliding and z spin damped
            S_lin, S_ang = np.diag([1.0, 1.0, 0.0]), np.diag([0.0, 0.0, 1.0])
            v_point = R @ S_lin @ R.T @ v_point
            w_foot = R @ S_ang @ R.T @ w_foot
        A, b = [Jp], [-g.kd_stance_foot * v_point - bp]
        if d.angular == FREE_PITCH:
            Rt = R.T[[0, 2]]
            A.append(Rt @ J6[3:])
            b_ang = -Rt @ b6[3:]
            if g.stance_foot_damping == "slip":  # the spin about the sole normal damped (w_foot: the spin)
                b_ang = b_ang - g.kd_stance_foot * (Rt @ w_foot)
            b.append(b_ang)
        elif d.angular == HOLD:
            A.append(J6[3:])
            b.append(-g.kd_stance_foot * w_foot - b6[3:])
        elif d.angular == TOE:
            A.append(J6[3:])
            b.append(R @ np.array([0.0, g.toe_off_pitch_acc, 0.0]) - b6[3:])
        else:
            R_star = c.assembly.feet[i].R_landing
            wd = tasks.orientation_pd_reference(R, v6[3:], R_star, z, z, g.kp_swing, g.kd_swing)
            A.append(J6[3:])
            b.append(d.track_blend * wd + (1.0 - d.track_blend) * (-g.kd_stance_foot * w_foot) - b6[3:])
        A, b = np.vstack(A), np.concatenate(b)
        return A, b, np.full(len(b), w2.w_stance_footdd)
    s = ref.swing[i]
    if s is None:
        return np.zeros((0, c.nv)), np.zeros(0), np.zeros(0)
    p_star, v_star, a_star = s.p, s.v, s.a
    if d.late:
        p_star = np.array([s.p[0], s.p[1], kin.p_W_foot[i][2]])
        v_star, a_star = np.array([0.0, 0.0, -c.cfg.contact.late_reach_velocity]), z
    lin = a_star - g.kp_swing * (kin.p_W_foot[i] - p_star) - g.kd_swing * (v6[:3] - v_star)
    ang = tasks.orientation_pd_reference(R, v6[3:], s.R, s.w, s.wd, g.kp_swing, g.kd_swing)
    ramp = c.assembly.feet[i].swing_angular_factor(ref, d)  # gains.swing_orientation_ramp
    return J6.copy(), np.concatenate([lin, ang]) - b6, np.repeat([w2.w_footdd, ramp * w2.w_footdd], 3)


@pytest.mark.parametrize("pair", PAIRS, ids=["-".join(p) for p in PAIRS])
@pytest.mark.parametrize("seed,near_limit,damping",
                         [(1, False, "slip"), (2, True, "slip"), (3, False, "all")])
def test_every_foot_task_kind_gives_its_rows_and_one_qp(robot, pair, seed, near_limit, damping):
    """Stance (hold, toe-off, landing track, free pitch, reference point off the sole centre), swing,
    late swing and no task, in single, double and no support, with and without a joint near a limit:
    the task list writes each foot's rows as Section III-B.1 gives them, the COM and torso rows and
    the wrench blocks in their places, and the compiled QP equals the plain reduced form."""
    st = _moving_state(robot, seed, near_limit)
    c = make_controller(robot, gains={"stance_foot_damping": damping})  # the stance foot's damped part
    c.step(st)  # kinematics, tau_prev and F_prev of a solved tick
    c.F_prev[:] = np.arange(12.0).reshape(2, 6) + 1.0
    c.assembly.feet[0].R_landing, c.assembly.feet[1].R_landing = np.eye(3), c.kin.R_W_foot[1].copy()
    ref = c._reference(None, st.utime * 1e-6)
    swing = [SwingSample(c.kin.p_W_foot[i] + [0.01, 0.0, 0.03], np.array([0.1, 0.0, 0.2]),
                         np.array([0.0, 0.5, -1.0]), np.eye(3), np.array([0.0, 0.1, 0.0]), np.zeros(3))
             if pair[i] in ("swing", "late") else None for i in range(2)]
    weight_left = 0.3 if pair == ("hold", "hold") else ref.weight_left
    ref = dataclasses.replace(ref, swing=swing, weight_left=weight_left)
    dec = [_decision(k, 400.0 + 100.0 * i) for i, k in enumerate(pair)]
    R_landing = [f.R_landing for f in c.assembly.feet]
    p = c.assembly.build(st.q, st.v, ref, dec, c.F_prev, c.tau_prev)
    kin, g = c.kin, c.cfg.gains
    # COM and torso rows, then each foot's.
    np.testing.assert_array_equal(p.A_q[0:3], kin.J_com)
    np.testing.assert_allclose(p.b_q[0:3], ref.comdd - kin.a_bias_com, rtol=0, atol=1e-12)
    wd = tasks.orientation_pd_reference(kin.R_W_torso, kin.w_W_torso, ref.R_torso, ref.w_torso, ref.wd_torso,
                                        g.kp_torso, g.kd_torso)
    np.testing.assert_allclose(p.b_q[3:6], wd - kin.a_bias_W_torso_ang, rtol=0, atol=1e-9)
    r = 6
    for i in range(2):
        c.assembly.feet[i].R_landing = R_landing[i]  # the expected rows read the landing target of before
        A, b, w = _expected_foot_rows(c, ref, dec[i], i)
        k = len(b)
        np.testing.assert_allclose(p.A_q[r : r + k], A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(p.b_q[r : r + k], b, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(p.w_q[r : r + k], w)
        r += k
    assert p.A_q.shape[0] == r
    # Wrench rows: AcomF, AcomTau, Acop per foot, Aw in double support (III-B.2..4).
    contacts = tuple(i for i in range(2) if dec[i].in_contact)
    assert p.contacts == contacts
    if contacts:
        Rs = [kin.R_W_foot[i] for i in contacts]
        A_F, b_F = tasks.com_force_rows(Rs, c.mass, ref.comdd)
        A_T, b_T = tasks.com_torque_rows(Rs, [kin.p_W_foot[i] for i in contacts], kin.p_W_com,
                                         -g.kd_angular_momentum * kin.k_com)
        A_C = np.zeros((2 * len(contacts), 6 * len(contacts)))
        for k, i in enumerate(contacts):
            A_C[2 * k : 2 * k + 2, 6 * k : 6 * k + 6] = tasks.cop_rows(dec[i].cop)[0]
        blocks = [A_F, A_T, A_C]
        if len(contacts) == 2:
            blocks.append(tasks.weight_rows(0.5 if ref.weight_left is None else ref.weight_left)[0])
        np.testing.assert_allclose(p.A_F, np.vstack(blocks), rtol=0, atol=1e-12)
        np.testing.assert_allclose(p.b_F[:6], np.concatenate([b_F, b_T]), rtol=1e-14, atol=1e-12)
        assert not p.b_F[6:].any()
    if near_limit:
        assert not np.array_equal(p.wq_diag, c.assembly.joint_space.wq_diag)  # push-back rows were added
    _assert_same_qp(c._compiled_form.build(p), p.reduced())
    _assert_same_qp(c._reduced_form.build(p), p.reduced())


def test_every_kind_is_covered():
    assert {k for p in PAIRS for k in p} == set(KINDS)


@pytest.mark.parametrize("pair", [("free_pitch", "swing"), ("swing", "hold"), ("hold_heel", "late")],
                         ids=lambda p: "-".join(p))
def test_long_step_options_shape_the_rows(robot, pair):
    """The long-step options on: the swing foot's angular weight ramp (early in a swing) and the
    heel-strike CoP upper bound; the compiled QP equals the plain one."""
    st = _moving_state(robot, 3)
    c = make_controller(robot, gains={"swing_orientation_ramp": 0.5})
    c.step(st)
    ref = c._reference(None, st.utime * 1e-6)
    swing = [SwingSample(c.kin.p_W_foot[i] + [0.01, 0.0, 0.03], np.array([0.1, 0.0, 0.2]),
                         np.zeros(3), np.eye(3)) if pair[i] in ("swing", "late") else None for i in range(2)]
    ref = dataclasses.replace(ref, swing=swing, swing_progress=np.array([0.2, 0.2]))
    dec = [_decision(k, 500.0) for k in pair]
    for d in dec:
        if d.in_contact:
            d.cop_x_max = -0.09  # heel strip
    p = c.assembly.build(st.q, st.v, ref, dec, c.F_prev, c.tau_prev)
    _assert_same_qp(c._compiled_form.build(p), p.reduced())
    k = p.contacts.index(next(i for i in range(2) if dec[i].in_contact))
    r1 = c.assembly.wrench_limits.r1
    assert p.C_F[r1 * k + tasks.ROW_COP_X_MAX, 6 * k + 2] == -0.09  # CoP x <= the heel strip's front edge
    i_sw = next(i for i in range(2) if pair[i] == "swing") if "swing" in pair else None
    if i_sw is not None:
        assert np.any(p.w_q < c.w2.w_footdd) and np.any(p.w_q == c.w2.w_footdd)
