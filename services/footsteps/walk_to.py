"""`make walk-to X=.. Y=.. YAW=..`: send a running stack footsteps to a goal pose, as an operator.

    python -m services.footsteps.walk_to --lcm-url URL --x 2.0 [--y 0.5] [--yaw 0.3]

Listens to the stack (SIM_TERRAIN for the terrain the sim stands on, the robot's state for where
the feet are, WALKING_PLAN for a walk in progress), plans footsteps from the feet to the goal (the
point midway between the feet and their heading): on flat ground by `omni.walk_to`, on other terrain
by the A* footstep planner (which plans along +x: the goal must lie ahead on the walk's x axis),
checks them as the planner will (`validate_footsteps`: reach, crossing, hip-yaw range, speed) and
publishes one FOOTSTEP_PLAN, starting `--lead` s of sim time after the newest state. It then reports
the planner's answer (refused: the reason, exit 1) and, unless --no-wait, waits for the walk to end
and prints where the feet stand against the goal. Exit codes: 0 walked (or planned, --no-wait),
1 refused (by this check or by the planner), 2 no stack answered / bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from services.common import lcm_util
from services.footsteps.core import FootstepError, to_lcm
from services.footsteps.omni import Pose2, StepBounds, path_frame, walk_to


def ground_height(terrain_spec: dict | None, x: float, y: float) -> float:
    """Height [m] of the sim's terrain (its SIM_TERRAIN spec; None: not heard yet, flat) at (x, y): where
    footsteps on flat ground are placed (the sole on the surface, as every scenario's footsteps are)."""
    from services.common.terrain import make_terrain

    spec = terrain_spec or {}
    return float(make_terrain(spec.get("name", "flat"), **spec.get("opts", {})).height_at(x, y))


class StackView:
    """What the tool needs of a running stack, from its LCM channels."""

    def __init__(self, lc, state_source: str):
        from atlas_lcm import footstep_plan_t, ground_truth_t, robot_state_t, service_status_t, walking_plan_t

        from services.planner.node import PinocchioStateAdapter, state_from_ground_truth

        self.lc = lc
        self.terrain_spec: dict | None = None
        self.state = None  # ComFeetState, newest
        self.plans: dict[int, object] = {}  # plan_id -> newest WalkingPlan of it
        self.latest_plan = None
        self.footstep_plans_acked = None  # PLANNER_STATUS footstep_plans counter
        self.max_plan_id = 0
        self._types = (service_status_t, walking_plan_t, footstep_plan_t)
        if state_source == "ground_truth":
            self._decode_state = lambda d: state_from_ground_truth(ground_truth_t.decode(d))
            state_channel = lcm_util.GROUND_TRUTH
        else:
            adapter = PinocchioStateAdapter()
            self._decode_state = lambda d: adapter(robot_state_t.decode(d))
            state_channel = lcm_util.STATE
        self._raw_state = None
        lc.subscribe(lcm_util.SIM_TERRAIN, self._on_terrain)
        lc.subscribe(state_channel, self._on_state)
        lc.subscribe(lcm_util.WALKING_PLAN, self._on_plan)
        lc.subscribe(lcm_util.PLANNER_STATUS, self._on_planner_status)
        lc.subscribe(lcm_util.FOOTSTEP_PLAN, self._on_footstep_plan)

    def _on_terrain(self, _c, data):
        self.terrain_spec = json.loads(self._types[0].decode(data).message)

    def _on_state(self, _c, data):
        self._raw_state = data  # decoded on demand: the states come at 1 kHz

    def _on_plan(self, _c, data):
        from services.common.walking_plan import WalkingPlan

        plan = WalkingPlan.from_lcm(self._types[1].decode(data))
        self.plans[plan.plan_id] = plan
        if plan.status == 0:
            self.latest_plan = plan
        self.max_plan_id = max(self.max_plan_id, plan.plan_id)

    def _on_planner_status(self, _c, data):
        st = self._types[0].decode(data)
        self.footstep_plans_acked = dict(zip(st.counter_name, st.counter_value, strict=False)).get(
            "footstep_plans")

    def _on_footstep_plan(self, _c, data):
        self.max_plan_id = max(self.max_plan_id, int(self._types[2].decode(data).plan_id))

    def current_state(self):
        if self._raw_state is not None:
            self.state = self._decode_state(self._raw_state)
            self._raw_state = None
        return self.state

    def spin(self, seconds: float, until=None) -> bool:
        """Handle messages for up to `seconds` of wall time, or until until() is true."""
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            if until is not None and until():
                return True
            self.lc.handle_timeout(20)
        return until is not None and until()

    def walking(self) -> bool:
        st, plan = self.current_state(), self.latest_plan
        return st is not None and plan is not None and not plan.is_finished(plan.rel_time(st.utime))


def plan_footsteps_to(goal: Pose2, state, terrain_spec: dict, bounds: StepBounds = StepBounds()) -> list:
    """Footsteps from the state's feet to `goal` on the sim's terrain (module docstring)."""
    from services.common.terrain import make_terrain
    from services.footsteps import astar

    name = terrain_spec.get("name", "flat")
    if name == "flat":
        p = np.asarray(state.p_world_foot, dtype=float).reshape(2, 3)
        z = ground_height(terrain_spec, *np.mean(p[:, :2], 0))
        return walk_to(state.p_world_foot, state.quat_world_foot, goal, bounds, ground_z=z)
    P = path_frame(state.p_world_foot, state.quat_world_foot)
    if abs(P.yaw) > 0.05 or abs(goal.yaw) > 0.05 or abs(goal.y - P.y) > 0.05:
        raise FootstepError(f"on terrain {name!r} the A* footstep planner walks along +x facing +x: the goal"
                            f" needs y = {P.y:.2f} m and yaw 0 (the feet face {P.yaw:.2f} rad)")
    if goal.x <= P.x:
        raise FootstepError(f"on terrain {name!r} the A* footstep planner walks forward: goal x {goal.x:.2f}"
                            f" m is not ahead of the feet ({P.x:.2f} m)")
    terrain = make_terrain(name, **terrain_spec.get("opts", {}))
    p = np.asarray(state.p_world_foot, dtype=float).reshape(2, 3)
    return astar.plan_footsteps(terrain, tuple(p[0, :2]), tuple(p[1, :2]), goal_x=goal.x)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.footsteps.walk_to", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lcm-url", default=None, help="the running stack's URL (the scenario prints it)")
    ap.add_argument("--x", type=float, required=True, help="goal: the point between the feet, world x [m]")
    ap.add_argument("--y", type=float, default=0.0, help="world y [m]")
    ap.add_argument("--yaw", type=float, default=0.0, help="the feet's heading at the goal [rad]")
    ap.add_argument("--state", choices=["estimated", "ground_truth"], default="estimated",
                    help="where the feet are: the estimator's ATLAS_STATE or the sim's ground truth")
    ap.add_argument("--period", type=float, default=0.8, help="step period [s]")
    ap.add_argument("--double-support", type=float, default=0.15, help="[s]")
    ap.add_argument("--lead", type=float, default=0.5, help="the walk starts this long after the newest state"
                    " [s of sim time]")
    ap.add_argument("--timeout", type=float, default=20.0, help="wall time to wait for the stack [s]")
    ap.add_argument("--no-wait", action="store_true", help="return once the planner answered")
    args = ap.parse_args(argv)
    if not all(math.isfinite(v) for v in (args.x, args.y, args.yaw, args.period, args.lead)):
        print("walk-to: the goal and timing must be finite numbers", file=sys.stderr)
        return 2
    from services.planner.config import PlannerConfig
    from services.planner.core import FootstepError as PlanError
    from services.planner.core import FootstepPlan, validate_footsteps

    url = args.lcm_url or lcm_util.DEFAULT_URL
    view = StackView(lcm_util.make_lcm(url), args.state)

    def ready() -> bool:
        return view.terrain_spec is not None and view.current_state() is not None

    if not view.spin(args.timeout, ready):
        what = "SIM_TERRAIN" if view.terrain_spec is None else f"a state ({args.state})"
        print(f"walk-to: no {what} on {url} within {args.timeout:.0f} s: is a stack running there"
              f" (make scenario NAME=operator prints its URL)?", file=sys.stderr)
        return 2
    if view.walking():
        print("walk-to: a walk is in progress; waiting for it to end", file=sys.stderr)
        view.spin(600.0, lambda: not view.walking())
    state = view.current_state()
    goal = Pose2(args.x, args.y, args.yaw)
    try:
        steps = plan_footsteps_to(goal, state, view.terrain_spec)
        if not steps:
            print("walk-to: the feet already stand at the goal")
            return 0
        plan_id = max(view.max_plan_id, int(state.utime // 1000)) + 1
        msg = to_lcm(steps, int(state.utime + args.lead * 1e6), plan_id, args.period, args.double_support)
        fplan = FootstepPlan.from_lcm(msg)
        validate_footsteps(fplan, 0, np.asarray(state.p_world_foot, dtype=float), PlannerConfig())
    except (FootstepError, PlanError, ValueError) as e:
        print(f"walk-to: refused: {e}", file=sys.stderr)
        return 1
    print(f"walk-to: {len(steps)} footsteps to ({args.x:.2f}, {args.y:.2f}, {args.yaw:.2f} rad) on"
          f" {view.terrain_spec.get('name')} terrain, plan {plan_id}, starting at t ="
          f" {msg.utime * 1e-6:.2f} s")
    acked0 = view.footstep_plans_acked or 0
    data = msg.encode()
    t_end = time.monotonic() + args.timeout
    while plan_id not in view.plans and time.monotonic() < t_end:
        if (view.footstep_plans_acked or 0) <= acked0:
            view.lc.publish(lcm_util.FOOTSTEP_PLAN, data)  # until the planner counts it
        view.spin(0.2, lambda: plan_id in view.plans)
    answer = view.plans.get(plan_id)
    if answer is None:
        print(f"walk-to: the planner did not answer plan {plan_id} within {args.timeout:.0f} s",
              file=sys.stderr)
        return 2
    if answer.status != 0:
        print(f"walk-to: the planner refused it: {answer.status_reason}", file=sys.stderr)
        return 1
    print(f"walk-to: planned (replan {answer.replan_index}, {answer.solve_ms:.1f} ms)")
    if args.no_wait:
        return 0
    view.spin(5.0 + len(steps) * args.period * 20, lambda: not view.walking())
    st = view.current_state()
    P = path_frame(st.p_world_foot, st.quat_world_foot)
    dx, dy = P.to_local(goal.x, goal.y)
    dyaw = math.atan2(math.sin(goal.yaw - P.yaw), math.cos(goal.yaw - P.yaw))
    print(f"walk-to: standing at ({P.x:.3f}, {P.y:.3f}, {P.yaw:.3f} rad): {math.hypot(dx, dy) * 100:.1f} cm"
          f" and {abs(dyaw):.3f} rad from the goal")
    return 0


if __name__ == "__main__":
    sys.exit(main())
