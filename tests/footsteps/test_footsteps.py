import math

import numpy as np
import pytest

from services.common.atlas_model import FOOT_SOLE
from services.common.terrain import make_terrain
from services.footsteps.astar import AStarConfig, FootholdEvaluator, plan_footsteps
from services.footsteps.core import FootstepError, curved, straight, surface_rpy


def test_straight_walk_alternates_and_squares_up():
    st = straight(6, 0.4, 0.22, start_x=0.1)
    assert [s.foot for s in st] == [1, 0, 1, 0, 1, 0]
    xs = [s.x for s in st]
    assert xs[0] == pytest.approx(0.3) and xs[1] == pytest.approx(0.7)
    assert xs[-1] == pytest.approx(xs[-2])  # feet side by side at the end
    assert all(s.y < 0 for s in st if s.foot == 1) and all(s.y > 0 for s in st if s.foot == 0)


def test_straight_walk_final_capture_step():
    st = straight(6, 0.8, 0.22, final_advance=0.3)
    assert st[-1].x == pytest.approx(st[-2].x + 0.3)  # the last footstep lands ahead, to stop
    assert [s.x for s in st[:-1]] == [s.x for s in straight(6, 0.8, 0.22)[:-1]]
    with pytest.raises(FootstepError):
        straight(6, 0.8, 0.22, final_advance=-0.1)


def test_straight_walk_full_first_step():
    half = straight(6, 0.8, 0.22)
    full = straight(6, 0.8, 0.22, first_step=0.8)
    assert half[0].x == pytest.approx(0.4) and full[0].x == pytest.approx(0.8)
    assert [b.x - a.x for a, b in zip(full[:-2], full[1:-1], strict=True)] == pytest.approx([0.8] * 4)
    for bad in (0.0, 0.9):
        with pytest.raises(FootstepError):
            straight(6, 0.8, 0.22, first_step=bad)


def test_curved_walk_turns_by_yaw_per_step():
    st = curved(5, 0.3, 0.2)
    yaws = [s.yaw for s in st]
    assert yaws[3] == pytest.approx(0.8)
    with pytest.raises(FootstepError):
        curved(5, 0.3, 0.9)


def test_surface_rpy_inverts_the_rotation():
    from services.common.terrain import rotation_rpy

    rng = np.random.default_rng(3)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-0.4, 0.4, 3)
        n = rotation_rpy((roll, pitch, yaw))[:, 2]
        r2, p2 = surface_rpy(n, yaw)
        assert r2 == pytest.approx(roll, abs=1e-9) and p2 == pytest.approx(pitch, abs=1e-9)


@pytest.mark.parametrize(
    "name,opts,goal",
    [
        ("rough", dict(seed=1), 12.5),
        ("stairs", dict(height=0.2, run=0.4, count=5), 2.8),
        ("slope", dict(angle=0.4), 8.0),
        # treads shorter than the sole plus 5 cm at each end, up and down
        ("stairs", dict(height=0.2, run=0.3, count=4, descend=True), 4.9),
        ("stairs", dict(height=0.15, run=0.35, count=4, descend=True), 5.3),
    ],
)
def test_astar_reaches_goal_on_safe_footholds(name, opts, goal):
    terrain = make_terrain(name, **opts)
    cfg = AStarConfig()
    st = plan_footsteps(terrain, (0.075, 0.11), (0.075, -0.11), goal_x=goal, cfg=cfg)
    assert min(st[-1].x, st[-2].x) >= goal - 1e-9
    ev = FootholdEvaluator(terrain, cfg)
    prev_z = {0: 0.0, 1: 0.0}
    for s in st:
        ok, z, *_ = ev.at(round(s.x / cfg.res), round(s.y / cfg.res))
        assert ok, f"unsafe foothold {s}"
        assert s.z == pytest.approx(z)
        assert abs(s.z - terrain.height_at(s.x, s.y)) < 0.02
        assert abs(s.z - prev_z[1 - s.foot]) <= cfg.max_step_height + 1e-9
        prev_z[s.foot] = s.z
        # the whole sole plus its edge margin on one plane: no part of the foot over an edge
        half = 0.5 * FOOT_SOLE.length + cfg.edge_margin
        heel, toe = terrain.height_at(s.x - half, s.y), terrain.height_at(s.x + half, s.y)
        # (a heel or toe over a tread edge would be off by a whole rise, >= 0.1 m)
        assert abs(heel + toe - 2.0 * terrain.height_at(s.x, s.y)) < 0.03, f"sole over an edge {s}"
    # consecutive footholds stay within reach, shorter onto a steep foothold
    for a, b in zip(st, st[1:], strict=False):
        assert b.x - a.x <= ev.reach(math.hypot(b.pitch, b.roll)) + 1e-9


def test_astar_prefers_mid_tread_and_shortens_steps_on_a_steep_ramp():
    cfg = AStarConfig()
    st = plan_footsteps(make_terrain("stairs", height=0.2, run=0.4, count=5), (0.075, 0.11), (0.075, -0.11),
                        goal_x=2.8, cfg=AStarConfig(square_up=False))
    on_treads = [s for s in st if s.z > 0.1]
    assert on_treads and all(abs((s.x - 1.0) % 0.4 - 0.2) < 0.03 for s in on_treads)  # mid-tread
    ev = FootholdEvaluator(make_terrain("slope", angle=0.4), cfg)
    assert ev.reach(0.0) == cfg.reach and ev.reach(0.4) == pytest.approx(cfg.reach_steep)
    ramp = [s for s in plan_footsteps(make_terrain("slope", angle=0.4), (0.075, 0.11), (0.075, -0.11),
                                      goal_x=8.0, cfg=cfg) if abs(s.pitch) > 0.35]
    assert len(ramp) >= 10


def test_astar_refuses_unreachable_goal():
    terrain = make_terrain("stairs", height=0.2, run=0.4, count=5)  # the top landing ends in a 1 m drop
    with pytest.raises(FootstepError, match="no footstep path"):
        plan_footsteps(
            terrain, (0.075, 0.11), (0.075, -0.11), goal_x=6.0, cfg=AStarConfig(max_expansions=20000)
        )
    assert math.isfinite(terrain.height_at(2.0, 0.0))


def test_backward_mirrors_the_straight_walk():
    from services.footsteps.core import backward

    fwd, back = straight(6, 0.3, 0.22, start_x=0.1), backward(6, 0.3, 0.22, start_x=0.1)
    assert [s.foot for s in back] == [s.foot for s in fwd]
    assert [round(0.1 - s.x, 12) for s in back] == [round(s.x - 0.1, 12) for s in fwd]
    assert all(s.yaw == 0.0 for s in back)  # facing +x, walking backwards
    with pytest.raises(FootstepError):
        backward(6, -0.3)


def test_sideways_opens_and_closes_without_crossing():
    from services.footsteps.core import sideways

    st = sideways(4, 0.2, 0.22)
    assert [s.foot for s in st] == [0, 1, 0, 1]  # the leading (left) foot first
    assert [round(s.y, 12) for s in st] == [0.31, 0.09, 0.51, 0.29]
    assert len(sideways(3, 0.2, 0.22)) == 4  # ends with a close: feet side by side
    right = sideways(2, 0.2, 0.22, direction=-1)
    assert [s.foot for s in right] == [1, 0] and right[0].y == pytest.approx(-0.31)


def test_turn_in_place_turns_about_the_point_between_the_feet():
    from services.footsteps.core import turn_in_place

    st = turn_in_place(5, 0.3, 0.22, start_x=0.1)
    assert [s.foot for s in st] == [0, 1, 0, 1, 0, 1]  # the inner foot of a left turn opens first
    assert [round(s.yaw, 12) for s in st] == [0.6, 0.6, 1.2, 1.2, 1.8, 1.8]  # open, close parallel
    for s in st:
        assert math.hypot(s.x - 0.1, s.y) == pytest.approx(0.11)
    assert turn_in_place(2, -0.3)[0].foot == 1
    with pytest.raises(FootstepError, match="0.5 rad"):
        turn_in_place(4, 0.6)


def test_turn_in_place_at_0_4_rad_a_step_is_within_the_hip_yaw_range():
    """The planner's footstep check accepts the open-close turn: toe-out 0.8 rad, never toe-in."""
    from services.footsteps.core import turn_in_place
    from services.planner.config import PlannerConfig
    from services.planner.core import Footstep, FootstepPlan, validate_footsteps

    st = turn_in_place(12, 0.4, 0.22)
    assert max(abs(a.yaw - b.yaw) for a, b in zip(st, st[1:], strict=False)) == pytest.approx(0.8)
    plan = FootstepPlan(tuple(Footstep(s.foot, (s.x, s.y, 0.0), s.yaw) for s in st), 0.8, 0.15)
    feet = np.array([[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]])
    validate_footsteps(plan, 0, feet, PlannerConfig(), feet_yaw=np.zeros(2))
