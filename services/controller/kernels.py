"""Compiled (numba) kernels of the 1 kHz QP path, each next to the plain code it must equal.

* `build_reduced` writes the reduced-form QP of Section III (see formulation.IdProblem.reduced, its
  plain reference) into preallocated buffers in one call:
      H = T' W T + blockdiag(A_q' W_q A_q + diag(wq_diag), A_F' W_F A_F + diag(wF_diag))
      g = T' W (h_a - tau*) + [-(A_q' W_q b_q) - wq_diag qdd*;  -(A_F' W_F b_F) - wF_diag F*]
      A = [M, -Jc^T; 0, C_F],  T = A[6:nv] = [M_a, -J_a^T]  (tau = T x + h_a)
      l, u = [-h_b; tau_min - h_a; l_F],  [-h_b; tau_max - h_a; u_F]
* `solve_equality_kkt` solves the QP with its equality rows only (the floating-base dynamics),
      min 1/2 x'Hx + g'x  s.t.  A_eq x = b:   x = x0 - Y lam,  H x0 = -g,  H Y = A_eq',
      (A_eq Y) lam = A_eq x0 - b,
  by one Cholesky factorisation of H, and reports whether x satisfies every inequality row. When it
  does, x is the optimum of the whole QP (the KKT conditions hold with zero inequality
  multipliers), so the active-set solver is only needed on ticks where an inequality binds.
  `solve_equality_kkt_reference` is the same problem as one dense KKT system in numpy.
* `split_reduced`: the torques of a reduced-form solution and the equations-of-motion residual.
* `stance_rows`: assembly.FootMotion's rows of a stance foot held at its sole centre (hold, toe
  push-off), the numpy form's operations in their order.
* `centroidal_torque_rows`: assembly.CentroidalTorque's rows (tasks.skew_times's products in its
  order, bit for bit).
* `plan_sample`: PlanReference.evaluate's numbers of one tick (the COM policy u = u0 - K (X - Xp)
  through the point-mass dynamics, the torso and swing-foot slerps with minimum-jerk timing, the
  swing quintic, the CoP cue), the operations of its scalar Python form (walking_plan's
  slerp_motion_floats, min_jerk, quat_to_matrix_tuple) in their order; its plain reference is
  PlanReference.evaluate_reference.
* `observer_step`: disturbance.MomentumObserver.update with its contact_wrench (the numpy form,
  MomentumObserver.update_reference, is the reference), one tick of the unmodelled-wrench observer.
* `posture_targets`: assembly.JointSpace's posture target qdd_j* = kp (q_nom - q) - kd v, the test
  whether a joint is within the push-back margin of a limit, and there the push-back of
  tasks.joint_limit_acc combined in (the same operations per element as the numpy form, so the same
  numbers bit for bit).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def build_reduced(M, h, Jc, A_q, b_q, w_q, wq_diag, qdd_star, A_F, b_F, w_F, wF_diag, F_star, wtau,
                  tau_star, tau_min, tau_max, C_F, l_F, u_F, H, g, A, lo, up):  # fmt: skip
    """The reduced-form QP into H (n, n), g (n,), A (m, n), lo, up (m,): see the module docstring."""
    nv = M.shape[0]
    nF = Jc.shape[0]
    na = nv - 6
    n = nv + nF
    kq = A_q.shape[0]
    kf = A_F.shape[0]
    r = C_F.shape[0]
    # Constraint matrix.
    for i in range(nv):
        for j in range(nv):
            A[i, j] = M[i, j]
        for j in range(nF):
            A[i, nv + j] = -Jc[j, i]
    for i in range(r):
        for j in range(nv):
            A[nv + i, j] = 0.0
        for j in range(nF):
            A[nv + i, nv + j] = C_F[i, j]
    # Torque cost through tau = T x + h_a: H = T' W T, g = T' W (h_a - tau*).
    WT = np.empty((na, n))
    dtau = np.empty(na)
    for i in range(na):
        w = wtau[i]
        for j in range(n):
            WT[i, j] = w * A[6 + i, j]
        dtau[i] = w * (h[6 + i] - tau_star[i])
    T = A[6:nv]
    H[:, :] = np.dot(T.T, WT)
    g[:] = np.dot(T.T, dtau)
    # Cost on qdd: A_q' W_q A_q + diag(wq_diag); -(A_q' W_q b_q) - wq_diag qdd*.
    if kq > 0:
        Wq = np.empty((kq, nv))
        wb = np.empty(kq)
        for i in range(kq):
            for j in range(nv):
                Wq[i, j] = w_q[i] * A_q[i, j]
            wb[i] = w_q[i] * b_q[i]
        H[:nv, :nv] += np.dot(A_q.T, Wq)
        g[:nv] -= np.dot(A_q.T, wb)
    for j in range(nv):
        H[j, j] += wq_diag[j]
        g[j] -= wq_diag[j] * qdd_star[j]
    # Cost on F.
    if kf > 0 and nF > 0:
        WF = np.empty((kf, nF))
        wbF = np.empty(kf)
        for i in range(kf):
            for j in range(nF):
                WF[i, j] = w_F[i] * A_F[i, j]
            wbF[i] = w_F[i] * b_F[i]
        H[nv:, nv:] += np.dot(A_F.T, WF)
        g[nv:] -= np.dot(A_F.T, wbF)
    for j in range(nF):
        H[nv + j, nv + j] += wF_diag[j]
        g[nv + j] -= wF_diag[j] * F_star[j]
    # Bounds.
    for i in range(6):
        lo[i] = -h[i]
        up[i] = -h[i]
    for i in range(na):
        lo[6 + i] = tau_min[i] - h[6 + i]
        up[6 + i] = tau_max[i] - h[6 + i]
    for i in range(r):
        lo[nv + i] = l_F[i]
        up[nv + i] = u_F[i]


@njit(cache=True)
def _cholesky(H, L):
    """H = L L' into L (lower triangular); False if a pivot is not positive (H not positive definite)."""
    n = H.shape[0]
    for j in range(n):
        d = H[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    return True


@njit(cache=True)
def _chol_solve(L, b):
    """x with L L' x = b (L lower triangular), b (n,)."""
    n = L.shape[0]
    y = b.copy()
    for i in range(n):
        s = y[i]
        for j in range(i):
            s -= L[i, j] * y[j]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for j in range(i + 1, n):
            s -= L[j, i] * y[j]
        y[i] = s / L[i, i]
    return y


@njit(cache=True)
def _chol_solve_cols(L, B):
    """X with L L' X = B, B (n, k)."""
    n, k = B.shape
    X = B.copy()
    for c in range(k):
        for i in range(n):
            s = X[i, c]
            for j in range(i):
                s -= L[i, j] * X[j, c]
            X[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = X[i, c]
            for j in range(i + 1, n):
                s -= L[j, i] * X[j, c]
            X[i, c] = s / L[i, i]
    return X


@njit(cache=True)
def solve_equality_kkt(H, g, A, lo, up, n_eq, x, tol):
    """Equality-constrained optimum of the QP into x (see the module docstring).

    Returns 1 if x satisfies every inequality row lo - tol <= A x <= up + tol (then x is the optimum of
    the whole QP), 0 if some row is violated (x is then only the equality-constrained optimum), -1
    if H is not positive definite (numerically)."""
    n = H.shape[0]
    m = A.shape[0]
    L = np.zeros((n, n))
    if not _cholesky(H, L):
        return -1
    x0 = _chol_solve(L, -g)
    Aeq = A[:n_eq]
    Y = _chol_solve_cols(L, np.ascontiguousarray(Aeq.T))
    S = np.dot(Aeq, Y)
    rhs = np.dot(Aeq, x0) - lo[:n_eq]
    lam = np.linalg.solve(S, rhs)
    xs = x0 - np.dot(Y, lam)
    for i in range(n):
        x[i] = xs[i]
    for i in range(n_eq, m):
        s = 0.0
        for j in range(n):
            s += A[i, j] * xs[j]
        scale = 1.0 + abs(s)
        if s < lo[i] - tol * scale or s > up[i] + tol * scale:
            return 0
    return 1


@njit(cache=True)
def split_reduced(M, h, Jc, x, tau):
    """tau = M_a qdd + h_a - J_a' F from a reduced-form solution x = [qdd, F] (into tau), and the
    relative residual of the equations of motion M qdd + h = S' tau + J' F (IdProblem.split and
    IdProblem.eom_residual, their plain references)."""
    nv = M.shape[0]
    nF = Jc.shape[0]
    n_Mq = 0.0
    n_h = 0.0
    n_JF = 0.0
    n_r = 0.0
    for i in range(nv):
        mq = 0.0
        for j in range(nv):
            mq += M[i, j] * x[j]
        jf = 0.0
        for j in range(nF):
            jf += Jc[j, i] * x[nv + j]
        r = mq + h[i] - jf
        if i >= 6:
            tau[i - 6] = r
            r = 0.0  # the actuated rows hold by construction of tau
        n_Mq += mq * mq
        n_h += h[i] * h[i]
        n_JF += jf * jf
        n_r += r * r
    return np.sqrt(n_r) / (np.sqrt(n_Mq) + np.sqrt(n_h) + np.sqrt(n_JF) + 1.0)


STANCE_HOLD, STANCE_TOE = 0, 1  # stance_rows' angular modes


@njit(cache=True)
def stance_rows(J6, b6, v6, R, mode, slip_only, kd, toe_acc_y, A, b):
    """assembly.FootMotion.write's rows of a stance foot whose reference point is the sole centre
    (ref_x = 0), in the operations of its numpy form: linear rows J_lin qdd = -kd v_slip - J'v_lin
    (v_slip = v - n (n . v) with slip_only, n the sole normal; else v); angular rows by mode:
    STANCE_HOLD J_ang qdd = -kd w_damp - J'v_ang (w_damp = n (n . w) with slip_only, else w),
    STANCE_TOE J_ang qdd = R (0, toe_acc_y, 0) - J'v_ang. Returns the number of rows written (6).
    The free-pitch rows stay numpy: their R[:, (0, 2)]^T J_ang is a BLAS product, which rounds
    differently from a plain loop."""
    nv = J6.shape[1]
    for k in range(nv):
        A[0, k] = J6[0, k]
        A[1, k] = J6[1, k]
        A[2, k] = J6[2, k]
    n0, n1, n2 = R[0, 2], R[1, 2], R[2, 2]
    v0, v1, v2 = v6[0], v6[1], v6[2]
    if slip_only:
        s = n0 * v0 + n1 * v1 + n2 * v2
        v0, v1, v2 = v0 - n0 * s, v1 - n1 * s, v2 - n2 * s
    m = -kd
    b[0] = m * v0 - b6[0]
    b[1] = m * v1 - b6[1]
    b[2] = m * v2 - b6[2]
    for k in range(nv):
        A[3, k] = J6[3, k]
        A[4, k] = J6[4, k]
        A[5, k] = J6[5, k]
    if mode == STANCE_TOE:
        b[3] = (R[0, 0] * 0.0 + R[0, 1] * toe_acc_y + R[0, 2] * 0.0) - b6[3]
        b[4] = (R[1, 0] * 0.0 + R[1, 1] * toe_acc_y + R[1, 2] * 0.0) - b6[4]
        b[5] = (R[2, 0] * 0.0 + R[2, 1] * toe_acc_y + R[2, 2] * 0.0) - b6[5]
        return 6
    w0, w1, w2 = v6[3], v6[4], v6[5]
    if slip_only:
        s = n0 * w0 + n1 * w1 + n2 * w2
        w0, w1, w2 = n0 * s, n1 * s, n2 * s
    b[3] = m * w0 - b6[3]
    b[4] = m * w1 - b6[4]
    b[5] = m * w2 - b6[5]
    return 6


@njit(cache=True)
def centroidal_torque_rows(R_feet, p_feet, p_com, contacts, k_com, kd, weight, A, b, w):
    """AcomTau (III-B.2) into A[0:3], b[0:3], w[0:3]: per contact k (foot i), the columns 6k..6k+2
    are [p_i - x_com]x R_i and 6k+3..6k+5 are R_i; b = -kd k_com."""
    for k in range(contacts.shape[0]):
        i = contacts[k]
        x = p_feet[i, 0] - p_com[0]
        y = p_feet[i, 1] - p_com[1]
        z = p_feet[i, 2] - p_com[2]
        c6 = 6 * k
        for j in range(3):
            a0 = R_feet[i, 0, j]
            b0 = R_feet[i, 1, j]
            c0 = R_feet[i, 2, j]
            A[0, c6 + j] = -z * b0 + y * c0
            A[1, c6 + j] = z * a0 - x * c0
            A[2, c6 + j] = -y * a0 + x * b0
            A[0, c6 + 3 + j] = a0
            A[1, c6 + 3 + j] = b0
            A[2, c6 + 3 + j] = c0
    for r in range(3):
        b[r] = -kd * k_com[r]
        w[r] = weight


@njit(cache=True)
def posture_targets(q, v, q_nom, kp, kd, q_lo, q_range, margin, gain, max_acc, w_limit, wq_base, qs, wq):
    """assembly.JointSpace.write's numbers: qs[j] = kp[j] (q_nom[j] - q[7 + j]) - kd v[6 + j] for the
    joints; if some joint's normalised position s = (q - q_lo) / q_range is within margin of either
    end, the IV-F push-back of tasks.joint_limit_acc (gain, margin, max_acc) is combined in
    (weights add: wq[6 + j] = wq_base[6 + j] + active_j w_limit, targets average), wq[:6] =
    wq_base[:6], and True is returned; else qs alone is written and False returned."""
    n = qs.shape[0]
    near = False
    for j in range(n):
        qj = q[7 + j]
        a = kp[j] * (q_nom[j] - qj)
        b = kd * v[6 + j]
        qs[j] = a - b
        s = (qj - q_lo[j]) / q_range[j]
        if s < margin or s > 1.0 - margin:
            near = True
    if not near:
        return False
    edge = math.tan(math.pi * (0.5 - margin))
    for i in range(6):
        wq[i] = wq_base[i]
    for j in range(n):
        s = (q[7 + j] - q_lo[j]) / q_range[j]
        active = 1.0 if (s < margin or s > 1.0 - margin) else 0.0
        sc = min(max(s, 1e-3), 1.0 - 1e-3)
        x = sc - 0.5
        sign = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
        acc = -gain * (math.tan(math.pi * x) - sign * edge)
        acc = min(max(acc, -max_acc), max_acc)
        push = acc if active != 0.0 else 0.0
        wj = wq_base[6 + j]
        tot = wj + active * w_limit
        qs[j] = (wj * qs[j] + active * w_limit * push) / tot
        wq[6 + j] = tot
    return True


# PlanReference's per-phase constants (one float64 row per phase) and plan_sample's output layout.
PC_T0, PC_T1, PC_SWING, PC_TORSO, PC_FOOT, PC_COEFFS, PC_COP0, PC_COP1, PC_WINDOW, PC_SIZE = (
    0, 1, 2, 3, 11, 19, 37, 41, 45, 47)
OUT_COMDD, OUT_PCOM, OUT_RT, OUT_WT, OUT_WDT = 0, 3, 6, 15, 18
OUT_P, OUT_V, OUT_A, OUT_RF, OUT_WF, OUT_WDF = 21, 24, 27, 30, 39, 42
OUT_COP, OUT_PROGRESS, OUT_SIZE = 45, 49, 50


@njit(cache=True)
def _slerp_motion(qa, qb, t, t0, t1, out, iq, iw, iwd, two):
    """walking_plan.slerp_motion_floats(qa, qb, t, t0, t1): the rotation matrix of q into
    out[iq:iq + 9] (walking_plan.quat_to_matrix_tuple, row-major), w and wd into out[iw:], out[iwd:].
    two = 2.0, at run time: min_jerk's (1 - tau) ** 2 is CPython's pow(); a constant exponent would let
    LLVM turn it into a product, which rounds differently in about 1 case in 1000."""
    ax, ay, az, aw = qa[0], qa[1], qa[2], qa[3]
    bx, by, bz, bw = qb[0], qb[1], qb[2], qb[3]
    T = t1 - t0
    tau = (t - t0) / T if T > 0 else 1.0
    if tau <= 0.0:
        s = ds = dds = 0.0
    elif tau >= 1.0:
        s, ds, dds = 1.0, 0.0, 0.0
    else:
        t2 = tau * tau
        s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
        ds = 30.0 * t2 * math.pow(1.0 - tau, two)
        dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    d = ax * bx + ay * by + az * bz + aw * bw
    if d < 0.0:
        bx, by, bz, bw, d = -bx, -by, -bz, -bw, -d
    rx = -bw * ax + bx * aw - by * az + bz * ay
    ry = -bw * ay + bx * az + by * aw - bz * ax
    rz = -bw * az - bx * ay + by * ax + bz * aw
    rw = bw * aw + bx * ax + by * ay + bz * az
    sin_half = math.sqrt(rx * rx + ry * ry + rz * rz)
    if d > 0.9999995 or sin_half < 1e-12:
        q0, q1, q2, q3 = ax + s * (bx - ax), ay + s * (by - ay), az + s * (bz - az), aw + s * (bw - aw)
        nq = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        x, y, z, w = q0 / nq, q1 / nq, q2 / nq, q3 / nq
    else:
        th2 = math.acos(min(1.0, d))
        st = math.sin(th2)
        c0 = math.sin((1.0 - s) * th2) / st
        c1 = math.sin(s * th2) / st
        x, y, z, w = c0 * ax + c1 * bx, c0 * ay + c1 * by, c0 * az + c1 * bz, c0 * aw + c1 * bw
    out[iq + 0] = 1 - 2 * (y * y + z * z)
    out[iq + 1] = 2 * (x * y - z * w)
    out[iq + 2] = 2 * (x * z + y * w)
    out[iq + 3] = 2 * (x * y + z * w)
    out[iq + 4] = 1 - 2 * (x * x + z * z)
    out[iq + 5] = 2 * (y * z - x * w)
    out[iq + 6] = 2 * (x * z - y * w)
    out[iq + 7] = 2 * (y * z + x * w)
    out[iq + 8] = 1 - 2 * (x * x + y * y)
    if sin_half < 1e-12 or T <= 0:
        for i in range(3):
            out[iw + i] = 0.0
            out[iwd + i] = 0.0
        return
    th = 2.0 * math.atan2(sin_half, rw)
    kk = th / (T * sin_half)
    wv = kk * ds
    al = kk * dds / T
    out[iw + 0], out[iw + 1], out[iw + 2] = rx * wv, ry * wv, rz * wv
    out[iwd + 0], out[iwd + 1], out[iwd + 2] = rx * al, ry * al, rz * al


@njit(cache=True)
def plan_sample(X_plan, u_plan, K_plan, dt, tp, p_com, v_com, pz, mass, gravity, pc, out, two):
    """One tick of a walking plan (PlanReference.evaluate) into out (OUT_SIZE,): the point-mass COM
    acceleration under the local policy u = u0 - K (X - Xp) (paper II-A, IV-B) at the measured X =
    (p_com, v_com), interpolated linearly between the knots of X_plan (N, 6), u_plan (N, 3), K_plan
    (N, 18) at tp / dt; the desired COM position; the torso orientation (IV-C) and, in a swing
    phase, the swing foot's quintic (p, v, a) and orientation (II); the CoP cue of both feet and
    the swing progress. pc: the phase's constants (PC_* layout); pz: the support height [m]; two: see
    _slerp_motion."""
    n = X_plan.shape[0]
    x = tp / dt
    if x <= 0.0:
        kk, a = 0, 0.0
    elif int(x) >= n - 1:
        kk, a = n - 1, 0.0
    else:
        kk = int(x)
        a = x - kk
    k1 = kk + 1 if a > 0.0 else kk
    b = 1.0 - a
    X = (p_com[0], p_com[1], p_com[2], v_com[0], v_com[1], v_com[2])
    dX = np.empty(6)
    for i in range(6):
        dX[i] = X[i] - (b * X_plan[kk, i] + a * X_plan[k1, i])
    u = np.empty(3)
    for r in range(3):
        acc = b * u_plan[kk, r] + a * u_plan[k1, r]
        o = 6 * r
        for j in range(6):
            acc -= (b * K_plan[kk, o + j] + a * K_plan[k1, o + j]) * dX[j]
        u[r] = acc
    w = u[2] / (mass * (X[2] - pz))
    out[OUT_COMDD + 0] = (X[0] - u[0]) * w
    out[OUT_COMDD + 1] = (X[1] - u[1]) * w
    out[OUT_COMDD + 2] = u[2] / mass - gravity
    for i in range(3):
        out[OUT_PCOM + i] = X_plan[kk, i] if a == 0.0 else X_plan[kk, i] + a * (X_plan[k1, i] - X_plan[kk, i])
    t0, t1 = pc[PC_T0], pc[PC_T1]
    _slerp_motion(pc[PC_TORSO:PC_TORSO + 4], pc[PC_TORSO + 4:PC_TORSO + 8], tp, t0, t1, out, OUT_RT, OUT_WT,
                  OUT_WDT, two)
    out[OUT_PROGRESS] = 0.0
    if pc[PC_SWING] >= 0.0:
        s = min(max(tp, t0), t1) - t0
        still = tp < t0 or tp > t1
        for ax in range(3):
            o = PC_COEFFS + 6 * ax
            c0, c1, c2, c3, c4, c5 = pc[o], pc[o + 1], pc[o + 2], pc[o + 3], pc[o + 4], pc[o + 5]
            out[OUT_P + ax] = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
            if still:
                out[OUT_V + ax] = 0.0
                out[OUT_A + ax] = 0.0
            else:
                out[OUT_V + ax] = c1 + s * (2 * c2 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5)))
                out[OUT_A + ax] = 2 * c2 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5))
        _slerp_motion(pc[PC_FOOT:PC_FOOT + 4], pc[PC_FOOT + 4:PC_FOOT + 8], tp, t0, t1, out, OUT_RF, OUT_WF,
                      OUT_WDF, two)
        t_a, t_b = pc[PC_WINDOW], pc[PC_WINDOW + 1]
        out[OUT_PROGRESS] = min(max((tp - t_a) / max(t_b - t_a, 1e-6), 0.0), 1.0)
    if t1 - t0 > 0:
        tau = min(max((tp - t0) / (t1 - t0), 0.0), 1.0)
    else:
        tau = 0.0
    for i in range(4):
        c0, c1 = pc[PC_COP0 + i], pc[PC_COP1 + i]
        out[OUT_COP + i] = c0 + tau * (c1 - c0)


@njit(cache=True)
def observer_step(F, R_feet, p_feet, p_com, integrate, mass, v_com, k_com, dt, K, max_force, max_moment,
                  gravity, h0, integral, w_hat, h, W):
    """disturbance.MomentumObserver.update_reference in one call: h = [m v_com; k_com]; if not
    integrate, restart (h0 = h, integral = -w_hat / K: w_hat held); else W = the soles' wrench
    sum about the COM (contact_wrench), integral += (W + m g + w_hat) dt, w_hat = K (h - h0 -
    integral), its force and moment parts clipped to their norms."""
    for j in range(3):
        h[j] = mass * v_com[j]
        h[3 + j] = k_com[j]
    if not integrate:
        for j in range(6):
            h0[j] = h[j]
            integral[j] = -w_hat[j] / K if K > 0.0 else 0.0
        return
    for j in range(6):
        W[j] = 0.0
    for i in range(2):
        f0 = R_feet[i, 0, 0] * F[i, 0] + R_feet[i, 0, 1] * F[i, 1] + R_feet[i, 0, 2] * F[i, 2]
        f1 = R_feet[i, 1, 0] * F[i, 0] + R_feet[i, 1, 1] * F[i, 1] + R_feet[i, 1, 2] * F[i, 2]
        f2 = R_feet[i, 2, 0] * F[i, 0] + R_feet[i, 2, 1] * F[i, 1] + R_feet[i, 2, 2] * F[i, 2]
        n0 = R_feet[i, 0, 0] * F[i, 3] + R_feet[i, 0, 1] * F[i, 4] + R_feet[i, 0, 2] * F[i, 5]
        n1 = R_feet[i, 1, 0] * F[i, 3] + R_feet[i, 1, 1] * F[i, 4] + R_feet[i, 1, 2] * F[i, 5]
        n2 = R_feet[i, 2, 0] * F[i, 3] + R_feet[i, 2, 1] * F[i, 4] + R_feet[i, 2, 2] * F[i, 5]
        x = p_feet[i, 0] - p_com[0]
        y = p_feet[i, 1] - p_com[1]
        z = p_feet[i, 2] - p_com[2]
        W[0] += f0
        W[1] += f1
        W[2] += f2
        W[3] += n0 + (y * f2 - z * f1)
        W[4] += n1 + (z * f0 - x * f2)
        W[5] += n2 + (x * f1 - y * f0)
    for j in range(6):
        integral[j] += W[j] * dt
    integral[2] -= mass * gravity * dt
    for j in range(6):
        integral[j] += w_hat[j] * dt
        w_hat[j] = K * (h[j] - h0[j] - integral[j])
    _clip_norm3(w_hat, 0, max_force)
    _clip_norm3(w_hat, 3, max_moment)


@njit(cache=True)
def _clip_norm3(x, a, limit):
    """x[a:a+3] scaled down to the norm `limit` if it is longer (disturbance._clip_norm)."""
    nrm = math.sqrt(x[a] * x[a] + x[a + 1] * x[a + 1] + x[a + 2] * x[a + 2])
    if nrm > limit:
        sc = limit / nrm
        for j in range(a, a + 3):
            x[j] *= sc


def solve_equality_kkt_reference(H, g, A, lo, n_eq) -> np.ndarray:
    """The same equality-constrained optimum as one dense KKT system [H A_eq'; A_eq 0] (numpy)."""
    n = H.shape[0]
    Aeq = A[:n_eq]
    K = np.zeros((n + n_eq, n + n_eq))
    K[:n, :n] = H
    K[:n, n:] = Aeq.T
    K[n:, :n] = Aeq
    sol = np.linalg.solve(K, np.concatenate([-g, lo[:n_eq]]))
    return sol[:n]


def warm_up() -> None:
    """Compile the kernels on a tiny problem (cached on disk after the first time), so that the first
    controller tick does not pay the JIT."""
    nv, nF, r = 8, 6, 2
    rng = np.random.default_rng(0)
    M = np.eye(nv) * 2.0
    Jc = rng.standard_normal((nF, nv))
    A_q = rng.standard_normal((3, nv))
    A_F = rng.standard_normal((2, nF))
    C_F = rng.standard_normal((r, nF))
    n, m = nv + nF, nv + r
    H, g, A, lo, up = np.zeros((n, n)), np.zeros(n), np.zeros((m, n)), np.zeros(m), np.zeros(m)
    na = nv - 6
    build_reduced(M, np.zeros(nv), Jc, A_q, np.zeros(3), np.ones(3), np.ones(nv), np.zeros(nv), A_F,
                  np.zeros(2), np.ones(2), np.ones(nF), np.zeros(nF), np.ones(na), np.zeros(na), -np.ones(na),
                  np.ones(na), C_F, -np.ones(r), np.ones(r), H, g, A, lo, up)  # fmt: skip
    solve_equality_kkt(H, g, A, lo, up, 6, np.zeros(n), 1e-9)
    split_reduced(M, np.zeros(nv), Jc, np.zeros(n), np.zeros(na))
    centroidal_torque_rows(np.zeros((2, 3, 3)), np.zeros((2, 3)), np.zeros(3), np.zeros(2, dtype=np.int64),
                           np.zeros(3), 1.0, 1.0, np.zeros((4, 12)), np.zeros(4), np.zeros(4))
    nj = 30
    for mode in (STANCE_HOLD, STANCE_TOE):
        stance_rows(np.zeros((6, nj + 6)), np.zeros(6), np.zeros(6), np.eye(3), mode, True, 1.0, 1.0,
                    np.zeros((18, nj + 6)), np.zeros(18))
    wq_base = np.ones(nj + 6)
    wq_base.flags.writeable = False  # JointSpace.wq_diag, shared read-only by the ticks
    posture_targets(np.zeros(nj + 7), np.zeros(nj + 6), np.zeros(nj), np.ones(nj), 1.0, np.zeros(nj),
                    np.ones(nj), 0.05, 10.0, 200.0, 1.0, wq_base, np.zeros(nj), np.zeros(nj + 6))
    pc = np.zeros(PC_SIZE)
    pc[PC_T1], pc[PC_TORSO + 3], pc[PC_TORSO + 7], pc[PC_FOOT + 3], pc[PC_FOOT + 7] = 1.0, 1.0, 1.0, 1.0, 1.0
    plan_sample(np.zeros((3, 6)), np.zeros((3, 3)), np.zeros((3, 18)), 0.01, 0.005, np.ones(3), np.zeros(3),
                0.0, 1.0, 9.81, pc, np.zeros(OUT_SIZE), 2.0)
    z6 = np.zeros(6)
    for integrate in (False, True):
        observer_step(np.zeros((2, 6)), np.zeros((2, 3, 3)), np.zeros((2, 3)), np.zeros(3), integrate, 1.0,
                      np.zeros(3), np.zeros(3), 1e-3, 3.0, 1.0, 1.0, 9.81, z6.copy(), z6.copy(), z6.copy(),
                      z6.copy(), z6.copy())
    # No compilation at 1 kHz: a call with another signature raises (the controller then falls back
    # and reports it) instead of stalling the loop for seconds.
    build_reduced.disable_compile()
    solve_equality_kkt.disable_compile()
    split_reduced.disable_compile()
    posture_targets.disable_compile()
    centroidal_torque_rows.disable_compile()
    plan_sample.disable_compile()
    observer_step.disable_compile()
