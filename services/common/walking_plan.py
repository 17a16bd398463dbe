"""The walking plan shared by the planner (producer) and the controller (consumer).

`WalkingPlan` and `WalkingPhase` mirror lcmtypes/walking_plan_t.lcm and walking_phase_t.lcm field
for field (same names, same units), with `to_lcm()` / `from_lcm()`. The only change of shape is
`com_gain`, kept as (num_knots, 3, 6) here and flattened row-major to [num_knots][18] in LCM.
This module imports nothing from the planner: the controller imports it at 1 kHz.

Conventions (docs/CONTRACTS.md): world z up, SI units, quaternions x y z w, feet 0 = left, 1 = right.
Times given to the evaluation helpers are seconds relative to the plan's `t0_utime`
(`plan.rel_time(utime)` converts a sim utime).

What the plan means (paper Section II and IV-B):
  * COM knots k = 0..N-1 at t = k dt: Xp (x y z [m], xd yd zd [m/s]), feed-forward u0 (px py [m]
    CoP in the world, Fz [N]) and gain K (3 x 6); the local policy is u = u0 - K (X - Xp) (II-A).
    The last knot carries the terminal LQR policy (II-B), held after the horizon.
  * The point-mass model (Section II) on terrain: xdd = (x - px) Fz / (m (z - pz)),
    ydd = (y - py) Fz / (m (z - pz)), zdd = Fz / m - g, where pz is the height of the support
    surface under the CoP. It is a known function of time, fixed by the phases
    (`support_height`): the stance sole height in single support, a linear ramp in double support
    from the trailing foot (the next swing foot) to the next stance foot, or, in a double support
    that no single support follows (the final one, or the horizon's end), from the previous stance
    foot to the mean height of both feet. The planner uses exactly this function.
  * Phases: an initial double support, then per step a single support split in two phases
    (swing lift-off to apex, apex to touchdown: a quintic per axis and half, so the foot has an
    apex while velocity and acceleration are zero at lift-off and touchdown) and a short double
    support (II-E); a final double support where the COM comes to rest between the feet.
    `swing_coeffs[axis]` is a quintic in s = t - t_start_s [s].
  * Foot and torso orientations go from the phase's start quaternion to its end quaternion by slerp
    (Section II) with a minimum-jerk time scaling, so angular velocity and acceleration are zero at
    every phase boundary.
  * cop_foot: desired CoP of each foot in its own frame (x forward, y left, origin the sole centre)
    at the phase start; `cop_foot_at` ramps it linearly to the next phase's value (heel -> middle
    after a heel strike). heel_strike marks the phase whose end is a heel-first touchdown (the
    landing foot's end orientation is pitched toe-up); toe_off marks the double support in which the
    trailing foot pushes off its toe (II-E).
"""

from __future__ import annotations

import bisect
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from services.common.constants import GRAVITY_MPS2
from services.common.status import PLAN_OK, SUPPORT_LEFT, SUPPORT_RIGHT

# --------------------------------------------------------------------------------------------------
# Quaternion helpers (x y z w)
# --------------------------------------------------------------------------------------------------

def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion x y z w of R = Rz(yaw) Ry(pitch) Rx(roll) [rad]."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a * b of quaternions x y z w."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def quat_to_matrix_tuple(x, y, z, w) -> tuple:
    """Rotation matrix of a unit quaternion x y z w as a flat row-major 9-tuple (scalar code paths)."""
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion x y z w (not normalized here)."""
    return np.array(quat_to_matrix_tuple(*q)).reshape(3, 3)


def yaw_of_quat(q) -> float:
    """Yaw [rad] of the x axis of a quaternion x y z w, projected on the ground plane."""
    x, y, z, w = q
    return math.atan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z))


def mean_yaw(a: float, b: float) -> float:
    """Circular mean of two yaw angles [rad] (Section II: torso yaw from consecutive footsteps)."""
    return math.atan2(math.sin(a) + math.sin(b), math.cos(a) + math.cos(b))


def min_jerk(tau: float) -> tuple[float, float, float]:
    """s, ds/dtau, d2s/dtau2 of the minimum-jerk scaling s = 10 tau^3 - 15 tau^4 + 6 tau^5, for
    0 <= tau <= 1 (not clamped here: callers handle the ends)."""
    t2 = tau * tau
    return (t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - tau) ** 2,
            60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau))


def slerp(q0, q1, s: float) -> np.ndarray:
    """Spherical linear interpolation (Section II) from q0 (s = 0) to q1 (s = 1), x y z w."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    d = float(q0 @ q1)
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9999995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(min(1.0, d))
    st = math.sin(th)
    return (math.sin((1.0 - s) * th) / st) * q0 + (math.sin(s * th) / st) * q1


def slerp_motion(q0, q1, t: float, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orientation, world angular velocity [rad/s] and acceleration [rad/s^2] at time t [s] moving
    from q0 at t0 to q1 at t1 along the slerp geodesic with minimum-jerk timing (zero angular
    velocity and acceleration at both ends), as arrays."""
    q, w, wd = slerp_motion_floats(np.asarray(q0, dtype=float).tolist(), np.asarray(q1, dtype=float).tolist(),
                                   t, t0, t1)
    return np.array(q), np.array(w), np.array(wd)


def slerp_motion_floats(q0, q1, t: float, t0: float, t1: float):
    """slerp_motion on sequences of Python floats: (q, w, wd) as tuples (the controller's 1 kHz path)."""
    ax, ay, az, aw = q0
    bx, by, bz, bw = q1
    T = t1 - t0
    tau = (t - t0) / T if T > 0 else 1.0
    if tau <= 0.0:
        s = ds = dds = 0.0
    elif tau >= 1.0:
        s, ds, dds = 1.0, 0.0, 0.0
    else:
        s, ds, dds = min_jerk(tau)
    d = ax * bx + ay * by + az * bz + aw * bw
    if d < 0.0:
        bx, by, bz, bw, d = -bx, -by, -bz, -bw, -d
    rx = -bw * ax + bx * aw - by * az + bz * ay
    ry = -bw * ay + bx * az + by * aw - bz * ax
    rz = -bw * az - bx * ay + by * ax + bz * aw
    rw = bw * aw + bx * ax + by * ay + bz * az
    sin_half = math.sqrt(rx * rx + ry * ry + rz * rz)
    if d > 0.9999995 or sin_half < 1e-12:
        q = [ax + s * (bx - ax), ay + s * (by - ay), az + s * (bz - az), aw + s * (bw - aw)]
        nq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        q = (q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq)
    else:
        th2 = math.acos(min(1.0, d))
        st = math.sin(th2)
        c0 = math.sin((1.0 - s) * th2) / st
        c1 = math.sin(s * th2) / st
        q = (c0 * ax + c1 * bx, c0 * ay + c1 * by, c0 * az + c1 * bz, c0 * aw + c1 * bw)
    if sin_half < 1e-12 or T <= 0:
        return q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    th = 2.0 * math.atan2(sin_half, rw)
    kk = th / (T * sin_half)
    w = kk * ds
    al = kk * dds / T
    return q, (rx * w, ry * w, rz * w), (rx * al, ry * al, rz * al)


# --------------------------------------------------------------------------------------------------
# Quintic splines
# --------------------------------------------------------------------------------------------------

def quintic_rest_to_rest(p0: float, p1: float, T: float) -> np.ndarray:
    """Coefficients c[0..5] of p(s) = sum c_k s^k from p0 (s = 0) to p1 (s = T [s]) with zero
    velocity and acceleration at both ends."""
    d = p1 - p0
    return np.array([p0, 0.0, 0.0, 10.0 * d / T ** 3, -15.0 * d / T ** 4, 6.0 * d / T ** 5])


def quintic_boundary(p0: float, v0: float, a0: float, p1: float, T: float) -> np.ndarray:
    """Coefficients c[0..5] of the quintic from p0, v0, a0 at s = 0 to p1 at rest (zero velocity and
    acceleration) at s = T [s]: a swing spline retargeted in flight (Section II's quintic)."""
    T2 = T * T
    b = np.array([p1 - (p0 + v0 * T + 0.5 * a0 * T2), -(v0 + a0 * T), -a0])
    return np.concatenate([[p0, v0, 0.5 * a0], np.linalg.solve(_quintic_end_rows(T), b)])


def _quintic_end_rows(T: float) -> np.ndarray:
    """Position, velocity and acceleration at s = T of the quintic's c3..c5 terms (3 x 3)."""
    T2 = T * T
    return np.array([[T2 * T, T2 * T2, T2 * T2 * T],
                     [3 * T2, 4 * T2 * T, 5 * T2 * T2],
                     [6 * T, 12 * T2, 20 * T2 * T]])


def quintic_to_speed(p0: float, p1: float, v1: float, T: float) -> np.ndarray:
    """Coefficients c[0..5] of the quintic from p0 at rest (s = 0) to p1 with velocity v1 and zero
    acceleration at s = T [s]: a swing's descent that hands over to a constant-speed approach."""
    c = np.linalg.solve(_quintic_end_rows(T), np.array([p1 - p0, v1, 0.0]))
    return np.concatenate([[p0, 0.0, 0.0], c])


_BINOMIAL = [[math.comb(j, k) for k in range(j + 1)] for j in range(6)]


def quintic_shift(c, s0: float) -> np.ndarray:
    """Coefficients of q(s) = p(s + s0) for a polynomial p with coefficients c (Taylor shift):
    q_k = sum_{j >= k} c_j C(j, k) s0^(j - k). On Python floats (the planner shifts a few hundred
    splines a second), in the order of the array code it replaced, so the values are the same bits."""
    cl = np.asarray(c, dtype=float).tolist()
    s0 = float(s0)
    n = len(cl)
    out = []
    for k in range(n):
        acc = 0.0
        for j in range(k, n):
            acc += cl[j] * (_BINOMIAL[j][k] if j < 6 else math.comb(j, k)) * s0 ** (j - k)
        out.append(acc)
    return np.array(out)


def quintic_eval(c, s: float) -> tuple[float, float, float]:
    """p, dp/ds, d2p/ds2 of sum c_k s^k at s (Horner)."""
    c0, c1, c2, c3, c4, c5 = c
    p = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
    v = c1 + s * (2 * c2 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5)))
    a = 2 * c2 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5))
    return p, v, a


# --------------------------------------------------------------------------------------------------
# The plan
# --------------------------------------------------------------------------------------------------

def _arr(x, shape) -> np.ndarray:
    return np.asarray(x, dtype=float).reshape(shape)


@dataclass
class WalkingPhase:
    """One contact phase (walking_phase_t). Arrays are numpy with the LCM shapes."""

    t_start_s: float  # relative to the plan's t0_utime [s]
    t_end_s: float  # [s]
    support: int  # 0 double, 1 left stance, 2 right stance
    swing_foot: int  # -1 none, 0 left, 1 right
    step_index: int  # index into the footstep plan of the step this phase belongs to
    p_world_foot: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))  # at start [m]
    quat_world_foot: np.ndarray = field(default_factory=lambda: np.tile([0.0, 0, 0, 1], (2, 1)))
    p_world_foot_end: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))  # at end [m]
    quat_world_foot_end: np.ndarray = field(default_factory=lambda: np.tile([0.0, 0, 0, 1], (2, 1)))
    swing_coeffs: np.ndarray = field(default_factory=lambda: np.zeros((3, 6)))  # quintic per axis
    quat_world_torso_start: np.ndarray = field(default_factory=lambda: np.array([0.0, 0, 0, 1]))
    quat_world_torso_end: np.ndarray = field(default_factory=lambda: np.array([0.0, 0, 0, 1]))
    cop_foot: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))  # foot frame x y [m]
    heel_strike: bool = False
    toe_off: bool = False

    @property
    def duration(self) -> float:
        return self.t_end_s - self.t_start_s

    @property
    def stance_foot(self) -> int:
        """-1 in double support, else the stance foot index."""
        return self.support - 1 if self.support in (SUPPORT_LEFT, SUPPORT_RIGHT) else -1

    def in_contact(self, foot: int) -> bool:
        return self.swing_foot != foot

    def to_lcm(self):
        from atlas_lcm import walking_phase_t

        m = walking_phase_t()
        m.t_start_s = float(self.t_start_s)
        m.t_end_s = float(self.t_end_s)
        m.support = int(self.support)
        m.swing_foot = int(self.swing_foot)
        m.step_index = int(self.step_index)
        m.p_world_foot = _arr(self.p_world_foot, (2, 3)).tolist()
        m.quat_world_foot = _arr(self.quat_world_foot, (2, 4)).tolist()
        m.p_world_foot_end = _arr(self.p_world_foot_end, (2, 3)).tolist()
        m.quat_world_foot_end = _arr(self.quat_world_foot_end, (2, 4)).tolist()
        m.swing_coeffs = _arr(self.swing_coeffs, (3, 6)).tolist()
        m.quat_world_torso_start = _arr(self.quat_world_torso_start, (4,)).tolist()
        m.quat_world_torso_end = _arr(self.quat_world_torso_end, (4,)).tolist()
        m.cop_foot = _arr(self.cop_foot, (2, 2)).tolist()
        m.heel_strike = bool(self.heel_strike)
        m.toe_off = bool(self.toe_off)
        return m

    @classmethod
    def from_lcm(cls, m) -> WalkingPhase:
        return cls(
            t_start_s=float(m.t_start_s), t_end_s=float(m.t_end_s), support=int(m.support),
            swing_foot=int(m.swing_foot), step_index=int(m.step_index),
            p_world_foot=_arr(m.p_world_foot, (2, 3)), quat_world_foot=_arr(m.quat_world_foot, (2, 4)),
            p_world_foot_end=_arr(m.p_world_foot_end, (2, 3)),
            quat_world_foot_end=_arr(m.quat_world_foot_end, (2, 4)),
            swing_coeffs=_arr(m.swing_coeffs, (3, 6)),
            quat_world_torso_start=_arr(m.quat_world_torso_start, (4,)),
            quat_world_torso_end=_arr(m.quat_world_torso_end, (4,)),
            cop_foot=_arr(m.cop_foot, (2, 2)), heel_strike=bool(m.heel_strike), toe_off=bool(m.toe_off),
        )


@dataclass
class SwingReference:
    """Desired swing-foot sole centre on its quintic: position [m], velocity [m/s], acceleration
    [m/s^2] (world frame), for the controller's PD servo of IV-B."""

    foot: int
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


@dataclass
class WalkingPlan:
    """walking_plan_t as a dataclass, with the evaluation helpers the controller calls at 1 kHz."""

    utime: int = 0  # sim time of the state the plan was computed from [us]
    plan_id: int = 0  # id of the footstep plan this answers
    replan_index: int = 0  # increases with every published plan
    status: int = PLAN_OK  # PLAN_OK, PLAN_INVALID_FOOTSTEPS or PLAN_SOLVER_FAILURE
    status_reason: str = ""
    solve_ms: float = 0.0  # wall-clock compute time of this replan [ms]
    iterations: int = 0  # DDP iterations
    cost: float = 0.0  # final DDP cost
    t0_utime: int = 0  # time origin of knots and phases [us]
    dt: float = 0.01  # knot spacing [s]
    mass_kg: float = 0.0  # point mass [kg]
    com_state: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # Xp (N, 6)
    com_control: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # u0 (N, 3)
    com_gain: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 6)))  # K (N, 3, 6)
    phases: list[WalkingPhase] = field(default_factory=list)
    num_steps_remaining: int = 0  # footsteps still to take after this plan's first step
    # footstep adjustment (Section VI): the footstep moved by the planner (-1: none), its nominal and
    # its adjusted foothold (sole centre, world [m]); the phases hold the adjusted one
    adjusted_step_index: int = -1
    p_world_sole_nominal: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p_world_sole_adjusted: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        self._prepare()

    def _prepare(self) -> None:
        """Cache what the 1 kHz helpers need (call again after editing phases or knots)."""
        self.com_state = np.asarray(self.com_state, dtype=float).reshape(-1, 6)
        self.com_control = np.asarray(self.com_control, dtype=float).reshape(-1, 3)
        self.com_gain = np.asarray(self.com_gain, dtype=float).reshape(-1, 3, 6)
        self._starts = [p.t_start_s for p in self.phases]
        # float copies for the 1 kHz policy evaluation
        self._Xl = self.com_state.tolist()
        self._ul = self.com_control.tolist()
        self._Kl = self.com_gain.reshape(-1, 18).tolist()

    # ---------------------------------------------------------------- LCM
    @property
    def num_knots(self) -> int:
        return int(self.com_state.shape[0])

    @property
    def num_phases(self) -> int:
        return len(self.phases)

    def to_lcm(self):
        from atlas_lcm import walking_plan_t

        m = walking_plan_t()
        m.utime = int(self.utime)
        m.plan_id = int(self.plan_id)
        m.replan_index = int(self.replan_index)
        m.status = int(self.status)
        m.status_reason = str(self.status_reason)
        m.solve_ms = float(self.solve_ms)
        m.iterations = int(self.iterations)
        m.cost = float(self.cost)
        m.t0_utime = int(self.t0_utime)
        m.dt = float(self.dt)
        m.mass_kg = float(self.mass_kg)
        m.num_knots = self.num_knots
        m.com_state = self.com_state.tolist()
        m.com_control = self.com_control.tolist()
        m.com_gain = self.com_gain.reshape(-1, 18).tolist()
        m.num_phases = self.num_phases
        m.phases = [p.to_lcm() for p in self.phases]
        m.num_steps_remaining = int(self.num_steps_remaining)
        m.adjusted_step_index = int(self.adjusted_step_index)
        m.p_world_sole_nominal = [float(v) for v in self.p_world_sole_nominal]
        m.p_world_sole_adjusted = [float(v) for v in self.p_world_sole_adjusted]
        return m

    def encode(self) -> bytes:
        """walking_plan_t bytes: those of to_lcm().encode(), packed with struct and numpy (encode_plan)."""
        return encode_plan(self)

    @classmethod
    def from_lcm(cls, m) -> WalkingPlan:
        if isinstance(m, bytes | bytearray):
            from atlas_lcm import walking_plan_t

            m = walking_plan_t.decode(m)
        n = int(m.num_knots)
        return cls(
            utime=int(m.utime), plan_id=int(m.plan_id), replan_index=int(m.replan_index),
            status=int(m.status), status_reason=m.status_reason, solve_ms=float(m.solve_ms),
            iterations=int(m.iterations), cost=float(m.cost), t0_utime=int(m.t0_utime), dt=float(m.dt),
            mass_kg=float(m.mass_kg),
            com_state=np.asarray(m.com_state, dtype=float).reshape(n, 6),
            com_control=np.asarray(m.com_control, dtype=float).reshape(n, 3),
            com_gain=np.asarray(m.com_gain, dtype=float).reshape(n, 3, 6),
            phases=[WalkingPhase.from_lcm(p) for p in m.phases],
            num_steps_remaining=int(m.num_steps_remaining),
            adjusted_step_index=int(m.adjusted_step_index),
            p_world_sole_nominal=np.asarray(m.p_world_sole_nominal, dtype=float),
            p_world_sole_adjusted=np.asarray(m.p_world_sole_adjusted, dtype=float),
        )

    # ---------------------------------------------------------------- time and phases
    def rel_time(self, utime: int) -> float:
        """Plan time [s] of a sim utime [us]."""
        return (utime - self.t0_utime) * 1e-6

    @property
    def duration(self) -> float:
        """End of the last phase [s]."""
        return self.phases[-1].t_end_s if self.phases else 0.0

    def phase_index(self, t: float) -> int:
        """Index of the phase containing t [s] (t_start <= t < t_end), clamped to the first/last."""
        if not self._starts:
            return -1
        i = bisect.bisect_right(self._starts, t) - 1
        return min(max(i, 0), len(self._starts) - 1)

    def phase_at(self, t: float) -> WalkingPhase | None:
        """The phase at t [s]; before the plan the first, after it the last (None if no phases)."""
        i = self.phase_index(t)
        return self.phases[i] if i >= 0 else None

    def is_finished(self, t: float) -> bool:
        """True when t [s] is at or past the end of the last phase (the horizon)."""
        return (not self.phases) or t >= self.phases[-1].t_end_s

    def next_touchdown(self, t: float) -> tuple[np.ndarray, np.ndarray, int] | None:
        """(soles (2, 3), quaternions (2, 4), swing foot) at the end of the swing in progress at t [s],
        or of the next one in a double support: the stance the walk stands in at its next touchdown.
        A swing is split at its apex into two phases; this is the end of its last. None when no swing
        is left."""
        phases = self.phases
        for i, ph in enumerate(phases):
            if ph.swing_foot >= 0 and ph.t_end_s > t:
                j = i
                while (j + 1 < len(phases) and phases[j + 1].swing_foot == ph.swing_foot
                       and phases[j + 1].step_index == ph.step_index):
                    j += 1
                return phases[j].p_world_foot_end, phases[j].quat_world_foot_end, ph.swing_foot
        return None

    @property
    def is_final(self) -> bool:
        """True if the plan's window holds every remaining footstep (it ends with the final double
        support, where the COM comes to rest), False if footsteps remain beyond its horizon."""
        in_plan = {p.step_index for p in self.phases if p.swing_foot >= 0}
        return self.num_steps_remaining <= max(0, len(in_plan) - 1)

    # ---------------------------------------------------------------- support height (pz)
    def support_height(self, t: float) -> float:
        """pz(t) [m]: height of the support surface under the CoP used by the point-mass model.

        Single support: the stance sole. Double support followed by a single support: linear ramp
        from the trailing foot (the next swing foot) to the next stance foot. Double support with no
        single support after it: ramp from the previous stance foot (or the feet's mean if none) to
        the mean height of both feet."""
        i = self.phase_index(t)
        if i < 0:
            return 0.0
        return support_height_of(self.phases, i, t)

    # ---------------------------------------------------------------- COM policy (IV-B)
    def _knot(self, t: float) -> tuple[int, float]:
        n = self.com_state.shape[0]
        x = t / self.dt
        if x <= 0.0:
            return 0, 0.0
        k = int(x)
        if k >= n - 1:
            return n - 1, 0.0
        return k, x - k

    def com_reference(self, t: float) -> np.ndarray:
        """Xp(t): planned COM state (x y z [m], xd yd zd [m/s]) interpolated linearly between knots."""
        k, a = self._knot(t)
        X = self.com_state
        if a == 0.0:
            return X[k].copy()
        return X[k] + a * (X[k + 1] - X[k])

    def com_policy(self, t: float, X) -> tuple[np.ndarray, np.ndarray]:
        """The local linear policy u = u0 - K (X - Xp) (II-A), knots interpolated linearly, and the
        desired COM acceleration [m/s^2] from the point-mass dynamics (Section II) under that u:
        the controller's desired COM acceleration (IV-B). Returns (u = (px, py, Fz), a_world_com)."""
        k, a = self._knot(t)
        k1 = k + 1 if a > 0.0 else k
        b = 1.0 - a
        Xa, Xb = self._Xl[k], self._Xl[k1]
        ua, ub = self._ul[k], self._ul[k1]
        Ka, Kb = self._Kl[k], self._Kl[k1]
        X = [float(v) for v in X]
        dX = [X[i] - (b * Xa[i] + a * Xb[i]) for i in range(6)]
        u = [0.0, 0.0, 0.0]
        for r in range(3):
            acc = b * ua[r] + a * ub[r]
            o = 6 * r
            for c in range(6):
                acc -= (b * Ka[o + c] + a * Kb[o + c]) * dX[c]
            u[r] = acc
        pz = self.support_height(t)
        w = u[2] / (self.mass_kg * (X[2] - pz))
        acc = np.array([(X[0] - u[0]) * w, (X[1] - u[1]) * w, u[2] / self.mass_kg - GRAVITY_MPS2])
        return np.array(u), acc

    # ---------------------------------------------------------------- feet and torso
    def swing_reference(self, t: float) -> SwingReference | None:
        """Swing foot sole centre on its quintic at t [s] (None outside single support)."""
        ph = self.phase_at(t)
        if ph is None or ph.swing_foot < 0:
            return None
        s = min(max(t, ph.t_start_s), ph.t_end_s) - ph.t_start_s
        p = np.empty(3)
        v = np.empty(3)
        a = np.empty(3)
        for ax in range(3):
            p[ax], v[ax], a[ax] = quintic_eval(ph.swing_coeffs[ax], s)
        if t < ph.t_start_s or t > ph.t_end_s:
            v[:] = 0.0
            a[:] = 0.0
        return SwingReference(ph.swing_foot, p, v, a)

    def foot_position(self, t: float, foot: int) -> np.ndarray:
        """Desired sole centre of a foot [m]: on the spline when swinging, else its phase pose
        (the start pose of the phase; a foot landing heel-first is at p_world_foot_end after its
        rolling double support)."""
        ph = self.phase_at(t)
        if ph is None:
            return np.zeros(3)
        if ph.swing_foot == foot:
            return self.swing_reference(t).p
        return ph.p_world_foot_end[foot].copy() if t >= ph.t_end_s else ph.p_world_foot[foot].copy()

    def foot_orientation(self, t: float, foot: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(quat x y z w, world angular velocity [rad/s], angular acceleration [rad/s^2]) of a foot:
        slerp from the phase's start to end orientation with minimum-jerk timing."""
        ph = self.phase_at(t)
        return slerp_motion(ph.quat_world_foot[foot], ph.quat_world_foot_end[foot], t, ph.t_start_s,
                            ph.t_end_s)

    def torso_orientation(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(quat x y z w, world angular velocity [rad/s], angular acceleration [rad/s^2]) of the
        torso: slerp from the phase's start to end torso orientation with minimum-jerk timing."""
        ph = self.phase_at(t)
        return slerp_motion(ph.quat_world_torso_start, ph.quat_world_torso_end, t, ph.t_start_s,
                            ph.t_end_s)

    def cop_foot_at(self, t: float, foot: int) -> np.ndarray:
        """Desired CoP of a foot in its frame (x y [m]): this phase's cop_foot ramped linearly to the
        next phase's (heel -> middle after a heel strike, II-E)."""
        i = self.phase_index(t)
        ph = self.phases[i]
        c0 = ph.cop_foot[foot]
        if i + 1 >= len(self.phases) or ph.duration <= 0:
            return c0.copy()
        tau = min(max((t - ph.t_start_s) / ph.duration, 0.0), 1.0)
        return c0 + tau * (self.phases[i + 1].cop_foot[foot] - c0)


def point_mass_acceleration(X, u, pz: float, mass_kg: float) -> np.ndarray:
    """COM acceleration [m/s^2] of the paper's 3D point mass (Section II) with the CoP on a support
    surface at height pz [m]: ((x - px) Fz / (m (z - pz)), (y - py) Fz / (m (z - pz)), Fz/m - g)."""
    w = u[2] / (mass_kg * (X[2] - pz))
    return np.array([(X[0] - u[0]) * w, (X[1] - u[1]) * w, u[2] / mass_kg - GRAVITY_MPS2])


def _ds_endpoints(phases: list[WalkingPhase], i: int) -> tuple[int | None, int | None]:
    """For a double-support phase i: (start foot, end foot) of the CoP ramp; None means the mean of
    both feet. Shared by `support_height_of` and the planner's CoP reference."""
    nxt = phases[i + 1] if i + 1 < len(phases) else None
    if nxt is not None and nxt.stance_foot >= 0:
        s = nxt.stance_foot
        return 1 - s, s
    prv = phases[i - 1] if i > 0 else None
    return (prv.stance_foot if (prv is not None and prv.stance_foot >= 0) else None), None


def support_height_of(phases: list[WalkingPhase], i: int, t: float) -> float:
    """pz [m] at time t [s] in phase i (see WalkingPlan.support_height)."""
    ph = phases[i]
    s = ph.stance_foot
    if s >= 0:
        return float(ph.p_world_foot[s][2])
    a, b = _ds_endpoints(phases, i)
    feet = ph.p_world_foot_end
    za = 0.5 * (feet[0][2] + feet[1][2]) if a is None else feet[a][2]
    zb = 0.5 * (feet[0][2] + feet[1][2]) if b is None else feet[b][2]
    T = ph.duration
    tau = min(max((t - ph.t_start_s) / T, 0.0), 1.0) if T > 0 else 1.0
    return float(za + tau * (zb - za))


def ds_ramp_endpoints(phases: list[WalkingPhase], i: int) -> tuple[int | None, int | None]:
    """Public alias of the double-support ramp rule (start foot, end foot; None = feet's mean)."""
    return _ds_endpoints(phases, i)


# ------------------------------------------------------------------------ the plan's tube (issue 17)
@dataclass(frozen=True)
class TubeSettings:
    """When the measured COM has left the tube around the plan in force, so the planner should
    replan from it in single support (not only at the touchdowns): the tube is a bound on the
    capture-point error |dx_xy + dv_xy / omega| of the COM state from the plan's knots, omega =
    sqrt(g / h) with h the plan's COM height above its support then. Requests come at least
    min_interval_s apart and while at least min_remaining_s of the swing of the plan's first
    footstep remain (the footstep a replan may still move)."""

    enabled: bool = False
    cp_error_m: float = 0.05
    min_remaining_s: float = 0.15
    min_interval_s: float = 0.05


def capture_point_error(plan: WalkingPlan, t: float, p_com, v_com) -> float:
    """|dx_xy + dv_xy / omega| [m] of the COM (position, velocity) from the plan's knots at t [s]
    (TubeSettings); 0 outside the plan's horizon."""
    if plan.num_knots < 2 or not 0.0 <= t <= (plan.num_knots - 1) * plan.dt:
        return 0.0
    X = plan.com_reference(t)
    h = max(float(X[2]) - plan.support_height(t), 0.3)
    omega = math.sqrt(GRAVITY_MPS2 / h)
    dx, dy = float(p_com[0]) - float(X[0]), float(p_com[1]) - float(X[1])
    dvx, dvy = float(v_com[0]) - float(X[3]), float(v_com[1]) - float(X[4])
    return math.hypot(dx + dvx / omega, dy + dvy / omega)


def tube_replan_due(plan: WalkingPlan, utime: int, p_com, v_com, cfg: TubeSettings,
                    last_request_utime: int | None) -> bool:
    """Whether the COM state at `utime` asks for a replan in single support (TubeSettings): the
    plan is in the swing of its first footstep, min_remaining_s or more before that footstep's
    touchdown, min_interval_s after the last request, and the capture-point error beyond cp_error_m."""
    if not cfg.enabled or plan.status != 0 or not plan.phases:
        return False
    if last_request_utime is not None and utime - last_request_utime < cfg.min_interval_s * 1e6:
        return False
    t = plan.rel_time(utime)
    ph = plan.phase_at(t)
    first = next((p.step_index for p in plan.phases if p.swing_foot >= 0), None)
    if ph is None or ph.swing_foot < 0 or ph.step_index != first or t < ph.t_start_s:
        return False
    t_td = max(p.t_end_s for p in plan.phases if p.swing_foot >= 0 and p.step_index == first)
    if t_td - t < cfg.min_remaining_s:
        return False
    return capture_point_error(plan, t, p_com, v_com) > cfg.cp_error_m


# ------------------------------------------------------------------------ a recovery step (issue 17)
@dataclass(frozen=True)
class RecoverySettings:
    """Standing, a push the balance controller cannot absorb in place asks for a recovery step: the
    instantaneous capture point c_xy + v_xy / omega (omega = sqrt(g / h), h the COM above the feet)
    beyond the support polygon of the two soles by more than margin_m, both feet down. The planner
    then plans the step (PlannerConfig.recovery_step); requests come min_interval_s apart."""

    enabled: bool = False
    margin_m: float = 0.0
    min_interval_s: float = 0.5


def capture_point(p_com, v_com, feet_z: float) -> np.ndarray:
    """The instantaneous capture point (x, y) [m] of the COM over ground at height feet_z."""
    h = max(float(p_com[2]) - feet_z, 0.3)
    omega = math.sqrt(GRAVITY_MPS2 / h)
    return np.array([float(p_com[0]) + float(v_com[0]) / omega, float(p_com[1]) + float(v_com[1]) / omega])


# ---------------------------------------------------------------- fast decoding
# walking_plan_t decoded with struct and numpy views of its byte layout instead of the lcm-gen
# class's per-number Python (a 5-step plan is ~90 kB, 12 000 doubles: 1.5 ms to decode and convert
# that way, which the controller spent between two 1 kHz states). The same values and types as
# WalkingPlan.from_lcm(walking_plan_t.decode(data)) (tests/common/test_walking_plan_codec.py).
_PLAN_HEAD = struct.Struct(">8sqqqi")  # fingerprint, utime, plan_id, replan_index, status
_PLAN_MID = struct.Struct(">didqddi")  # solve_ms, iterations, cost, t0_utime, dt, mass_kg, num_knots
_PLAN_TAIL = struct.Struct(">ii3d3d")  # num_steps_remaining, adjusted_step_index, nominal, adjusted
_PHASE_DTYPE = np.dtype([
    ("t_start_s", ">f8"), ("t_end_s", ">f8"), ("support", "i1"), ("swing_foot", "i1"), ("step_index", ">i4"),
    ("p_world_foot", ">f8", (2, 3)), ("quat_world_foot", ">f8", (2, 4)), ("p_world_foot_end", ">f8", (2, 3)),
    ("quat_world_foot_end", ">f8", (2, 4)), ("swing_coeffs", ">f8", (3, 6)),
    ("quat_world_torso_start", ">f8", (4,)), ("quat_world_torso_end", ">f8", (4,)),
    ("cop_foot", ">f8", (2, 2)), ("heel_strike", "i1"), ("toe_off", "i1"),
])  # fmt: skip
_PHASE_ARRAYS = ("p_world_foot", "quat_world_foot", "p_world_foot_end", "quat_world_foot_end", "swing_coeffs",
                 "quat_world_torso_start", "quat_world_torso_end", "cop_foot")
_fingerprint = None


def _packed_fingerprint() -> bytes:
    global _fingerprint
    if _fingerprint is None:
        from atlas_lcm import walking_plan_t

        _fingerprint = walking_plan_t._get_packed_fingerprint()
    return _fingerprint


def encode_plan(plan: WalkingPlan) -> bytes:
    """walking_plan_t bytes of `plan`, equal to plan.to_lcm().encode() (the lcm-gen reference, ~1.4 ms for
    a 5-step plan), with the knots and phases packed as numpy arrays."""
    n = plan.num_knots
    reason = str(plan.status_reason).encode("utf-8")
    head = _PLAN_HEAD.pack(_packed_fingerprint(), int(plan.utime), int(plan.plan_id), int(plan.replan_index),
                           int(plan.status))
    mid = _PLAN_MID.pack(float(plan.solve_ms), int(plan.iterations), float(plan.cost), int(plan.t0_utime),
                         float(plan.dt), float(plan.mass_kg), n)
    knots = np.concatenate([plan.com_state.reshape(-1), plan.com_control.reshape(-1),
                            plan.com_gain.reshape(-1)]).astype(">f8")
    ph = np.zeros(len(plan.phases), _PHASE_DTYPE)
    for i, p in enumerate(plan.phases):
        ph[i] = (p.t_start_s, p.t_end_s, p.support, p.swing_foot, p.step_index, p.p_world_foot,
                 p.quat_world_foot, p.p_world_foot_end, p.quat_world_foot_end, p.swing_coeffs,
                 p.quat_world_torso_start, p.quat_world_torso_end, p.cop_foot, bool(p.heel_strike),
                 bool(p.toe_off))
    tail = _PLAN_TAIL.pack(int(plan.num_steps_remaining), int(plan.adjusted_step_index),
                           *(float(v) for v in plan.p_world_sole_nominal[:3]),
                           *(float(v) for v in plan.p_world_sole_adjusted[:3]))
    return b"".join((head, struct.pack(">I", len(reason) + 1), reason, b"\0", mid, knots.tobytes(),
                     struct.pack(">i", len(plan.phases)), ph.tobytes(), tail))


def plan_is_finite(plan: WalkingPlan) -> bool:
    """Every number of a WalkingPlan finite (the plain check decode_plan's flag is tested against)."""
    for obj in (plan, *plan.phases):
        for v in vars(obj).values():
            if isinstance(v, float) and not math.isfinite(v):
                return False
            if isinstance(v, np.ndarray) and v.dtype.kind == "f" and not np.isfinite(v).all():
                return False
    return True


def decode_plan(data: bytes) -> tuple[WalkingPlan, bool]:
    """(WalkingPlan, every number finite) from walking_plan_t bytes. ValueError if the bytes are not
    a walking_plan_t (fingerprint, truncated or trailing bytes, negative counts)."""
    mv = memoryview(data)
    try:
        fp, utime, plan_id, replan_index, status = _PLAN_HEAD.unpack_from(mv, 0)
        if fp != _packed_fingerprint():
            raise ValueError("not a walking_plan_t (fingerprint)")
        off = _PLAN_HEAD.size
        (n_reason,) = struct.unpack_from(">I", mv, off)
        off += 4
        reason = bytes(mv[off : off + n_reason])[:-1].decode("utf-8", "replace")
        off += n_reason
        solve_ms, iterations, cost, t0_utime, dt, mass_kg, n = _PLAN_MID.unpack_from(mv, off)
        off += _PLAN_MID.size
        if n < 0:
            raise ValueError(f"num_knots {n}")
        knots = np.frombuffer(mv, ">f8", 27 * n, off).astype(float)
        off += 8 * 27 * n
        (n_phases,) = struct.unpack_from(">i", mv, off)
        off += 4
        if n_phases < 0:
            raise ValueError(f"num_phases {n_phases}")
        ph = np.frombuffer(mv, _PHASE_DTYPE, n_phases, off)
        off += _PHASE_DTYPE.itemsize * n_phases
        steps_remaining, adjusted, *soles = _PLAN_TAIL.unpack_from(mv, off)
        off += _PLAN_TAIL.size
    except struct.error as e:
        raise ValueError(f"walking_plan_t truncated: {e}") from None
    if off != len(data):
        raise ValueError(f"walking_plan_t of {len(data)} bytes, its fields take {off}")
    cols = {name: ph[name].astype(float) for name in _PHASE_ARRAYS}
    t_start, t_end = ph["t_start_s"].tolist(), ph["t_end_s"].tolist()
    support, swing, step = ph["support"].tolist(), ph["swing_foot"].tolist(), ph["step_index"].tolist()
    heel, toe = ph["heel_strike"].tolist(), ph["toe_off"].tolist()
    phases = [
        WalkingPhase(t_start[i], t_end[i], support[i], swing[i], step[i],
                     **{name: cols[name][i] for name in _PHASE_ARRAYS},
                     heel_strike=bool(heel[i]), toe_off=bool(toe[i]))
        for i in range(n_phases)
    ]  # fmt: skip
    finite = bool(np.isfinite(knots).all() and all(np.isfinite(c).all() for c in cols.values())
                  and np.isfinite(ph["t_start_s"]).all() and np.isfinite(ph["t_end_s"]).all()
                  and math.isfinite(solve_ms + cost + dt + mass_kg + sum(soles)))  # fmt: skip
    plan = WalkingPlan(
        utime=utime, plan_id=plan_id, replan_index=replan_index, status=status, status_reason=reason,
        solve_ms=solve_ms, iterations=iterations, cost=cost, t0_utime=t0_utime, dt=dt, mass_kg=mass_kg,
        com_state=knots[: 6 * n], com_control=knots[6 * n : 9 * n], com_gain=knots[9 * n :],
        phases=phases, num_steps_remaining=steps_remaining, adjusted_step_index=adjusted,
        p_world_sole_nominal=np.array(soles[:3]), p_world_sole_adjusted=np.array(soles[3:]),
    )  # fmt: skip
    return plan, finite
