"""The inverse-dynamics QP of paper Section III, in full or reduced form, as a solver-agnostic QpProblem.

Variables (III-A): X = [qdd (nv), tau (na), F (6 nc)], F the stacked contact wrenches of the feet in
contact, each [fx fy fz mx my mz] expressed in its *sole frame* about the sole centre, so that the
contact wrench cone and CoP limits (III-C) are constant linear rows, and J^T F uses the sole-frame
(LOCAL) Jacobian.

Cost (III-B): sum_k w_k ||A_k X - b_k||^2. Every task of III-B acts either on qdd alone (Cartesian
accelerations, Astate qdd rows) or on F alone (AcomF, AcomTau, Acop, Aw, regularisation, wFd) or is
diagonal in tau (wregTau, wTaud), so the caller passes the cost in three parts:
    qdd:  A_q (k, nv), b_q, w_q (k,)   + diagonal  wq_diag (nv,) towards qdd_star
    F:    A_F (kf, nF), b_F, w_F (kf,) + diagonal  wF_diag (nF,) towards F_star
    tau:  diagonal wtau (na,) towards tau_star
Constraints: M qdd + h = S^T tau + J^T F (equalities), tau_min <= tau <= tau_max, C_F F in [l_F, u_F]
(Fz bounds, CoP in the sole, the sole's contact wrench cone).

Full form: x = [qdd, tau, F], 36 equalities, tau limits as simple bounds.
Reduced form: x = [qdd, F]; tau = M_a qdd + h_a - J_a^T F eliminated through the na actuated rows,
the 6 floating-base rows kept as equalities, torque limits become rows on [qdd, F]. The reduced
problem is the full one with tau substituted: same cost (up to a constant), same constraints.

`IdProblem.reduced()` / `full()` build the QP plainly (new arrays, stacking); they are the reference.
The controller's 1 kHz path uses `ReducedForm.build()`, which computes the very same numbers with the
same floating-point operations in the same order, into buffers kept per structure (tests compare
the two bit for bit on recorded states).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.controller.qp import QpProblem

_PATTERNS: dict = {}  # (form, contacts, rows) -> (H pattern, A pattern)
_INF: dict = {}


def _inf_vec(n: int, sign: float) -> np.ndarray:
    """A cached read-only (n,) vector of sign * inf (no simple bounds in the reduced form)."""
    k = (n, sign)
    if k not in _INF:
        a = np.full(n, sign * np.inf)
        a.flags.writeable = False
        _INF[k] = a
    return _INF[k]


@dataclass
class IdProblem:
    """One tick's inverse-dynamics problem (shapes: nv, na = nv - 6, nF = 6 nc)."""

    M: np.ndarray  # (nv, nv) joint-space inertia
    h: np.ndarray  # (nv,) nonlinear effects (Coriolis, centrifugal, gravity)
    Jc: np.ndarray  # (nF, nv) stacked sole-frame contact Jacobians
    A_q: np.ndarray  # (k, nv)
    b_q: np.ndarray  # (k,)
    w_q: np.ndarray  # (k,)
    wq_diag: np.ndarray  # (nv,)
    qdd_star: np.ndarray  # (nv,)
    A_F: np.ndarray  # (kf, nF)
    b_F: np.ndarray  # (kf,)
    w_F: np.ndarray  # (kf,)
    wF_diag: np.ndarray  # (nF,)
    F_star: np.ndarray  # (nF,)
    wtau: np.ndarray  # (na,)
    tau_star: np.ndarray  # (na,)
    tau_min: np.ndarray  # (na,) [N m]
    tau_max: np.ndarray  # (na,) [N m]
    C_F: np.ndarray  # (r, nF) wrench inequality rows
    l_F: np.ndarray  # (r,)
    u_F: np.ndarray  # (r,)
    C_F_pattern: np.ndarray | None = None  # (r, nF) bool structural nonzeros (block diagonal per foot)
    contacts: tuple = ()  # feet in contact (identifies the structure)

    @property
    def nv(self) -> int:
        return self.M.shape[0]

    @property
    def na(self) -> int:
        return self.M.shape[0] - 6

    @property
    def nF(self) -> int:
        return self.Jc.shape[0]

    # ---- cost pieces on qdd and F (shared by both forms) ----
    def _cost_qF(self):
        Wq = self.A_q * self.w_q[:, None]
        Hqq = self.A_q.T @ Wq
        Hqq.flat[:: Hqq.shape[0] + 1] += self.wq_diag
        gq = -(Wq.T @ self.b_q) - self.wq_diag * self.qdd_star
        WF = self.A_F * self.w_F[:, None]
        HFF = self.A_F.T @ WF
        HFF.flat[:: HFF.shape[0] + 1] += self.wF_diag
        gF = -(WF.T @ self.b_F) - self.wF_diag * self.F_star
        return Hqq, gq, HFF, gF

    def full(self) -> QpProblem:
        """x = [qdd, tau, F] (Section III-A as written)."""
        nv, na, nF = self.nv, self.na, self.nF
        n = nv + na + nF
        Hqq, gq, HFF, gF = self._cost_qF()
        H = np.zeros((n, n))
        H[:nv, :nv] = Hqq
        it = np.arange(nv, nv + na)
        H[it, it] = self.wtau
        H[nv + na :, nv + na :] = HFF
        g = np.concatenate([gq, -self.wtau * self.tau_star, gF])
        r = self.C_F.shape[0]
        m = nv + r
        A = np.zeros((m, n))
        A[:nv, :nv] = self.M
        A[6 + np.arange(na), it] = -1.0  # -S^T tau
        A[:nv, nv + na :] = -self.Jc.T
        A[nv:, nv + na :] = self.C_F
        l = np.concatenate([-self.h, self.l_F])
        u = np.concatenate([-self.h, self.u_F])
        lb = np.full(n, -np.inf)
        ub = np.full(n, np.inf)
        lb[it] = self.tau_min
        ub[it] = self.tau_max
        key = ("full", self.contacts, r)
        if key not in _PATTERNS:  # structural nonzeros: fixed per structure, built once
            Hpat = np.zeros((n, n), dtype=bool)
            Hpat[:nv, :nv] = True
            Hpat[it, it] = True
            Hpat[nv + na :, nv + na :] = True
            Apat = np.zeros((m, n), dtype=bool)
            Apat[:nv, :nv] = True
            Apat[6 + np.arange(na), it] = True
            Apat[:nv, nv + na :] = True
            Apat[nv:, nv + na :] = True if self.C_F_pattern is None else self.C_F_pattern
            _PATTERNS[key] = (Hpat, Apat)
        Hpat, Apat = _PATTERNS[key]
        return QpProblem(H, g, A, l, u, nv, lb, ub, key=key, H_pattern=Hpat, A_pattern=Apat)

    def reduced(self) -> QpProblem:
        """x = [qdd, F]; tau = T x + h_a with T = [M_a, -J_a^T] (actuated rows of the dynamics)."""
        nv, na, nF = self.nv, self.na, self.nF
        n = nv + nF
        Hqq, gq, HFF, gF = self._cost_qF()
        T = self.tau_map()
        ha = self.h[6:]
        H = np.zeros((n, n))
        H[:nv, :nv] = Hqq
        H[nv:, nv:] = HFF
        WT = T * self.wtau[:, None]
        H += T.T @ WT
        g = np.concatenate([gq, gF]) + WT.T @ (ha - self.tau_star)
        r = self.C_F.shape[0]
        m = 6 + na + r
        A = np.zeros((m, n))
        A[:6, :nv] = self.M[:6]
        A[:6, nv:] = -self.Jc[:, :6].T
        A[6 : 6 + na] = T
        A[6 + na :, nv:] = self.C_F
        l = np.concatenate([-self.h[:6], self.tau_min - ha, self.l_F])
        u = np.concatenate([-self.h[:6], self.tau_max - ha, self.u_F])
        key = ("reduced", self.contacts, r)
        if key not in _PATTERNS:
            Apat = np.ones((m, n), dtype=bool)
            Apat[6 + na :, :nv] = False
            if self.C_F_pattern is not None:
                Apat[6 + na :, nv:] = self.C_F_pattern
            _PATTERNS[key] = (None, Apat)
        return QpProblem(H, g, A, l, u, 6, _inf_vec(n, -1.0), _inf_vec(n, 1.0), key=key, H_pattern=None,
                         A_pattern=_PATTERNS[key][1])

    def tau_map(self) -> np.ndarray:
        """T (na, nv + nF) with tau = T [qdd; F] + h_a (actuated rows of M qdd + h = S^T tau + J^T F)."""
        return np.hstack([self.M[6:], -self.Jc[:, 6:].T])

    def build(self, form: str) -> QpProblem:
        return self.full() if form == "full" else self.reduced()

    def split(self, x: np.ndarray, form: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(qdd, tau, F) from a solution of the given form."""
        nv, na = self.nv, self.na
        if form == "full":
            return x[:nv], x[nv : nv + na], x[nv + na :]
        qdd, F = x[:nv], x[nv:]
        tau = self.M[6:] @ qdd + self.h[6:] - self.Jc[:, 6:].T @ F
        return qdd, tau, F

    def eom_residual(self, qdd: np.ndarray, tau: np.ndarray, F: np.ndarray) -> float:
        """Relative residual ||M qdd + h - S^T tau - J^T F|| / (||M qdd|| + ||h|| + ||J^T F|| + 1)."""
        Mq = self.M @ qdd
        JF = self.Jc.T @ F
        r = Mq + self.h - JF
        r[6:] -= tau
        scale = math.sqrt(Mq @ Mq) + math.sqrt(self.h @ self.h) + math.sqrt(JF @ JF) + 1.0
        return math.sqrt(r @ r) / scale

    def cost(self, qdd: np.ndarray, tau: np.ndarray, F: np.ndarray) -> float:
        """The task cost sum_k w_k ||A_k X - b_k||^2 (for tests and solver comparisons)."""
        rq = self.A_q @ qdd - self.b_q
        rF = self.A_F @ F - self.b_F
        return float(self.w_q @ rq**2 + self.wq_diag @ (qdd - self.qdd_star) ** 2 + self.w_F @ rF**2
                     + self.wF_diag @ (F - self.F_star) ** 2 + self.wtau @ (tau - self.tau_star) ** 2)


class ReducedForm:
    """The reduced form of an IdProblem (see IdProblem.reduced, the reference), built into buffers kept
    per structure key (contacts, wrench rows): the cost Hessian and gradient are written directly

        H = T' W T  +  blockdiag(A_q' W_q A_q + diag(wq_diag),  A_F' W_F A_F + diag(wF_diag))
        g = T' W (h_a - tau*) + [-(A_q' W_q b_q) - wq_diag qdd*;  -(A_F' W_F b_F) - wF_diag F*]

    with T = [M_a, -J_a^T] taken as a view of the constraint matrix's torque-limit rows (no hstack,
    no concatenation, no allocation per tick). Same operations in the same order as the reference, so
    the result is identical to it, not merely close.

    The returned QpProblem's arrays are these buffers: valid until the next build with the same key.
    """

    def __init__(self):
        self._ws: dict = {}

    def _workspace(self, p: IdProblem, key: tuple) -> dict:
        nv, na, nF = p.nv, p.na, p.nF
        n = nv + nF
        r = p.C_F.shape[0]
        m = 6 + na + r
        kq = p.A_q.shape[0]
        kf = p.A_F.shape[0]
        Apat = np.ones((m, n), dtype=bool)
        Apat[6 + na :, :nv] = False
        if p.C_F_pattern is not None:
            Apat[6 + na :, nv:] = p.C_F_pattern
        Hqq = np.zeros((nv, nv))
        HFF = np.zeros((nF, nF))
        A = np.zeros((m, n))
        ws = dict(H=np.zeros((n, n)), g=np.zeros(n), A=A, l=np.zeros(m), u=np.zeros(m),
                  Hqq=Hqq, Hqq_diag=Hqq.reshape(-1)[:: nv + 1], HFF=HFF, HFF_diag=HFF.reshape(-1)[:: nF + 1],
                  gq=np.zeros(nv), gq2=np.zeros(nv), gF=np.zeros(nF), gF2=np.zeros(nF),
                  Wq=np.zeros((max(kq, 18), nv)), WF=np.zeros((kf, nF)), WT=np.zeros((na, n)),
                  dtau=np.zeros(na), T=A[6 : 6 + na], lb=_inf_vec(n, -1.0), ub=_inf_vec(n, 1.0),
                  Apat=Apat, kf=kf)
        self._ws[key] = ws
        return ws

    def build(self, p: IdProblem) -> QpProblem:
        nv = p.nv
        key = ("reduced", p.contacts, p.C_F.shape[0])
        ws = self._ws.get(key)
        if ws is None or ws["kf"] != p.A_F.shape[0]:
            ws = self._workspace(p, key)
        H, g, A, lo, up = ws["H"], ws["g"], ws["A"], ws["l"], ws["u"]
        # Cost on qdd: A_q' W_q A_q + diag, -(A_q' W_q b_q) - wq_diag qdd*.
        kq = p.A_q.shape[0]
        if kq > ws["Wq"].shape[0]:
            ws["Wq"] = np.zeros((kq, nv))
        Wq = ws["Wq"][:kq]
        np.multiply(p.A_q, p.w_q[:, None], out=Wq)
        Hqq = ws["Hqq"]
        np.matmul(p.A_q.T, Wq, out=Hqq)
        ws["Hqq_diag"] += p.wq_diag
        gq, gq2 = ws["gq"], ws["gq2"]
        np.matmul(Wq.T, p.b_q, out=gq)
        np.negative(gq, out=gq)
        np.multiply(p.wq_diag, p.qdd_star, out=gq2)
        gq -= gq2
        # Cost on F.
        WF, HFF, gF, gF2 = ws["WF"], ws["HFF"], ws["gF"], ws["gF2"]
        np.multiply(p.A_F, p.w_F[:, None], out=WF)
        np.matmul(p.A_F.T, WF, out=HFF)
        ws["HFF_diag"] += p.wF_diag
        np.matmul(WF.T, p.b_F, out=gF)
        np.negative(gF, out=gF)
        np.multiply(p.wF_diag, p.F_star, out=gF2)
        gF -= gF2
        # Constraint matrix: rows 0..nv-1 are [M, -J^T] (floating base rows, then T), then the wrench rows.
        A[:nv, :nv] = p.M
        np.negative(p.Jc.T, out=A[:nv, nv:])
        A[nv:, nv:] = p.C_F
        T, WT = ws["T"], ws["WT"]
        # Torque cost through tau = T x + h_a: T' W T and T' W (h_a - tau*).
        np.multiply(T, p.wtau[:, None], out=WT)
        np.matmul(T.T, WT, out=H)
        H[:nv, :nv] += Hqq
        H[nv:, nv:] += HFF
        ha = p.h[6:]
        dtau = ws["dtau"]
        np.subtract(ha, p.tau_star, out=dtau)
        np.matmul(WT.T, dtau, out=g)
        g[:nv] += gq
        g[nv:] += gF
        # Bounds: floating-base equalities, torque limits on T x, wrench rows.
        np.negative(p.h[:6], out=lo[:6])
        up[:6] = lo[:6]
        np.subtract(p.tau_min, ha, out=lo[6:nv])
        np.subtract(p.tau_max, ha, out=up[6:nv])
        lo[nv:] = p.l_F
        up[nv:] = p.u_F
        return QpProblem(H, g, A, lo, up, 6, ws["lb"], ws["ub"], key=key, H_pattern=None,
                         A_pattern=ws["Apat"])


class CompiledReducedForm(ReducedForm):
    """ReducedForm.build in one compiled call (kernels.build_reduced) into the same kind of per-key
    buffers; equal to IdProblem.reduced up to rounding (different operation order), not bit for bit."""

    def build(self, p: IdProblem) -> QpProblem:
        from services.controller import kernels

        key = ("reduced", p.contacts, p.C_F.shape[0])
        ws = self._ws.get(key)
        if ws is None or ws["kf"] != p.A_F.shape[0]:
            ws = self._workspace(p, key)
        H, g, A, lo, up = ws["H"], ws["g"], ws["A"], ws["l"], ws["u"]
        Jc = p.Jc if p.Jc.flags.c_contiguous else np.ascontiguousarray(p.Jc)
        # The kernel is compiled for writeable arrays: the controller's read-only weight vectors are
        # copied into writeable buffers (a second signature would compile in the middle of a walk).
        kq = p.w_q.shape[0]
        if ws.get("w_q") is None or ws["w_q"].shape[0] < kq:
            ws["w_q"], ws["wq_diag"] = np.zeros(max(kq, 18)), np.zeros(p.nv)
        w_q, wq_diag = ws["w_q"][:kq], ws["wq_diag"]
        w_q[:] = p.w_q
        wq_diag[:] = p.wq_diag
        kernels.build_reduced(p.M, p.h, Jc, p.A_q, p.b_q, w_q, wq_diag, p.qdd_star, p.A_F, p.b_F, p.w_F,
                              p.wF_diag, p.F_star, p.wtau, p.tau_star, p.tau_min, p.tau_max, p.C_F, p.l_F,
                              p.u_F, H, g, A, lo, up)  # fmt: skip
        return QpProblem(H, g, A, lo, up, 6, ws["lb"], ws["ub"], key=key, H_pattern=None,
                         A_pattern=ws["Apat"])
