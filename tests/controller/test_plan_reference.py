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
