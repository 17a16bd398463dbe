"""The gait rules (services/planner/gait.py): which gait the footholds of a plan give, and what the
planner then plans with."""

import dataclasses

import pytest

from services.common.overrides import merge
from services.common.pin_model import nominal_sole_xy
from services.common.terrain import make_terrain
from services.footsteps import astar
from services.footsteps.core import straight
from services.planner import gait
from services.planner.config import PlannerConfig
from services.planner.core import Footstep, FootstepPlan, gait_config, prepared_for_validation


def _fplan(steps, double_support=0.0, heel_toe=False) -> FootstepPlan:
    return FootstepPlan(tuple(Footstep(s.foot, (s.x, s.y, s.z), s.yaw, s.pitch, s.roll) for s in steps),
                        0.8, double_support, 0.0, heel_toe, plan_id=1)


def _straight(length, n=8):
    left, _ = nominal_sole_xy()
    return straight(n, length, 0.22, start_x=left[0])


def _astar(name, goal, **opts):
    left, right = nominal_sole_xy()
    return astar.plan_footsteps(make_terrain(name, **opts), left, right, goal_x=goal,
                                cfg=astar.AStarConfig(square_up=name != "stairs"))


RULES = gait.GaitRules()


def test_level_short_footsteps_keep_the_planners_own_settings():
    fp = gait.apply(_fplan(_straight(0.45)), RULES)
    assert fp.gait.classes == () and fp.gait.planner == () and fp.gait.name == "level"
    assert fp.double_support_s == RULES.double_support_s and not fp.heel_toe
    base = PlannerConfig()
    assert gait_config(base, fp) is base


def test_long_strides_get_heel_strike_toe_off_and_the_com_height_arc():
    fp = gait.apply(_fplan(_straight(0.8)), RULES)
    ls = RULES.long_stride
    assert fp.gait.classes == ("long_stride",) and fp.heel_toe
    assert fp.double_support_s == ls.double_support_s
    cfg = gait_config(PlannerConfig(), fp)
    assert cfg.com_height_m == ls.com_height_m
    assert cfg.com_height_double_support_m == ls.double_support_height(0.8)
    assert cfg.horizon_steps == ls.horizon_steps and cfg.heel_toe_cop_reference
    assert cfg.final_double_support_s == ls.final_double_support_s
    # the threshold: a stride just short of it is level
    short = gait.apply(_fplan(_straight(ls.min_advance_m - 0.01)), RULES)
    assert short.gait.classes == ()


def test_the_double_support_height_follows_the_longest_stride():
    ls = RULES.long_stride
    h = {L: gait_config(PlannerConfig(), gait.apply(_fplan(_straight(L)), RULES)).com_height_double_support_m
         for L in (0.5, 0.6, 0.7, 0.75, 0.8)}
    # the plan's longest stride decides (these walks start with half a stride); linear in between
    assert (h[0.5], h[0.7], h[0.8]) == pytest.approx((0.78, 0.74, 0.70))
    assert h[0.6] == pytest.approx(0.76) and h[0.75] == pytest.approx(0.72)
    assert ls.double_support_height(0.9) == pytest.approx(0.70) and ls.double_support_height(0.4) == 0.78
    fixed = dataclasses.replace(RULES, long_stride=dataclasses.replace(ls, com_height_double_support_m=0.74))
    cfg = gait_config(PlannerConfig(), gait.apply(_fplan(_straight(0.8)), fixed))
    assert cfg.com_height_double_support_m == 0.74


def test_stairs_ramp_and_rough_ground_are_told_apart():
    stairs = gait.classify(_fplan(_astar("stairs", 2.8, height=0.2, run=0.4, count=5)).steps, RULES)
    assert stairs.classes == ("stairs",) and stairs.double_support_s == RULES.stairs.double_support_s
    assert dict(stairs.planner)["swing_clearance_m"] == RULES.stairs.swing_clearance_m
    ramp = gait.classify(_fplan(_astar("slope", 9.5, angle=0.4)).steps, RULES)
    assert ramp.classes == ("ramp",) and dict(ramp.planner)["swing_height_profile"] == "chord"
    assert ramp.double_support_s == RULES.double_support_s
    rough = gait.classify(_fplan(_astar("rough", 4.0, seed=1)).steps, RULES)
    assert rough.classes == ("uneven",)
    assert dict(rough.planner)["swing_clearance_m"] == RULES.uneven.swing_clearance_m
    assert "0.2" in stairs.describe() and ramp.reasons and rough.reasons


def test_the_messages_own_timing_and_heel_strike_are_kept():
    fp = gait.apply(_fplan(_straight(0.45), double_support=0.2, heel_toe=True), RULES)
    assert fp.double_support_s == 0.2 and fp.heel_toe
    assert gait.apply(fp, RULES) is fp  # prepared once


def test_disabled_rules_plan_with_the_configuration_as_given():
    off = dataclasses.replace(RULES, enabled=False)
    fp = gait.apply(_fplan(_straight(0.8)), off)
    assert fp.gait.planner == () and not fp.heel_toe and fp.double_support_s == off.double_support_s
    base = PlannerConfig(gait=off)
    assert gait_config(base, fp) is base


def test_the_rules_are_configured_like_any_planner_setting():
    cfg = merge(PlannerConfig(), {"gait": {"long_stride": {"com_height_m": 0.8, "min_advance_m": 0.6}}})
    fp, planned = prepared_for_validation(_fplan(_straight(0.8)), cfg)
    assert fp.gait.classes == ("long_stride",) and planned.com_height_m == 0.8
    assert prepared_for_validation(_fplan(_straight(0.55)), cfg)[0].gait.classes == ()


@pytest.mark.parametrize("name", ["flat", "long_steps", "fast", "turn", "slope", "stairs", "rough", "push"])
def test_every_walking_scenario_sends_footsteps_only(name):
    """Issue 16: a scenario carries the task; the gait comes from the rules."""
    from services.scenario.scenarios import SCENARIOS

    builder = SCENARIOS[name]
    d = builder.__closure__ and next((c.cell_contents for c in builder.__closure__
                                      if type(c.cell_contents).__name__ == "WalkDefaults"), None)
    assert d is not None
    fields = set(vars(d))
    assert not fields & {"planner", "controller", "estimator", "double_support", "heel_toe"}


def test_two_feet_on_one_tilted_block_are_no_ramp():
    """A rough field's 0.5 m block can hold both feet with one tilt; a ramp is one incline over at
    least ramp.min_run_m of footholds."""
    def fs(foot, x, pitch):
        return Footstep(foot, (x, 0.1 if foot == 0 else -0.1, 0.0), 0.0, pitch, 0.0)

    block = [fs(1, 0.3, 0.0), fs(0, 0.6, 0.07), fs(1, 0.6, 0.07), fs(0, 0.9, 0.0)]
    assert "ramp" not in gait.classify(block, RULES).classes
    incline = [fs(i % 2, 0.3 * (i + 1), 0.07) for i in range(4)]  # 0.9 m of one 0.07 rad plane
    assert gait.classify(incline, RULES).classes == ("ramp",)
