"""The inverse-dynamics QP on Atlas: equations of motion, limits, friction and CoP, full vs reduced form,
solvers agreeing on the very same problem, and cost blocks that move the answer the right way."""

from __future__ import annotations

import numpy as np
import pytest

from services.controller.qp import available_solvers, make_solver

from .conftest import make_controller, nominal_state

FORMS = ("reduced", "full")


def _problem(robot, **sections):
    """One tick's IdProblem from a controller at the nominal state (double support)."""
    c = make_controller(robot, **sections)
    cmd, st = c.step(nominal_state(robot))
    assert st.qp_status == 0, st.qp_status_text
    return c, c.last_problem


def _solve(prob, form, solver="daqp"):
    r = make_solver(solver).solve(prob.build(form))
    assert r.ok, r.text
    return prob.split(r.x, form)


def _check_physics(c, prob, qdd, tau, F):
    assert prob.eom_residual(qdd, tau, F) < 1e-6
    assert np.all(np.abs(tau) <= c.tau_max * (1 + 1e-9) + 1e-6)
    mu = c.cfg.contact.mu
    for k in range(prob.nF // 6):
        fx, fy, fz, mx, my, _mz = F[6 * k : 6 * k + 6]
        assert fz >= c.cfg.contact.fz_min - 1e-6
        assert abs(fx) <= mu * fz + 1e-6 and abs(fy) <= mu * fz + 1e-6
        cop = np.array([-my / fz, mx / fz])
        assert np.all(cop >= c.d_lo - 1e-6) and np.all(cop <= c.d_hi + 1e-6)


@pytest.mark.parametrize("form", FORMS)
def test_solution_satisfies_dynamics_limits_friction_cop(robot, form):
    c, prob = _problem(robot)
    qdd, tau, F = _solve(prob, form)
    _check_physics(c, prob, qdd, tau, F)
    # Standing still: the feet carry the weight.
    assert F[2] + F[8] == pytest.approx(robot.mass * 9.81, rel=0.05)


def test_full_and_reduced_forms_give_the_same_torques(robot):
    # A perturbed, moving state in single support makes the comparison non-trivial.
    rng = np.random.default_rng(0)
    c = make_controller(robot)
    st = nominal_state(robot, dq=0.05 * rng.standard_normal(30), v=0.2 * rng.standard_normal(36))
    from services.controller.references import BalanceTarget

    c.step(st, BalanceTarget(com_offset_m=(0.01, 0.02, -0.01)))
    prob = c.last_problem
    _, tau_r, F_r = _solve(prob, "reduced")
    qdd_f, tau_f, F_f = _solve(prob, "full")
    assert np.max(np.abs(tau_r - tau_f)) < 1e-5
    assert np.max(np.abs(F_r - F_f)) < 1e-4
    # Same cost terms either way: the full form's cost at the reduced solution is the same optimum.
    cost_full = prob.cost(qdd_f, tau_f, F_f)
    assert prob.cost(*_solve(prob, "reduced")) == pytest.approx(cost_full, rel=1e-7, abs=1e-9)


@pytest.mark.parametrize("solver", ["quadprog", "osqp", "proxsuite"])
@pytest.mark.parametrize("form", FORMS)
def test_solvers_agree_on_the_same_problem(robot, solver, form):
    if solver not in available_solvers():
        pytest.skip(f"{solver} not installed")
    c, prob = _problem(robot)
    _, tau_ref, _ = _solve(prob, form, "daqp")
    qdd, tau, F = _solve(prob, form, solver)
    _check_physics(c, prob, qdd, tau, F)
    assert np.max(np.abs(tau - tau_ref)) < 1e-2  # N m


def test_weight_distribution_block_moves_the_load(robot):
    """Aw (III-B.4): a larger weight towards w* = 0.8 puts ~80 % of the load on the left foot."""
    c, prob = _problem(robot, weights={"w_w": 1.0})
    from services.controller import tasks

    A, _ = tasks.weight_rows(0.8)
    prob.A_F[-1] = A[0]  # the last F row is the weight-distribution row in double support
    _, _, F = _solve(prob, "reduced")
    assert F[2] / (F[2] + F[8]) == pytest.approx(0.8, abs=0.03)


def test_cop_block_moves_the_cop(robot):
    """Acop (III-B.3): a heavy CoP target 4 cm forward on both soles is reached."""
    c, prob = _problem(robot, weights={"w_cop": 1.0})
    from services.controller import tasks

    A, _ = tasks.cop_rows(np.array([0.04, 0.0]))
    # rows 6..7 and 8..9 of A_F are the two feet's CoP rows (after AcomF 0..2 and AcomTau 3..5)
    prob.A_F[6:8, 0:6] = A
    prob.A_F[8:10, 6:12] = A
    prob.A_F[0:6] = 0.0  # release net force/torque tracking so the CoP can move
    _, _, F = _solve(prob, "reduced")
    for k in range(2):
        assert -F[6 * k + 4] / F[6 * k + 2] == pytest.approx(0.04, abs=5e-3)


def test_stance_foot_acceleration_is_near_zero(robot):
    c, prob = _problem(robot)
    qdd, _, _ = _solve(prob, "reduced")
    kin = c.kin
    for i in range(2):
        a = kin.J_W_foot[i] @ qdd + kin.a_bias_W_foot[i]
        assert np.linalg.norm(a) < 0.05
