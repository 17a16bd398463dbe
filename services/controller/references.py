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

from services.common.constants import GRAVITY_MPS2
from services.common.status import MODE_BALANCE
from services.common.support import convex_hull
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


def _rest_basis(x: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The initial-velocity and initial-acceleration terms of a minimum-jerk stop, with their first two
    derivatives: H(x) = x - 6x^3 + 8x^4 - 3x^5 (H'(0) = 1) and G(x) = x^2/2 - 3x^3/2 + 3x^4/2 - x^5/2
    (G''(0) = 1); every other value and derivative at 0 and 1 is zero (quintic Hermite basis)."""
    if x >= 1.0:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    x = max(x, 0.0)
    x2 = x * x
    h = (x - 6.0 * x2 * x + 8.0 * x2 * x2 - 3.0 * x2 * x2 * x,
         1.0 - 18.0 * x2 + 32.0 * x2 * x - 15.0 * x2 * x2, -36.0 * x + 96.0 * x2 - 60.0 * x2 * x)
    g = (0.5 * x2 - 1.5 * x2 * x + 1.5 * x2 * x2 - 0.5 * x2 * x2 * x,
         x - 4.5 * x2 + 6.0 * x2 * x - 2.5 * x2 * x2, 1.0 - 9.0 * x + 18.0 * x2 - 10.0 * x2 * x)
    return h, g


@dataclass(frozen=True)
class ComRest:
    """The COM brought from (p0, v0, a0) at t0 to rest at p1 in duration_s: the minimum-jerk quintic
    p(s) = p0 + (p1 - p0) S(s/T) + v0 T H(s/T) + a0 T^2 G(s/T), S the smoothstep (_rest_basis)."""

    t0_s: float  # absolute time of p0, v0, a0 [s]
    p0: tuple[float, float, float]  # [m]
    v0: tuple[float, float, float]  # [m/s]
    a0: tuple[float, float, float]  # [m/s^2]
    p1: tuple[float, float, float]  # [m]
    duration_s: float  # [s]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a) at absolute time t [m, m/s, m/s^2]; p1 at rest from t0 + T on."""
        T = self.duration_s
        x = (t - self.t0_s) / T
        s, ds, dds = _smooth_d(x)
        (h, dh, ddh), (g, dg, ddg) = _rest_basis(x)
        p0, v0, a0 = np.asarray(self.p0), np.asarray(self.v0), np.asarray(self.a0)
        d = np.subtract(self.p1, self.p0)
        return (p0 + s * d + T * h * v0 + T * T * g * a0, ds / T * d + dh * v0 + T * dg * a0,
                dds / (T * T) * d + ddh / T * v0 + ddg * a0)


def support_polygon(p_feet: np.ndarray, R_feet: np.ndarray, sole_length: float,
                    sole_width: float) -> np.ndarray:
    """(k, 2) counter-clockwise convex hull of the two soles' corners, projected on the ground."""
    half_l, half_w = 0.5 * sole_length, 0.5 * sole_width
    corners = [np.array([sx * half_l, sy * half_w, 0.0]) for sx in (-1, 1) for sy in (-1, 1)]
    return convex_hull([p_feet[f] + R_feet[f] @ k for f in range(2) for k in corners])


def polygon_margin(poly: np.ndarray, pt) -> float:
    """Signed distance [m] from a point to the edges of a counter-clockwise convex polygon: > 0 inside."""
    d = math.inf
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        d = min(d, (e[0] * (pt[1] - a[1]) - e[1] * (pt[0] - a[0])) / math.hypot(e[0], e[1]))
    return d


STAND_DURATIONS_S = (1.0, 1.25, 1.5)  # candidate durations of the stop [s]
STAND_REST_SHARES = (1.0, 0.75, 0.5, 0.25, 0.0)  # rest point: this share of the way capture point -> midpoint
STAND_COP_MARGIN_M = 0.01  # the stop's CoP path stays this far inside the support polygon [m]


def standing_target(t: float, p_com: np.ndarray, v_com: np.ndarray, p_feet: np.ndarray, R_feet: np.ndarray,
                    sole_length: float, sole_width: float, torso_pitch: float = 0.0,
                    durations=STAND_DURATIONS_S) -> tuple[BalanceTarget | None, str]:
    """A standing BalanceTarget that brings the COM from its state at t to rest over the support
    polygon at its current height (ComRest), or None and the reason it is refused.

    LIPM (omega = sqrt(g / (z - pz)), pz the feet's mean height): the capture point xi = x + v / omega
    must lie in the support polygon of both soles, else no CoP in it stops the COM: refused. The stop
    starts with the CoP at xi (a0 = -omega v, the LIPM deceleration that ends at rest over xi) and ends
    at rest over the feet's midpoint, or, when that CoP path leaves the polygon, over the nearest point
    on the way from xi to it that keeps it inside (STAND_REST_SHARES); the CoP is that of the paper's
    point mass (Section II), p = x - (z - pz) a_xy / (a_z + g), checked every 10 ms, and of the
    candidate durations the one with the largest margin is taken."""
    poly = support_polygon(p_feet, R_feet, sole_length, sole_width)
    pz = 0.5 * float(p_feet[0][2] + p_feet[1][2])
    height = float(p_com[2]) - pz
    if height <= 0.1:
        return None, f"COM {height:.3f} m above the feet"
    omega = math.sqrt(GRAVITY_MPS2 / height)
    xi = p_com[:2] + v_com[:2] / omega
    m = polygon_margin(poly, xi)
    if m < 0.0:
        return None, (f"capture point ({xi[0]:.3f}, {xi[1]:.3f}) m is {-m:.3f} m outside the support "
                      "polygon")
    mid = 0.5 * (p_feet[0][:2] + p_feet[1][:2])
    a0 = (float(-omega * v_com[0]), float(-omega * v_com[1]), 0.0)
    best_margin = -math.inf
    for share in STAND_REST_SHARES:
        rest_xy = xi + share * (mid - xi)
        p1 = (float(rest_xy[0]), float(rest_xy[1]), float(p_com[2]))
        best, best_margin = None, -math.inf
        for T in durations:
            rest = ComRest(float(t), tuple(map(float, p_com)), tuple(map(float, v_com)), a0, p1, float(T))
            worst = math.inf
            for k in range(int(round(T / 0.01)) + 1):
                p, _v, a = rest.at(t + 0.01 * k)
                worst = min(worst, polygon_margin(poly, p[:2] - (p[2] - pz) * a[:2] / (a[2] + GRAVITY_MPS2)))
            if worst > best_margin:
                best, best_margin = rest, worst
        if best is not None and best_margin >= STAND_COP_MARGIN_M:
            return BalanceTarget(rest=best, torso_pitch=torso_pitch), (
                f"COM to rest at ({p1[0]:.3f}, {p1[1]:.3f}) m, {share:.0%} of the way from the capture point "
                f"to the feet's midpoint, in {best.duration_s:.2f} s (capture point {m:.3f} m, CoP path "
                f"{best_margin:.3f} m inside the support polygon)")
    return None, (f"the stop's CoP path leaves the support polygon (margin {best_margin:.3f} m with the "
                  "rest over the capture point)")


@dataclass(frozen=True)
class BalanceTarget:
    """Balance without a planner: a COM reference (position, velocity, acceleration) over the feet.

    Stand (defaults), a lateral / vertical sine sway about the start COM, or a weight shift onto one
    foot followed by lifting the other foot by lift_height_m; with a finite hold_s the foot is then
    lowered (its swing progress runs 0 -> 1, so the contact logic sees an ordinary touchdown) and the
    weight shifted back. Times are relative to the first tick the target is used at. With `rest` (a
    stop when the planner is dead: standing_target) the COM follows that trajectory instead.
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
    rest: ComRest | None = None  # a stop from walking: the COM reference (standing_target)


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
        if tg.rest is not None:
            return tg.rest.at(t)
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
