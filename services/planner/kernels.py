"""Compiled (numba) kernels of the DDP planner (paper Section II-C, II-D) on the point-mass model.

Each kernel computes what its plain numpy reference in `services.planner.ddp` /
`services.planner.dynamics` computes (tests/planner/test_planner_kernels.py compares them), as
one loop over the knots without per-knot Python overhead. Arrays are float64 and C-contiguous
(`ddp` makes them so, so that every call hits the one compiled signature); the compiled code is
cached on disk (cache=True) and `warm_up()` loads or compiles it ahead of the first replan. The
kernels release the GIL (nogil), so the node's message handling runs while its worker solves.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from services.common.constants import GRAVITY_MPS2


@njit(cache=True, nogil=True)
def jacobian_at(x, y, z, px, py, fz, pz, dt, m, F):
    """F = [f_X | f_u] (6, 9) of the symplectic-Euler step at one knot, written into F (the
    discretisation of `dynamics.jacobians`: f_X = [[I, dt I], [0, I]] + [dt^2 a_X; dt a_X],
    f_u = [dt^2 a_u; dt a_u])."""
    zz = z - pz
    w = fz / (m * zz)
    dx = x - px
    dy = y - py
    dt2 = dt * dt
    ax_z = -dx * w / zz  # d ax / dz
    ay_z = -dy * w / zz
    ax_fz = dx / (m * zz)  # d ax / dFz
    ay_fz = dy / (m * zz)
    F[:, :] = 0.0
    for i in range(6):
        F[i, i] = 1.0
    for i in range(3):
        F[i, i + 3] = dt
    F[0, 0] += dt2 * w
    F[0, 2] += dt2 * ax_z
    F[1, 1] += dt2 * w
    F[1, 2] += dt2 * ay_z
    F[3, 0] += dt * w
    F[3, 2] += dt * ax_z
    F[4, 1] += dt * w
    F[4, 2] += dt * ay_z
    F[0, 6] = dt2 * -w
    F[0, 8] = dt2 * ax_fz
    F[1, 7] = dt2 * -w
    F[1, 8] = dt2 * ay_fz
    F[2, 8] = dt2 * (1.0 / m)
    F[3, 6] = dt * -w
    F[3, 8] = dt * ax_fz
    F[4, 7] = dt * -w
    F[4, 8] = dt * ay_fz
    F[5, 8] = dt * (1.0 / m)


@njit(cache=True, nogil=True)
def jacobians(X, u, pz, dt, m):
    """F (N, 6, 9) at every knot: `dynamics.jacobians` knot by knot."""
    N = X.shape[0]
    F = np.empty((N, 6, 9))
    for t in range(N):
        jacobian_at(X[t, 0], X[t, 1], X[t, 2], u[t, 0], u[t, 1], u[t, 2], pz[t], dt, m, F[t])
    return F


@njit(cache=True, nogil=True)
def rollout(X0, Xb, ub, K, du, alpha, pz, dt, m):
    """Forward pass (II-D): u_new,t = (u_t - alpha du_t) - K_t (X_new,t - X_t), X_new,0 = X0, then
    X_new,t+1 = f(X_new,t, u_new,t). Returns (ok, X_new (N+1, 6), u_new (N, 3)); ok is False if
    the COM falls to 5 cm above the support (the model is singular there) or the state is not
    finite at the end."""
    N = ub.shape[0]
    g = GRAVITY_MPS2
    Xn = np.empty((N + 1, 6))
    un = np.empty((N, 3))
    x, y, z, vx, vy, vz = X0[0], X0[1], X0[2], X0[3], X0[4], X0[5]
    Xn[0, 0], Xn[0, 1], Xn[0, 2], Xn[0, 3], Xn[0, 4], Xn[0, 5] = x, y, z, vx, vy, vz
    for t in range(N):
        d0 = x - Xb[t, 0]
        d1 = y - Xb[t, 1]
        d2 = z - Xb[t, 2]
        d3 = vx - Xb[t, 3]
        d4 = vy - Xb[t, 4]
        d5 = vz - Xb[t, 5]
        k = K[t]
        px = (ub[t, 0] - alpha * du[t, 0]) - (k[0, 0] * d0 + k[0, 1] * d1 + k[0, 2] * d2
                                              + k[0, 3] * d3 + k[0, 4] * d4 + k[0, 5] * d5)
        py = (ub[t, 1] - alpha * du[t, 1]) - (k[1, 0] * d0 + k[1, 1] * d1 + k[1, 2] * d2
                                              + k[1, 3] * d3 + k[1, 4] * d4 + k[1, 5] * d5)
        fz = (ub[t, 2] - alpha * du[t, 2]) - (k[2, 0] * d0 + k[2, 1] * d1 + k[2, 2] * d2
                                              + k[2, 3] * d3 + k[2, 4] * d4 + k[2, 5] * d5)
        zz = z - pz[t]
        if zz < 0.05:
            return False, Xn, un
        w = fz / (m * zz)
        vx += (x - px) * w * dt
        vy += (y - py) * w * dt
        vz += (fz / m - g) * dt
        x += vx * dt
        y += vy * dt
        z += vz * dt
        un[t, 0], un[t, 1], un[t, 2] = px, py, fz
        Xn[t + 1, 0], Xn[t + 1, 1], Xn[t + 1, 2] = x, y, z
        Xn[t + 1, 3], Xn[t + 1, 4], Xn[t + 1, 5] = vx, vy, vz
    ok = math.isfinite(x + y + z + vx + vy + vz)
    return ok, Xn, un


@njit(cache=True, nogil=True)
def total_cost(X, u, Xref, uref, qd, rd, P):
    """J = sum_t L(X_t, u_t) + 1/2 (X_N - X*_N)' P (X_N - X*_N), L = 1/2 (dX' Q dX + du' R du) with
    diagonal Q = diag(qd), R = diag(rd) (II-A, II-B)."""
    N = u.shape[0]
    sx = 0.0
    su = 0.0
    for t in range(N):
        for i in range(6):
            e = X[t, i] - Xref[t, i]
            sx += e * e * qd[i]
        for i in range(3):
            e = u[t, i] - uref[t, i]
            su += e * e * rd[i]
    eN = np.empty(6)
    for i in range(6):
        eN[i] = X[N, i] - Xref[N, i]
    sN = 0.0
    for i in range(6):
        r = 0.0
        for j in range(6):
            r += P[i, j] * eN[j]
        sN += eN[i] * r
    return 0.5 * (sx + su) + 0.5 * sN


@njit(cache=True, nogil=True)
def cop_bound_terms(u, A, b, w):
    """`ddp.cop_bound_terms`: (J_b, g (N, 2), H (N, 2, 2)) of the CoP bounds' one-sided cost
    L_b = w/2 sum_j max(0, a_tj' p_t - b_tj)^2 at the controls u (N, 3), A (N, M, 2), b (N, M)."""
    N = u.shape[0]
    M = A.shape[1]
    g = np.zeros((N, 2))
    H = np.zeros((N, 2, 2))
    J = 0.0
    for t in range(N):
        px = u[t, 0]
        py = u[t, 1]
        for j in range(M):
            a0 = A[t, j, 0]
            a1 = A[t, j, 1]
            r = a0 * px + a1 * py - b[t, j]
            if r > 0.0:
                J += r * r
                g[t, 0] += w * r * a0
                g[t, 1] += w * r * a1
                H[t, 0, 0] += w * a0 * a0
                H[t, 0, 1] += w * a0 * a1
                H[t, 1, 0] += w * a1 * a0
                H[t, 1, 1] += w * a1 * a1
    return 0.5 * w * J, g, H


@njit(cache=True, nogil=True)
def _inv3_spd(a, b, c, e, f, i_, Minv):
    """Minv = S^-1 of the symmetric 3x3 S = [[a, b, c], [b, e, f], [c, f, i_]] by its Cholesky factor
    L (S = L L', S^-1 = L^-T L^-1); False (Minv untouched) if S is not positive definite."""
    if not a > 0.0:
        return False
    l00 = math.sqrt(a)
    l10 = b / l00
    l20 = c / l00
    d1 = e - l10 * l10
    if not d1 > 0.0:
        return False
    l11 = math.sqrt(d1)
    l21 = (f - l20 * l10) / l11
    d2 = i_ - l20 * l20 - l21 * l21
    if not d2 > 0.0:
        return False
    l22 = math.sqrt(d2)
    m00 = 1.0 / l00
    m11 = 1.0 / l11
    m22 = 1.0 / l22
    m10 = -l10 * m00 * m11
    m21 = -l21 * m11 * m22
    m20 = -(l20 * m00 + l21 * m10) * m22
    Minv[0, 0] = m00 * m00 + m10 * m10 + m20 * m20
    Minv[0, 1] = Minv[1, 0] = m10 * m11 + m20 * m21
    Minv[0, 2] = Minv[2, 0] = m20 * m22
    Minv[1, 1] = m11 * m11 + m21 * m21
    Minv[1, 2] = Minv[2, 1] = m21 * m22
    Minv[2, 2] = m22 * m22
    return True


@njit(cache=True, nogil=True)
def backward(X, u, Xref, uref, pz, qd, rd, P, mu, dt, m, second_order, gb, Hb):
    """Backward pass (II-C) from V_N = P (X - X*_N) at the end of the horizon:
        Q_X = L_X + f_X' V_X,  Q_u = L_u + f_u' V_X,
        Q_XX = L_XX + f_X' V_XX f_X (+ V_X f_XX),  Q_uX = f_u' V_XX f_X (+ V_X f_uX),
        Q_uu = L_uu + f_u' V_XX f_u (+ V_X f_uu),
        [K | du] = (Q_uu + mu R)^-1 [Q_uX | Q_u],  V_X = Q_X - Q_Xu du,  V_XX = Q_XX - Q_Xu K,
    (the bracketed full-DDP terms with second_order; L with the CoP bounds' gradient gb (N, 2) and
    Hessian Hb (N, 2, 2) in (px, py) added) knot by knot as `DDP.backward` computes it:
    Hh = [f_X f_u]' [V_XX | V_X] [[f_X, 0, f_u], [0, 1, 0]] + cost terms (9 x 10). Returns
    (ok, K (N, 3, 6), du (N, 3), dV1 = sum du' Q_u); ok is False if Q_uu + mu R is not positive
    definite at some knot."""
    N = u.shape[0]
    dt2 = dt * dt
    K = np.empty((N, 3, 6))
    dU = np.empty((N, 3))
    F = np.empty((6, 9))
    V = np.empty((6, 7))
    FV = np.empty((9, 7))
    Hh = np.empty((9, 10))
    S = np.empty((3, 7))
    Minv = np.empty((3, 3))
    eN = np.empty(6)
    for i in range(6):
        eN[i] = X[N, i] - Xref[N, i]
    for i in range(6):
        r = 0.0
        for j in range(6):
            V[i, j] = P[i, j]
            r += P[i, j] * eN[j]
        V[i, 6] = r
    Rmu0 = mu * rd[0]
    Rmu1 = mu * rd[1]
    Rmu2 = mu * rd[2]
    dV1 = 0.0
    for t in range(N - 1, -1, -1):
        jacobian_at(X[t, 0], X[t, 1], X[t, 2], u[t, 0], u[t, 1], u[t, 2], pz[t], dt, m, F)
        # FV = [f_X f_u]' V (9 x 7)
        for i in range(9):
            for j in range(7):
                s = 0.0
                for k in range(6):
                    s += F[k, i] * V[k, j]
                FV[i, j] = s
        # Hh = FV [[f_X, 0, f_u], [0, 1, 0]]: columns X (0..5), Q_X;Q_u (6), u (7..9)
        for i in range(9):
            for j in range(6):
                s = 0.0
                for k in range(6):
                    s += FV[i, k] * F[k, j]
                Hh[i, j] = s
            Hh[i, 6] = FV[i, 6]
            for j in range(3):
                s = 0.0
                for k in range(6):
                    s += FV[i, k] * F[k, 6 + j]
                Hh[i, 7 + j] = s
        # cost terms: L_XX, L_uu on the diagonal, [L_X; L_u] in column 6
        for i in range(6):
            Hh[i, i] += qd[i]
            Hh[i, 6] += (X[t, i] - Xref[t, i]) * qd[i]
        for i in range(3):
            Hh[6 + i, 7 + i] += rd[i]
            Hh[6 + i, 6] += (u[t, i] - uref[t, i]) * rd[i]
        for i in range(2):
            Hh[6 + i, 6] += gb[t, i]
            Hh[6 + i, 7] += Hb[t, i, 0]
            Hh[6 + i, 8] += Hb[t, i, 1]
        if second_order:  # V_X f_XX, V_X f_uX, V_X f_uu from the Hessians of ax and ay
            zz = X[t, 2] - pz[t]
            fz = u[t, 2]
            inv = 1.0 / (m * zz)
            for r in range(2):
                sc = V[r, 6] * dt2 + V[3 + r, 6] * dt
                d = X[t, r] - u[t, r]
                xi = r  # x or y (state index)
                pi = 6 + r  # px or py (row index in w = (X, u))
                # (row in w, column in w, value); column c of w is column c (X) or c + 1 (u) of Hh
                _add_sym(Hh, xi, 2, sc * (-fz * inv / zz))
                _add_sym(Hh, xi, 8, sc * inv)
                Hh[2, 2] += sc * (2.0 * d * fz * inv / (zz * zz))
                _add_sym(Hh, 2, pi, sc * (fz * inv / zz))
                _add_sym(Hh, 2, 8, sc * (-d * inv / zz))
                _add_sym(Hh, pi, 8, sc * -inv)
        # Q_uu + mu R: inverse by the Cholesky factor of the 3x3 (not positive definite -> not ok)
        if not _inv3_spd(Hh[6, 7] + Rmu0, Hh[6, 8], Hh[6, 9], Hh[7, 8] + Rmu1, Hh[7, 9], Hh[8, 9] + Rmu2,
                         Minv):
            return False, K, dU, dV1
        # S = (Q_uu + mu R)^-1 [Q_uX | Q_u] = [K | du]
        for i in range(3):
            for j in range(7):
                S[i, j] = Minv[i, 0] * Hh[6, j] + Minv[i, 1] * Hh[7, j] + Minv[i, 2] * Hh[8, j]
        for i in range(3):
            for j in range(6):
                K[t, i, j] = S[i, j]
            dU[t, i] = S[i, 6]
        # V_prev = [Q_XX | Q_X] - Q_Xu S
        for i in range(6):
            for j in range(7):
                V[i, j] = Hh[i, j] - (Hh[i, 7] * S[0, j] + Hh[i, 8] * S[1, j] + Hh[i, 9] * S[2, j])
        if not t & 15:  # V_XX is symmetric up to round-off: re-symmetrise now and then
            for i in range(6):
                for j in range(i + 1, 6):
                    s = 0.5 * (V[i, j] + V[j, i])
                    V[i, j] = s
                    V[j, i] = s
        dV1 += S[0, 6] * Hh[6, 6] + S[1, 6] * Hh[7, 6] + S[2, 6] * Hh[8, 6]
    return True, K, dU, dV1


@njit(cache=True, nogil=True)
def _add_sym(Hh, a, b, v):
    """Add v at (a, b) and (b, a) of the symmetric Hessian in w = (X, u) coordinates, written into
    Hh (9 x 10) whose u columns are shifted by one (column 6 holds [Q_X; Q_u])."""
    Hh[a, b + 1 if b >= 6 else b] += v
    Hh[b, a + 1 if a >= 6 else a] += v


@njit(cache=True, nogil=True)
def backward_param(eX, eu, G, F, Hx, Hy, qd, rd, P, mu, dt, second_order, gb, Hb):
    """`ddp.backward_param` (II-C over the augmented state z = (X, e), e' = e) as one loop: eX, eu
    the errors from the shifted references (N+1, 6), (N, 3); G (N+1, 2, 2); F = [f_X | f_u] per knot
    (N, 6, 9); Hx, Hy the Hessians of ax, ay in (X, u) per knot (N, 9, 9; read only with
    second_order); gb (N, 2), Hb (N, 2, 2) the CoP bounds' gradient and Hessian in (px, py), added to
    Q_u and Q_uu. Returns (ok, K (N, 3, 6), K_e (N, 3, 2), du (N, 3),
    dV1, Vz_e (2,), Vzz_ee (2, 2)) before the prior 1/2 e' W e - c' e (the caller adds it); ok is
    False where Q_uu + mu R is not positive definite."""
    N = eu.shape[0]
    K = np.empty((N, 3, 6))
    K_e = np.empty((N, 3, 2))
    dU = np.empty((N, 3))
    Vzz = np.zeros((8, 8))
    Vz = np.zeros(8)
    # terminal: V_N = 1/2 (X - X*_N(e))' P (.), X*_N(e) moving by G_N e in x, y
    GN = np.zeros((6, 2))
    GN[0, 0], GN[0, 1], GN[1, 0], GN[1, 1] = G[N, 0, 0], G[N, 0, 1], G[N, 1, 0], G[N, 1, 1]
    PG = np.zeros((6, 2))
    for i in range(6):
        for j in range(2):
            s = 0.0
            for k in range(6):
                s += P[i, k] * GN[k, j]
            PG[i, j] = s
    for i in range(6):
        for j in range(6):
            Vzz[i, j] = P[i, j]
        for j in range(2):
            Vzz[i, 6 + j] = -PG[i, j]
            Vzz[6 + j, i] = -PG[i, j]
    for a in range(2):
        for b in range(2):
            s = 0.0
            for k in range(6):
                s += GN[k, a] * PG[k, b]
            Vzz[6 + a, 6 + b] = s
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += P[i, k] * eX[N, k]
        Vz[i] = s
    for a in range(2):
        s = 0.0
        for k in range(6):
            s += GN[k, a] * Vz[k]
        Vz[6 + a] = -s
    Fz = np.eye(8)
    Fu = np.zeros((8, 3))
    VF = np.empty((8, 8))
    Qz = np.empty(8)
    Qu = np.empty(3)
    Qzz = np.empty((8, 8))
    Quz = np.empty((3, 8))
    Quu = np.empty((3, 3))
    S = np.empty((3, 9))
    Minv = np.empty((3, 3))
    dV1 = 0.0
    for t in range(N - 1, -1, -1):
        for i in range(6):
            for j in range(6):
                Fz[i, j] = F[t, i, j]
            for j in range(3):
                Fu[i, j] = F[t, i, 6 + j]
        # VF = Vzz Fz
        for i in range(8):
            for j in range(8):
                s = 0.0
                for k in range(8):
                    s += Vzz[i, k] * Fz[k, j]
                VF[i, j] = s
        # L terms: L_z = [Q eX; -G' (Q eX)_xy - G' (R eu)_xy], L_zz, L_uz
        g00, g01, g10, g11 = G[t, 0, 0], G[t, 0, 1], G[t, 1, 0], G[t, 1, 1]
        q0, q1, r0, r1 = qd[0] * eX[t, 0], qd[1] * eX[t, 1], rd[0] * eu[t, 0], rd[1] * eu[t, 1]
        for i in range(8):
            s = 0.0
            for k in range(8):
                s += Fz[k, i] * Vz[k]
            Qz[i] = s
        for i in range(6):
            Qz[i] += qd[i] * eX[t, i]
        Qz[6] += -(g00 * q0 + g10 * q1) - (g00 * r0 + g10 * r1)
        Qz[7] += -(g01 * q0 + g11 * q1) - (g01 * r0 + g11 * r1)
        for i in range(3):
            s = 0.0
            for k in range(8):
                s += Fu[k, i] * Vz[k]
            Qu[i] = rd[i] * eu[t, i] + s
        for i in range(8):
            for j in range(8):
                s = 0.0
                for k in range(8):
                    s += Fz[k, i] * VF[k, j]
                Qzz[i, j] = s
        for i in range(6):
            Qzz[i, i] += qd[i]
        # L_Xe = -Q G_X (x, y rows), L_ee = G' Q_xy G + G' R_xy G
        Qzz[0, 6] += -qd[0] * g00
        Qzz[0, 7] += -qd[0] * g01
        Qzz[1, 6] += -qd[1] * g10
        Qzz[1, 7] += -qd[1] * g11
        Qzz[6, 0] += -qd[0] * g00
        Qzz[7, 0] += -qd[0] * g01
        Qzz[6, 1] += -qd[1] * g10
        Qzz[7, 1] += -qd[1] * g11
        wq0, wq1 = qd[0] + rd[0], qd[1] + rd[1]
        Qzz[6, 6] += g00 * wq0 * g00 + g10 * wq1 * g10
        Qzz[6, 7] += g00 * wq0 * g01 + g10 * wq1 * g11
        Qzz[7, 6] += g01 * wq0 * g00 + g11 * wq1 * g10
        Qzz[7, 7] += g01 * wq0 * g01 + g11 * wq1 * g11
        for i in range(3):
            for j in range(8):
                s = 0.0
                for k in range(8):
                    s += Fu[k, i] * VF[k, j]
                Quz[i, j] = s
        Quz[0, 6] += -rd[0] * g00
        Quz[0, 7] += -rd[0] * g01
        Quz[1, 6] += -rd[1] * g10
        Quz[1, 7] += -rd[1] * g11
        for i in range(3):
            for j in range(3):
                s = 0.0
                for k in range(8):
                    for l_ in range(8):
                        s += Fu[k, i] * Vzz[k, l_] * Fu[l_, j]
                Quu[i, j] = s
            Quu[i, i] += rd[i]
        for i in range(2):
            Qu[i] += gb[t, i]
            Quu[i, 0] += Hb[t, i, 0]
            Quu[i, 1] += Hb[t, i, 1]
        if second_order:  # V_X f_XX, V_X f_uX, V_X f_uu (only ax, ay are nonlinear)
            cx = Vz[0] * dt * dt + Vz[3] * dt
            cy = Vz[1] * dt * dt + Vz[4] * dt
            for i in range(6):
                for j in range(6):
                    Qzz[i, j] += cx * Hx[t, i, j] + cy * Hy[t, i, j]
            for i in range(3):
                for j in range(6):
                    Quz[i, j] += cx * Hx[t, 6 + i, j] + cy * Hy[t, 6 + i, j]
                for j in range(3):
                    Quu[i, j] += cx * Hx[t, 6 + i, 6 + j] + cy * Hy[t, 6 + i, 6 + j]
        # (Q_uu + mu R)^-1 by the Cholesky factor of the 3x3
        if not _inv3_spd(Quu[0, 0] + mu * rd[0], Quu[1, 0], Quu[2, 0], Quu[1, 1] + mu * rd[1], Quu[2, 1],
                         Quu[2, 2] + mu * rd[2], Minv):
            return False, K, K_e, dU, dV1, Vz[6:].copy(), Vzz[6:, 6:].copy()
        # S = [K_z | du]
        for i in range(3):
            for j in range(8):
                S[i, j] = Minv[i, 0] * Quz[0, j] + Minv[i, 1] * Quz[1, j] + Minv[i, 2] * Quz[2, j]
            S[i, 8] = Minv[i, 0] * Qu[0] + Minv[i, 1] * Qu[1] + Minv[i, 2] * Qu[2]
        for i in range(3):
            for j in range(6):
                K[t, i, j] = S[i, j]
            K_e[t, i, 0] = S[i, 6]
            K_e[t, i, 1] = S[i, 7]
            dU[t, i] = S[i, 8]
        dV1 += S[0, 8] * Qu[0] + S[1, 8] * Qu[1] + S[2, 8] * Qu[2]
        for i in range(8):
            Vz[i] = Qz[i] - (S[0, i] * Qu[0] + S[1, i] * Qu[1] + S[2, i] * Qu[2])
            for j in range(8):
                Vzz[i, j] = Qzz[i, j] - (Quz[0, i] * S[0, j] + Quz[1, i] * S[1, j] + Quz[2, i] * S[2, j])
        for i in range(8):
            for j in range(i + 1, 8):
                s = 0.5 * (Vzz[i, j] + Vzz[j, i])
                Vzz[i, j] = s
                Vzz[j, i] = s
    return True, K, K_e, dU, dV1, Vz[6:].copy(), Vzz[6:, 6:].copy()


def warm_up() -> None:
    """Load (or on a cold cache compile) every kernel with the signature `ddp` calls it with, on a
    three-knot problem, so that no compile lands in a replan."""
    N = 3
    X = np.zeros((N + 1, 6))
    X[:, 2] = 0.8
    u = np.zeros((N, 3))
    u[:, 2] = 9.81
    pz = np.zeros(N + 1)
    K = np.zeros((N, 3, 6))
    qd = np.ones(6)
    rd = np.ones(3)
    P = np.eye(6)
    jacobians(X[:-1], u, pz[:-1], 0.01, 1.0)
    rollout(X[0].copy(), X, u, K, u, 0.5, pz, 0.01, 1.0)
    total_cost(X, u, X, u, qd, rd, P)
    _, gb, Hb = cop_bound_terms(u, np.zeros((N, 4, 2)), np.ones((N, 4)), 1.0)
    for second in (False, True):
        backward(X, u, X, u, pz, qd, rd, P, 0.0, 0.01, 1.0, second, gb, Hb)
        backward_param(X, u, np.zeros((N + 1, 2, 2)), np.zeros((N, 6, 9)), np.zeros((N, 9, 9)),
                       np.zeros((N, 9, 9)), qd, rd, P, 0.0, 0.01, second, gb, Hb)
