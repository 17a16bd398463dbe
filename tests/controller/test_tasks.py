"""Each cost block and constraint of Section III-B/C on a small case with a known answer."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from services.common.constants import GRAVITY_MPS2
from services.controller import tasks
from services.controller.robot import Kinematics

M_KG = 100.0


def test_com_force_rows_balance_weight():
    R = [np.eye(3), pin.utils.rpyToMatrix(0.0, 0.0, 0.5)]
    A, b = tasks.com_force_rows(R, M_KG, np.zeros(3))
    F = np.zeros(12)
    F[2] = F[8] = 0.5 * M_KG * GRAVITY_MPS2  # vertical forces: yaw does not change the sole z axis
    assert np.allclose(A @ F, b)
    A, b = tasks.com_force_rows(R, M_KG, np.array([1.0, 0.0, 0.0]))
    assert b[0] == pytest.approx(M_KG)  # F = m (comdd + g)
    assert not np.allclose(A @ F, b)


def test_com_torque_rows_lever_arm():
    # One foot 0.1 m in front of the COM pushing up with 100 N: torque about the COM is -10 N m about y.
    A, b = tasks.com_torque_rows([np.eye(3)], [np.array([0.1, 0.0, 0.0])], np.array([0.0, 0.0, 1.0]),
                                 np.zeros(3))
    F = np.array([0.0, 0.0, 100.0, 0.0, 0.0, 0.0])
    assert np.allclose(A @ F, [0.0, -10.0, 0.0])
    # A pure moment maps through the sole rotation.
    R = pin.utils.rpyToMatrix(0.0, 0.0, np.pi / 2)
    A, _ = tasks.com_torque_rows([R], [np.zeros(3)], np.zeros(3), np.zeros(3))
    assert np.allclose(A @ np.array([0, 0, 0, 1.0, 0, 0]), [0.0, 1.0, 0.0])


def test_cop_rows_zero_at_desired_cop():
    p = np.array([0.05, -0.02])
    A, b = tasks.cop_rows(p)
    fz = 300.0
    # CoP (px, py) = (-My/Fz, Mx/Fz)  ->  My = -px Fz, Mx = py Fz
    F = np.array([0.0, 0.0, fz, p[1] * fz, -p[0] * fz, 0.0])
    assert np.allclose(A @ F, b)
    F_off = np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0])  # CoP at the sole centre
    assert np.linalg.norm(A @ F_off - b) == pytest.approx(fz * np.linalg.norm(p))


def test_weight_rows():
    A, b = tasks.weight_rows(0.7)
    F = np.zeros(12)
    F[2], F[8] = 700.0, 300.0
    assert np.allclose(A @ F, b)
    F[2], F[8] = 500.0, 500.0
    assert abs((A @ F)[0]) > 100.0


def _feasible(C, lo, hi, F):
    y = C @ F
    return bool(np.all(y >= lo - 1e-9) and np.all(y <= hi + 1e-9))


def test_wrench_constraints_cop_fz_and_cone():
    d_lo, d_hi = np.array([-0.12, -0.055]), np.array([0.12, 0.055])
    cone = tasks.contact_wrench_cone(0.26, 0.13, 0.7)
    C, lo, hi = tasks.wrench_constraints(cone, 10.0, 1000.0, d_lo, d_hi)
    assert C.shape == (5 + cone.shape[0], 6)
    fz = 400.0
    ok = np.array([50.0, -50.0, fz, 0.02 * fz, -0.05 * fz, 2.0])  # CoP (0.05, 0.02)
    assert _feasible(C, lo, hi, ok)
    for k, bad_value in ((0, 0.75 * fz), (1, -0.75 * fz), (4, -0.125 * fz), (4, 0.125 * fz),
                         (3, 0.06 * fz), (3, -0.06 * fz), (5, 40.0), (5, -40.0)):
        bad = ok.copy()
        bad[k] = bad_value
        assert not _feasible(C, lo, hi, bad), (k, bad_value)
    low = ok.copy()
    low[:] *= 5.0 / fz  # fz = 5 N < fz_min
    assert not _feasible(C, lo, hi, low)
    high = ok * 3.0  # fz = 1200 N > fz_max
    assert not _feasible(C, lo, hi, high)
    # the rows the contact decisions rewrite: fz's bounds and the CoP's x range
    assert C[tasks.ROW_FZ, 2] == 1.0 and lo[tasks.ROW_FZ] == 10.0 and hi[tasks.ROW_FZ] == 1000.0
    assert C[tasks.ROW_COP_X_MAX, 2] == d_hi[0] and C[tasks.ROW_COP_X_MIN, 2] == d_lo[0]


def _sole_corner_wrench(forces, L, W):
    """Wrench about the sole centre of point forces (4, 3) at the corners of an L x W sole."""
    w = np.zeros(6)
    for (sx, sy), f in zip(((1, 1), (1, -1), (-1, -1), (-1, 1)), forces, strict=True):
        p = np.array([0.5 * sx * L, 0.5 * sy * W, 0.0])
        w[:3] += f
        w[3:] += np.cross(p, f)
    return w


def test_contact_wrench_cone_of_the_sole_corners():
    L, W, mu = 0.26, 0.13, 0.7
    G = tasks.contact_wrench_cone(L, W, mu)
    assert 20 <= G.shape[0] <= 40  # one row per face (the triangulated facets merged)
    np.testing.assert_allclose(np.linalg.norm(G, axis=1), 1.0)
    inside = lambda w: bool(np.all(G @ w <= 1e-9 * np.linalg.norm(w)))
    # Corner forces each inside its friction square (|fx| + |fy| <= mu fz): their wrench is inside.
    rng = np.random.default_rng(3)
    for _ in range(200):
        fz = rng.uniform(0.0, 300.0, 4)
        t = rng.uniform(-1.0, 1.0, (4, 2))
        t *= (mu * fz * rng.uniform(0.0, 1.0, 4) / np.maximum(np.abs(t).sum(axis=1), 1e-12))[:, None]
        assert inside(_sole_corner_wrench(np.column_stack([t, fz]), L, W))
    fz = 400.0
    # Pure yaw moment: the corners reach at most mu (L / 2) fz (each corner's force mu fz / 4 along
    # y, opposite at heel and toe: the net force stays 0).
    mz_max = mu * 0.5 * L * fz
    reach = np.full((4, 3), [0.0, mu * fz / 4, fz / 4])
    reach[2:, 1] *= -1.0
    np.testing.assert_allclose(_sole_corner_wrench(reach, L, W), [0, 0, fz, 0, 0, mz_max], atol=1e-9)
    for sign in (1.0, -1.0):
        assert inside(np.array([0, 0, fz, 0, 0, sign * 0.99 * mz_max]))
        assert not inside(np.array([0, 0, fz, 0, 0, sign * 1.01 * mz_max]))
    # Shear: mu fz along an axis, mu fz / 2 on each axis at once (the squares' diagonal edge).
    assert inside(np.array([0.99 * mu * fz, 0, fz, 0, 0, 0]))
    assert not inside(np.array([1.01 * mu * fz, 0, fz, 0, 0, 0]))
    assert inside(np.array([0.49 * mu * fz, 0.49 * mu * fz, fz, 0, 0, 0]))
    assert not inside(np.array([0.51 * mu * fz, 0.51 * mu * fz, fz, 0, 0, 0]))
    # CoP beyond the toe edge (My = -x fz), or a pulling foot: outside.
    assert inside(np.array([0, 0, fz, 0, -0.99 * 0.5 * L * fz, 0]))
    assert not inside(np.array([0, 0, fz, 0, -1.01 * 0.5 * L * fz, 0]))
    assert not inside(np.array([0, 0, -fz, 0, 0, 0]))


def test_joint_limit_push_back_direction():
    lo, hi = np.array([-1.0]), np.array([1.0])
    gain, margin = 10.0, 0.05
    acc = lambda q: tasks.joint_limit_acc(np.array([q]), lo, hi, gain, margin, 200.0)[0][0]
    assert acc(0.0) == 0.0 and acc(0.8) == 0.0  # far from the limits: off
    assert acc(0.9001) == pytest.approx(0.0, abs=0.1)  # continuous where it switches on (s = 0.95)
    assert acc(0.92) < 0.0 and acc(-0.92) > 0.0  # near the upper limit: push down; lower: push up
    assert acc(0.99) < acc(0.97) < 0.0  # grows towards the limit
    assert acc(1.2) < 0.0 and acc(-1.2) > 0.0  # past the limit: keeps pushing back (clipped)
    assert abs(acc(1.2)) <= 200.0
    # The paper's curve (IV-F), shifted by its value at the margin.
    s = (0.96 + 1.0) / 2.0
    expected = -gain * (np.tan(np.pi * (s - 0.5)) - np.tan(np.pi * (0.5 - margin)))
    assert acc(0.96) == pytest.approx(expected)


def test_orientation_pd_direction():
    R_star = pin.utils.rpyToMatrix(0.0, 0.0, 0.1)
    wd = tasks.orientation_pd(np.eye(3), np.zeros(3), R_star, np.zeros(3), np.zeros(3), 10.0, 1.0)
    assert np.allclose(wd, [0.0, 0.0, 1.0], atol=1e-9)
    wd = tasks.orientation_pd(np.eye(3), np.array([0.0, 0.0, 1.0]), np.eye(3), np.zeros(3), np.zeros(3),
                              10.0, 2.0)
    assert np.allclose(wd, [0.0, 0.0, -2.0])


def test_linear_pd():
    a = tasks.linear_pd(np.array([1.0, 0, 0]), np.zeros(3), np.zeros(3), np.array([0, 1.0, 0]),
                        np.array([0, 0, 3.0]), 4.0, 2.0)
    assert np.allclose(a, [-4.0, 2.0, 3.0])


def test_kinematics_bias_accelerations_match_pinocchio(robot):
    """J qdd + J'v of every task (feet, torso, COM, sole point) against pinocchio's forward pass."""
    rng = np.random.default_rng(3)
    m = robot.model
    q = pin.neutral(m)
    q[7:] = robot.q_nominal[7:] + 0.1 * rng.standard_normal(m.nv - 6)
    q[3:7] = pin.Quaternion(pin.utils.rpyToMatrix(0.1, -0.05, 0.3)).coeffs()
    v = rng.standard_normal(m.nv)
    qdd = rng.standard_normal(m.nv)
    kin = Kinematics(robot)
    kin.update(q, v)
    d = m.createData()
    pin.forwardKinematics(m, d, q, v, qdd)
    pin.updateFramePlacements(m, d)
    pin.centerOfMass(m, d, q, v, qdd)
    for i, fid in enumerate(kin.foot_ids):
        a = pin.getFrameClassicalAcceleration(m, d, fid, pin.LOCAL_WORLD_ALIGNED).vector
        assert np.allclose(kin.J_W_foot[i] @ qdd + kin.a_bias_W_foot[i], a, atol=1e-9)
        # A point 0.1 m forward on the sole.
        r = kin.R_W_foot[i][:, 0] * 0.1
        J, b = tasks.point_rows(kin.J_W_foot[i], kin.a_bias_W_foot[i], kin.v_W_foot[i][3:], r)
        fr = pin.Frame("pt", m.frames[fid].parentJoint, fid, m.frames[fid].placement * pin.SE3(np.eye(3),
                       np.array([0.1, 0.0, 0.0])), pin.FrameType.OP_FRAME)
        m2 = pin.Model(m)
        pid = m2.addFrame(fr)
        d2 = m2.createData()
        pin.forwardKinematics(m2, d2, q, v, qdd)
        pin.updateFramePlacements(m2, d2)
        a_pt = pin.getFrameClassicalAcceleration(m2, d2, pid, pin.LOCAL_WORLD_ALIGNED).linear
        assert np.allclose(J @ qdd + b, a_pt, atol=1e-9)
    a_t = pin.getFrameClassicalAcceleration(m, d, kin.torso_id, pin.LOCAL_WORLD_ALIGNED).angular
    assert np.allclose(kin.J_W_torso_ang @ qdd + kin.a_bias_W_torso_ang, a_t, atol=1e-9)
    assert np.allclose(kin.J_com @ qdd + kin.a_bias_com, d.acom[0], atol=1e-9)
    h = pin.computeCentroidalMomentum(m, m.createData(), q, v)
    assert np.allclose(kin.k_com, h.angular, atol=1e-9)


def test_kinematics_update_reads_this_ticks_data_on_every_call(robot):
    """Kinematics keeps numpy views of pinocchio's Data members (M, nle, COM terms, frame poses)
    from its construction: over successive random states, every quantity equals what a fresh Data
    computes for that state (the views follow pinocchio's in-place writes)."""
    rng = np.random.default_rng(4)
    m = robot.model
    kin = Kinematics(robot)
    for _ in range(5):
        q = pin.neutral(m)
        q[:3] = rng.standard_normal(3)
        q[7:] = robot.q_nominal[7:] + 0.2 * rng.standard_normal(m.nv - 6)
        q[3:7] = pin.Quaternion(pin.utils.rpyToMatrix(*(0.3 * rng.standard_normal(3)))).coeffs()
        v = rng.standard_normal(m.nv)
        kin.update(q, v)
        d = m.createData()
        pin.computeAllTerms(m, d, q, v)
        pin.updateFramePlacements(m, d)
        pin.centerOfMass(m, d, pin.KinematicLevel.ACCELERATION, False)
        assert np.array_equal(kin.M, d.M.T) and np.array_equal(kin.h, d.nle)
        assert np.array_equal(kin.p_W_com, d.com[0]) and np.array_equal(kin.v_W_com, d.vcom[0])
        assert np.array_equal(kin.a_bias_com, d.acom[0]) and np.array_equal(kin.J_com, d.Jcom)
        assert np.array_equal(kin.k_com, d.hg.angular)
        for i, fid in enumerate(kin.foot_ids):
            assert np.array_equal(kin.R_W_foot[i], d.oMf[fid].rotation)
            assert np.array_equal(kin.p_W_foot[i], d.oMf[fid].translation)
        assert np.array_equal(kin.R_W_torso, d.oMf[kin.torso_id].rotation)


def test_float_orientation_pd_and_skew_times_match_their_numpy_references():
    """The float forms used at 1 kHz against numpy + pinocchio, over rotation errors from 1e-9 rad to
    just short of pi (near pi, log3_product defers to pin.log3)."""
    import pinocchio as pin

    rng = np.random.default_rng(0)
    for i in range(3000):
        scale = (1e-9, 1e-5, 1e-3, 0.1, 1.0, 2.0, 3.0, 3.1, 3.14, 3.1414)[i % 10]
        R_star = pin.exp3(rng.standard_normal(3))
        axis = rng.standard_normal(3)
        R = pin.exp3(scale * axis / np.linalg.norm(axis)) @ R_star
        w, w_star, wd_star = rng.standard_normal((3, 3))
        np.testing.assert_allclose(tasks.orientation_pd(R, w, R_star, w_star, wd_star, 50.0, 7.0),
                                   tasks.orientation_pd_reference(R, w, R_star, w_star, wd_star, 50.0, 7.0),
                                   rtol=0, atol=1e-9)  # fmt: skip
        r = rng.standard_normal(3)
        np.testing.assert_allclose(tasks.skew_times(r, R), tasks.skew(r) @ R, rtol=0, atol=1e-15)


def test_strip_wrench_cone_holds_only_what_the_strip_can_exert():
    """The cone of the toe strip (moments about the sole centre) is inside the sole's and holds the
    strip's corner forces, but no wrench that needs the heel: a CoP behind the strip, or the yaw
    moment that the heel's sideways friction gives the whole sole."""
    L, W, mu, strip = 0.26, 0.13, 0.7, 0.05
    xc = 0.5 * (L - strip)
    G_sole = tasks.contact_wrench_cone(L, W, mu)
    G_toe = tasks.contact_wrench_cone(strip, W, mu, x_centre=xc)
    assert G_toe.shape == G_sole.shape
    gens = tasks.corner_wrench_generators(strip, W, mu, x_centre=xc)
    np.testing.assert_allclose(gens[0, 3:], np.cross([0.5 * L, 0.5 * W, 0.0], gens[0, :3]))  # the toe corner
    assert np.all(G_sole @ gens.T <= 1e-9)  # every strip wrench is a sole wrench
    inside = lambda G, w: bool(np.all(G @ w <= 1e-9 * np.linalg.norm(w)))
    fz = 400.0
    # CoP on the strip's centre line: inside both; behind it (the sole's middle): the sole's only.
    assert inside(G_toe, np.array([0, 0, fz, 0, -0.99 * xc * fz, 0]))
    assert inside(G_sole, np.array([0, 0, fz, 0, 0, 0])) and not inside(G_toe, np.array([0, 0, fz, 0, 0, 0]))
    # Yaw moment about the CoP on the strip: at most mu (W / 2) fz (each corner's friction along x at
    # +-W / 2; the strip is shorter than wide), half the sole's mu (L / 2) fz.
    for mz, toe_ok in ((0.99 * mu * 0.5 * W * fz, True), (1.01 * mu * 0.5 * W * fz, False)):
        w = np.array([0, 0, fz, 0, -xc * fz, mz])
        assert inside(G_toe, w) is toe_ok and inside(G_sole, w)
