"""Footsteps on flat ground from where the feet are: to a goal pose (`walk_to`) or at a commanded
velocity (`at_velocity`), the operator's two ways of driving the walk (README, "Operator").

Both move a *path frame* P (x, y, heading) a bounded increment per footstep and put each footstep
half the step width to its foot's side of P, square to P's heading, the way `core.straight` places
its footholds along +x. Per footstep the increment is bounded by `StepBounds`: forward / backward
along P's heading, sideways, and the heading change (a turn of at most 0.3 rad a step keeps the two
soles within the hip yaws' 0.349 rad of toe-in). A sideways increment is only taken by the foot on
that side (the leading foot opens, the other follows), so the feet never cross. The walk ends with
a footstep that places the other foot beside the last one (both feet on the final P).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.common.walking_plan import mean_yaw, yaw_of_quat
from services.footsteps.core import Footstep, FootstepError


@dataclass(frozen=True)
class StepBounds:
    """Largest change of the path frame per footstep (the walks README's scenarios show walking)."""

    forward_m: float = 0.40
    backward_m: float = 0.20
    sideways_m: float = 0.10
    turn_rad: float = 0.30
    forward_turning_m: float = 0.30  # forward bound while the heading turns by more than 0.1 rad
    step_width_m: float = 0.22  # sole centres apart, across the path frame
    max_footsteps: int = 60


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass(frozen=True)
class Pose2:
    x: float
    y: float
    yaw: float

    def to_local(self, x: float, y: float) -> tuple[float, float]:
        """World point (x, y) in this frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = x - self.x, y - self.y
        return c * dx + s * dy, -s * dx + c * dy

    def moved(self, fwd: float, left: float, dyaw: float) -> Pose2:
        """This frame moved by (fwd, left) along its own axes, then turned by dyaw."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2(self.x + c * fwd - s * left, self.y + s * fwd + c * left, _wrap(self.yaw + dyaw))


def path_frame(p_world_foot, quat_world_foot) -> Pose2:
    """The path frame of a stance: midway between the sole centres, heading the soles' mean yaw."""
    p = np.asarray(p_world_foot, dtype=float).reshape(2, 3)
    q = np.asarray(quat_world_foot, dtype=float).reshape(2, 4)
    return Pose2(float(0.5 * (p[0, 0] + p[1, 0])), float(0.5 * (p[0, 1] + p[1, 1])),
                 mean_yaw(yaw_of_quat(q[0]), yaw_of_quat(q[1])))


def foothold(P: Pose2, foot: int, width: float, z: float = 0.0) -> Footstep:
    """Footstep of `foot` (0 left, 1 right) half `width` to its side of P, square to P's heading."""
    side = 0.5 * width if foot == 0 else -0.5 * width
    q = P.moved(0.0, side, 0.0)
    return Footstep(foot, q.x, q.y, z, P.yaw)


def _increment(foot: int, fwd: float, left: float, dyaw: float, b: StepBounds) -> tuple[float, float, float]:
    """(fwd, left, dyaw) bounded for one footstep of `foot`: the sideways part only toward its own
    side, the forward bound lower while turning."""
    dyaw = min(b.turn_rad, max(-b.turn_rad, dyaw))
    top = b.forward_turning_m if abs(dyaw) > 0.1 else b.forward_m
    fwd = min(top, max(-b.backward_m, fwd))
    own_side = left > 0 if foot == 0 else left < 0
    left = min(b.sideways_m, max(-b.sideways_m, left)) if own_side else 0.0
    return fwd, left, dyaw


def _wish(P: Pose2, goal: Pose2) -> tuple[float, float, float]:
    """The unbounded (fwd, left, dyaw) from P toward `goal`: farther than 1 m, face the goal and walk
    to it (no forward motion while the heading is off by more than 0.5 rad), except a goal less
    than 2 m straight behind, which is walked to backwards; nearer, move straight onto it and turn
    to its heading."""
    fx, fy = P.to_local(goal.x, goal.y)
    dist = math.hypot(fx, fy)
    bearing = math.atan2(fy, fx)
    if dist > 1.0 and not (dist < 2.0 and abs(bearing) > math.pi - 0.5):
        return (fx if abs(bearing) < 0.5 else 0.0), 0.0, bearing
    if dist > 1.0:  # behind: backwards, facing away from it
        return fx, fy, _wrap(bearing - math.pi)
    return fx, fy, _wrap(goal.yaw - P.yaw)


def walk_to(p_world_foot, quat_world_foot, goal: Pose2, bounds: StepBounds = StepBounds(),
            tolerance_m: float = 0.01, tolerance_rad: float = 0.01, ground_z: float | None = None
            ) -> list[Footstep]:
    """Footsteps from the stance (sole centres (2, 3), quaternions x y z w (2, 4)) to stand with the
    path frame at `goal` (the point midway between the feet and their heading), every footstep
    within `bounds` (`_wish` says the route), ending with the feet side by side, at height ground_z
    (the flat ground's [m]; None: the mean of the soles'). No footsteps when the stance is already
    there; FootstepError when max_footsteps do not reach it."""
    P = path_frame(p_world_foot, quat_world_foot)
    z = float(np.mean(np.asarray(p_world_foot, dtype=float).reshape(2, 3)[:, 2])) if ground_z is None \
        else float(ground_z)
    b = bounds
    steps: list[Footstep] = []

    def arrived(P: Pose2) -> bool:
        fx, fy = P.to_local(goal.x, goal.y)
        return math.hypot(fx, fy) <= tolerance_m and abs(_wrap(goal.yaw - P.yaw)) <= tolerance_rad

    if arrived(P):
        return steps
    f, l_, d = _wish(P, goal)
    # the first foot: the one on the side the walk first moves (or turns) to
    foot = (0 if l_ > 0 else 1) if abs(l_) > tolerance_m else (0 if d > tolerance_rad else 1)
    while not arrived(P):
        if len(steps) >= b.max_footsteps:
            raise FootstepError(f"walk_to: the goal ({goal.x:.2f}, {goal.y:.2f}, {goal.yaw:.2f} rad) is"
                                f" not reached in {b.max_footsteps} footsteps")
        P = P.moved(*_increment(foot, *_wish(P, goal), b))
        steps.append(foothold(P, foot, b.step_width_m, z))
        foot = 1 - foot
    steps.append(foothold(P, foot, b.step_width_m, z))  # the other foot beside the last
    return steps


def at_velocity(P: Pose2, first_foot: int, v_forward: float, v_left: float, yaw_rate: float,
                period_s: float, n_steps: int, bounds: StepBounds = StepBounds(), z: float = 0.0
                ) -> list[Footstep]:
    """`n_steps` footsteps from path frame P, starting with `first_foot`, at the commanded velocity:
    per footstep the increment (v_forward, v_left, yaw_rate) x period_s, within `bounds` (so a
    command beyond them walks at their speed)."""
    steps = []
    foot = first_foot
    for _ in range(n_steps):
        f, l_, d = _increment(foot, v_forward * period_s, v_left * period_s, yaw_rate * period_s, bounds)
        P = P.moved(f, l_, d)
        steps.append(foothold(P, foot, bounds.step_width_m, z))
        foot = 1 - foot
    return steps
