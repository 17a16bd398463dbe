"""What the QP tracks at one tick, from a WalkingPlan (walking) or a BalanceTarget (no planner).

Both are turned into a `TickReference`: the scheduled support, the desired COM acceleration, the
upper-torso orientation, the swing-foot spline sample, desired CoPs, weight distribution, and the
heel-strike / toe-off cues (paper II-E, IV-B, IV-C).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from services.common.status import MODE_BALANCE
from services.controller.tasks import linear_pd


@dataclass
class SwingSample:
    """A swing-foot reference at one instant (sole frame), world frame."""

    p: np.ndarray  # [m]
    v: np.ndarray  # [m/s]
    a: np.ndarray  # [m/s^2]
    R: np.ndarray  # (3, 3)
    w: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [rad/s]
    wd: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [rad/s^2]


@dataclass
class TickReference:
    mode: int  # MODE_BALANCE or MODE_WALK (controller_status_t.mode)
    support: tuple[bool, bool]  # scheduled contact of (left, right)
    comdd: np.ndarray  # desired COM acceleration [m/s^2] (world)
    p_com: np.ndarray  # desired COM position [m] (for status / logging)
    R_torso: np.ndarray  # desired upper-torso orientation (world)
    swing: list[SwingSample | None]  # per foot, None if the foot is not scheduled to swing
    swing_progress: np.ndarray  # (2,) share of the swing elapsed [0, 1] (0 if not swinging)
    cop: np.ndarray  # (2, 2) desired CoP of each foot in its sole frame [m]
    weight_left: float | None  # desired Fz_l / (Fz_l + Fz_r) in double support, None = free
    heel_strike: tuple[bool, bool] = (False, False)  # foot will land / has landed on its heel
    toe_off: tuple[bool, bool] = (False, False)  # foot pushes off its toe now
    liftoff_in_s: np.ndarray = field(default_factory=lambda: np.full(2, np.inf))  # time to lift-off [s]
    replan_index: int = -1
    w_torso: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wd_torso: np.ndarray = field(default_factory=lambda: np.zeros(3))


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def mean_yaw(R_a: np.ndarray, R_b: np.ndarray) -> float:
    ya, yb = yaw_of(R_a), yaw_of(R_b)
    return math.atan2(math.sin(ya) + math.sin(yb), math.cos(ya) + math.cos(yb))


def weight_share(p_com: np.ndarray, p_left: np.ndarray, p_right: np.ndarray) -> float:
    """Left-foot share of the weight from the COM's projection on the line between the soles
    (on Python floats: it runs every double-support tick)."""
    (lx, ly, _), (rx, ry, _), (cx, cy, _) = p_left.tolist(), p_right.tolist(), p_com.tolist()
    dx, dy = rx - lx, ry - ly
    n2 = dx * dx + dy * dy
    if n2 < 1e-9:
        return 0.5
    s = ((cx - lx) * dx + (cy - ly) * dy) / n2
    return min(max(1.0 - s, 0.0), 1.0)


def _smooth(x: float) -> float:
    """Quintic smoothstep on [0, 1] with zero velocity and acceleration at both ends: the curve of
    walking_plan.min_jerk, in Horner form (it rounds differently, so the balance references keep it)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def _smooth_d(x: float) -> tuple[float, float, float]:
    """smoothstep value, first and second derivative w.r.t. x."""
    if x <= 0.0 or x >= 1.0:
        return (0.0 if x <= 0.0 else 1.0), 0.0, 0.0
    return _smooth(x), 30.0 * x * x * (1.0 - x) ** 2, 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)


@dataclass(frozen=True)
class BalanceTarget:
    """Balance without a planner: a COM reference (position, velocity, acceleration) over the feet.

    Stand (defaults), a lateral / vertical sine sway about the start COM, or a weight shift onto one
    foot followed by lifting the other foot by lift_height_m; with a finite hold_s the foot is then
    lowered (its swing progress runs 0 -> 1, so the contact logic sees an ordinary touchdown) and the
    weight shifted back. Times are relative to the first tick the target is used at.
    """

    com_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # target COM - start COM [m]
    sway_lateral_m: float = 0.0  # amplitude of the lateral (world y) sine [m]
    sway_vertical_m: float = 0.0  # amplitude of the vertical sine [m]
    sway_hz: float = 0.25  # [Hz]
    one_foot: int = -1  # -1 stand on both; 0 / 1: shift onto this foot and lift the other
    lift_height_m: float = 0.05  # [m]
    shift_s: float = 2.0  # weight-shift duration [s]
    lift_s: float = 1.0  # lift duration [s] (and lowering duration)
    hold_s: float = math.inf  # time the foot stays up before it is put down again [s]
    ramp_s: float = 1.0  # sway amplitude ramps in over this [s]
    stance_inset_m: float = 0.02  # COM target for one-foot stance: inboard of the sole centre by this [m]
    torso_pitch: float = 0.0  # desired upper-torso pitch [rad]


class BalanceReference:
    """A BalanceTarget bound to the robot's pose at its first tick."""

    def __init__(self, target: BalanceTarget, t0: float, p_com: np.ndarray, p_feet: np.ndarray,
                 R_feet: np.ndarray):
        self.target = target
        self.t0 = t0
        self.com0 = p_com.copy() + np.asarray(target.com_offset_m)
        self.p_feet0 = p_feet.copy()
        self.R_feet0 = R_feet.copy()
        yaw = mean_yaw(R_feet[0], R_feet[1])
        self.R_torso = yaw_rotation(yaw) @ pin.utils.rpyToMatrix(0.0, target.torso_pitch, 0.0)
        if target.one_foot in (0, 1):
            st = target.one_foot
            p = p_feet[st].copy()
            inward = p_feet[1 - st][:2] - p[:2]
            nrm = np.linalg.norm(inward)
            if nrm > 1e-6:
                p[:2] += target.stance_inset_m * inward / nrm
            self.com_stance = np.array([p[0], p[1], self.com0[2]])
        # End of lowering the lifted foot (inf if it stays up).
        self._t_lower = target.shift_s + target.lift_s + target.hold_s
        self._t_down = self._t_lower + target.lift_s

    def com_reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p*, v*, a*) of the COM at time t [m, m/s, m/s^2]."""
        tg = self.target
        s = t - self.t0
        p = self.com0.copy()
        v = np.zeros(3)
        a = np.zeros(3)
        if tg.one_foot in (0, 1):
            back = s - self._t_down
            if back > 0.0:  # shift back to the start COM after the foot is down again
                x, dx, ddx = _smooth_d(back / tg.shift_s)
                x, dx, ddx = 1.0 - x, -dx, -ddx
            else:
                x, dx, ddx = _smooth_d(s / tg.shift_s)
            d = self.com_stance - self.com0
            p += x * d
            v += dx / tg.shift_s * d
            a += ddx / tg.shift_s**2 * d
        om = 2.0 * math.pi * tg.sway_hz
        if tg.ramp_s > 0:
            r, dr, ddr = _smooth_d(s / tg.ramp_s)
            dr, ddr = dr / tg.ramp_s, ddr / tg.ramp_s**2
        else:
            r, dr, ddr = 1.0, 0.0, 0.0
        sn, cs = math.sin(om * s), math.cos(om * s)
        for axis, amp in ((1, tg.sway_lateral_m), (2, tg.sway_vertical_m)):
            if amp != 0.0:  # p = r(s) A sin(om s) and its exact derivatives
                p[axis] += r * amp * sn
                v[axis] += amp * (dr * sn + r * om * cs)
                a[axis] += amp * (ddr * sn + 2.0 * dr * om * cs - r * om * om * sn)
        return p, v, a

    def evaluate(self, t: float, p_com: np.ndarray, v_com: np.ndarray, p_feet: np.ndarray,
                 gains) -> TickReference:
        tg = self.target
        pc, vc, ac = self.com_reference(t)
        comdd = linear_pd(p_com, v_com, pc, vc, ac, gains.kp_com, gains.kd_com)
        s = t - self.t0
        support = [True, True]
        swing: list[SwingSample | None] = [None, None]
        progress = np.zeros(2)
        liftoff = np.full(2, np.inf)
        weight = weight_share(pc, p_feet[0], p_feet[1])
        if tg.one_foot in (0, 1):
            sw = 1 - tg.one_foot
            liftoff[sw] = tg.shift_s - s if s < tg.shift_s else np.inf
            if s >= tg.shift_s:
                if s < self._t_lower:
                    x, dx, ddx = _smooth_d((s - tg.shift_s) / tg.lift_s)
                else:  # lowering: progress 0 -> 1 towards touchdown
                    x, dx, ddx = _smooth_d((s - self._t_lower) / tg.lift_s)
                    x, dx, ddx = 1.0 - x, -dx, -ddx
                    progress[sw] = min(1.0, (s - self._t_lower) / tg.lift_s)
                h = tg.lift_height_m
                p = self.p_feet0[sw] + np.array([0.0, 0.0, h * x])
                v = np.array([0.0, 0.0, h * dx / tg.lift_s])
                a = np.array([0.0, 0.0, h * ddx / tg.lift_s**2])
                swing[sw] = SwingSample(p, v, a, self.R_feet0[sw])
                if s < self._t_down:
                    support[sw] = False
                    weight = None  # single support
        return TickReference(mode=MODE_BALANCE, support=(support[0], support[1]), comdd=comdd, p_com=pc,
                             R_torso=self.R_torso, swing=swing, swing_progress=progress,
                             cop=np.zeros((2, 2)), weight_left=weight, liftoff_in_s=liftoff)
