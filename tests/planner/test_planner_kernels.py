"""The compiled DDP kernels (services.planner.kernels) against the plain numpy reference: the model's
Jacobians, one backward pass, one rollout, and whole replans of the benchmark walks (same
iterations, same plans to 1e-9)."""

import numpy as np
import pytest

from services.bench import planner_bench
from services.planner import dynamics as dyn
from services.planner import kernels
from services.planner.config import PlannerConfig, SolverSettings
from services.planner.core import Planner
from services.planner.ddp import DDP, CopBounds, Policy, Problem, cop_bound_terms, lqr_at, rollout, total_cost
from services.planner.demo import straight_walk

M = 173.2
DT = 0.01


def _random_knots(n=40, seed=0):
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.normal(0, 0.3, n), rng.normal(0, 0.3, n), 0.9 + rng.normal(0, 0.05, n),
                         rng.normal(0, 0.5, (n, 3))])
    u = np.column_stack([X[:, 0] + rng.normal(0, 0.1, n), X[:, 1] + rng.normal(0, 0.1, n),
                         M * 9.81 * (1 + rng.normal(0, 0.2, n))])
    pz = rng.normal(0, 0.05, n)
    return X, u, pz


def _problem(N=40, seed=1) -> tuple[Problem, np.ndarray]:
    """A random problem around a random trajectory (X (N+1, 6), u (N, 3)) and its terminal P."""
    X, u, pz = _random_knots(N + 1, seed)
    cfg = PlannerConfig()
    rng = np.random.default_rng(seed + 100)
    Xref = X + rng.normal(0, 0.02, X.shape)
    uref = u[:-1] + rng.normal(0, 0.02, (N, 3)) * np.array([1, 1, 100])
    prob = Problem(X[0].copy(), Xref, uref, pz, DT, M, cfg.weights.Q(), cfg.weights.R())
    P, _ = lqr_at(Xref[-1], prob.u_terminal, float(pz[-1]), DT, M, prob.Q, prob.R)
    return prob, P


def _bounds(prob: Problem, u: np.ndarray, seed=2) -> CopBounds:
    """Random CoP bounds around u: 6 unit normals per knot, their b set so that about a third of
    the rows are active at u (distance outside up to 2 cm)."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, (prob.N, 6))
    A = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    b = np.einsum("tmk,tk->tm", A, u[:, :2]) + rng.uniform(-0.02, 0.04, (prob.N, 6))
    return CopBounds(A, b, 1e6)


def _no_bounds(N):
    return np.zeros((N, 2)), np.zeros((N, 2, 2))


def test_cop_bound_terms_kernel_equals_numpy_and_finite_differences():
    prob, _ = _problem()
    u = prob.uref.copy()
    cb = _bounds(prob, u)
    J, g, H = cop_bound_terms(u, cb)
    r = np.einsum("tmk,tk->tm", cb.A, u[:, :2]) - cb.b
    assert 0.2 < np.mean(r > 0) < 0.5 and J > 0
    Jk, gk, Hk = kernels.cop_bound_terms(u, cb.A, cb.b, cb.w)
    assert Jk == pytest.approx(J, rel=1e-13)
    np.testing.assert_allclose(gk, g, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(Hk, H, rtol=1e-12, atol=1e-9)
    # central differences of J in each knot's (px, py), and of g for H (no row within 1e-6 of its kink)
    assert np.min(np.abs(r)) > 1e-5
    h = 1e-7
    for t in range(0, prob.N, 7):
        for k in range(2):
            up, dn = u.copy(), u.copy()
            up[t, k] += h
            dn[t, k] -= h
            assert (cop_bound_terms(up, cb)[0] - cop_bound_terms(dn, cb)[0]) / (2 * h) == pytest.approx(
                g[t, k], rel=1e-5, abs=1e-3)
            dg = (cop_bound_terms(up, cb)[1][t] - cop_bound_terms(dn, cb)[1][t]) / (2 * h)
            np.testing.assert_allclose(dg, H[t, :, k], rtol=1e-5, atol=1e-2)


def test_cop_bounds_hold_the_cop_inside_a_box():
    """A known answer: the COM at rest over x = 0 and a CoP reference 10 cm ahead of it, outside a
    bound |px| <= 5 cm. Without the bound the optimal CoP goes past 5 cm; with it, at most 1 mm past
    (the reference's pull r_cop * 5 cm against w = 1e6 leaves ~0.5 mm)."""
    cfg = PlannerConfig()
    N = 60
    X0 = np.array([0.0, 0.0, 0.8, 0.0, 0.0, 0.0])
    Xref = np.repeat(X0[None], N + 1, 0)
    uref = np.tile([0.1, 0.0, M * 9.81], (N, 1))
    prob = Problem(X0, Xref, uref, np.zeros(N + 1), DT, M, cfg.weights.Q(), cfg.weights.R())
    free = DDP(cfg.solver).solve(prob)
    assert free.u[:, 0].max() > 0.06
    A = np.zeros((N, 2, 2))
    A[:, 0] = (1.0, 0.0)
    A[:, 1] = (-1.0, 0.0)
    prob.cop_bounds = CopBounds(A, np.full((N, 2), 0.05), 1e6)
    sols = [DDP(cfg.solver, compiled=compiled).solve(prob) for compiled in (True, False)]
    for sol in sols:
        assert sol.converged and sol.u[:, 0].max() <= 0.051 and sol.u[:, 0].max() > 0.045
    _assert_same_solution(*sols)


def test_jacobians_kernel_equals_numpy():
    X, u, pz = _random_knots()
    np.testing.assert_allclose(kernels.jacobians(X, u, pz, DT, M), dyn.jacobians(X, u, pz, DT, M),
                               rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("second_order", [False, True])
@pytest.mark.parametrize("mu", [0.0, 1e-3])
@pytest.mark.parametrize("with_bounds", [False, True])
def test_backward_kernel_equals_numpy(second_order, mu, with_bounds):
    prob, P = _problem()
    X, _, _ = _random_knots(prob.N + 1, 1)
    u = prob.uref + 0.01
    if with_bounds:
        prob.cop_bounds = _bounds(prob, u)
    ref = DDP(SolverSettings(second_order=second_order), compiled=False).backward(prob, X, u, P, mu)
    _, gb, Hb = cop_bound_terms(u, prob.cop_bounds)
    ok, K, du, dV1 = kernels.backward(X, u, prob.Xref, prob.uref, prob.pz, np.diag(prob.Q).copy(),
                                      np.diag(prob.R).copy(), P, mu, prob.dt, prob.m, second_order, gb, Hb)
    assert ok and ref is not None
    np.testing.assert_allclose(K, ref[0], rtol=1e-9, atol=1e-9 * np.abs(ref[0]).max())
    np.testing.assert_allclose(du, ref[1], rtol=1e-9, atol=1e-9 * np.abs(ref[1]).max())
    assert dV1 == pytest.approx(ref[2], rel=1e-9)


def test_backward_kernel_refuses_an_indefinite_quu():
    prob, P = _problem()
    X, _, _ = _random_knots(prob.N + 1, 1)
    rd = -np.diag(prob.R).copy()  # L_uu < 0: Q_uu is not positive definite at the last knot
    ok, *_ = kernels.backward(X, prob.uref, prob.Xref, prob.uref, prob.pz, np.diag(prob.Q).copy(), rd,
                              np.zeros((6, 6)), 0.0, prob.dt, prob.m, False, *_no_bounds(prob.N))
    assert not ok


def test_rollout_and_cost_kernels_equal_numpy():
    prob, P = _problem()
    _, K_lqr = lqr_at(prob.Xref[-1], prob.u_terminal, float(prob.pz[-1]), DT, M, prob.Q, prob.R)
    rng = np.random.default_rng(3)
    policy = Policy(prob.Xref, prob.uref, K_lqr * (1 + rng.normal(0, 0.1, (prob.N, 3, 6))))
    du = rng.normal(0, 0.01, (prob.N, 3))
    Xr, ur = rollout(prob, policy, du, 0.5)
    ok, Xk, uk = kernels.rollout(prob.X0, policy.X, policy.u, policy.K, du, 0.5, prob.pz, prob.dt, prob.m)
    assert ok
    np.testing.assert_allclose(Xk, Xr, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(uk, ur, rtol=1e-13, atol=1e-10)
    Jr = total_cost(prob, Xr, ur, P)
    Jk = kernels.total_cost(Xk, uk, prob.Xref, prob.uref, np.diag(prob.Q).copy(), np.diag(prob.R).copy(), P)
    assert Jk == pytest.approx(Jr, rel=1e-12)
    prob.cop_bounds = _bounds(prob, ur)
    Jb = total_cost(prob, Xr, ur, P)
    assert Jb > Jr
    assert Jk + kernels.cop_bound_terms(uk, prob.cop_bounds.A, prob.cop_bounds.b, 1e6)[0] == pytest.approx(
        Jb, rel=1e-12)


def test_rollout_kernel_stops_when_the_com_falls_to_the_support():
    prob, _ = _problem()
    X0 = prob.X0.copy()
    X0[2] = prob.pz[0] + 0.04
    ok, *_ = kernels.rollout(X0, prob.Xref, prob.uref, np.zeros((prob.N, 3, 6)), np.zeros((prob.N, 3)), 0.0,
                             prob.pz, prob.dt, prob.m)
    assert not ok
    prob.X0 = X0
    assert rollout(prob, Policy(prob.Xref, prob.uref, np.zeros((prob.N, 3, 6)))) is None


def _assert_same_solution(a, b):
    assert a.iterations == b.iterations and a.converged == b.converged and a.status == b.status
    assert len(a.cost_history) == len(b.cost_history)
    np.testing.assert_allclose(a.cost_history, b.cost_history, rtol=1e-9)
    np.testing.assert_allclose(a.X, b.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9 * M * 9.81)
    np.testing.assert_allclose(a.K, b.K, rtol=0, atol=1e-9 * np.abs(b.K).max())


@pytest.mark.parametrize("name", planner_bench.FOOTSTEP_SETS)
def test_compiled_replans_equal_the_numpy_reference(name):
    """Plans of one benchmark walk (the first plan and every third of the warm and cold replans at
    the touchdowns) solved by the compiled kernels and by the numpy reference: same iterations, same
    plans."""
    problems = planner_bench.recorded_problems(name)[::3]
    assert len(problems) >= 4 and any(w is None for _, w in problems[1:]) and any(w for _, w in problems)
    cfg = planner_bench.config_of(name)
    fast, ref = DDP(cfg.solver), DDP(cfg.solver, compiled=False)
    for prob, warm in problems:
        _assert_same_solution(fast.solve(prob, warm), ref.solve(prob, warm))


def test_full_ddp_compiled_equals_the_numpy_reference():
    fplan, state = straight_walk(3, 0.3)
    settings = SolverSettings(second_order=True, max_iterations=50, tol_rel=1e-9)
    prob = Planner(PlannerConfig(solver=settings)).plan(fplan, 0, state).problem
    _assert_same_solution(DDP(settings).solve(prob), DDP(settings, compiled=False).solve(prob))


def test_planner_construction_warms_up_the_first_replan():
    """After Planner() the kernels are compiled and the terminal LQR of the configuration is cached,
    so the first plan compiles nothing and solves no DARE."""
    from services.planner import ddp

    ddp._LQR_CACHE.clear()
    cfg = PlannerConfig(com_height_m=0.8, com_height_double_support_m=0.75)
    planner = Planner(cfg)
    assert kernels.backward.signatures and kernels.rollout.signatures and kernels.total_cost.signatures
    n_sig = len(kernels.backward.signatures) + len(kernels.rollout.signatures)
    assert len(ddp._LQR_CACHE) == 1
    fplan, state = straight_walk(3, 0.3)
    assert planner.plan(fplan, 0, state).plan.status == 0
    assert len(ddp._LQR_CACHE) == 1  # the plan's terminal (X*, u*) hit the cached DARE solution
    assert len(kernels.backward.signatures) + len(kernels.rollout.signatures) == n_sig


@pytest.mark.parametrize("second_order,with_bounds", [(False, False), (True, False), (False, True)])
@pytest.mark.parametrize("mu", [0.0, 1e-3])
def test_backward_param_kernel_equals_numpy(second_order, mu, with_bounds):
    """The augmented-state backward pass of the footstep parameter (kernels.backward_param against
    ddp.backward_param) on a replan where a push moved the COM off its plan."""
    from services.planner.ddp import backward_param, backward_param_compiled
    from tests.planner.test_step_adjust import _touchdown_problem

    planner, fplan, st, first = _touchdown_problem((0.15, -0.3), iterations=1)
    res = planner.plan(fplan, 1, st, from_standing=False, previous=first)
    prob, sol = res.problem, res.solution
    assert prob.param is not None
    e = np.array([0.03, -0.02])
    prob.cop_bounds = _bounds(prob, sol.u) if with_bounds else None
    a = backward_param(prob, sol.X, sol.u, e, sol.P, mu, second_order)
    b = backward_param_compiled(prob, sol.X, sol.u, e, sol.P, mu, second_order)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-9)


def test_replans_with_the_footstep_parameter_compiled_equal_the_numpy_reference():
    from tests.planner.test_step_adjust import _touchdown_problem

    planner, fplan, st, first = _touchdown_problem((-0.4, 0.0))
    plain = Planner(planner.config)
    plain.ddp = DDP(planner.config.solver, compiled=False)
    a = planner.plan(fplan, 1, st, from_standing=False, previous=first)
    b = plain.plan(fplan, 1, st, from_standing=False, previous=first)
    assert a.plan.adjusted_step_index == b.plan.adjusted_step_index == 1
    np.testing.assert_allclose(a.plan.p_world_sole_adjusted, b.plan.p_world_sole_adjusted, atol=1e-9)
    np.testing.assert_allclose(a.plan.com_state, b.plan.com_state, atol=1e-8)
