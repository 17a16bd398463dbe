"""Finite-difference checks of every analytic derivative of the point-mass model (Section II) and
of the DDP backward pass's predicted cost change (II-C), on seeded random inputs."""

import numpy as np
import pytest

from services.common.walking_plan import point_mass_acceleration
from services.planner import dynamics as dyn
from services.planner.config import CostWeights, PlannerConfig, SolverSettings
from services.planner.core import Planner
from services.planner.ddp import DDP, Policy, cop_bound_terms, rollout, total_cost
from services.planner.demo import straight_walk

M = 173.2
DT = 0.01


def _random_knots(n=7, seed=0):
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.normal(0, 0.3, n), rng.normal(0, 0.3, n), 1.0 + rng.normal(0, 0.1, n),
                         rng.normal(0, 0.5, (n, 3))])
    u = np.column_stack([X[:, 0] + rng.normal(0, 0.1, n), X[:, 1] + rng.normal(0, 0.1, n),
                         M * 9.81 * (1 + rng.normal(0, 0.2, n))])
    pz = rng.normal(0, 0.15, n)
    return X, u, pz


def _fd(fun, w, h):
    """Central differences of fun (N, 9) -> (N, k...) along each of the 9 coordinates."""
    cols = []
    for j in range(w.shape[1]):
        e = np.zeros(w.shape[1])
        e[j] = h[j]
        cols.append((fun(w + e) - fun(w - e)) / (2 * h[j]))
    return np.stack(cols, axis=-1)


STEPS = np.array([1e-6] * 6 + [1e-6, 1e-6, 1e-3])  # Fz is ~1700 N: a larger absolute step


def test_acceleration_matches_shared_helper():
    X, u, pz = _random_knots()
    a = dyn.acceleration(X, u, pz, M)
    for k in range(len(X)):
        np.testing.assert_allclose(a[k], point_mass_acceleration(X[k], u[k], pz[k], M), rtol=1e-12)


def test_step_jacobians_match_finite_differences():
    X, u, pz = _random_knots()
    w = np.concatenate([X, u], axis=1)
    F = dyn.jacobians(X, u, pz, DT, M)
    Fn = _fd(lambda w: dyn.step(w[:, :6], w[:, 6:], pz, DT, M), w, STEPS)
    np.testing.assert_allclose(F, Fn, atol=1e-8, rtol=1e-6)


def test_acceleration_jacobians_match_finite_differences():
    X, u, pz = _random_knots(seed=1)
    w = np.concatenate([X, u], axis=1)
    aX, au = dyn.accel_jacobians(X, u, pz, M)
    J = np.concatenate([aX, au], axis=2)
    Jn = _fd(lambda w: dyn.acceleration(w[:, :6], w[:, 6:], pz, M), w, STEPS)
    np.testing.assert_allclose(J, Jn, atol=1e-7, rtol=1e-6)


def test_acceleration_hessians_match_finite_differences():
    X, u, pz = _random_knots(seed=2)
    w = np.concatenate([X, u], axis=1)
    Hx, Hy = dyn.accel_hessians(X, u, pz, M)

    def jac(w):
        aX, au = dyn.accel_jacobians(w[:, :6], w[:, 6:], pz, M)
        return np.concatenate([aX, au], axis=2)  # (N, 3, 9)

    Hn = _fd(jac, w, STEPS)  # (N, 3, 9, 9)
    np.testing.assert_allclose(Hx, Hn[:, 0], atol=1e-8, rtol=1e-5)
    np.testing.assert_allclose(Hy, Hn[:, 1], atol=1e-8, rtol=1e-5)
    np.testing.assert_allclose(Hn[:, 2], 0.0, atol=1e-9)  # zdd = Fz/m - g is linear
    np.testing.assert_allclose(Hx, Hx.transpose(0, 2, 1))


@pytest.mark.parametrize("second_order", [False, True])
def test_backward_pass_predicts_the_first_order_cost_change(second_order):
    """d J(alpha) / d alpha at alpha = 0 of the forward pass u = (u - alpha du) - K (X_new - X) is
    -sum du' Q_u: checks Q_X, Q_u, Q_uX, K and the V_X recursion together. After one iteration from
    the LQR start the CoP is still outside its bounds at some knots, so the iLQR case checks the
    bounds' L_b terms too; the full-DDP case runs without them (with them its Q_uu is indefinite
    there at mu = 0, where the solver raises mu)."""
    fplan, state = straight_walk(3, 0.3)
    weights = CostWeights(w_cop_bound=0.0 if second_order else 1e6)
    planner = Planner(PlannerConfig(solver=SolverSettings(max_iterations=1, second_order=second_order),
                                    weights=weights))
    res = planner.plan(fplan, 0, state)
    prob, sol = res.problem, res.solution
    ddp = DDP(SolverSettings(second_order=second_order))
    K, du, dV1, _ = ddp.backward(prob, sol.X, sol.u, sol.P, 0.0)
    pol = Policy(sol.X, sol.u, K)
    eps = 1e-5
    Jp = total_cost(prob, *rollout(prob, pol, du, eps), sol.P)
    Jm = total_cost(prob, *rollout(prob, pol, du, -eps), sol.P)
    slope = (Jp - Jm) / (2 * eps)
    assert dV1 > 0
    assert slope == pytest.approx(-dV1, rel=1e-4)
    if not second_order:
        assert cop_bound_terms(sol.u, prob.cop_bounds)[0] > 0.0
