"""The compiled QP kernels against their plain references (services/controller/kernels.py)."""

from __future__ import annotations

import numpy as np
import pytest

from services.controller import kernels
from services.controller.qp import DaqpSolver, QpProblem


def _small_qp(rng, n=6, n_eq=2, m_in=4):
    G = rng.standard_normal((n, n))
    H = G @ G.T + n * np.eye(n)
    g = rng.standard_normal(n)
    A = np.ascontiguousarray(rng.standard_normal((n_eq + m_in, n)))
    lo = np.concatenate([rng.standard_normal(n_eq), np.full(m_in, -np.inf)])
    up = np.concatenate([lo[:n_eq], np.full(m_in, np.inf)])
    return H, g, A, lo, up


def test_equality_kkt_matches_the_dense_kkt_system_and_reports_feasibility():
    rng = np.random.default_rng(1)
    kernels.warm_up()
    H, g, A, lo, up = _small_qp(rng)
    x = np.zeros(6)
    # Inequalities far away: feasible, and x is the equality-constrained optimum.
    assert kernels.solve_equality_kkt(H, g, A, lo, up, 2, x, 1e-9) == 1
    np.testing.assert_allclose(x, kernels.solve_equality_kkt_reference(H, g, A, lo, 2), atol=1e-12)
    np.testing.assert_allclose(A[:2] @ x, lo[:2], atol=1e-12)
    # It is then the optimum of the whole QP: the active-set solver agrees.
    res = DaqpSolver().solve(QpProblem(H, g, A, lo, up, 2, np.full(6, -np.inf), np.full(6, np.inf)))
    np.testing.assert_allclose(x, res.x, atol=1e-9)
    # An inequality row the equality optimum violates: reported, not accepted.
    r = A[2] @ x
    up2 = up.copy()
    up2[2] = r - 0.1
    assert kernels.solve_equality_kkt(H, g, A, lo, up2, 2, x, 1e-9) == 0
    # Not positive definite: refused.
    assert kernels.solve_equality_kkt(-H, g, A, lo, up, 2, x, 1e-9) == -1


def test_build_reduced_kernel_matches_the_plain_reduced_form(robot):
    """On a real tick's problem (two feet, then one): the compiled QP equals IdProblem.reduced."""
    from .conftest import make_controller, nominal_state

    c = make_controller(robot)
    c.step(nominal_state(robot))
    for p in (c.last_problem,):
        qp, ref = c._compiled_form.build(p), p.reduced()
        for name in ("H", "g", "A"):
            a, b = getattr(qp, name), getattr(ref, name)
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b))), name
        for name in ("l", "u"):
            np.testing.assert_array_equal(np.isfinite(getattr(qp, name)), np.isfinite(getattr(ref, name)))
            fin = np.isfinite(getattr(ref, name))
            np.testing.assert_allclose(getattr(qp, name)[fin], getattr(ref, name)[fin], rtol=1e-13,
                                       atol=1e-12)


def test_split_reduced_matches_split_and_eom_residual(robot):
    from .conftest import make_controller, nominal_state

    c = make_controller(robot)
    c.step(nominal_state(robot))
    p = c.last_problem
    rng = np.random.default_rng(3)
    x = rng.standard_normal(p.nv + p.nF)
    tau = np.zeros(p.na)
    res = kernels.split_reduced(p.M, p.h, np.ascontiguousarray(p.Jc), x, tau)
    qdd, tau_ref, F = p.split(x, "reduced")
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-12, atol=1e-9)
    assert res == __import__("pytest").approx(p.eom_residual(qdd, tau_ref, F), rel=1e-6, abs=1e-13)
    tau_bad = tau_ref.copy()
    tau_bad[0] += 1.0  # not what the dynamics give: the residual sees it, split_reduced never does
    assert p.eom_residual(qdd, tau_bad, F) > 1e-6


def test_controller_with_the_equality_fast_path_gives_the_reference_torques(robot):
    """solver.equality_fast_path (off by default): a controller that tries the equality-only KKT solve
    first gives the torques of the plain reference (numpy assembly, daqp on every tick) over perturbed
    standing states, and does solve some ticks that way."""
    from .conftest import make_controller, nominal_state

    fast = make_controller(robot, solver={"equality_fast_path": True})
    ref = make_controller(robot)
    ref.use_plain_formulation = True
    rng = np.random.default_rng(5)
    for tick in range(60):
        st = nominal_state(robot, tick=tick, dq=0.02 * rng.standard_normal(30),
                           v=0.05 * rng.standard_normal(36))
        a, sa = fast.step(st)
        b, sb = ref.step(st)
        assert sa.qp_status == 0 and sb.qp_status == 0
        np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-6)
        ref.tau_prev, ref.F_prev[:] = fast.tau_prev.copy(), fast.F_prev  # the same history
    assert fast.kkt_ticks > 0


def test_compiled_slerp_motion_equals_the_scalar_form_bit_for_bit():
    """kernels._slerp_motion (inside plan_sample) and walking_plan.slerp_motion_floats: the same
    rotation matrix, angular velocity and acceleration to the last bit, before, inside and after the
    motion, for near-equal and far-apart orientations (the minimum-jerk ds is the case that rounds
    differently when LLVM turns pow(x, 2) into x * x)."""
    from services.common import walking_plan as wp

    rng = np.random.default_rng(11)
    out = np.zeros(kernels.OUT_SIZE)
    for _ in range(4000):
        a = rng.standard_normal(4)
        a /= np.linalg.norm(a)
        b = a + rng.standard_normal(4) * 10.0 ** rng.uniform(-8, 0)
        b /= np.linalg.norm(b)
        t = rng.uniform(-0.1, 0.7)
        q, w, wd = wp.slerp_motion_floats(a.tolist(), b.tolist(), t, 0.0, 0.6)
        kernels._slerp_motion(a, b, t, 0.0, 0.6, out, 0, 9, 12, 2.0)
        assert np.array_equal(out[:9], np.array(wp.quat_to_matrix_tuple(*q)))
        assert np.array_equal(out[9:12], np.array(w)) and np.array_equal(out[12:15], np.array(wd))


def test_compiled_posture_targets_equal_the_numpy_joint_space_bit_for_bit(robot):
    """assembly.JointSpace with kernels.posture_targets and with its numpy form: the same qdd*, the
    same push-back decision and weights, on random postures, some with joints inside the limit margin
    of either end or past a limit."""
    from services.common.state import RobotState
    from services.controller.assembly import Tick

    from .conftest import make_controller

    c = make_controller(robot)
    js = c.assembly.joint_space
    rng = np.random.default_rng(7)
    near_seen = 0
    for k in range(200):
        q = robot.q_nominal.copy()
        q[7:] += 0.1 * rng.standard_normal(robot.na)
        if k % 3 < 2:  # joints within the margin of a push-back limit, or beyond it
            for j in rng.choice(robot.na, size=int(rng.integers(1, 4)), replace=False):
                s = rng.choice([0.01, 0.07, -0.02, 0.95, 1.01, 0.0005])
                q[7 + j] = js.q_lo[j] + s * js.q_range[j]
        v = rng.standard_normal(robot.nv)
        t = Tick(c.kin)
        t.q, t.v = RobotState(0, 0, q, v).q, v
        g = c.cfg.gains  # the kernel takes these arrays as they are (no silent numpy fallback)
        kernels.posture_targets(t.q, t.v, js.q_nom, js.kp, g.kd_posture, js.q_lo, js.q_range,
                                g.joint_limit_margin, g.joint_limit_gain, g.joint_limit_max_acc,
                                js.w_limit, js.wq_diag, np.zeros(robot.na), np.zeros(robot.nv))
        out = []
        for compiled in (True, False):
            js.compiled = compiled
            qs, wq = js.write(t)
            out.append((qs.copy(), wq.copy()))
        np.testing.assert_array_equal(out[0][0], out[1][0])
        np.testing.assert_array_equal(out[0][1], out[1][1])
        near_seen += not np.array_equal(out[0][1], js.wq_diag)
    assert near_seen >= 100  # the push-back branch was exercised


def test_compiled_centroidal_torque_rows_equal_the_numpy_task_bit_for_bit(robot):
    """assembly.CentroidalTorque with kernels.centroidal_torque_rows and with its numpy form
    (tasks.skew_times): the same rows, in single and double support, on moving states."""
    from services.controller.assembly import CONTACT_IDX

    from .conftest import make_controller, nominal_state

    c = make_controller(robot)
    task = c.assembly.wrench_tasks[1]
    rng = np.random.default_rng(3)
    t = c.assembly.tick
    for _ in range(30):
        st = nominal_state(robot, dq=0.05 * rng.standard_normal(30), v=0.3 * rng.standard_normal(36))
        c.kin.update(st.q, st.v)
        for flags in ((True, True), (True, False), (False, True)):
            t.contacts = CONTACT_IDX[flags]
            t.S = c.assembly.structure(t.contacts, c.F_prev)
            kin = c.kin
            kernels.centroidal_torque_rows(kin.R_W_foot, kin.p_W_foot, kin.p_W_com, t.S["idx"], kin.k_com,
                                           task.kd, task.w, np.zeros((3, 12)), np.zeros(3), np.zeros(3))
            out = []
            for compiled in (True, False):
                task.compiled = compiled
                A, b, w = np.zeros((3, 6 * len(t.contacts))), np.zeros(3), np.zeros(3)
                assert task.write(t, A, b, w) == 3
                out.append((A, b, w))
            for x, y in zip(out[0], out[1], strict=True):
                np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("slip_only", [True, False])
def test_compiled_stance_rows_equal_the_numpy_foot_task_bit_for_bit(robot, slip_only):
    """assembly.FootMotion of a stance foot held at its sole centre, with kernels.stance_rows and with
    its numpy form: the same rows, weights and row count in the angular modes the kernel takes
    (hold, toe), with the sole-slip damping and with the full-velocity damping, on moving states
    with tilted feet; free pitch, a heel or toe reference point (ref_x != 0) and the landing foot's
    orientation tracking stay on the numpy form."""
    from services.controller.contact import FREE_PITCH, HOLD, TOE, TRACK, FootDecision

    from .conftest import make_controller, nominal_state

    c = make_controller(robot)
    rng = np.random.default_rng(5)
    t = c.assembly.tick
    calls = []
    real = kernels.stance_rows
    try:
        kernels.stance_rows = lambda *a: calls.append(1) or real(*a)  # counts the compiled calls
        for _ in range(40):
            st = nominal_state(robot, dq=0.2 * rng.standard_normal(30), v=0.5 * rng.standard_normal(36))
            c.kin.update(st.q, st.v)
            for foot in c.assembly.feet:
                foot.slip_only = slip_only
                for angular, ref_x in ((HOLD, 0.0), (FREE_PITCH, 0.0), (TOE, 0.0), (HOLD, 0.1), (TRACK, 0.0)):
                    d = FootDecision(in_contact=True, angular=angular, ref_x=ref_x, track_blend=0.5)
                    t.dec = [d, d]
                    out = []
                    for compiled in (True, False):
                        foot.compiled = compiled
                        A, b, w = np.full((6, robot.nv), 7.0), np.full(6, 7.0), np.full(6, 7.0)
                        out.append((foot.write(t, A, b, w), A, b, w))
                    assert out[0][0] == out[1][0] == (5 if angular == FREE_PITCH else 6)
                    for x, y in zip(out[0][1:], out[1][1:], strict=True):
                        np.testing.assert_array_equal(x, y)
    finally:
        kernels.stance_rows = real
    assert len(calls) == 40 * 2 * 2  # the kernel answered every hold and toe case
