"""DDP behaviour (II-B..D): monotone convergence, full DDP = iLQR at the optimum, warm start, and the
flat-ground answer against Kajita's preview control of the linear inverted pendulum."""

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from services.common.walking_plan import GRAVITY_MPS2
from services.planner.config import CostWeights, PlannerConfig, SolverSettings
from services.planner.core import ComFeetState, Planner
from services.planner.demo import straight_walk


def test_cost_decreases_monotonically_and_converges():
    fplan, state = straight_walk(4, 0.35)
    sol = Planner().plan(fplan, 0, state).solution
    h = np.array(sol.cost_history)
    assert sol.converged and sol.status == "ok"
    assert len(h) >= 2
    assert np.all(np.diff(h) < 0), h  # every accepted iteration lowers the cost
    assert h[-1] < 1e-2 * h[0]  # the LQR initial trajectory is far from optimal
    assert sol.iterations < 10
    # stopped where the cost-to-go no longer changes: iterating much longer gains < 0.1 %
    tight = PlannerConfig(solver=SolverSettings(tol_rel=1e-10, max_iterations=60))
    best = Planner(tight).plan(fplan, 0, state).solution
    assert best.converged
    h2 = np.array(best.cost_history)
    assert np.all(np.diff(h2) < 0)
    assert (h2[-2] - h2[-1]) <= 1e-8 * h2[-1]  # converges (the changes vanish)
    assert best.cost <= sol.cost <= best.cost * (1 + 1e-3)


def test_full_ddp_and_ilqr_reach_the_same_optimum():
    fplan, state = straight_walk(3, 0.3)
    sols = []
    for second in (True, False):
        cfg = PlannerConfig(solver=SolverSettings(second_order=second, max_iterations=50, tol_rel=1e-9))
        sols.append(Planner(cfg).plan(fplan, 0, state).solution)
    assert all(s.converged for s in sols)
    assert sols[0].cost == pytest.approx(sols[1].cost, rel=1e-6)
    np.testing.assert_allclose(sols[0].X[:, :3], sols[1].X[:, :3], atol=1e-4)


def test_warm_start_from_the_shifted_previous_plan():
    """Replanning at the first touchdown from the previous plan's state there: the warm start starts
    far closer to the optimum and reaches the same cost as a cold (LQR) start."""
    fplan, state = straight_walk(6, 0.35)
    planner = Planner()
    first = planner.plan(fplan, 0, state).plan
    t_td = max(p.t_end_s for p in first.phases if p.swing_foot >= 0 and p.step_index == 0)
    i_ds = next(i for i, p in enumerate(first.phases) if p.t_start_s >= t_td - 1e-9)
    st = ComFeetState(first.t0_utime + int(round(t_td * 1e6)), first.com_reference(t_td),
                      first.phases[i_ds].p_world_foot_end, first.phases[i_ds].quat_world_foot_end)
    cold = planner.plan(fplan, 1, st, from_standing=False)
    warm = planner.plan(fplan, 1, st, from_standing=False, previous=first)
    assert warm.plan.status == 0 and cold.plan.status == 0
    assert warm.solution.cost_history[0] < 0.5 * cold.solution.cost_history[0]
    assert warm.solution.cost == pytest.approx(cold.solution.cost, rel=1e-4)
    assert warm.solution.iterations <= cold.solution.iterations
    # the replan continues the previous plan where the two overlap (same footsteps ahead)
    k = int(round(t_td / first.dt))
    np.testing.assert_allclose(warm.plan.com_state[:50, :2], first.com_state[k:k + 50, :2], atol=0.01)


# ------------------------------------------------------------------------------ Kajita preview control

def kajita_preview(p_ref: np.ndarray, x0: float, zc: float, dt: float, preview_s: float = 2.0,
                   Qe: float = 1.0, R: float = 1e-6) -> np.ndarray:
    """COM positions of Kajita et al. 2003 ZMP preview control on the cart-table model.

    State (x, xd, xdd), control the jerk, ZMP p = x - zc/g xdd; minimise sum Qe (p - p_ref)^2 + R jerk^2
    with the future p_ref known over preview_s: u_k = -K x_k + sum_j f_j p_ref(k + j), with
    K = (R + B'PB)^-1 B'PA, f_j = (R + B'PB)^-1 B' ((A - BK)')^(j-1) C' Qe (P from the DARE)."""
    A = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    B = np.array([[dt ** 3 / 6], [dt * dt / 2], [dt]])
    C = np.array([[1, 0, -zc / GRAVITY_MPS2]])
    P = scipy.linalg.solve_discrete_are(A, B, C.T @ C * Qe, np.array([[R]]))
    S = R + (B.T @ P @ B).item()
    K = (B.T @ P @ A) / S
    Ac = A - B @ K
    NL = int(round(preview_s / dt))
    f = np.empty(NL)
    v = C.T * Qe
    for j in range(NL):
        f[j] = (B.T @ v).item() / S
        v = Ac.T @ v
    n = len(p_ref)
    ref = np.concatenate([p_ref, np.full(NL + 1, p_ref[-1])])
    x = np.array([x0, 0.0, 0.0])
    out = np.empty(n)
    for k in range(n):
        out[k] = x[0]
        u = -(K @ x).item() + f @ ref[k + 1:k + 1 + NL]
        x = A @ x + B[:, 0] * u
    return out


def test_flat_ground_matches_kajita_preview_control():
    """With z held constant (flat ground, stiff height weight) the point mass is the linear inverted
    pendulum, and the optimised COM is the preview-control COM for the same CoP reference u*.

    Tolerance 1 cm max / 6 mm RMS over the walk (measured 6 / 5 mm in x, 2 / 1 mm in y): the two
    minimise different costs -- DDP the CoP error plus a small COM-position/velocity term, with the
    CoP free to jump; preview control the ZMP error plus a small jerk term -- and integrate
    differently (symplectic Euler vs the exact cart-table step): they agree up to millimetres."""
    weights = CostWeights(q_z=1e8, q_vz=1e4)
    cfg = PlannerConfig(weights=weights, horizon_steps=6)
    fplan, state = straight_walk(6, 0.3)
    res = Planner(cfg).plan(fplan, 0, state)
    sol, prob = res.solution, res.problem
    assert sol.converged
    assert np.ptp(sol.X[:, 2]) < 1e-3  # z held constant
    zc = cfg.com_height_m
    for axis in (0, 1):
        preview = kajita_preview(prob.uref[:, axis], state.X[axis], zc, cfg.dt_s)
        err = sol.X[:-1, axis] - preview
        assert np.max(np.abs(err)) < 0.010, (axis, np.max(np.abs(err)))
        assert np.sqrt(np.mean(err ** 2)) < 0.006, (axis, np.sqrt(np.mean(err ** 2)))
        # and preview control itself tracks the reference (the comparison is not vacuous)
        assert np.ptp(preview) > 0.1 if axis == 1 else np.ptp(preview) > 1.0


def test_terminal_lqr_value_is_the_dare_solution():
    """II-B: V_XX of the LQR at the last (X*, u*) seeds the backward pass; it is symmetric positive
    definite and its gain stabilises the linearised model."""
    fplan, state = straight_walk(2, 0.3)
    res = Planner().plan(fplan, 0, state)
    P, K = res.solution.P, res.solution.K_lqr
    assert np.allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    from services.planner import dynamics as dyn

    prob = res.problem
    F = dyn.jacobians(prob.Xref[-1:], prob.u_terminal[None], prob.pz[-1:], prob.dt, prob.m)[0]
    A, B = F[:, :6], F[:, 6:]
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0


def test_config_is_frozen():
    cfg = PlannerConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.mass_kg = 1.0
