"""The operator's footsteps (services/footsteps/omni.py, walk_to.py): to a goal pose on flat ground
within the planner's checks, refusals with reasons, and the running stack walking them."""

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from services.common import lcm_util
from services.common.pin_model import nominal_sole_xy
from services.footsteps.core import FootstepError, to_lcm
from services.footsteps.omni import Pose2, StepBounds, at_velocity, path_frame, walk_to
from services.planner.config import PlannerConfig
from services.planner.core import ComFeetState, FootstepPlan, validate_footsteps

QUAT0 = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]])


def _stance():
    left, right = nominal_sole_xy()
    return np.array([[left[0], left[1], 0.0], [right[0], right[1], 0.0]])


GOALS = [Pose2(2.0, 0.0, 0.0), Pose2(1.0, 0.5, 0.5), Pose2(0.2, 0.3, 0.0), Pose2(0.1, -0.25, -0.2),
         Pose2(-0.5, 0.0, 0.0), Pose2(-1.5, 0.2, 0.0), Pose2(0.0, 0.0, math.pi / 2),
         Pose2(-2.0, 1.0, math.pi), Pose2(0.0, 1.5, 0.0)]


@pytest.mark.parametrize("goal", GOALS, ids=lambda g: f"{g.x}_{g.y}_{g.yaw:.2f}")
def test_walk_to_reaches_the_goal_within_the_bounds_and_the_planners_checks(goal):
    b = StepBounds()
    feet = _stance()
    steps = walk_to(feet, QUAT0, goal, b)
    fplan = FootstepPlan.from_lcm(to_lcm(steps, 0, 1, 0.8, 0.15))
    validate_footsteps(fplan, 0, feet, PlannerConfig(), [0.0, 0.0])  # raises with the reason
    # both feet end side by side on the goal
    last = {s.foot: s for s in steps[-2:]}
    assert set(last) == {0, 1}
    p = np.array([[last[0].x, last[0].y, 0.0], [last[1].x, last[1].y, 0.0]])
    q = np.array([[0, 0, math.sin(0.5 * s.yaw), math.cos(0.5 * s.yaw)] for s in (last[0], last[1])])
    P = path_frame(p, q)
    assert math.hypot(P.x - goal.x, P.y - goal.y) <= 0.01
    assert abs(math.atan2(math.sin(P.yaw - goal.yaw), math.cos(P.yaw - goal.yaw))) <= 0.01
    # every footstep: the feet alternate, each within reach and turn bounds of its stance foot
    placed = {0: (feet[0, 0], feet[0, 1], 0.0), 1: (feet[1, 0], feet[1, 1], 0.0)}
    for s in steps:
        o = placed[1 - s.foot]
        assert math.hypot(s.x - o[0], s.y - o[1]) <= b.forward_m + b.step_width_m + 1e-9
        assert abs(math.atan2(math.sin(s.yaw - o[2]), math.cos(s.yaw - o[2]))) <= b.turn_rad + 1e-9
        placed[s.foot] = (s.x, s.y, s.yaw)
    assert all(a.foot != b_.foot for a, b_ in zip(steps, steps[1:], strict=False))


def test_walk_to_the_stance_itself_is_no_footsteps_and_too_far_is_refused():
    feet = _stance()
    P = path_frame(feet, QUAT0)
    assert walk_to(feet, QUAT0, P) == []
    with pytest.raises(FootstepError, match="not reached in 60 footsteps"):
        walk_to(feet, QUAT0, Pose2(40.0, 0.0, 0.0))


def test_a_velocity_beyond_the_bounds_walks_at_the_bounds():
    b = StepBounds()
    steps = at_velocity(Pose2(0.0, 0.0, 0.0), 0, 2.0, 0.5, 0.0, 0.8, 4, b)
    x = [s.x for s in steps]
    np.testing.assert_allclose(np.diff(x), b.forward_m)
    # sideways only on the left foot's steps (it opens, the right one follows): y of the path frame
    mid_y = [s.y - (0.11 if s.foot == 0 else -0.11) for s in steps]
    np.testing.assert_allclose(mid_y, [0.1, 0.1, 0.2, 0.2])


def test_on_terrain_only_a_goal_ahead_on_the_x_axis_is_planned():
    from services.footsteps.walk_to import plan_footsteps_to

    feet = _stance()
    st = ComFeetState(0, np.zeros(6), feet, QUAT0)
    spec = {"name": "stairs", "opts": {"height": 0.15, "run": 0.4, "count": 2}}
    with pytest.raises(FootstepError, match="walks along \\+x facing \\+x"):
        plan_footsteps_to(Pose2(2.0, 0.5, 0.0), st, spec)
    with pytest.raises(FootstepError, match="walks forward"):
        plan_footsteps_to(Pose2(-1.0, 0.0, 0.0), st, spec)
    steps = plan_footsteps_to(Pose2(1.6, 0.0, 0.0), st, spec)
    assert max(s.z for s in steps) == pytest.approx(0.30)


def test_walk_to_without_a_stack_says_so():
    url = lcm_util.unique_test_url()
    proc = subprocess.run([sys.executable, "-m", "services.footsteps.walk_to", "--lcm-url", url, "--x", "1",
                           "--timeout", "1"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "no SIM_TERRAIN on" in proc.stderr and "is a stack running there" in proc.stderr


def _operator_stack(duration_s: float, out):
    """The operator scenario started (lockstep, estimated state) and the LCM URL it prints."""
    stack = subprocess.Popen([sys.executable, "-m", "services.scenario", "operator", "--duration",
                              str(duration_s), "--quiet", "--out", str(out)],
                             stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end:
        line = stack.stderr.readline()
        if "make walk-to LCM_URL=" in line:
            return stack, line.split("LCM_URL='")[1].split("'")[0]
        if not line and stack.poll() is not None:
            break
    stack.kill()
    raise AssertionError("the operator scenario did not print its URL")


@pytest.mark.slow
def test_the_operator_stack_walks_to_a_goal_sent_over_lcm(tmp_path):
    """Issue 16 item 4: a stack standing by (scenario `operator`, default configuration, lockstep,
    estimated state) walks the footsteps `walk-to` sends it, and stands at the goal."""
    out = tmp_path / "r.json"
    stack, url = _operator_stack(14, out)
    try:
        walk = subprocess.run([sys.executable, "-m", "services.footsteps.walk_to", "--lcm-url", url,
                               "--x", "0.9", "--y", "0.2", "--yaw", "0.3", "--timeout", "120"],
                              capture_output=True, text=True, timeout=600)
        assert walk.returncode == 0, walk.stdout + walk.stderr
        assert "planned" in walk.stdout
        err = walk.stdout.split("standing at")[1]
        cm = float(err.split(":")[1].split("cm")[0])
        rad = float(err.split("and")[1].split("rad")[0])
        assert cm < 3.0 and rad < 0.05, walk.stdout  # the estimate's feet, against the goal
    finally:
        rest = stack.communicate(timeout=600)[1]
    import json

    r = json.loads(out.read_text())
    assert r["fell"] is False, rest
    assert r["steps_planned"] >= 4 and r["steps_completed"] == r["steps_planned"]


def test_velocity_footsteps_walk_the_command_and_end_side_by_side():
    from services.footsteps.teleop import velocity_footsteps

    feet = _stance()
    b = StepBounds()
    steps = velocity_footsteps(feet, QUAT0, 1, (0.3, 0.0, 0.0), 0.8, 3, b)
    assert [s.foot for s in steps] == [1, 0, 1, 0]
    np.testing.assert_allclose([s.x for s in steps], feet[0, 0] + 0.24 * np.array([1, 2, 3, 3]))
    # placed from the frame under the left foot (the one that stays), its y 0.11001 (nominal stance)
    assert steps[-1].y == pytest.approx(feet[0, 1]) and steps[-2].y == pytest.approx(feet[0, 1] - 0.22)
    # walking: from a stance half a step staggered (the right foot landing 0.24 m ahead), the next
    # footstep goes a whole increment (0.24 m) past the landing foot, the one after another
    walking = velocity_footsteps(np.array([[0.5, 0.11, 0.0], [0.74, -0.11, 0.0]]), QUAT0, 0, (0.3, 0.0, 0.0),
                                 0.8, 3, b)
    np.testing.assert_allclose([s.x for s in walking], [0.98, 1.22, 1.46, 1.46])
    np.testing.assert_allclose([s.y for s in walking], [0.11, -0.11, 0.11, -0.11])
    stop = velocity_footsteps(np.array([[0.5, 0.11, 0.0], [0.2, -0.11, 0.0]]), QUAT0, 1, (0.0, 0.0, 0.0),
                              0.8, 3, b)
    assert len(stop) == 1 and stop[0].foot == 1
    assert stop[0].x == pytest.approx(0.5) and stop[0].y == pytest.approx(-0.11)  # beside the left foot


def test_footsteps_on_flat_ground_are_placed_on_its_surface():
    """The stance's sole heights come partly from measurement (a few mm above the surface in contact):
    footsteps are placed at the terrain's height instead, as the scenarios' own footsteps are (placed
    at the mean of the soles, teleoperation's touchdowns came 30-90 ms late each footstep)."""
    from services.footsteps.omni import walk_to
    from services.footsteps.teleop import velocity_footsteps
    from services.footsteps.walk_to import ground_height

    assert ground_height(None, 1.0, 0.0) == 0.0
    assert ground_height({"name": "flat", "opts": {}}, 3.0, 1.0) == 0.0
    assert ground_height({"name": "stairs", "opts": {"height": 0.2, "run": 0.4, "count": 5}}, 3.0, 0.0) \
        == pytest.approx(1.0)
    feet = _stance()
    feet[:, 2] = (0.004, 0.006)
    steps = velocity_footsteps(feet, QUAT0, 1, (0.3, 0.0, 0.1), 0.8, 3, StepBounds(), ground_z=0.0)
    assert [s.z for s in steps] == [0.0] * 4
    old = velocity_footsteps(feet, QUAT0, 1, (0.3, 0.0, 0.1), 0.8, 3, StepBounds())  # the soles' mean
    assert old[0].z == pytest.approx(0.005)
    assert {s.z for s in walk_to(feet, QUAT0, Pose2(1.0, 0.0, 0.0), StepBounds(), ground_z=0.0)} == {0.0}


YAW_RATE = 0.15  # [rad/s]
STOP_X = 1.0  # [m]


@pytest.mark.slow
def test_teleoperation_walks_the_commanded_velocity_and_stops(tmp_path):
    """Issue 16 item 4: WALK_VELOCITY_COMMAND -> services.footsteps.teleop -> FOOTSTEP_PLANs replacing
    each other at the touchdowns -> the operator stack walks them (lockstep, estimated state): forward
    at 0.3 m/s turning at YAW_RATE until the pelvis is 1 m out, then a zero command: the feet come
    side by side and the robot stands."""
    import json

    from atlas_lcm import ground_truth_t, walk_velocity_command_t

    out = tmp_path / "r.json"
    stack, url = _operator_stack(16, out)
    teleop = None
    try:
        teleop = subprocess.Popen([sys.executable, "-m", "services.footsteps.teleop", "--lcm-url", url,
                                   "--duration", "900"], stderr=subprocess.DEVNULL)
        lc = lcm_util.make_lcm(url)
        seen = {}
        lc.subscribe(lcm_util.GROUND_TRUTH, lambda _c, d: seen.__setitem__("gt", d))
        cmd = walk_velocity_command_t()
        cmd.v_forward, cmd.yaw_rate = 0.3, YAW_RATE
        x, t_end = 0.0, time.monotonic() + 600
        while x < STOP_X and stack.poll() is None and time.monotonic() < t_end:
            lc.publish(lcm_util.WALK_VELOCITY_COMMAND, cmd.encode())
            lc.handle_timeout(100)
            if "gt" in seen:
                x = float(np.asarray(ground_truth_t.decode(seen["gt"]).state.q[0]))
        assert x >= STOP_X, "the robot did not walk out on the command"
        cmd.v_forward = cmd.yaw_rate = 0.0
        while stack.poll() is None:
            lc.publish(lcm_util.WALK_VELOCITY_COMMAND, cmd.encode())
            lc.handle_timeout(100)
    finally:
        rest = stack.communicate(timeout=600)[1]
        if teleop is not None:
            teleop.kill()
    r = json.loads(out.read_text())
    assert r["fell"] is False, rest
    assert r["steps_planned"] >= 4 and r["steps_completed"] == r["steps_planned"]
    gt = ground_truth_t.decode(seen["gt"])
    feet = np.asarray(gt.p_world_foot).reshape(2, 3)
    assert all(gt.foot_contact)
    yaw = [math.atan2(2 * (q[2] * q[3] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
           for q in np.asarray(gt.quat_world_foot).reshape(2, 4)]
    assert yaw[0] > 2.0 * YAW_RATE and abs(yaw[0] - yaw[1]) < 0.05  # turned left, the feet parallel
    c, s = math.cos(yaw[0]), math.sin(yaw[0])
    d = feet[0] - feet[1]
    assert abs(c * d[0] + s * d[1]) < 0.05  # side by side: no advance of one over the other
