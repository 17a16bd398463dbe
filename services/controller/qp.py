"""Solver-agnostic dense QP and the solver back-ends (paper Section III-A: min X'GX + g'X s.t. CE, CI).

Standard form used by every back-end:

    minimise   1/2 x' H x + g' x
    subject to A[:n_eq] x  = l[:n_eq] (= u[:n_eq])      (equations of motion)
               l[n_eq:] <= A[n_eq:] x <= u[n_eq:]        (+-inf where one-sided)
               lb <= x <= ub                            (simple bounds, +-inf where none)

A problem carries a `key` naming its structure (form, contacts): a back-end that keeps a workspace
(OSQP, daqp Model) sets it up once per key and afterwards only updates the numbers in place, with
the fixed sparsity pattern `H_pattern` / `A_pattern` the formulation declares. Solvers are called
directly (no qpsolvers wrapper: docs/experiments.md, ~80 us per call saved).
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass

import numpy as np

INF = 1e20  # what we pass for "no bound" to solvers that dislike inf


@dataclass
class QpProblem:
    H: np.ndarray  # (n, n) symmetric positive definite
    g: np.ndarray  # (n,)
    A: np.ndarray  # (m, n) rows: n_eq equalities first, then two-sided inequalities
    l: np.ndarray  # (m,)
    u: np.ndarray  # (m,)
    n_eq: int
    lb: np.ndarray  # (n,) simple bounds (-inf where none)
    ub: np.ndarray  # (n,)
    key: tuple = ()  # structure identifier: same key -> same shapes and patterns
    H_pattern: np.ndarray | None = None  # (n, n) bool, fixed structural nonzeros of H (upper part used)
    A_pattern: np.ndarray | None = None  # (m, n) bool, fixed structural nonzeros of A

    @property
    def n(self) -> int:
        return self.H.shape[0]

    def bounded(self) -> np.ndarray:
        """Indices of variables with at least one finite simple bound."""
        return np.flatnonzero(np.isfinite(self.lb) | np.isfinite(self.ub))

    def violation(self, x: np.ndarray) -> float:
        """Largest constraint violation of x (absolute)."""
        ax = self.A @ x
        v = max(np.max(self.l - ax, initial=0.0), np.max(ax - self.u, initial=0.0))
        v = max(v, np.max(self.lb - x, initial=0.0), np.max(x - self.ub, initial=0.0))
        return float(v)

    def objective(self, x: np.ndarray) -> float:
        return float(0.5 * x @ self.H @ x + self.g @ x)


@dataclass
class QpResult:
    x: np.ndarray | None
    status: int  # 0 solved; otherwise solver-specific failure code (non-zero)
    text: str  # human-readable status
    iterations: int = 0

    @property
    def ok(self) -> bool:
        # a finite sum means every entry is finite (NaN and inf propagate into it)
        return self.status == 0 and self.x is not None and math.isfinite(float(self.x.sum()))


class QpSolver:
    """Interface: solve(problem) -> QpResult. Back-ends may keep a workspace per problem.key."""

    name = "base"

    def solve(self, p: QpProblem) -> QpResult:  # pragma: no cover - interface
        raise NotImplementedError

    def reset(self) -> None:
        """Forget workspaces and warm starts."""


class DaqpSolver(QpSolver):
    """daqp dense active-set solver, called through the stateless daqp.solve.

    Measured (build/bench, Atlas reduced form, n = 42..48, m = 47..58): daqp.solve 50-110 us against
    100-140 us for a daqp.Model set up once and updated in place with the new H and A each tick
    (updating H and A refactorises anyway, and the Model path copies more); the working set of the
    previous tick did not save iterations (one iteration per tick from the equality start), so no
    warm start is passed. Simple bounds are handed over only when a variable has one (full form)."""

    name = "daqp"

    def __init__(self, warm_start: bool = True):
        import daqp

        self._daqp = daqp
        self.reset()

    def reset(self) -> None:
        self._key = None
        self._sense = None
        self._with_bounds = True

    def solve(self, p: QpProblem) -> QpResult:
        n, m = p.n, p.A.shape[0]
        if self._key != p.key:
            self._with_bounds = bool(np.any(np.isfinite(p.lb)) or np.any(np.isfinite(p.ub)))
            k = n if self._with_bounds else 0
            sense = np.zeros(k + m, dtype=np.int32)
            sense[k : k + p.n_eq] = 5  # equality
            self._sense = sense
            self._bu, self._bl = np.zeros(k + m), np.zeros(k + m)  # bounds handed over, reused per key
            self._key = p.key
        bu, bl = self._bu, self._bl
        if self._with_bounds:
            np.minimum(p.ub, INF, out=bu[:n])
            np.minimum(p.u, INF, out=bu[n:])
            np.maximum(p.lb, -INF, out=bl[:n])
            np.maximum(p.l, -INF, out=bl[n:])
        else:
            np.minimum(p.u, INF, out=bu)
            np.maximum(p.l, -INF, out=bl)
        if (bl > bu).any():  # daqp does not report crossed bounds as infeasible
            return QpResult(None, 199, "daqp: lower bound above upper bound (infeasible)")
        x, _fval, flag, info = self._daqp.solve(p.H, p.g, p.A, bu, bl, self._sense)
        if flag < 1:
            return QpResult(None, 100 + abs(int(flag)), f"daqp exitflag {flag}")
        return QpResult(np.asarray(x, dtype=float), 0, "solved", int(info.get("iterations", 0)))


class QuadprogSolver(QpSolver):
    """Goldfarb-Idnani dual active set (quadprog). Stateless: no warm start in its Python API."""

    name = "quadprog"

    def __init__(self, warm_start: bool = True):
        import quadprog

        self._qp = quadprog

    def solve(self, p: QpProblem) -> QpResult:
        # quadprog: min 1/2 x'Gx - a'x  s.t.  C' x >= b, first meq equalities.
        ne = p.n_eq
        Ai, li, ui = p.A[ne:], p.l[ne:], p.u[ne:]
        lo = np.isfinite(li) & (li > -INF)
        hi = np.isfinite(ui) & (ui < INF)
        bidx = p.bounded()
        blo = bidx[np.isfinite(p.lb[bidx])]
        bhi = bidx[np.isfinite(p.ub[bidx])]
        eye = np.eye(p.n)
        C = np.vstack([p.A[:ne], Ai[lo], -Ai[hi], eye[blo], -eye[bhi]])
        b = np.concatenate([p.l[:ne], li[lo], -ui[hi], p.lb[blo], -p.ub[bhi]])
        try:
            x, *_ = self._qp.solve_qp(p.H, -p.g, C.T.copy(), b, ne)
        except ValueError as e:
            return QpResult(None, 200, f"quadprog: {e}")
        return QpResult(np.asarray(x, dtype=float), 0, "solved")


class OsqpSolver(QpSolver):
    """OSQP (ADMM, sparse). Set up once per key with the problem's fixed sparsity pattern, then
    updated in place every tick (Px, Ax, q, l, u) and warm-started from the previous primal/dual
    solution. Tight tolerances and polishing so that its answer is accurate (docs/experiments.md)."""

    name = "osqp"

    def __init__(self, eps_abs: float = 1e-9, eps_rel: float = 1e-9, max_iter: int = 20000,
                 warm_start: bool = True):
        import osqp
        import scipy.sparse as sp

        self._osqp = osqp
        self._sp = sp
        self.settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, polishing=True,
                             polish_refine_iter=10, verbose=False, warm_starting=warm_start,
                             adaptive_rho=True, check_termination=10, scaling=10)
        self.reset()

    def reset(self) -> None:
        self._key = None
        self._solver = None

    def _stack(self, p: QpProblem):
        """The constraint matrix OSQP sees: [A; I_bounded] with its pattern, and the bounds."""
        bidx = p.bounded()
        eye = np.eye(p.n)[bidx]
        A = np.vstack([p.A, eye])
        Apat = np.ones_like(p.A, dtype=bool) if p.A_pattern is None else p.A_pattern
        Apat = np.vstack([Apat, eye.astype(bool)])
        lo = np.concatenate([p.l, p.lb[bidx]])
        hi = np.concatenate([p.u, p.ub[bidx]])
        return A, Apat, np.clip(lo, -np.inf, np.inf), hi

    def solve(self, p: QpProblem) -> QpResult:
        sp = self._sp
        A, Apat, lo, hi = self._stack(p)
        lo = np.where(lo <= -INF, -np.inf, lo)
        hi = np.where(hi >= INF, np.inf, hi)
        if self._key != p.key or self._solver is None:
            Hpat = np.ones_like(p.H, dtype=bool) if p.H_pattern is None else p.H_pattern
            Hpat = np.triu(Hpat | np.eye(p.n, dtype=bool))
            self._Hidx, Hc = _csc_with_pattern(p.H, Hpat, sp)
            self._Aidx, Ac = _csc_with_pattern(A, Apat, sp)
            self._solver = self._osqp.OSQP()
            self._solver.setup(Hc, p.g, Ac, lo, hi, **self.settings)
            self._key = p.key
        else:
            self._solver.update(q=p.g, l=lo, u=hi, Px=p.H[self._Hidx], Ax=A[self._Aidx])
        res = self._solver.solve(raise_error=False)
        st = res.info.status_val
        if st not in (1,):  # only OSQP_SOLVED is accepted
            x = None if res.x is None else np.asarray(res.x, dtype=float)
            return QpResult(x if st == 2 else None, 300 + int(st), f"osqp {res.info.status}",
                            int(res.info.iter))
        return QpResult(np.asarray(res.x, dtype=float).copy(), 0, "solved", int(res.info.iter))


def _csc_with_pattern(M: np.ndarray, pattern: np.ndarray, sp):
    """CSC matrix holding M at exactly the `pattern` entries (explicit zeros kept), and the (rows, cols)
    index arrays in CSC storage order, so that later values are M[idx] (OSQP Px / Ax updates)."""
    cols, rows = np.nonzero(pattern.T)  # column-major: sorted by column, then row
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=M.shape[1]))])
    mat = sp.csc_matrix((M[rows, cols].astype(float), rows.astype(np.int64), indptr), shape=M.shape)
    return (rows, cols), mat


class ProxsuiteSolver(QpSolver):
    """proxsuite dense ProxQP (optional: only if the package is installed)."""

    name = "proxsuite"

    def __init__(self, eps_abs: float = 1e-9, max_iter: int = 20000, warm_start: bool = True):
        import proxsuite

        self._px = proxsuite
        self.eps_abs = eps_abs
        self.max_iter = max_iter
        self.reset()

    def reset(self) -> None:
        self._key = None
        self._qp = None

    def solve(self, p: QpProblem) -> QpResult:
        ne = p.n_eq
        bidx = p.bounded()
        eye = np.eye(p.n)[bidx]
        C = np.vstack([p.A[ne:], eye])
        lo = np.concatenate([p.l[ne:], p.lb[bidx]])
        hi = np.concatenate([p.u[ne:], p.ub[bidx]])
        lo = np.maximum(lo, -INF)
        hi = np.minimum(hi, INF)
        if self._key != p.key or self._qp is None:
            self._qp = self._px.proxqp.dense.QP(p.n, ne, C.shape[0])
            self._qp.settings.eps_abs = self.eps_abs
            self._qp.settings.max_iter = self.max_iter
            self._qp.init(p.H, p.g, p.A[:ne], p.l[:ne], C, lo, hi)
            self._key = p.key
        else:
            self._qp.update(p.H, p.g, p.A[:ne], p.l[:ne], C, lo, hi)
        self._qp.solve()
        st = self._qp.results.info.status
        if st != self._px.proxqp.QPSolverOutput.PROXQP_SOLVED:
            return QpResult(None, 400, f"proxsuite {st}")
        return QpResult(np.asarray(self._qp.results.x, dtype=float).copy(), 0, "solved",
                        int(self._qp.results.info.iter))


# The solver registry: every list of QP solver names (config check, command-line choices, bench)
# comes from here. Each back-end's Python package has the solver's name.
SOLVERS = {c.name: c for c in (DaqpSolver, QuadprogSolver, OsqpSolver, ProxsuiteSolver)}


def available_solvers() -> list[str]:
    """Names of the back-ends whose Python package is importable."""
    return [n for n in SOLVERS if importlib.util.find_spec(n) is not None]


def make_solver(name: str, eps_abs: float = 1e-9, eps_rel: float = 1e-9, max_iter: int = 20000,
                warm_start: bool = True) -> QpSolver:
    if name not in SOLVERS:
        raise ValueError(f"unknown QP solver {name!r} (known: {', '.join(SOLVERS)})")
    if name not in available_solvers():
        raise ValueError(f"QP solver {name!r} is not installed (available: {', '.join(available_solvers())})")
    if name == "osqp":
        return OsqpSolver(eps_abs, eps_rel, max_iter, warm_start)
    if name == "proxsuite":
        return ProxsuiteSolver(eps_abs, max_iter, warm_start)
    return SOLVERS[name](warm_start=warm_start)
