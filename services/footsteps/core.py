"""Footstep generators and the foothold model shared by them.

Feet: 0 = left, 1 = right. A foothold is the sole centre in the world frame at touchdown, with
yaw from the path and roll/pitch from the terrain surface under the sole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class FootstepError(ValueError):
    """A footstep request that cannot be met (unreachable goal, bad option)."""


@dataclass(frozen=True)
class Footstep:
    foot: int  # 0 left, 1 right
    x: float  # sole centre, world [m]
    y: float
    z: float
    yaw: float = 0.0  # [rad]
    pitch: float = 0.0  # terrain pitch under the sole, foot frame [rad]
    roll: float = 0.0  # [rad]

    @property
    def p(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])


def surface_rpy(normal, yaw: float) -> tuple[float, float]:
    """(roll, pitch) [rad] of a sole with the given yaw lying on a plane with upward unit normal.

    With R = Rz(yaw) Ry(pitch) Rx(roll), the sole's z axis R e_z equals the normal:
    in the yawed frame n' = Rz(-yaw) n = (cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch)).
    """
    n = np.asarray(normal, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    nx, ny, nz = c * n[0] + s * n[1], -s * n[0] + c * n[1], n[2]
    roll = math.asin(max(-1.0, min(1.0, -ny)))
    pitch = math.atan2(nx, nz)
    return roll, pitch


def on_terrain(foot: int, x: float, y: float, yaw: float, terrain=None) -> Footstep:
    """A foothold at (x, y) with its height and tilt from the terrain (flat z = 0 without one)."""
    if terrain is None:
        return Footstep(foot, x, y, 0.0, yaw)
    z = float(terrain.height_at(x, y))
    if not math.isfinite(z):
        raise FootstepError(f"no ground under the foothold at ({x:.2f}, {y:.2f})")
    roll, pitch = surface_rpy(terrain.normal_at(x, y), yaw)
    return Footstep(foot, x, y, z, yaw, pitch, roll)


def straight(
    n_steps: int,
    step_length: float,
    step_width: float = 0.22,
    start_x: float = 0.0,
    first_foot: int = 1,
    terrain=None,
    final_advance: float = 0.0,
    first_step: float | None = None,
) -> list[Footstep]:
    """A straight walk along +x from feet side by side at `start_x` (sole centres, y = +-w/2):
    a first step of `first_step` (default half the step length), full steps, and a last step that
    brings the feet side by side, or with `final_advance` > 0 that far ahead of the leading foot (a
    capture step to stop a fast walk). `n_steps` counts every footstep, the last one included."""
    if n_steps < 1:
        raise FootstepError("need at least one step")
    if step_length <= 0 or step_width <= 0:
        raise FootstepError(f"step length {step_length} and width {step_width} must be > 0")
    first = 0.5 * step_length if first_step is None else first_step
    if not 0.0 < first <= step_length:
        raise FootstepError(f"first step {first} must be in (0, step length {step_length}]")
    if not 0.0 <= final_advance <= step_length:
        raise FootstepError(f"final advance {final_advance} must be in [0, step length {step_length}]")
    steps = []
    foot = first_foot
    x_front = start_x
    for k in range(n_steps):
        last = k == n_steps - 1 and n_steps > 1
        if last:
            x = x_front + final_advance  # square up beside (or final_advance ahead of) the leading foot
        else:
            x = x_front + (first if k == 0 else step_length)
        y = 0.5 * step_width if foot == 0 else -0.5 * step_width
        steps.append(on_terrain(foot, x, y, 0.0, terrain))
        x_front = max(x_front, x)
        foot = 1 - foot
    return steps


def curved(
    n_steps: int,
    step_length: float,
    yaw_per_step: float,
    step_width: float = 0.22,
    start_x: float = 0.0,
    first_foot: int = 1,
) -> list[Footstep]:
    """A walk along an arc: the path midline advances `step_length` per step while its heading
    turns by `yaw_per_step` [rad]; each foot sits `step_width`/2 to its side, yawed with the path."""
    if abs(yaw_per_step) > 0.5:
        raise FootstepError(f"yaw change {yaw_per_step} rad per step is beyond the 0.5 rad this walk allows")
    steps = []
    foot = first_foot
    mx, my, heading = start_x, 0.0, 0.0
    for k in range(n_steps):
        last = k == n_steps - 1 and n_steps > 1
        if not last:
            d = 0.5 * step_length if k == 0 else step_length
            heading += yaw_per_step
            mx += d * math.cos(heading)
            my += d * math.sin(heading)
        side = 1.0 if foot == 0 else -1.0
        x = mx - side * 0.5 * step_width * math.sin(heading)
        y = my + side * 0.5 * step_width * math.cos(heading)
        steps.append(Footstep(foot, x, y, 0.0, heading))
        foot = 1 - foot
    return steps


def backward(n_steps: int, step_length: float, step_width: float = 0.22, start_x: float = 0.0,
             first_foot: int = 1) -> list[Footstep]:
    """A straight walk backwards along -x, facing +x: the mirror of `straight` (a first step of half
    the step length, full steps, and a last step that squares the feet up)."""
    if step_length <= 0:
        raise FootstepError(f"step length {step_length} must be > 0 (the walk goes backwards)")
    fwd = straight(n_steps, step_length, step_width, start_x=0.0, first_foot=first_foot)
    return [Footstep(s.foot, start_x - s.x, s.y, s.z, s.yaw) for s in fwd]


def sideways(n_steps: int, step: float, step_width: float = 0.22, start_x: float = 0.0,
             direction: int = 1) -> list[Footstep]:
    """Side steps, facing +x: the leading foot (left for direction +1, to +y; right for -1) steps
    `step` [m] out, widening the stance to step_width + step, and the other foot follows it `step`
    back to step_width; the feet alternate and never cross. An odd last footstep is a close, so the
    walk ends with the feet side by side (n_steps rounds up to even)."""
    if n_steps < 1:
        raise FootstepError("need at least one step")
    if step <= 0 or step_width <= 0:
        raise FootstepError(f"side step {step} and width {step_width} must be > 0")
    if direction not in (1, -1):
        raise FootstepError(f"direction {direction} must be +1 (left) or -1 (right)")
    lead = 0 if direction > 0 else 1
    y = {0: 0.5 * step_width, 1: -0.5 * step_width}
    steps = []
    for k in range(n_steps + (n_steps % 2)):
        foot = lead if k % 2 == 0 else 1 - lead
        y[foot] += direction * step
        steps.append(Footstep(foot, start_x, y[foot], 0.0, 0.0))
    return steps


def turn_in_place(n_steps: int, yaw_per_step: float, step_width: float = 0.22, start_x: float = 0.0,
                  first_foot: int | None = None) -> list[Footstep]:
    """Turning on the spot about the point between the feet, open then close: the inner foot of the
    turn (left for a left turn) opens 2 `yaw_per_step` [rad], toes out, and the outer foot closes
    parallel to it, so the heading (the feet's mean yaw) turns `yaw_per_step` a footstep and the
    feet never toe in (Atlas's hip yaws reach 0.35 rad toed in together, 1.57 rad toed out). Each
    footstep lands `step_width`/2 to its side of the turn's centre, square to its own yaw. The walk
    ends with the feet parallel (n_steps rounds up to even)."""
    if n_steps < 1:
        raise FootstepError("need at least one step")
    if yaw_per_step == 0:
        raise FootstepError("turning in place needs a non-zero yaw per step")
    if abs(yaw_per_step) > 0.5:
        raise FootstepError(f"yaw change {yaw_per_step} rad per step is beyond the 0.5 rad this walk allows")
    inner = first_foot if first_foot is not None else (0 if yaw_per_step > 0 else 1)
    steps = []
    yaw = 0.0
    for k in range(n_steps + (n_steps % 2)):
        foot = inner if k % 2 == 0 else 1 - inner
        if k % 2 == 0:
            yaw += 2.0 * yaw_per_step  # open; the close that follows lands at the same yaw
        side = 1.0 if foot == 0 else -1.0
        x = start_x - side * 0.5 * step_width * math.sin(yaw)
        y = side * 0.5 * step_width * math.cos(yaw)
        steps.append(Footstep(foot, x, y, 0.0, yaw))
    return steps


def to_lcm(steps: list[Footstep], utime: int, plan_id: int, period_s: float, double_support_s: float,
           torso_pitch: float = 0.0, heel_toe: bool = False):  # fmt: skip
    from atlas_lcm import footstep_plan_t, footstep_t

    msg = footstep_plan_t()
    msg.utime = int(utime)
    msg.plan_id = int(plan_id)
    msg.step_period_s = float(period_s)
    msg.double_support_s = float(double_support_s)
    msg.torso_pitch = float(torso_pitch)
    msg.heel_toe = bool(heel_toe)
    msg.num_steps = len(steps)
    out = []
    for s in steps:
        f = footstep_t()
        f.foot = int(s.foot)
        f.p_world_sole = [float(s.x), float(s.y), float(s.z)]
        f.yaw, f.pitch, f.roll = float(s.yaw), float(s.pitch), float(s.roll)
        out.append(f)
    msg.steps = out
    return msg
