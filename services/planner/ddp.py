"""Differential Dynamic Programming on the point-mass COM model (paper Section II-A..D).

* Initialisation (II-B): an LQR solution at the last (X*, u*) of the horizon; its policy, applied
  around the reference (u = u*_t - K_lqr (X - X*_t)), rolls out the initial trajectory from X0,
  and its V_XX (the DARE solution P) is the terminal value V_N(X) = 1/2 (X - X*_N)' P (X - X*_N).
  When replanning, the previous solution shifted in time replaces that initial policy (warm start).
* Backward pass (II-C), in the paper's Q-function notation:
      Q_X = L_X + V_X f_X,    Q_u = L_u + V_X f_u,
      Q_XX = L_XX + V_X f_XX + f_X' V_XX f_X,   Q_uX = L_uX + V_X f_uX + f_u' V_XX f_X,
      Q_uu = L_uu + V_X f_uu + f_u' V_XX f_u,
      K = Q_uu^-1 Q_uX,  du = Q_uu^-1 Q_u,  V_X = Q_X - Q_u K,  V_XX = Q_XX - Q_Xu K.
  The V_X f_.. terms (full DDP) are implemented and switched by `SolverSettings.second_order`; off
  (the default, see there for the measurements) gives iLQR, whose Q_uu is always positive definite
  here (L_uu = R > 0), so the far-off LQR initial trajectory never needs regularisation. Q_uu is
  regularised as Q_uu + mu R (Levenberg-Marquardt, mu raised when Q_uu is not positive definite or
  no step is accepted) and solved as one 3x3 system per knot (no general inverse).
* Forward pass (II-D): u_new = (u - alpha du) - K (X_new - X), X_new,0 = X0, with a backtracking line
  search on alpha; stop when the cost-to-go at X0 stops changing.
* The backward pass, the rollouts and the cost run as compiled kernels (`services.planner.kernels`);
  `backward`, `rollout` and `total_cost` here are their plain numpy reference (`DDP(compiled=False)`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from services.common.constants import GRAVITY_MPS2
from services.planner import dynamics as dyn
from services.planner import kernels
from services.planner.config import SolverSettings


@dataclass
class Problem:
    """One trajectory optimisation: N steps of dt [s] from X0.

    Xref (N+1, 6) = X*, uref (N, 3) = u*, pz (N+1,) support height under the CoP [m]; Q (6, 6),
    R (3, 3) the one-step cost weights; m [kg]."""

    X0: np.ndarray
    Xref: np.ndarray
    uref: np.ndarray
    pz: np.ndarray
    dt: float
    m: float
    Q: np.ndarray
    R: np.ndarray
    param: FootholdParameter | None = None  # the next footstep as a DDP parameter (Section VI)
    cop_bounds: CopBounds | None = None  # the support polygons the CoP u_t[:2] is held inside


    @property
    def N(self) -> int:
        return int(self.uref.shape[0])

    @property
    def u_terminal(self) -> np.ndarray:
        """u* at the last knot: the CoP under the terminal COM reference and Fz = m g."""
        return np.array([self.Xref[-1, 0], self.Xref[-1, 1], self.m * GRAVITY_MPS2])


@dataclass
class FootholdParameter:
    """The next footstep's horizontal offset e (2,) [m] from its nominal foothold, in the footstep's
    heading frame, as a parameter of the DDP (Section VI), constant along the trajectory.

    The references are linear in the foothold: the CoP reference points (and with them X*'s x, y and
    u*'s px, py) at knot t move by G_t e, G (N+1, 2, 2) [m/m] (the stance share s_t of the footstep
    at knot t, 0..1 across the double-support ramps, times the heading rotation). The cost is
        J(e) = sum_t L(X_t, u_t; X*_t + G_t e, u*_t + G_t e) + V_N + 1/2 e' W e,
        - c' e,
    with e in the box lo <= e <= hi (the viable region) and W = diag(w) [1/m^2]. The linear term c
    (2,) makes the nominal foothold the optimum of the undisturbed motion (`Planner.plan` sets it to
    the gradient of the optimal cost in e along the plan the walk was expected to follow), so that
    e answers the COM's deviation from that plan rather than the footstep planner's choice."""

    G: np.ndarray  # (N+1, 2, 2)
    lo: np.ndarray  # (2,)
    hi: np.ndarray  # (2,)
    w: np.ndarray  # (2,) diagonal of W
    c: np.ndarray = field(default_factory=lambda: np.zeros(2))  # (2,) linear term


@dataclass
class CopBounds:
    """The support polygon of each knot (II-E: the CoP stays inside the feet in contact) as rows
    A_t p <= b_t, and the one-sided quadratic cost of leaving it, added to L(X_t, u_t):
        L_b(u_t) = w/2 sum_j max(0, a_tj' p_t - b_tj)^2,   p_t = (u_t[0], u_t[1]) the CoP,
    each a_tj a unit outward edge normal, so a_tj' p - b_tj is the distance [m] outside edge j. The
    CoP reference u* is inside by construction; the bound matters where the COM state pulls the
    optimal CoP away from it (e.g. a COM behind its plan at a touchdown). Rows with a = 0, b = 1
    pad polygons with fewer than M edges (never active)."""

    A: np.ndarray  # (N, M, 2) [1]
    b: np.ndarray  # (N, M) [m]
    w: float  # [1/m^2], per knot like Q and R


def cop_bound_terms(u: np.ndarray, bounds: CopBounds | None) -> tuple[float, np.ndarray, np.ndarray]:
    """(J_b, g, H) of CopBounds at the controls u (N, 3): J_b = sum_t L_b(u_t), g (N, 2) = dL_b/dp_t =
    w sum_j max(0, r_tj) a_tj, H (N, 2, 2) = d2L_b/dp_t2 = w sum_{j: r_tj > 0} a_tj a_tj' (exact
    away from the kinks r_tj = 0; r_tj = a_tj' p_t - b_tj). The plain reference of
    `kernels.cop_bound_terms`."""
    N = u.shape[0]
    if bounds is None:
        return 0.0, np.zeros((N, 2)), np.zeros((N, 2, 2))
    r = np.einsum("tmk,tk->tm", bounds.A, u[:, :2]) - bounds.b
    v = np.maximum(r, 0.0)
    w = float(bounds.w)
    g = w * np.einsum("tm,tmk->tk", v, bounds.A)
    H = w * np.einsum("tm,tmk,tml->tkl", (r > 0.0).astype(float), bounds.A, bounds.A)
    return 0.5 * w * float(np.sum(v * v)), g, H


def _cop_bound_kernel_terms(prob: Problem, u: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """`cop_bound_terms` through its compiled kernel (zeros without bounds)."""
    N = u.shape[0]
    if prob.cop_bounds is None:
        return 0.0, np.zeros((N, 2)), np.zeros((N, 2, 2))
    cb = prob.cop_bounds
    return kernels.cop_bound_terms(_f64(u), _f64(cb.A), _f64(cb.b), float(cb.w))


@dataclass
class Policy:
    """A time-varying affine policy u_t = u_t - K_t (X - X_t) around a trajectory (X, u, K)."""

    X: np.ndarray  # (N+1, 6)
    u: np.ndarray  # (N, 3)
    K: np.ndarray  # (N, 3, 6)


@dataclass
class Solution:
    X: np.ndarray  # (N+1, 6) optimised states
    u: np.ndarray  # (N, 3) optimised controls
    K: np.ndarray  # (N, 3, 6) feedback gains of the last backward pass
    cost: float
    iterations: int
    converged: bool
    P: np.ndarray  # terminal value Hessian (LQR V_XX)
    K_lqr: np.ndarray  # terminal LQR gain (3, 6)
    X_init: np.ndarray  # initial trajectory (before DDP), for plots
    u_init: np.ndarray
    cost_history: list[float] = field(default_factory=list)
    status: str = "ok"
    e: np.ndarray | None = None  # the optimised foothold parameter (FootholdParameter), if any
    K_e: np.ndarray | None = None  # (N, 3, 2) feedback gains on e of the last backward pass


_LQR_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def lqr_at(Xs: np.ndarray, us: np.ndarray, pz: float, dt: float, m: float, Q: np.ndarray,
           R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete infinite-horizon LQR about the equilibrium (X*, u*) (II-B): (P = V_XX, K).

    At an equilibrium (x = px, y = py, Fz = m g, zero velocity) the linearisation depends only on
    the height z - pz, m and dt, so solutions are cached on those and Q, R (the DARE solve costs
    ~10 ms; every replan with the same nominal height reuses it)."""
    key = (round(float(Xs[2] - pz), 9), round(float(us[2]), 6), float(m), float(dt), Q.tobytes(), R.tobytes())
    equilibrium = abs(Xs[0] - us[0]) < 1e-12 and abs(Xs[1] - us[1]) < 1e-12 and not np.any(Xs[3:])
    if equilibrium and key in _LQR_CACHE:
        P, K = _LQR_CACHE[key]
        return P.copy(), K.copy()
    F = dyn.jacobians(Xs[None, :], us[None, :], np.array([pz]), dt, m)[0]
    A, B = F[:, :6], F[:, 6:]
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    if equilibrium:
        if len(_LQR_CACHE) > 64:
            _LQR_CACHE.clear()
        _LQR_CACHE[key] = (P.copy(), K.copy())
    return P, K


def rollout(prob: Problem, policy: Policy, du: np.ndarray | None = None, alpha: float = 0.0
            ) -> tuple[np.ndarray, np.ndarray] | None:
    """Forward pass (II-D): u_new = (u - alpha du) - K (X_new - X), X_new,0 = X0. None if the COM
    falls to the support height (the model is singular there). Pure-float loop: a knot costs a few
    microseconds, less than the numpy call overhead of a vectorised step."""
    N, dt, m = prob.N, prob.dt, prob.m
    g = GRAVITY_MPS2
    uff = policy.u if du is None else policy.u - alpha * du
    Kl = np.asarray(policy.K).reshape(N, 18).tolist()
    Xbl = np.asarray(policy.X).tolist()
    ul = uff.tolist()
    pz = prob.pz.tolist()
    Xn = [None] * (N + 1)
    un = [None] * N
    x, y, z, vx, vy, vz = (float(v) for v in prob.X0)
    Xn[0] = [x, y, z, vx, vy, vz]
    for t in range(N):
        xb = Xbl[t]
        d0 = x - xb[0]
        d1 = y - xb[1]
        d2 = z - xb[2]
        d3 = vx - xb[3]
        d4 = vy - xb[4]
        d5 = vz - xb[5]
        k = Kl[t]
        ub = ul[t]
        px = ub[0] - (k[0] * d0 + k[1] * d1 + k[2] * d2 + k[3] * d3 + k[4] * d4 + k[5] * d5)
        py = ub[1] - (k[6] * d0 + k[7] * d1 + k[8] * d2 + k[9] * d3 + k[10] * d4 + k[11] * d5)
        fz = ub[2] - (k[12] * d0 + k[13] * d1 + k[14] * d2 + k[15] * d3 + k[16] * d4 + k[17] * d5)
        zz = z - pz[t]
        if zz < 0.05:
            return None
        w = fz / (m * zz)
        vx += (x - px) * w * dt
        vy += (y - py) * w * dt
        vz += (fz / m - g) * dt
        x += vx * dt
        y += vy * dt
        z += vz * dt
        un[t] = [px, py, fz]
        Xn[t + 1] = [x, y, z, vx, vy, vz]
    if not math.isfinite(x + y + z + vx + vy + vz):
        return None
    return np.array(Xn), np.array(un)


def total_cost(prob: Problem, X: np.ndarray, u: np.ndarray, P: np.ndarray) -> float:
    """J = sum_t L(X_t, u_t) + 1/2 (X_N - X*_N)' P (X_N - X*_N) (II-A, II-B), L with the CoP bounds'
    L_b (CopBounds) when the problem has them."""
    dX = X[:-1] - prob.Xref[:-1]
    du = u - prob.uref
    qd = np.diag(prob.Q)
    rd = np.diag(prob.R)
    eN = X[-1] - prob.Xref[-1]
    return float(0.5 * (np.sum(dX * dX * qd) + np.sum(du * du * rd)) + 0.5 * eN @ P @ eN
                 + cop_bound_terms(u, prob.cop_bounds)[0])


def _f64(a) -> np.ndarray:
    """A C-contiguous float64 array: the one layout the compiled kernels are compiled for."""
    return np.ascontiguousarray(a, dtype=np.float64)


class DDP:
    """DDP solver for `Problem` (II-A..D).

    compiled: the backward pass, the rollouts and the cost run as the numba kernels of
    `services.planner.kernels` (the default); False runs the plain numpy reference (`backward`,
    `rollout`, `total_cost` here), which gives the same plans up to round-off."""

    def __init__(self, settings: SolverSettings | None = None, compiled: bool = True):
        self.settings = settings or SolverSettings()
        self.compiled = compiled
        if compiled:
            kernels.warm_up()

    def initial_policy(self, prob: Problem, K_lqr: np.ndarray) -> Policy:
        """LQR policy of II-B around the reference: u = u*_t - K_lqr (X - X*_t)."""
        return Policy(prob.Xref, prob.uref, np.broadcast_to(K_lqr, (prob.N, 3, 6)))

    def _pad(self, prob: Problem, warm: Policy, K_lqr: np.ndarray) -> Policy:
        """A warm-start policy (the previous solution shifted in time) covering the first M <= N knots,
        continued by the LQR policy around the reference for the rest."""
        N = prob.N
        M = min(int(warm.u.shape[0]), N)
        X = prob.Xref.copy()
        u = prob.uref.copy()
        K = np.empty((N, 3, 6))
        K[:] = K_lqr
        X[:M] = warm.X[:M]
        u[:M] = warm.u[:M]
        K[:M] = warm.K[:M]
        return Policy(X, u, K)

    def backward(self, prob: Problem, X: np.ndarray, u: np.ndarray, P: np.ndarray, mu: float):
        """Backward pass (II-C). Returns (K, du, dV1, dV2) or None if Q_uu + mu R is not positive
        definite at some knot (then mu must grow). dV1 = sum du' Q_u and dV2 = sum du' Q_uu du give
        the predicted cost decrease alpha dV1 - alpha^2/2 dV2 of a line-search step alpha.

        Lean layout (one knot = a dozen small matrix products): V = [V_XX | V_X] (6 x 7) and
        Hh = [f_X f_u]' V [[f_X, 0, f_u], [0, 1, 0]] + cost terms (9 x 10), whose columns are
        [X (6) | Q_X;Q_u (1) | u (3)] and rows [X (6); u (3)], so that
        Hh[6:, :7] = [Q_uX | Q_u], S = Q_uu^-1 Hh[6:, :7] = [K | du] (one 3x3 solve through a
        Cholesky factor computed in floats) and V_prev = Hh[:6, :7] - Q_Xu S = [Q_XX - Q_Xu K | Q_X - Q_u K].
        """
        N, dt, m = prob.N, prob.dt, prob.m
        F = dyn.jacobians(X[:-1], u, prob.pz[:-1], dt, m)  # (N, 6, 9) = [f_X | f_u]
        Ft = np.ascontiguousarray(F.transpose(0, 2, 1))  # (N, 9, 6)
        Faug = np.zeros((N, 7, 10))
        Faug[:, :6, :6] = F[:, :, :6]
        Faug[:, :6, 7:] = F[:, :, 6:]
        Faug[:, 6, 6] = 1.0
        W = np.concatenate([np.diag(prob.Q), np.diag(prob.R)])
        C = np.zeros((N, 9, 10))  # L_XX, L_uu on the diagonal, [L_X; L_u] in column 6
        cols = np.array([0, 1, 2, 3, 4, 5, 7, 8, 9])
        C[:, np.arange(9), cols] = W
        C[:, :6, 6] = (X[:-1] - prob.Xref[:-1]) * W[:6]
        C[:, 6:, 6] = (u - prob.uref) * W[6:]
        _, gb, Hb = cop_bound_terms(u, prob.cop_bounds)  # L_b's gradient and Hessian in (px, py)
        C[:, 6:8, 6] += gb
        C[:, 6:8, 7:9] += Hb
        second = self.settings.second_order
        if second:  # V_X f_XX, V_X f_uX, V_X f_uu from the Hessians of ax and ay
            Hx9, Hy9 = dyn.accel_hessians(X[:-1], u, prob.pz[:-1], m)
            Hx = np.zeros((N, 9, 10))
            Hy = np.zeros((N, 9, 10))
            Hx[:, :, cols] = Hx9
            Hy[:, :, cols] = Hy9
        Rmu = (mu * W[6:]).tolist()
        dt2 = dt * dt
        S_all = np.empty((N, 3, 7))
        V = np.empty((6, 7))
        V[:, :6] = P
        V[:, 6] = P @ (X[-1] - prob.Xref[-1])
        dV1 = 0.0
        dV2 = 0.0
        Minv = np.empty((3, 3))
        for t in range(N - 1, -1, -1):
            Hh = (Ft[t] @ V) @ Faug[t]
            Hh += C[t]
            if second:
                Hh += (V[0, 6] * dt2 + V[3, 6] * dt) * Hx[t]
                Hh += (V[1, 6] * dt2 + V[4, 6] * dt) * Hy[t]
            # Q_uu + mu R: Cholesky factor in floats (3x3); not positive definite -> None
            (q0, a, b, c), (q1, _, e, f), (q2, _, _, i) = Hh[6:, 6:].tolist()
            a += Rmu[0]
            e += Rmu[1]
            i += Rmu[2]
            if a <= 0.0:
                return None
            l00 = math.sqrt(a)
            l10 = b / l00
            l20 = c / l00
            d1 = e - l10 * l10
            if d1 <= 0.0:
                return None
            l11 = math.sqrt(d1)
            l21 = (f - l20 * l10) / l11
            d2 = i - l20 * l20 - l21 * l21
            if d2 <= 0.0:
                return None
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
            S = Minv @ Hh[6:, :7]  # [K | du]
            S_all[t] = S
            V = Hh[:6, :7] - Hh[:6, 7:] @ S
            if not t & 15:  # V_XX is symmetric up to round-off: re-symmetrise now and then
                V[:, :6] += V[:, :6].T
                V[:, :6] *= 0.5
            d0, d1_, d2_ = S[:, 6].tolist()
            dV1 += d0 * q0 + d1_ * q1 + d2_ * q2
        K = S_all[:, :, :6]
        du = S_all[:, :, 6]
        # du' Q_uu du = du' Q_u without regularisation; with mu > 0 it is smaller, so dV2 = dV1
        # under-predicts the decrease slightly (a conservative Armijo test)
        dV2 = dV1
        return K, du, dV1, dV2

    def _passes(self, prob: Problem, P: np.ndarray):
        """(rollout, cost, backward) of this solver on prob: the compiled kernels or the numpy
        reference, with the reference's signatures."""
        if not self.compiled:
            return (lambda policy, du=None, alpha=0.0: rollout(prob, policy, du, alpha),
                    lambda X, u: total_cost(prob, X, u, P),
                    lambda X, u, mu: self.backward(prob, X, u, P, mu))
        X0, Xref, uref, pz = _f64(prob.X0), _f64(prob.Xref), _f64(prob.uref), _f64(prob.pz)
        qd, rd, Pc = _f64(np.diag(prob.Q)), _f64(np.diag(prob.R)), _f64(P)
        dt, m = float(prob.dt), float(prob.m)
        zero = np.zeros((prob.N, 3))
        second = bool(self.settings.second_order)

        def roll(policy, du=None, alpha=0.0):
            ok, X, u = kernels.rollout(X0, _f64(policy.X), _f64(policy.u), _f64(policy.K),
                                       zero if du is None else _f64(du), float(alpha), pz, dt, m)
            return (X, u) if ok else None

        def cost(X, u):
            J = float(kernels.total_cost(X, u, Xref, uref, qd, rd, Pc))
            return J + _cop_bound_kernel_terms(prob, u)[0] if prob.cop_bounds is not None else J

        def back(X, u, mu):
            _, gb, Hb = _cop_bound_kernel_terms(prob, u)
            ok, K, du, dV1 = kernels.backward(X, u, Xref, uref, pz, qd, rd, Pc, float(mu), dt, m, second,
                                              gb, Hb)
            return (K, du, dV1, dV1) if ok else None

        return roll, cost, back

    def solve(self, prob: Problem, warm: Policy | None = None) -> Solution:
        """Optimise from X0: LQR initialisation (or a warm-start policy), then DDP iterations; with a
        FootholdParameter on the problem, the footstep along with the trajectory (`_solve_param`)."""
        if prob.param is not None:
            return _solve_param(self, prob, warm)
        s = self.settings
        us_N = prob.u_terminal
        P, K_lqr = lqr_at(prob.Xref[-1], us_N, float(prob.pz[-1]), prob.dt, prob.m, prob.Q, prob.R)
        roll, cost, back = self._passes(prob, P)
        policy = self.initial_policy(prob, K_lqr) if warm is None else self._pad(prob, warm, K_lqr)
        traj = roll(policy)
        if traj is None and warm is not None:
            policy = self.initial_policy(prob, K_lqr)
            traj = roll(policy)
        if traj is None:
            z = np.zeros((prob.N, 3))
            return Solution(np.repeat(prob.X0[None], prob.N + 1, 0), prob.uref.copy(),
                            np.zeros((prob.N, 3, 6)), math.inf, 0, False, P, K_lqr,
                            np.repeat(prob.X0[None], prob.N + 1, 0), z, [], "initial rollout diverged")
        X, u = traj
        X_init, u_init = X.copy(), u.copy()
        J = cost(X, u)
        history = [J]
        mu = s.reg_init
        K = np.asarray(policy.K, dtype=float).copy()
        converged = False
        it = 0
        status = "ok"
        while it < s.max_iterations:
            it += 1
            bw = back(X, u, mu)
            while bw is None:
                mu = max(s.reg_min, mu * s.reg_factor)
                if mu > s.reg_max:
                    break
                bw = back(X, u, mu)
            if bw is None:
                status = "Quu not positive definite at the largest regularisation"
                break
            Kn, du, dV1, dV2 = bw
            if it > 1 and 0.5 * dV1 <= s.tol_rel * abs(J) + s.tol_abs:
                # the full step would change the cost-to-go at X0 by about dV1 / 2 (exact for an LQ
                # problem): converged without another forward pass; keep the gains of this pass
                K = Kn
                converged = True
                break
            accepted = False
            for alpha in s.line_search:
                traj = roll(Policy(X, u, Kn), du, alpha)
                if traj is None:
                    continue
                Jn = cost(traj[0], traj[1])
                predicted = alpha * dV1 - 0.5 * alpha * alpha * dV2
                if Jn < J and (J - Jn) >= s.armijo * max(predicted, 0.0):
                    accepted = True
                    break
            if not accepted:
                if abs(dV1) <= s.tol_rel * abs(J) + s.tol_abs:
                    converged = True  # nothing left to gain: the step predicts no decrease
                    K = Kn
                    break
                mu = max(s.reg_min, mu * s.reg_factor)
                if mu > s.reg_max:
                    status = "line search failed at the largest regularisation"
                    break
                continue
            X, u = traj
            K = Kn
            change = J - Jn
            J = Jn
            history.append(J)
            mu = mu / s.reg_factor if mu > s.reg_min else 0.0
            if change <= s.tol_rel * abs(J) + s.tol_abs:
                converged = True
                break
        return Solution(X, u, K, J, it, converged, P, K_lqr, X_init, u_init, history, status)


# --------------------------------------------------------------------------------------------------
# the next footstep as a DDP parameter (Section VI)
# --------------------------------------------------------------------------------------------------

def shifted_references(prob: Problem, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """X*(e) (N+1, 6) and u*(e) (N, 3): the references with the footstep moved by e
    (FootholdParameter): x, y of X* and px, py of u* shifted by G_t e."""
    sh = prob.param.G @ np.asarray(e, dtype=float)  # (N+1, 2)
    Xr = prob.Xref.copy()
    ur = prob.uref.copy()
    Xr[:, :2] += sh
    ur[:, :2] += sh[:-1]
    return Xr, ur


def total_cost_param(prob: Problem, X: np.ndarray, u: np.ndarray, e: np.ndarray, P: np.ndarray) -> float:
    """J(e) of FootholdParameter: the cost of II-A, II-B on the shifted references plus 1/2 e' W e - c' e
    (and the CoP bounds' cost, which the planner keeps only on knots that e does not move)."""
    Xr, ur = shifted_references(prob, e)
    dX = X[:-1] - Xr[:-1]
    du = u - ur
    qd = np.diag(prob.Q)
    rd = np.diag(prob.R)
    eN = X[-1] - Xr[-1]
    e = np.asarray(e, dtype=float)
    return float(0.5 * (np.sum(dX * dX * qd) + np.sum(du * du * rd)) + 0.5 * eN @ P @ eN
                 + 0.5 * float(e @ (prob.param.w * e)) - float(prob.param.c @ e)
                 + cop_bound_terms(u, prob.cop_bounds)[0])


def rollout_param(prob: Problem, X: np.ndarray, u: np.ndarray, K: np.ndarray, K_e: np.ndarray, e: np.ndarray,
                  du: np.ndarray | None = None, de: np.ndarray | None = None, alpha: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Forward pass (II-D) of the augmented state (X, e): e_new = e + alpha de (once, at t = 0, e is
    constant), u_new = (u - alpha du) - K (X_new - X) - K_e (e_new - e): `rollout` with the parameter's
    step folded into the feed-forward. Returns (X, u, e_new), or None where the COM falls to the
    support height."""
    e = np.asarray(e, dtype=float)
    e_new = e if de is None else e + alpha * np.asarray(de, dtype=float)
    uff = u if du is None else u - alpha * du
    traj = rollout(prob, Policy(X, uff - K_e @ (e_new - e), K))
    return None if traj is None else (traj[0], traj[1], e_new)


def backward_param(prob: Problem, X: np.ndarray, u: np.ndarray, e: np.ndarray, P: np.ndarray, mu: float,
                   second_order: bool = False):
    """Backward pass (II-C) of the augmented state z = (X, e) with e' = e (FootholdParameter):
        f_z = [[f_X, 0], [0, I]],  f_u = [f_u; 0],
        L_X = Q eX, L_u = R eu, L_e = -G_X' Q eX - G_u' R eu, L_Xe = -Q G_X, L_ue = -R G_u,
        L_ee = G_X' Q G_X + G_u' R G_u   (eX = X - X*(e), eu = u - u*(e); G_X, G_u: G_t in the x, y rows),
    terminal V_N(X, e) = 1/2 (X - X*_N(e))' P (...), and the Q-function recursion of II-C over z.
    At t = 0, where e is chosen, the prior 1/2 e' W e - c' e is added to V. The CoP bounds' L_b
    (CopBounds, independent of e) add to Q_u and Q_uu. Returns (K (N, 3, 6),
    K_e (N, 3, 2), du (N, 3), dV1, V_e (2,), V_ee (2, 2)) or None if Q_uu + mu R is not positive
    definite somewhere."""
    N, dt, m = prob.N, prob.dt, prob.m
    Xr, ur = shifted_references(prob, e)
    F = dyn.jacobians(X[:-1], u, prob.pz[:-1], dt, m)
    qd = np.diag(prob.Q)
    rd = np.diag(prob.R)
    G = prob.param.G
    eX = X - Xr
    eu = u - ur
    if second_order:
        Hx, Hy = dyn.accel_hessians(X[:-1], u, prob.pz[:-1], m)
    Rmu = np.diag(mu * rd)
    # terminal value over z = (X, e)
    GN = np.zeros((6, 2))
    GN[:2] = G[-1]
    Vzz = np.zeros((8, 8))
    Vz = np.zeros(8)
    Vzz[:6, :6] = P
    Vzz[:6, 6:] = -P @ GN
    Vzz[6:, :6] = Vzz[:6, 6:].T
    Vzz[6:, 6:] = GN.T @ P @ GN
    Vz[:6] = P @ eX[-1]
    Vz[6:] = -GN.T @ Vz[:6]
    K = np.empty((N, 3, 6))
    K_e = np.empty((N, 3, 2))
    du = np.empty((N, 3))
    dV1 = 0.0
    Fz = np.eye(8)
    Fu = np.zeros((8, 3))
    Lzz = np.zeros((8, 8))
    Lzz[:6, :6] = np.diag(qd)
    Luz = np.zeros((3, 8))
    _, gb, Hb = cop_bound_terms(u, prob.cop_bounds)
    for t in range(N - 1, -1, -1):
        Fz[:6, :6] = F[t, :, :6]
        Fu[:6] = F[t, :, 6:]
        Gt = G[t]
        GX = np.zeros((6, 2))
        GX[:2] = Gt
        Gu = np.zeros((3, 2))
        Gu[:2] = Gt
        qeX = qd * eX[t]
        reu = rd * eu[t]
        Lz = np.concatenate([qeX, -(GX.T @ qeX) - (Gu.T @ reu)])
        Lzz[:6, 6:] = -(qd[:, None] * GX)
        Lzz[6:, :6] = Lzz[:6, 6:].T
        Lzz[6:, 6:] = GX.T @ (qd[:, None] * GX) + Gu.T @ (rd[:, None] * Gu)
        Luz[:, 6:] = -(rd[:, None] * Gu)
        VF = Vzz @ Fz
        Qz = Lz + Fz.T @ Vz
        Qu = reu + Fu.T @ Vz
        Qu[:2] += gb[t]
        Qzz = Lzz + Fz.T @ VF
        Quz = Luz + Fu.T @ VF
        Quu = np.diag(rd) + Fu.T @ Vzz @ Fu
        Quu[:2, :2] += Hb[t]
        if second_order:  # V_X f_XX, V_X f_uX, V_X f_uu (only ax, ay are nonlinear)
            c = (Vz[0] * dt * dt + Vz[3] * dt) * Hx[t] + (Vz[1] * dt * dt + Vz[4] * dt) * Hy[t]
            Qzz[:6, :6] += c[:6, :6]
            Quz[:, :6] += c[6:, :6]
            Quu = Quu + c[6:, 6:]
        try:
            L = np.linalg.cholesky(Quu + Rmu)
        except np.linalg.LinAlgError:
            return None
        S = scipy.linalg.cho_solve((L, True), np.column_stack([Quz, Qu]))  # [K_z | du]
        Kz = S[:, :8]
        dut = S[:, 8]
        K[t] = Kz[:, :6]
        K_e[t] = Kz[:, 6:]
        du[t] = dut
        dV1 += float(dut @ Qu)
        Vz = Qz - Kz.T @ Qu
        Vzz = Qzz - Quz.T @ Kz
        Vzz = 0.5 * (Vzz + Vzz.T)
    w = prob.param.w
    V_e = Vz[6:] + w * np.asarray(e, dtype=float) - prob.param.c
    V_ee = Vzz[6:, 6:] + np.diag(w)
    return K, K_e, du, dV1, V_e, V_ee


def backward_param_compiled(prob: Problem, X: np.ndarray, u: np.ndarray, e: np.ndarray, P: np.ndarray,
                            mu: float, second_order: bool = False):
    """`backward_param` through the compiled kernel (kernels.backward_param): the same recursion, the
    same returns (tests/planner/test_planner_kernels.py compares them)."""
    Xr, ur = shifted_references(prob, e)
    X, u = _f64(X), _f64(u)
    pz = _f64(prob.pz)
    F = kernels.jacobians(X[:-1], u, pz[:-1], prob.dt, prob.m)
    if second_order:
        Hx, Hy = (_f64(h) for h in dyn.accel_hessians(X[:-1], u, pz[:-1], prob.m))
    else:
        Hx = Hy = np.zeros((1, 9, 9))
    _, gb, Hb = _cop_bound_kernel_terms(prob, u)
    ok, K, K_e, du, dV1, Vz_e, Vzz_ee = kernels.backward_param(
        _f64(X - Xr), _f64(u - ur), _f64(prob.param.G), F, Hx, Hy, _f64(np.diag(prob.Q)),
        _f64(np.diag(prob.R)), _f64(P), float(mu), prob.dt, bool(second_order), gb, Hb)
    if not ok:
        return None
    w = prob.param.w
    return K, K_e, du, dV1, Vz_e + w * np.asarray(e, dtype=float) - prob.param.c, Vzz_ee + np.diag(w)


def box_qp2(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """argmin 1/2 x' H x + g' x over lo <= x <= hi for a 2x2 positive definite H (lo <= 0 <= hi):
    the best of the nine active sets (each coordinate free, at its lower or at its upper bound)."""
    best, best_f = np.zeros(2), 0.0
    for a in (None, 0, 1):
        for b in (None, 0, 1):
            x = np.empty(2)
            fixed = []
            for i, s in enumerate((a, b)):
                if s is not None:
                    x[i] = lo[i] if s == 0 else hi[i]
                    fixed.append(i)
            free = [i for i in range(2) if i not in fixed]
            if free:
                Hf = H[np.ix_(free, free)]
                rhs = g[free] + (H[np.ix_(free, fixed)] @ x[fixed] if fixed else 0.0)
                if np.linalg.det(np.atleast_2d(Hf)) <= 0:
                    continue
                x[free] = -np.linalg.solve(np.atleast_2d(Hf), np.atleast_1d(rhs))
            if np.any(x < lo - 1e-12) or np.any(x > hi + 1e-12):
                continue
            f = 0.5 * x @ H @ x + g @ x
            if f < best_f:
                best, best_f = x, f
    return best


def _solve_param(ddp: DDP, prob: Problem, warm: Policy | None) -> Solution:
    """DDP.solve for a Problem with a FootholdParameter: the same iterations (II-B..D) on the augmented
    state (X, e). Each backward pass also gives the quadratic model of the cost-to-go in e at t = 0
    (V_e, V_ee); its minimiser over the box (box_qp2) is the parameter's step de, taken with the
    controls' step in the same line search. e starts at the nominal foothold (0)."""
    s = ddp.settings
    prm = prob.param
    P, K_lqr = lqr_at(prob.Xref[-1], prob.u_terminal, float(prob.pz[-1]), prob.dt, prob.m, prob.Q, prob.R)
    e = np.zeros(2)
    policy = ddp.initial_policy(prob, K_lqr) if warm is None else ddp._pad(prob, warm, K_lqr)
    K = np.array(policy.K, dtype=float)
    K_e = np.zeros((prob.N, 3, 2))
    traj = rollout_param(prob, policy.X, policy.u, K, K_e, e)
    if traj is None and warm is not None:
        policy = ddp.initial_policy(prob, K_lqr)
        K = np.array(policy.K, dtype=float)
        traj = rollout_param(prob, policy.X, policy.u, K, K_e, e)
    if traj is None:
        z = np.zeros((prob.N, 3))
        X0s = np.repeat(prob.X0[None], prob.N + 1, 0)
        return Solution(X0s, prob.uref.copy(), np.zeros((prob.N, 3, 6)), math.inf, 0, False, P, K_lqr,
                        X0s.copy(), z, [], "initial rollout diverged", e, K_e)
    X, u, _ = traj
    X_init, u_init = X.copy(), u.copy()
    J = total_cost_param(prob, X, u, e, P)
    history = [J]
    mu = s.reg_init
    converged = False
    it = 0
    status = "ok"
    backward = backward_param_compiled if ddp.compiled else backward_param
    while it < s.max_iterations:
        it += 1
        bw = backward(prob, X, u, e, P, mu, s.second_order)
        while bw is None:
            mu = max(s.reg_min, mu * s.reg_factor)
            if mu > s.reg_max:
                break
            bw = backward(prob, X, u, e, P, mu, s.second_order)
        if bw is None:
            status = "Quu not positive definite at the largest regularisation"
            break
        Kn, Ken, du, dV1, V_e, V_ee = bw
        de = box_qp2(V_ee, V_e, prm.lo - e, prm.hi - e)
        dV1 = dV1 - float(V_e @ de)  # the parameter's share of the first-order decrease
        if it > 1 and 0.5 * dV1 <= s.tol_rel * abs(J) + s.tol_abs:
            K, K_e = Kn, Ken
            converged = True
            break
        accepted = False
        for alpha in s.line_search:
            traj = rollout_param(prob, X, u, Kn, Ken, e, du, de, alpha)
            if traj is None:
                continue
            Jn = total_cost_param(prob, traj[0], traj[1], traj[2], P)
            predicted = alpha * dV1 - 0.5 * alpha * alpha * dV1
            if Jn < J and (J - Jn) >= s.armijo * max(predicted, 0.0):
                accepted = True
                break
        if not accepted:
            if abs(dV1) <= s.tol_rel * abs(J) + s.tol_abs:
                converged = True
                K, K_e = Kn, Ken
                break
            mu = max(s.reg_min, mu * s.reg_factor)
            if mu > s.reg_max:
                status = "line search failed at the largest regularisation"
                break
            continue
        X, u, e = traj
        K, K_e = Kn, Ken
        change = J - Jn
        J = Jn
        history.append(J)
        mu = mu / s.reg_factor if mu > s.reg_min else 0.0
        if change <= s.tol_rel * abs(J) + s.tol_abs:
            converged = True
            break
    return Solution(X, u, K, J, it, converged, P, K_lqr, X_init, u_init, history, status, e, K_e)
