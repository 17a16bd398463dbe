"""The solver back-ends on tiny named problems with known answers (parametrized, absent solvers skipped)."""

from __future__ import annotations

import numpy as np
import pytest

from services.controller.qp import SOLVERS, QpProblem, available_solvers, make_solver

ALL = sorted(SOLVERS)


def _solver(name):
    if name not in available_solvers():
        pytest.skip(f"{name} not installed")
    return make_solver(name)


def simplex_projection() -> tuple[QpProblem, np.ndarray]:
    """min ||x - c||^2 s.t. sum x = 1, x >= 0 with c = (0.8, 0.6, -0.5): answer (0.6, 0.4, 0)."""
    c = np.array([0.8, 0.6, -0.5])
    p = QpProblem(H=2 * np.eye(3), g=-2 * c, A=np.ones((1, 3)), l=np.ones(1), u=np.ones(1), n_eq=1,
                  lb=np.zeros(3), ub=np.full(3, np.inf), key=("simplex",))
    return p, np.array([0.6, 0.4, 0.0])


def two_sided_rows() -> tuple[QpProblem, np.ndarray]:
    """min (x0-3)^2 + (x1+3)^2 s.t. -1 <= x0 + x1 <= 1, x0 - x1 <= 2: answer (1, -1)."""
    p = QpProblem(H=2 * np.eye(2), g=np.array([-6.0, 6.0]), A=np.array([[1.0, 1.0], [1.0, -1.0]]),
                  l=np.array([-1.0, -np.inf]), u=np.array([1.0, 2.0]), n_eq=0,
                  lb=np.full(2, -np.inf), ub=np.full(2, np.inf), key=("rows",))
    return p, np.array([1.0, -1.0])


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("problem", [simplex_projection, two_sided_rows])
def test_known_answer(name, problem):
    s = _solver(name)
    p, x_star = problem()
    r = s.solve(p)
    assert r.ok, r.text
    assert np.allclose(r.x, x_star, atol=1e-6)
    # Solving again (warm start, in-place update path) gives the same answer.
    p.g = p.g.copy()
    r2 = s.solve(p)
    assert r2.ok and np.allclose(r2.x, x_star, atol=1e-6)


@pytest.mark.parametrize("name", ALL)
def test_update_in_place_follows_new_data(name):
    s = _solver(name)
    p, _ = simplex_projection()
    assert s.solve(p).ok
    c = np.array([0.1, 0.2, 0.9])  # projection of c onto the simplex: c - 1/15
    p.g = -2 * c
    r = s.solve(p)
    assert r.ok and np.allclose(r.x, c - 1.0 / 15.0, atol=1e-6)


@pytest.mark.parametrize("name", ALL)
def test_infeasible_reports_failure(name):
    s = _solver(name)
    p, _ = simplex_projection()
    p.l, p.u = -np.ones(1), -np.ones(1)  # sum x = -1 with x >= 0
    p.key = ("infeasible",)
    r = s.solve(p)
    assert not r.ok and r.status != 0


def test_unknown_solver_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown QP solver"):
        make_solver("cplex")
