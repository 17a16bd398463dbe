"""The standing recovery step (issue 17 item 4): the capture point and the planner's recovery
footsteps."""

import math

import numpy as np
import pytest

from services.common.walking_plan import capture_point
from services.planner.config import PlannerConfig
from services.planner.core import ComFeetState, FootstepError, Planner, validate_footsteps

FEET = np.array([[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]])
QUATS = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]])


def test_capture_point_is_the_com_plus_its_velocity_over_omega():
    omega = math.sqrt(9.81 / 0.8)
    np.testing.assert_allclose(capture_point((0.1, 0.0, 0.8), (0.5, -0.2, 0.0), 0.0),
                               [0.1 + 0.5 / omega, -0.2 / omega], rtol=1e-3)  # g as the project's


@pytest.mark.parametrize("v, foot, sign", [((0.6, 0.0), None, (1, 0)), ((-0.5, 0.0), None, (-1, 0)),
                                           ((0.0, 0.5), 0, (0, 1)), ((0.0, -0.5), 1, (0, -1))])
def test_the_recovery_step_goes_where_the_push_sends_the_capture_point(v, foot, sign):
    planner = Planner()
    st = ComFeetState(1_000_000, np.array([0.0, 0.0, 0.8, v[0], v[1], 0.0]), FEET, QUATS)
    fplan = planner.recovery_footsteps(st, 7)
    assert fplan.plan_id == 7 and fplan.utime == st.utime and len(fplan.steps) == 2
    first, close = fplan.steps
    if foot is not None:
        assert first.foot == foot  # sideways: the foot on that side steps
    stance = FEET[1 - first.foot]
    d = first.p - stance
    axis = int(np.argmax(np.abs(sign)))
    if axis == 0:
        assert d[0] * sign[0] > 0.1
    else:
        assert d[1] * sign[1] > 0.22  # wider than the stance
    assert close.foot == 1 - first.foot and close.p[0] == pytest.approx(first.p[0])
    assert abs(close.p[1] - first.p[1]) == pytest.approx(PlannerConfig().recovery_step.step_width_m)
    validate_footsteps(fplan, 0, FEET, PlannerConfig(), [0.0, 0.0])


def test_no_recovery_step_on_terrain_or_from_a_bad_state():
    st = ComFeetState(0, np.array([0.0, 0.0, 0.8, 0.5, 0.0, 0.0]), FEET, QUATS)
    with pytest.raises(FootstepError, match="flat ground only"):
        Planner(height_fn=lambda x, y: 0.0).recovery_footsteps(st, 1)
    bad = ComFeetState(0, np.array([0.0, 0.0, np.nan, 0.5, 0.0, 0.0]), FEET, QUATS)
    with pytest.raises(FootstepError, match="not finite"):
        Planner().recovery_footsteps(bad, 1)
