"""A hand-made WalkingPlan drives the core: schedule, swing sample, policy, one solved tick."""

from __future__ import annotations

import numpy as np
import pytest

from services.common.walking_plan import WalkingPhase, WalkingPlan, quintic_rest_to_rest
from services.controller.plan_reference import PlanReference

from .conftest import make_controller, nominal_state


def _plan(kin, mass):
    c = kin.p_W_com.copy()
    feet = kin.p_W_foot.copy()
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    ds = WalkingPhase(0.0, 0.5, 0, -1, 0, feet, quat, feet, quat)
    end = feet.copy()
    end[1, 0] += 0.1
    coeffs = np.array([quintic_rest_to_rest(feet[1, a], end[1, a], 0.5) for a in range(3)])
    ss = WalkingPhase(0.5, 1.0, 1, 1, 0, feet, quat, end, quat, swing_coeffs=coeffs)
    n = 120
    X = np.tile(np.concatenate([c, np.zeros(3)]), (n, 1))
    u = np.tile([c[0], c[1], mass * 9.81], (n, 1))
    return WalkingPlan(t0_utime=0, dt=0.01, mass_kg=mass, com_state=X, com_control=u,
                       com_gain=np.zeros((n, 3, 6)), phases=[ds, ss], num_steps_remaining=0, replan_index=7)


def test_plan_reference_schedule_and_tick(robot):
    c = make_controller(robot)
    c.step(nominal_state(robot, tick=0))
    plan = _plan(c.kin, robot.mass)
    ref = PlanReference(plan).evaluate(0.75, c.kin, c.cfg.gains)
    assert ref.support == (True, False) and ref.mode == 2 and ref.replan_index == 7
    assert ref.swing[1] is not None and ref.swing[0] is None
    assert ref.swing[1].p[0] == pytest.approx(c.kin.p_W_foot[1, 0] + 0.05, abs=1e-6)  # half way
    assert ref.swing_progress[1] == pytest.approx(0.5)
    assert np.allclose(ref.comdd, 0.0, atol=1e-6)  # at the planned state with the weight as Fz
    ref0 = PlanReference(plan).evaluate(0.45, c.kin, c.cfg.gains)
    assert ref0.liftoff_in_s[1] == pytest.approx(0.05) and np.isinf(ref0.liftoff_in_s[0])
    cmd, st = c.step(nominal_state(robot, tick=750), plan)
    assert st.qp_status == 0 and st.mode == 2 and st.contact == (True, False)
    assert np.all(np.isfinite(cmd.tau))


def test_scalar_evaluate_equals_the_reference_on_a_planned_turning_heel_toe_walk(robot):
    """PlanReference.evaluate (floats, per-phase cache) against evaluate_reference (the plain code),
    through every phase of a DDP plan of turning heel-toe steps, at perturbed COM states."""
    import dataclasses

    from services.common import atlas_model
    from services.planner.config import PlannerConfig
    from services.planner.core import ComFeetState, Footstep, FootstepPlan, Planner

    c = make_controller(robot)
    c.step(nominal_state(robot, tick=0))
    kin = c.kin
    y = kin.p_W_foot[:, 1]
    steps = tuple(Footstep(f, (0.3 * (i + 1), y[f] + 0.02 * i, 0.0), 0.15 * (i + 1))
                  for i, f in enumerate((1, 0, 1)))  # fmt: skip
    fp = FootstepPlan(steps, 0.8, 0.15, 0.05, True, 1, 0)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    cfs = ComFeetState(0, np.concatenate([kin.p_W_com, [0.05, 0.0, 0.0]]), kin.p_W_foot.copy(), quat)
    plan = Planner(PlannerConfig(mass_kg=atlas_model.total_mass())).plan(fp, 0, cfs, True, None, 1).plan
    assert plan.status == 0
    pr = PlanReference(plan)
    rng = np.random.default_rng(0)
    com, vcom = kin.p_W_com.copy(), kin.v_W_com.copy()
    for t in np.linspace(-0.1, plan.phases[-1].t_end_s + 0.1, 400):
        kin.p_W_com[:] = com + 0.02 * rng.standard_normal(3)
        kin.v_W_com[:] = vcom + 0.1 * rng.standard_normal(3)
        a, b = pr.evaluate(t, kin, c.cfg.gains), pr.evaluate_reference(t, kin, c.cfg.gains)
        for f in dataclasses.fields(b):
            x, y_ = getattr(a, f.name), getattr(b, f.name)
            if f.name == "swing":
                for sa, sb in zip(x, y_, strict=True):
                    assert (sa is None) == (sb is None)
                    if sb is not None:
                        for g in dataclasses.fields(sb):
                            np.testing.assert_allclose(getattr(sa, g.name), getattr(sb, g.name), rtol=0,
                                                       atol=1e-12)
            elif isinstance(y_, np.ndarray):
                np.testing.assert_allclose(x, y_, rtol=0, atol=1e-12, err_msg=f.name)
            elif isinstance(y_, float):
                assert x == pytest.approx(y_, abs=1e-12), f.name
            else:
                assert x == y_, f.name
