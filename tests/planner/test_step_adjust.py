"""The next footstep as a DDP parameter (paper Section VI; issue 17): finite-difference checks of
the augmented backward pass's derivatives in the foothold offset e, the box step, the plan it gives
(adjusted swing target and support schedule, nominal and adjusted footholds in the message), and
that the option off leaves the planner's answer unchanged."""

import dataclasses

import numpy as np
import pytest

from services.planner.config import PlannerConfig, SolverSettings, StepAdjustSettings
from services.planner.core import ComFeetState, Planner
from services.planner.ddp import backward_param, box_qp2, rollout_param, total_cost_param
from services.planner.demo import straight_walk

ON = StepAdjustSettings(enabled=True)


def _touchdown_problem(dv=(0.0, 0.0), iterations=30):
    """The replan at the first touchdown of a 0.45 m walk, from the first plan's own state there
    plus a COM velocity change dv [m/s] (a push)."""
    fplan, state = straight_walk(6, 0.45)
    planner = Planner(PlannerConfig(step_adjust=ON, solver=SolverSettings(max_iterations=iterations)))
    first = planner.plan(fplan, 0, state).plan
    t_td = max(p.t_end_s for p in first.phases if p.swing_foot >= 0 and p.step_index == 0)
    i_ds = next(i for i, p in enumerate(first.phases) if p.t_start_s >= t_td - 1e-9)
    X = first.com_reference(t_td).copy()
    X[3:5] += dv
    st = ComFeetState(first.t0_utime + int(round(t_td * 1e6)), X, first.phases[i_ds].p_world_foot_end,
                      first.phases[i_ds].quat_world_foot_end)
    return planner, fplan, st, first


@pytest.fixture(scope="module")
def one_iteration():
    planner, fplan, st, first = _touchdown_problem((0.15, -0.3), iterations=1)
    res = planner.plan(fplan, 1, st, from_standing=False, previous=first)
    assert res.problem.param is not None and np.any(res.problem.param.c)
    return res.problem, res.solution


def test_backward_pass_gradient_in_e_matches_finite_differences(one_iteration):
    """V_e of the augmented recursion is the derivative of the closed-loop cost J(e + eps de) under
    the pass's feedback u = u - K (X_new - X) - K_e (e_new - e): checks L_e, L_Xe, L_ue, the
    terminal V_e and the V_z recursion in e."""
    prob, sol = one_iteration
    e = np.array([0.03, -0.02])
    # the trajectory the pass linearised about is the one of e: roll it out first
    X, u, _ = rollout_param(prob, sol.X, sol.u, sol.K, np.zeros((prob.N, 3, 2)), e)
    K, K_e, du, dV1, V_e, V_ee = backward_param(prob, X, u, e, sol.P, 0.0)
    eps = 1e-5
    for de in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.6, -0.8])):
        Jp = total_cost_param(prob, *rollout_param(prob, X, u, K, K_e, e, None, de, eps), sol.P)
        Jm = total_cost_param(prob, *rollout_param(prob, X, u, K, K_e, e, None, de, -eps), sol.P)
        assert (Jp - Jm) / (2 * eps) == pytest.approx(V_e @ de, rel=1e-5, abs=1e-6)
    # and the controls' step: dJ/dalpha = -sum du' Q_u, as for the plain pass
    Jp = total_cost_param(prob, *rollout_param(prob, X, u, K, K_e, e, du, None, eps)[:2], e, sol.P)
    Jm = total_cost_param(prob, *rollout_param(prob, X, u, K, K_e, e, du, None, -eps)[:2], e, sol.P)
    assert dV1 > 0
    assert (Jp - Jm) / (2 * eps) == pytest.approx(-dV1, rel=1e-4)


def test_backward_pass_hessian_in_e_matches_finite_differences(one_iteration):
    """With the second-order terms (full DDP, V_X f_zz), V_ee = Q_ee - Q_eu Q_uu^-1 Q_ue is the
    curvature of the closed-loop cost in e under the pass's gains (K = Q_uu^-1 Q_uz), also away from
    the optimum: checks L_ee and the V_zz recursion in e. Without the CoP bounds: their hinge's kinks,
    crossed by the finite steps in e, blur the second differences (their own Hessian has its
    finite-difference test in test_planner_kernels; they do not depend on e)."""
    prob, sol = one_iteration
    prob = dataclasses.replace(prob, cop_bounds=None)
    e = np.zeros(2)
    X, u, _ = rollout_param(prob, sol.X, sol.u, sol.K, np.zeros((prob.N, 3, 2)), e)
    K, K_e, du, dV1, V_e, V_ee = backward_param(prob, X, u, e, sol.P, 0.0, second_order=True)
    h = 1e-3
    H = np.empty((2, 2))
    J0 = total_cost_param(prob, X, u, e, sol.P)
    for i in range(2):
        for j in range(2):
            di, dj = np.eye(2)[i] * h, np.eye(2)[j] * h

            def J(d):
                Xn, un, en = rollout_param(prob, X, u, K, K_e, e, None, d, 1.0)
                return total_cost_param(prob, Xn, un, en, sol.P)

            H[i, j] = (J(di + dj) - J(di) - J(dj) + J0) / (h * h)
    np.testing.assert_allclose(V_ee, 0.5 * (H + H.T), rtol=2e-3)
    # far from the optimum the full curvature is indefinite; iLQR's (Gauss-Newton) V_ee, which the
    # solver uses by default, is positive definite, so the box step is well posed
    V_ee_gn = backward_param(prob, X, u, e, sol.P, 0.0)[5]
    assert np.all(np.linalg.eigvalsh(V_ee_gn) > 0)


def test_box_step_is_the_box_constrained_minimiser():
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 201), np.linspace(-1, 1, 201)), -1).reshape(-1, 2)
    for _ in range(20):
        A = rng.normal(size=(2, 2))
        H = A @ A.T + 0.1 * np.eye(2)
        g = rng.normal(size=2) * 2
        lo, hi = -rng.uniform(0, 1, 2), rng.uniform(0, 1, 2)
        x = box_qp2(H, g, lo, hi)
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        pts = grid * np.where(grid < 0, -lo, hi)  # the grid scaled into the box
        f = 0.5 * np.einsum("ni,ij,nj->n", pts, H, pts) + pts @ g
        assert 0.5 * x @ H @ x + g @ x <= f.min() + 1e-9


def test_a_push_moves_the_next_footstep_within_the_box_and_into_the_plan():
    """A COM velocity kick at the touchdown beyond the dead band moves the next footstep along the
    kick (capture-point like), never beyond the viable box; the plan's swing spline ends and its
    support schedule stands on the adjusted foothold; the message carries nominal and adjusted
    footholds."""
    from atlas_lcm import walking_plan_t

    from services.common.walking_plan import WalkingPlan, quintic_eval

    planner, fplan, st, first = _touchdown_problem()
    nominal = fplan.steps[1].p
    # where the plan in force expected the COM, or within the dead band of it: the nominal foothold
    for dv in ((0.0, 0.0), (0.15, 0.0), (0.0, -0.15)):
        _, _, stp, _ = _touchdown_problem(dv)
        calm = planner.plan(fplan, 1, stp, from_standing=False, previous=first)
        assert calm.plan.adjusted_step_index == -1 and calm.problem.param is None
    lo, hi = ON.box(fplan.steps[1].foot)
    for dv, sign in (((0.4, 0.0), (1, 0)), ((-0.4, 0.0), (-1, 0)), ((0.0, -0.4), (0, -1))):
        _, _, stp, _ = _touchdown_problem(dv)
        res = planner.plan(fplan, 1, stp, from_standing=False, previous=first)
        plan = res.plan
        e = res.solution.e
        assert np.all(e >= lo - 1e-12) and np.all(e <= hi + 1e-12)
        moved = plan.p_world_sole_adjusted - plan.p_world_sole_nominal
        np.testing.assert_allclose(plan.p_world_sole_nominal, nominal)
        axis = int(np.argmax(np.abs(sign)))
        assert moved[axis] * sign[axis] > 0.03, (dv, moved)
        swing = [p for p in plan.phases if p.swing_foot >= 0 and p.step_index == 1]
        end = np.array([quintic_eval(c, swing[-1].duration)[0] for c in swing[-1].swing_coeffs])
        np.testing.assert_allclose(end[:2], plan.p_world_sole_adjusted[:2], atol=1e-9)
        after = next(p for p in plan.phases if p.swing_foot < 0 and p.step_index == 2)
        np.testing.assert_allclose(after.p_world_foot[fplan.steps[1].foot], plan.p_world_sole_adjusted)
        back = WalkingPlan.from_lcm(walking_plan_t.decode(plan.encode()))
        assert back.adjusted_step_index == 1
        np.testing.assert_array_equal(back.p_world_sole_adjusted, plan.p_world_sole_adjusted)
        np.testing.assert_array_equal(back.p_world_sole_nominal, plan.p_world_sole_nominal)


def test_off_gives_the_planner_of_the_paper_bit_for_bit():
    fplan, state = straight_walk(4, 0.45)
    a = Planner().plan(fplan, 0, state).plan
    b = Planner(PlannerConfig(step_adjust=dataclasses.replace(ON, enabled=False))).plan(fplan, 0, state).plan
    assert a.adjusted_step_index == b.adjusted_step_index == -1
    np.testing.assert_array_equal(a.com_state, b.com_state)
    np.testing.assert_array_equal(a.com_gain, b.com_gain)
    a.solve_ms = b.solve_ms = 0.0  # wall clock
    assert a.encode() == b.encode()


def test_terrain_footsteps_keep_the_nominal_foothold():
    fplan, state = straight_walk(4, 0.4, stair_height=0.15, stair_run=0.4)
    res = Planner(PlannerConfig(step_adjust=ON)).plan(fplan, 0, state)
    assert res.plan.status == 0 and res.problem.param is None and res.plan.adjusted_step_index == -1


def test_tube_replan_in_swing_retargets_the_swing_from_its_current_sample():
    """Issue 17 item 2: a COM kicked out of its tube in single support is replanned from there; the
    swing in flight goes on from the plan in force's spline sample (position, velocity and
    acceleration continuous), lands on the adjusted foothold at the planned touchdown time, and
    the phase in progress keeps its start (in the past), so the swing's progress is unchanged."""
    from services.common.walking_plan import TubeSettings, quintic_eval, tube_replan_due
    from services.planner.session import WalkSession

    tube = TubeSettings(enabled=True)
    planner, fplan, st, first = _touchdown_problem()
    planner = Planner(PlannerConfig(step_adjust=ON))
    plan = planner.plan(fplan, 1, st, from_standing=False, previous=first).plan
    swing = [p for p in plan.phases if p.swing_foot >= 0 and p.step_index == 1]
    t_mid = swing[0].t_start_s + 0.4 * (swing[-1].t_end_s - swing[0].t_start_s)
    utime = plan.t0_utime + int(round(t_mid * 1e6))
    X = plan.com_reference(t_mid).copy()
    session = WalkSession(planner)
    session.fplan, session.next_step, session.last_good = fplan, 1, plan
    assert not tube_replan_due(plan, utime, X[:3], X[3:], tube, None)  # on the plan: inside the tube
    X[3] += 0.4  # pushed forward
    assert tube_replan_due(plan, utime, X[:3], X[3:], tube, None)
    assert not tube_replan_due(plan, utime, X[:3], X[3:], tube, utime - 1000)  # within min_interval_s
    assert not tube_replan_due(plan, utime, X[:3], X[3:], dataclasses.replace(tube, enabled=False), None)
    late = plan.t0_utime + int(round((swing[-1].t_end_s - 0.1) * 1e6))  # 0.1 s before touchdown
    assert not tube_replan_due(plan, late, X[:3], X[3:], tube, None)
    kicked = ComFeetState(utime, X, st.p_world_foot, st.quat_world_foot)
    req = session.swing_request(kicked)
    assert req.in_swing
    new = session.solve(req)
    assert new.status == 0 and new.adjusted_step_index == 1
    assert new.p_world_sole_adjusted[0] > new.p_world_sole_nominal[0] + 0.03  # stepped forward
    assert new.phases[0].t_start_s < 0.0 <= new.phases[0].t_end_s
    a, b = plan.swing_reference(t_mid), new.swing_reference(0.0)
    np.testing.assert_allclose(b.p, a.p, atol=1e-9)
    np.testing.assert_allclose(b.v, a.v, atol=1e-9)
    np.testing.assert_allclose(b.a, a.a, atol=1e-7)
    sw = [p for p in new.phases if p.swing_foot >= 0 and p.step_index == 1]
    assert sw[-1].t_end_s == pytest.approx(swing[-1].t_end_s - t_mid, abs=1e-9)  # same touchdown time
    end = np.array([quintic_eval(c, sw[-1].duration)[0] for c in sw[-1].swing_coeffs])
    np.testing.assert_allclose(end[:2], new.p_world_sole_adjusted[:2], atol=1e-9)
    np.testing.assert_allclose(new.com_state[0], X)  # the DDP from the measured state


def test_the_footsteps_after_a_moved_one_move_with_it_and_the_session_walks_them():
    """step_adjust.shift_following: a kick that moves footstep 1 moves every later level footstep by
    the same horizontal offset (the stride after it keeps its planned length; the plan's later
    double supports stand on the shifted footholds), and the walk session adopts the moved
    footsteps, so the next touchdown replans from them. Off: only footstep 1 moves, and the session
    keeps the footsteps it was given."""
    from services.planner.session import PlanRequest, WalkSession

    for follow in (True, False):
        planner = Planner(PlannerConfig(step_adjust=dataclasses.replace(ON, shift_following=follow)))
        _, fplan, stp, first = _touchdown_problem((-0.4, 0.0))
        session = WalkSession(planner)
        session.fplan, session.next_step, session.last_good = fplan, 1, first
        req = PlanRequest(fplan, 1, stp, False, first, session.next_index())
        plan = session.solve(req)
        assert plan.status == 0 and plan.adjusted_step_index == 1
        d = plan.p_world_sole_adjusted - plan.p_world_sole_nominal
        assert d[0] < -0.03  # pushed back: stepped back
        assert session.accept(plan)
        walked = session.fplan
        if follow:
            assert walked is not fplan and walked.plan_id == fplan.plan_id
            for j in range(1, len(fplan.steps)):
                np.testing.assert_allclose(walked.steps[j].p[:2] - fplan.steps[j].p[:2], d[:2], atol=1e-12)
                assert walked.steps[j].p[2] == fplan.steps[j].p[2]
            ds2 = next(p for p in plan.phases if p.swing_foot < 0 and p.step_index == 3)
            np.testing.assert_allclose(ds2.p_world_foot[fplan.steps[2].foot], walked.steps[2].p, atol=1e-12)
        else:
            assert walked is fplan
            np.testing.assert_array_equal(planner._moved(fplan, 1, fplan.steps[1].p + d).steps[2].p,
                                          fplan.steps[2].p)


def test_shifting_stops_at_the_first_footstep_that_is_not_level_with_the_moved_one():
    fplan, _ = straight_walk(5, 0.45)
    steps = list(fplan.steps)
    steps[3] = dataclasses.replace(steps[3], p_world_sole=(steps[3].p[0], steps[3].p[1], 0.1))
    fplan = dataclasses.replace(fplan, steps=tuple(steps))
    planner = Planner(PlannerConfig(step_adjust=ON))
    moved = planner._moved(fplan, 1, fplan.steps[1].p + np.array([-0.1, 0.02, 0.0]))
    np.testing.assert_allclose(moved.steps[2].p, fplan.steps[2].p + np.array([-0.1, 0.02, 0.0]))
    for j in (0, 3, 4):
        np.testing.assert_array_equal(moved.steps[j].p, fplan.steps[j].p)
