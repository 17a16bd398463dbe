"""Compiled (numba) kernels of the estimator's 1 kHz path, next to their plain references.

Each kernel does the algebra of one reference call on preallocated arrays, in place:
  kf_predict / kf_update   filterpy KalmanFilter.predict / .update (base_kf.py's models)
  log3 / exp3              pinocchio.log3 / pinocchio.exp3 (same branches and Taylor expansions)
  quat_to_matrix / matrix_to_quat   attitude.quat_to_matrix / matrix_to_quat (Eigen's formulas)
  attitude_step            attitude.AttitudeFilter.step (its module docstring's equations)
  anchor_points            core.Estimator's CoP anchor points (anchor_at_cop) of both feet
  LegKinematics            the two soles' placement and velocity that core.Estimator._kinematics
                           gets from one pinocchio forwardKinematics (only the 2 x 6 leg joints)
tests/estimator/test_estimator_fast.py checks each against its reference and the whole estimator
(EstimatorConfig.fast_path True against False) on recorded simulator runs, to ~1e-12.
cache=True: compiled once into __pycache__, later processes load it in well under a second.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

EPS = float(np.finfo(float).eps)
PREC_LOG3 = EPS ** (1.0 / 3.0)  # pinocchio TaylorSeriesExpansion::precision<2>
PREC_EXP3 = EPS ** (1.0 / 4.0)  # precision<3>


# ---------------------------------------------------------------------------------------------- Kalman
@njit(cache=True, fastmath=False)
def kf_predict(x, P, F, B, u, Q, W):
    """x = F x + B u,  P = F P F^T + Q  (filterpy predict with alpha = 1); x (n,1), u (m,1), W (n,n) work."""
    n = x.shape[0]
    m = u.shape[0]
    xn = np.empty(n)
    for i in range(n):
        s = 0.0
        for k in range(n):
            s += F[i, k] * x[k, 0]
        t = 0.0
        for k in range(m):
            t += B[i, k] * u[k, 0]
        xn[i] = s + t
    for i in range(n):
        x[i, 0] = xn[i]
    for i in range(n):  # W = F P
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += F[i, k] * P[k, j]
            W[i, j] = s
    for i in range(n):  # P = W F^T + Q
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += W[i, k] * F[j, k]
            P[i, j] = s + Q[i, j]


@njit(cache=True)
def _inv_spd(S, Si, L):
    """Si = S^-1 of a symmetric positive definite S by Cholesky (S = L L^T); L work, same shape."""
    m = S.shape[0]
    for j in range(m):
        s = S[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
        for i in range(j):
            L[i, j] = 0.0
    for c in range(m):  # solve L L^T si = e_c, column by column
        for i in range(m):
            s = 1.0 if i == c else 0.0
            for k in range(i):
                s -= L[i, k] * Si[k, c]
            Si[i, c] = s / L[i, i]
        for i in range(m - 1, -1, -1):
            s = Si[i, c]
            for k in range(i + 1, m):
                s -= L[k, i] * Si[k, c]
            Si[i, c] = s / L[i, i]


@njit(cache=True)
def kf_update(x, P, z, H, R):
    """filterpy update (Joseph form): y = z - H x, S = H P H^T + R, K = P H^T S^-1, x += K y,
    P = (I - K H) P (I - K H)^T + K R K^T.  x (n,1), z (m,1)."""
    n = x.shape[0]
    m = z.shape[0]
    PHT = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += P[i, k] * H[j, k]
            PHT[i, j] = s
    S = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += H[i, k] * PHT[k, j]
            S[i, j] = s + R[i, j]
    Si = np.empty((m, m))
    _inv_spd(S, Si, np.empty((m, m)))
    K = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += PHT[i, k] * Si[k, j]
            K[i, j] = s
    y = np.empty(m)
    for i in range(m):
        s = 0.0
        for k in range(n):
            s += H[i, k] * x[k, 0]
        y[i] = z[i, 0] - s
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += K[i, k] * y[k]
        x[i, 0] += s
    A = np.empty((n, n))  # I - K H
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(m):
                s += K[i, k] * H[k, j]
            A[i, j] = (1.0 if i == j else 0.0) - s
    AP = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += A[i, k] * P[k, j]
            AP[i, j] = s
    KR = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += K[i, k] * R[k, j]
            KR[i, j] = s
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += AP[i, k] * A[j, k]
            t = 0.0
            for k in range(m):
                t += KR[i, k] * K[j, k]
            P[i, j] = s + t


# ---------------------------------------------------------------------------------------------- SO(3)
@njit(cache=True)
def exp3(w, out):
    """out = exp([w]x) as pinocchio.exp3: ct I + (1 - ct)/t^2 w w^T + st/t [w]x, Taylor below eps^(1/4)."""
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] + EPS * EPS
    t = math.sqrt(t2)
    if t > PREC_EXP3:
        st, ct = math.sin(t), math.cos(t)
        a2, a1 = (1.0 - ct) / t2, st / t
    else:
        a2, a1, ct = 0.5 - t2 / 24.0, 1.0 - t2 / 6.0, 1.0 - t2 / 2.0
    for i in range(3):
        for j in range(3):
            out[i, j] = a2 * w[i] * w[j]
    out[0, 1] -= a1 * w[2]
    out[1, 0] += a1 * w[2]
    out[0, 2] += a1 * w[1]
    out[2, 0] -= a1 * w[1]
    out[1, 2] -= a1 * w[0]
    out[2, 1] += a1 * w[0]
    for i in range(3):
        out[i, i] += ct


@njit(cache=True)
def log3(R, out):
    """out = log3(R) as pinocchio.log3: R re-orthonormalized, theta from acos (or its expansion near 0
    and pi), out = theta / sin(theta) unskew(R); near theta = pi the axis from the largest diagonal."""
    N = np.empty((3, 3))
    n0 = math.sqrt(R[0, 0] ** 2 + R[1, 0] ** 2 + R[2, 0] ** 2)
    n1 = math.sqrt(R[0, 1] ** 2 + R[1, 1] ** 2 + R[2, 1] ** 2)
    for i in range(3):
        N[i, 0] = R[i, 0] / n0
        N[i, 1] = R[i, 1] / n1
    N[0, 2] = N[1, 0] * N[2, 1] - N[2, 0] * N[1, 1]  # col2 = col0 x col1
    N[1, 2] = N[2, 0] * N[0, 1] - N[0, 0] * N[2, 1]
    N[2, 2] = N[0, 0] * N[1, 1] - N[1, 0] * N[0, 1]
    c0, c1, c2 = N[1, 1] * N[2, 2] - N[2, 1] * N[1, 2], N[2, 1] * N[0, 2] - N[0, 1] * N[2, 2], \
        N[0, 1] * N[1, 2] - N[1, 1] * N[0, 2]  # col0 = col1 x col2
    N[0, 0], N[1, 0], N[2, 0] = c0, c1, c2
    tr = N[0, 0] + N[1, 1] + N[2, 2]
    cos_v = (tr - 1.0) / 2.0
    if cos_v >= -1.0 + PREC_LOG3:
        acos_exp = math.sqrt(2.0 * (1.0 - cos_v) + EPS * EPS)
        if tr <= 3.0 - PREC_LOG3:
            theta = math.acos(cos_v) if tr >= -1.0 + PREC_LOG3 else math.pi - acos_exp
        else:
            theta = acos_exp
        a0, a1, a2 = 0.5 * (N[2, 1] - N[1, 2]), 0.5 * (N[0, 2] - N[2, 0]), 0.5 * (N[1, 0] - N[0, 1])
        if theta >= PREC_LOG3:
            t = theta / math.sin(theta)
        else:
            nn = a0 * a0 + a1 * a1 + a2 * a2
            t = 1.0 + nn / 6.0 + nn * nn * 3.0 / 40.0
        out[0], out[1], out[2] = t * a0, t * a1, t * a2
        return
    # theta ~ pi: the axis from the column of the largest 2 N_ii - tr + 1 (pinocchio compute_theta_axis)
    best, i0 = -1e300, 0
    for i in range(3):
        v = 2.0 * N[i, i] - tr + 1.0
        if v > best:
            best, i0 = v, i
    i1, i2 = (i0 + 1) % 3, (i0 + 2) % 3
    s = math.sqrt(best + EPS + EPS * EPS) * (1.0 if N[i2, i1] >= N[i1, i2] else -1.0)
    ax = np.empty(3)
    ax[i0] = s / 2.0
    ax[i1] = 1.0 / (2.0 * s) * (N[i1, i0] + N[i0, i1])
    ax[i2] = 1.0 / (2.0 * s) * (N[i2, i0] + N[i0, i2])
    w = 1.0 / (2.0 * s) * (N[i2, i1] - N[i1, i2])
    an = math.sqrt(ax[0] ** 2 + ax[1] ** 2 + ax[2] ** 2)
    theta = 2.0 * math.atan2(an, w)
    for i in range(3):
        out[i] = theta * ax[i] / an


@njit(cache=True)
def quat_to_matrix(q, R):
    """R of the quaternion q = x y z w, normalized first (Eigen's toRotationMatrix)."""
    nrm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    x, y, z, w = q[0] / nrm, q[1] / nrm, q[2] / nrm, q[3] / nrm
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - (tyy + tzz), txy - twz, txz + twy
    R[1, 0], R[1, 1], R[1, 2] = txy + twz, 1.0 - (txx + tzz), tyz - twx
    R[2, 0], R[2, 1], R[2, 2] = txz - twy, tyz + twx, 1.0 - (txx + tyy)


@njit(cache=True)
def matrix_to_quat(R, q):
    """q = x y z w of R (Eigen's Quaternion(R), then normalized, w >= 0)."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        q[3] = 0.5 * t
        t = 0.5 / t
        q[0] = (R[2, 1] - R[1, 2]) * t
        q[1] = (R[0, 2] - R[2, 0]) * t
        q[2] = (R[1, 0] - R[0, 1]) * t
    else:
        i = 0
        if R[1, 1] > R[0, 0]:
            i = 1
        if R[2, 2] > R[i, i]:
            i = 2
        j, k = (i + 1) % 3, (i + 2) % 3
        t = math.sqrt(R[i, i] - R[j, j] - R[k, k] + 1.0)
        q[i] = 0.5 * t
        t = 0.5 / t
        q[3] = (R[k, j] - R[j, k]) * t
        q[j] = (R[j, i] + R[i, j]) * t
        q[k] = (R[k, i] + R[i, k]) * t
    nrm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sgn = -1.0 if q[3] / nrm < 0.0 else 1.0
    for i in range(4):
        q[i] = sgn * (q[i] / nrm)


@njit(cache=True)
def attitude_step(R, b, omega, dt, gyro, has_gyro, R_meas, has_meas, still, rate_error, has_rate_error,
                  k_p, k_i, tau_still, max_bias, reorthonormalize):
    """AttitudeFilter.step (attitude module docstring), in place on R, b, omega:
    e = log3(R^T R_meas), omega_corr = omega_gyro - b + k_p e, b -= k_i dt e (+ the standing-still
    relaxation), R <- R exp3(omega_corr dt); R re-orthonormalized through a quaternion if asked."""
    if has_gyro:
        for i in range(3):
            omega[i] = gyro[i] - b[i]
    wc = omega.copy()
    if has_meas:
        M = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                M[i, j] = R[0, i] * R_meas[0, j] + R[1, i] * R_meas[1, j] + R[2, i] * R_meas[2, j]
        e = np.empty(3)
        log3(M, e)
        for i in range(3):
            wc[i] += k_p * e[i]
        if has_gyro:
            g = k_i * dt
            for i in range(3):
                b[i] -= g * e[i]
    if still and has_gyro:
        a = min(dt / tau_still, 1.0)
        for i in range(3):
            target = b[i] + rate_error[i] if has_rate_error else gyro[i]
            b[i] += a * (target - b[i])
    for i in range(3):
        b[i] = min(max(b[i], -max_bias), max_bias)
    if has_gyro:
        for i in range(3):
            omega[i] = gyro[i] - b[i]
    for i in range(3):
        wc[i] *= dt
    E = np.empty((3, 3))
    exp3(wc, E)
    Rn = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Rn[i, j] = R[i, 0] * E[0, j] + R[i, 1] * E[1, j] + R[i, 2] * E[2, j]
    if reorthonormalize:
        qq = np.empty(4)
        matrix_to_quat(Rn, qq)
        quat_to_matrix(qq, Rn)
    R[:, :] = Rn


# ---------------------------------------------------------------------------------------------- legs
@njit(cache=True)
def _leg_fk(q, v, omega, pl_R, pl_p, axis, iq, sole_R, sole_p, p_out, R_out, v_out, w_out):
    """One leg from the pelvis (at the identity): T_j = T_parent M_j Rot_axis(q_j); the sole
    T_sole = T_last M_sole; its velocity v = omega x p + sum qd_j a_j x (p - o_j), angular
    omega + sum qd_j a_j (pelvis frame; a_j, o_j the joint axes and origins)."""
    nj = iq.shape[0]
    Rc = np.eye(3)
    pc = np.zeros(3)
    A = np.empty((nj, 3))
    O = np.empty((nj, 3))
    Rt = np.empty((3, 3))
    for j in range(nj):
        for r in range(3):
            O[j, r] = pc[r] + Rc[r, 0] * pl_p[j, 0] + Rc[r, 1] * pl_p[j, 1] + Rc[r, 2] * pl_p[j, 2]
            for c in range(3):
                Rt[r, c] = Rc[r, 0] * pl_R[j, 0, c] + Rc[r, 1] * pl_R[j, 1, c] + Rc[r, 2] * pl_R[j, 2, c]
        ax = axis[j]
        for r in range(3):
            A[j, r] = Rt[r, ax]
        s, c = math.sin(q[iq[j]]), math.cos(q[iq[j]])
        a1, a2 = (ax + 1) % 3, (ax + 2) % 3  # Rot_axis: columns a1, a2 rotate in their plane
        for r in range(3):
            Rc[r, ax] = Rt[r, ax]
            Rc[r, a1] = c * Rt[r, a1] + s * Rt[r, a2]
            Rc[r, a2] = -s * Rt[r, a1] + c * Rt[r, a2]
            pc[r] = O[j, r]
    for r in range(3):
        p_out[r] = pc[r] + Rc[r, 0] * sole_p[0] + Rc[r, 1] * sole_p[1] + Rc[r, 2] * sole_p[2]
        for c in range(3):
            R_out[r, c] = Rc[r, 0] * sole_R[0, c] + Rc[r, 1] * sole_R[1, c] + Rc[r, 2] * sole_R[2, c]
    p = p_out
    v_out[0] = omega[1] * p[2] - omega[2] * p[1]
    v_out[1] = omega[2] * p[0] - omega[0] * p[2]
    v_out[2] = omega[0] * p[1] - omega[1] * p[0]
    for r in range(3):
        w_out[r] = omega[r]
    for j in range(nj):
        qd = v[iq[j]]
        d0, d1, d2 = p[0] - O[j, 0], p[1] - O[j, 1], p[2] - O[j, 2]
        v_out[0] += qd * (A[j, 1] * d2 - A[j, 2] * d1)
        v_out[1] += qd * (A[j, 2] * d0 - A[j, 0] * d2)
        v_out[2] += qd * (A[j, 0] * d1 - A[j, 1] * d0)
        for r in range(3):
            w_out[r] += qd * A[j, r]


@njit(cache=True)
def legs_fk(q, v, omega, pl_R, pl_p, axis, iq, sole_R, sole_p, p_out, R_out, v_out, w_out):
    """_leg_fk for both legs (index 0 left, 1 right) into rows of the (2, 3) / (2, 3, 3) outputs."""
    for i in range(2):
        _leg_fk(q, v, omega, pl_R[i], pl_p[i], axis[i], iq[i], sole_R[i], sole_p[i], p_out[i], R_out[i],
                v_out[i], w_out[i])


class LegKinematics:
    """The leg chains of a pinocchio model (pelvis -> sole frame), for legs_fk.

    Every joint between the root and a sole must be a revolute joint about a coordinate axis
    (JointModelRX/RY/RZ, as in the Atlas URDF); the joint vector is q[7:] / v[6:] of the model."""

    def __init__(self, model, sole_ids):
        pl_R, pl_p, axis, iq, sole_R, sole_p = [], [], [], [], [], []
        for fid in sole_ids:
            frame = model.frames[fid]
            chain = []
            j = frame.parentJoint
            while model.parents[j] > 0:  # up to (not including) the root joint
                chain.append(j)
                j = model.parents[j]
            chain.reverse()
            names = [model.joints[k].shortname() for k in chain]
            if any(n not in ("JointModelRX", "JointModelRY", "JointModelRZ") for n in names):
                raise ValueError(f"LegKinematics: joints {names}: only RX/RY/RZ joints are supported")
            pl_R.append([model.jointPlacements[k].rotation for k in chain])
            pl_p.append([model.jointPlacements[k].translation for k in chain])
            axis.append(["XYZ".index(n[-1]) for n in names])
            iq.append([model.joints[k].idx_q - 7 for k in chain])
            sole_R.append(frame.placement.rotation)
            sole_p.append(frame.placement.translation)
        if len({len(a) for a in axis}) != 1:
            raise ValueError("LegKinematics: the legs have different joint counts")
        self.pl_R = np.ascontiguousarray(pl_R, dtype=float)
        self.pl_p = np.ascontiguousarray(pl_p, dtype=float)
        self.axis = np.ascontiguousarray(axis, dtype=np.int64)
        self.iq = np.ascontiguousarray(iq, dtype=np.int64)
        self.sole_R = np.ascontiguousarray(sole_R, dtype=float)
        self.sole_p = np.ascontiguousarray(sole_p, dtype=float)
        for jm, i in ((model.joints[k], k) for k in range(2, model.njoints)):
            if jm.idx_v - 6 != jm.idx_q - 7:
                raise ValueError(f"LegKinematics: joint {i} has idx_q {jm.idx_q}, idx_v {jm.idx_v}")

    def __call__(self, q_joints, v_joints, omega, p_out, R_out, v_out, w_out) -> None:
        legs_fk(q_joints, v_joints, omega, self.pl_R, self.pl_p, self.axis, self.iq, self.sole_R, self.sole_p,
                p_out, R_out, v_out, w_out)


# ---------------------------------------------------------------------------------------------- per-tick glue
@njit(cache=True)
def kf_predict_imu(x, P, F, B, Q, W, R, f, has_f, dt, g):
    """BaseKF.predict's model, then kf_predict: F's bias blocks -dt^2/2 R and -dt R, u = R f + g
    (base_kf module docstring); without an accelerometer sample (has_f False) both are zero."""
    c2, c1 = -0.5 * dt * dt, -dt
    u = np.empty((3, 1))
    for i in range(3):
        for j in range(3):
            F[i, 6 + j] = c2 * R[i, j] if has_f else 0.0
            F[3 + i, 6 + j] = c1 * R[i, j] if has_f else 0.0
        u[i, 0] = R[i, 0] * f[0] + R[i, 1] * f[1] + R[i, 2] * f[2] + g[i] if has_f else 0.0
    kf_predict(x, P, F, B, u, Q, W)


@njit(cache=True)
def kf_update_stance(x, P, z, H, Rm, p_W_foot, Rp, Rv, a, b):
    """BaseKF.update_stance, then kf_update:
    z = [a (pf_0 - R p_0) + b (pf_1 - R p_1), -(a R v_0 + b R v_1)]."""
    for i in range(3):
        z[i, 0] = a * (p_W_foot[0, i] - Rp[0, i]) + b * (p_W_foot[1, i] - Rp[1, i])
        z[3 + i, 0] = -(a * Rv[0, i] + b * Rv[1, i])
    kf_update(x, P, z, H, Rm)


@njit(cache=True)
def soles_world(R, p_P, v_P, v_W, Rp, Rv, speed):
    """Rows Rp_i = R p_P_i, Rv_i = R v_P_i, and speed_i = |v_W + Rv_i| (the anchor point's predicted
    world speed, contact.py "Stance anchor")."""
    for k in range(2):
        s = 0.0
        for i in range(3):
            Rp[k, i] = R[i, 0] * p_P[k, 0] + R[i, 1] * p_P[k, 1] + R[i, 2] * p_P[k, 2]
            Rv[k, i] = R[i, 0] * v_P[k, 0] + R[i, 1] * v_P[k, 1] + R[i, 2] * v_P[k, 2]
            d = v_W[i] + Rv[k, i]
            s += d * d
        speed[k] = math.sqrt(s)


@njit(cache=True)
def anchor_points(R, R_P_sole, p_P_sole, v_P_sole, w_P_sole, wrench, ft_ok, anchored, cop_min_fz, half_sole,
                  c_anchor, p_W_foot, P_anchor, V_anchor):
    """core.Estimator's CoP anchors (anchor_at_cop), both feet in one pass: per foot the CoP
    c = (-My, Mx) / Fz in the sole frame clipped to the half sole (the sole centre when the F/T is
    bad or carries cop_min_fz or less), r_P = R_P_sole c; an anchored foot's remembered point moves
    by R R_P_sole (c - c_anchor); then c_anchor = c and the anchor rows
    P_anchor = p_P_sole + r_P, V_anchor = v_P_sole + w_P_sole x r_P (pelvis frame)."""
    for i in range(2):
        c0 = 0.0
        c1 = 0.0
        fz = wrench[i, 2]
        if ft_ok[i] and fz > cop_min_fz:
            c0 = min(max(-wrench[i, 4] / fz, -half_sole[0]), half_sole[0])
            c1 = min(max(wrench[i, 3] / fz, -half_sole[1]), half_sole[1])
        Rs = R_P_sole[i]
        r0 = Rs[0, 0] * c0 + Rs[0, 1] * c1
        r1 = Rs[1, 0] * c0 + Rs[1, 1] * c1
        r2 = Rs[2, 0] * c0 + Rs[2, 1] * c1
        if anchored[i]:
            d0 = c0 - c_anchor[i, 0]
            d1 = c1 - c_anchor[i, 1]
            d2 = 0.0 - c_anchor[i, 2]
            e0 = Rs[0, 0] * d0 + Rs[0, 1] * d1 + Rs[0, 2] * d2
            e1 = Rs[1, 0] * d0 + Rs[1, 1] * d1 + Rs[1, 2] * d2
            e2 = Rs[2, 0] * d0 + Rs[2, 1] * d1 + Rs[2, 2] * d2
            for k in range(3):
                p_W_foot[i, k] += R[k, 0] * e0 + R[k, 1] * e1 + R[k, 2] * e2
        c_anchor[i, 0] = c0
        c_anchor[i, 1] = c1
        c_anchor[i, 2] = 0.0
        w0, w1, w2 = w_P_sole[i, 0], w_P_sole[i, 1], w_P_sole[i, 2]
        P_anchor[i, 0] = p_P_sole[i, 0] + r0
        P_anchor[i, 1] = p_P_sole[i, 1] + r1
        P_anchor[i, 2] = p_P_sole[i, 2] + r2
        V_anchor[i, 0] = v_P_sole[i, 0] + (w1 * r2 - w2 * r1)
        V_anchor[i, 1] = v_P_sole[i, 1] + (w2 * r0 - w0 * r2)
        V_anchor[i, 2] = v_P_sole[i, 2] + (w0 * r1 - w1 * r0)


@njit(cache=True)
def still_inputs(v_joints, legs, f, omega):
    """The standing-still test's three numbers (core.Estimator): max |leg joint rate| [rad/s], |f| [m/s^2],
    max |omega| [rad/s]."""
    m = 0.0
    for j in legs:
        m = max(m, abs(v_joints[j]))
    w = max(abs(omega[0]), abs(omega[1]), abs(omega[2]))
    return m, math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]), w


@njit(cache=True)
def fill_state(x, R, omega, q_joints, v_joints, q, v):
    """core.Estimator._output's q = [p_W, quat(R), joints], v = [R^T v_W, omega, joint rates]; returns the
    sum of all entries (finite iff every entry is)."""
    for i in range(3):
        q[i] = x[i, 0]
        v[i] = R[0, i] * x[3, 0] + R[1, i] * x[4, 0] + R[2, i] * x[5, 0]
        v[3 + i] = omega[i]
    matrix_to_quat(R, q[3:7])
    n = q_joints.shape[0]
    for j in range(n):
        q[7 + j] = q_joints[j]
        v[6 + j] = v_joints[j]
    s = 0.0
    for i in range(q.shape[0]):
        s += q[i]
    for i in range(v.shape[0]):
        s += v[i]
    return s


@njit(cache=True)
def _sum(a):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i]
    return s


@njit(cache=True)
def sensor_checks(a, b, quat, d, e, w):
    """(every entry of the sensor arrays is finite, |quat|^2): joint q, v; quaternion, gyro,
    accelerometer; the (2, 6) wrench."""
    s = _sum(a) + _sum(b) + _sum(quat) + _sum(d) + _sum(e)
    for i in range(w.shape[0]):
        for j in range(w.shape[1]):
            s += w[i, j]
    return math.isfinite(s), quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]


@njit(cache=True)
def row_dot(R, i, f):
    """R[i] . f (e.g. the world-vertical specific force from the pelvis-frame accelerometer)."""
    return R[i, 0] * f[0] + R[i, 1] * f[1] + R[i, 2] * f[2]


@njit(cache=True)
def row_mean(A, out):
    """out = (A[0] + A[1]) / 2, as 0.5 * (A[0] + A[1])."""
    for j in range(A.shape[1]):
        out[j] = 0.5 * (A[0, j] + A[1, j])


_WARM = [False]


def warm_up() -> None:
    """Compile (or load from the cache) every kernel for the argument types the estimator passes,
    once per process: at start-up instead of in the first ticks (cold: ~20 s, cached: ~0.5 s)."""
    if _WARM[0]:
        return
    z3, z4, e3 = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.eye(3)
    x, P, W = np.zeros((9, 1)), np.eye(9), np.zeros((9, 9))
    kf_predict_imu(x, P, np.eye(9), np.zeros((9, 3)), np.zeros((9, 9)), W, e3, z3, True, 0.001, z3)
    H6, H3 = np.eye(6, 9), np.eye(3, 9, 3)
    two3 = np.zeros((2, 3))
    kf_update_stance(x, P, np.zeros((6, 1)), H6, np.eye(6), two3, two3, two3, 0.5, 0.5)
    kf_update(x, P, np.zeros((3, 1)), H3, np.eye(3))
    attitude_step(np.eye(3), np.zeros(3), np.zeros(3), 0.001, z3, True, e3, True, False, z3, True,
                  2.0, 1.0, 0.5, 0.1, False)
    q30, legs = np.zeros(30), np.arange(12, dtype=np.int64)
    pl_R, pl_p = np.tile(np.eye(3), (2, 6, 1, 1)), np.zeros((2, 6, 3))
    ax, iq = np.zeros((2, 6), dtype=np.int64), np.arange(12, dtype=np.int64).reshape(2, 6)
    legs_fk(q30, q30, z3, pl_R, pl_p, ax, iq, np.tile(np.eye(3), (2, 1, 1)), two3, two3.copy(),
            np.tile(np.eye(3), (2, 1, 1)), two3.copy(), two3.copy())
    soles_world(e3, two3, two3, x[3:6, 0], two3.copy(), two3.copy(), np.zeros(2))
    still_inputs(q30, legs, z3, z3)
    w_ro = np.zeros((2, 6))
    w_ro.flags.writeable = False  # the node's wrench: a read-only view of the message buffer
    b2 = np.zeros(2, dtype=np.bool_)
    for w in (np.zeros((2, 6)), w_ro):
        anchor_points(e3, np.tile(e3, (2, 1, 1)), two3, two3, two3, w, b2, b2, 50.0, np.ones(2), two3.copy(),
                      two3.copy(), two3.copy(), two3.copy())
    fill_state(x, e3, z3, q30, q30, np.zeros(37), np.zeros(36))
    z4_ro = z4.copy()
    z4_ro.flags.writeable = False  # a quaternion from pinocchio's coeffs() is a read-only view
    for quat in (z4, z4_ro):
        sensor_checks(q30, q30, quat, z3, z3, np.zeros((2, 6)))
        quat_to_matrix(quat, np.eye(3))
    row_dot(e3, 2, z3)
    row_mean(two3, np.zeros(3))
    matrix_to_quat(e3, z4.copy())
    _WARM[0] = True
