"""Pure core of the state estimator: `Estimator(config).step(sensors) -> (RobotState | None, status)`.

Paper Section IV-G: the controller needs the root position, velocity, orientation, angular
velocity and all joint positions and velocities, "gathered by several state estimators" (ref. [14],
Xinjilefu et al.; the filter family of Bloesch et al. 2012). This core decouples them:

1. Base orientation and angular velocity: `attitude.AttitudeFilter` (IMU quaternion + gyro,
   gyro bias estimated continuously and, when standing still, from the gyro reading minus the
   pelvis rate the planted legs' kinematics give).
2. Contacts: `contact.FootContact` per foot (ankle F/T normal force with hysteresis; NaN and stuck
   sensors detected, their force replaced by the accelerometer-based estimate).
3. Base position and velocity: `base_kf.BaseKF`, a filterpy KalmanFilter predicting with the
   accelerometer (rotated to world, gravity removed) and corrected by stance-foot kinematics: one
   pinocchio forward kinematics per tick (pelvis fixed at the identity, velocity [0, omega, qdot])
   gives each sole's position p_P_sole and velocity omega x p_P_sole + J qdot in the pelvis frame.
   Only anchored feet (contact.py, "Stance anchor": loaded and still for 10 ms, released while
   slipping) give the position + velocity measurement; an unanchored foot's remembered sole
   position follows the kinematics every tick, so it anchors where it settled, not where its heel
   or edge first struck. While no foot is anchored but one touches the ground, its zero velocity
   alone is measured (loose std), which also re-converges the velocity after a sensor gap (without
   it a wrong predicted velocity would keep every foot from anchoring).
4. Joints: positions from the encoders as measured (their noise, 2e-4 rad in the sim, is far
   below what a filter's lag would cost); velocities optionally low-passed (first order, cutoff
   `joint_velocity_cutoff_hz`). Default pass-through: the encoder-rate noise (5e-3 rad/s in the
   sim) is already small against the controller's damping terms, and a 50 Hz filter, which would
   halve it, adds ~3 ms of lag to the stance-leg damping of paper Section IV. On hardware with
   noisier rates, set the cutoff (the filtered rates then also feed the standing-still test).

Fast path (`fast_path`, the default): the attitude filter, the Kalman predict / update, the leg
kinematics (the 2 x 6 leg joints only, not the whole model) and the per-tick vector glue run as
compiled kernels (fast.py) doing the same algebra on preallocated arrays; `fast_path=False` runs
the plain filterpy / pinocchio formulation, the reference the fast path is tested against
(tests/estimator/test_estimator_fast.py: the same states to ~1e-15 on recorded runs).

Stationary point of a stance foot: its sole centre, or with `anchor_at_cop` its centre of pressure
from the ankle F/T sensor (c = (-My, Mx) / Fz in the sole frame, clipped to the sole; the sole
centre below `cop_min_fz`). On a flat foot any
point of the sole is still; while a foot rolls on its heel or toe (II-E heel strike, toe push-off)
only the CoP is. The remembered world point moves with c (by R_W_sole dc) while the foot is anchored;
its velocity is the material point's, v_sole + w_sole x r. Measured on a 0.8 m heel-toe walk: 4.6 mm
position RMSE, against 31 mm with the sole centre as the anchor (`anchor_at_cop` False).

Initialization (first valid sample): the robot stands on flat ground. Orientation = the IMU's;
the stance soles (F/T contact, both if none reads loaded) are assumed on z = 0, which fixes the
pelvis height by forward kinematics; the pelvis x, y are `initial_x`, `initial_y` (0 unless given);
velocity 0, biases 0. Every foot's remembered world position is its sole position at that instant.

Bad input (never a NaN published; each problem is counted and named in the status):
- wrong joint count / malformed arrays: rejected (not applied); if the tick is new, a dead-
  reckoned state (constant velocity, last joints) is returned so lockstep consumers still get
  an answer, with status degraded.
- the same tick again (same tick and utime as the last one; the sim republishes tick 0 until the
  first command): answered again with the same state, counted as "repeated".
- older utime, or the same utime with another tick: rejected as stale, no state returned.
- gap in the ticks (missing sensor messages): predicted over the real elapsed time; counted;
  the attitude takes the measured IMU orientation (one gyro sample integrated over the gap can be
  tens of mrad off); for gap_slip_holdoff_ticks no foot is released as slipping (the predicted
  velocity is poor); a gap longer than max_gap_s resets the base velocity and covariance.
- NaN/inf IMU parts: without a gyro sample the pelvis rate comes from the anchored feet's leg
  kinematics (the last rate held when no foot is anchored) and the attitude dead-reckons with it;
  without a specific force the base filter predicts at constant velocity with inflated process
  noise; the kinematic update keeps it anchored.
- NaN joint values: the last good value is used; a leg with a bad joint gives no kinematic
  measurement.
- NaN or stuck foot sensor: its normal force comes from the accelerometer fallback.
- Frozen IMU (gyro and accelerometer repeating bit for bit for imu_frozen_ticks samples): as NaN
  rate and specific force; the frozen orientation is still used as a measurement.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from services.common import atlas_model as am
from services.common.constants import GRAVITY_MPS2
from services.common.overrides import merge
from services.common.pin_model import load_model, sole_frame_ids
from services.common.state import NQ, NUM_JOINTS, NV, RobotState
from services.common.status import SERVICE_DEGRADED, SERVICE_ERROR, SERVICE_OK
from services.estimator import fast as kernels
from services.estimator.attitude import AttitudeConfig, AttitudeFilter, matrix_to_quat, quat_to_matrix
from services.estimator.base_kf import BaseKF, BaseKFConfig
from services.estimator.contact import ContactConfig, FootContact
from services.estimator.fast import LegKinematics

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

TOUCHDOWN_COUNTERS = ("touchdowns_left", "touchdowns_right")
SLIP_COUNTERS = ("slips_left", "slips_right")
COUNTER_NAMES = (
    "ticks", "published", "repeated", "rejected_joint_count", "rejected_malformed", "rejected_stale",
    "sensor_gaps", "missed_ticks", "resets", "imu_invalid", "imu_frozen", "joint_invalid",
    "ft_invalid_left", "ft_invalid_right", "ft_stuck_left", "ft_stuck_right",
    "touchdowns_left", "touchdowns_right", "slips_left", "slips_right", "no_stance_ticks",
    "output_nonfinite",
)


@dataclass(frozen=True)
class EstimatorConfig:
    attitude: AttitudeConfig = field(default_factory=AttitudeConfig)
    base: BaseKFConfig = field(default_factory=BaseKFConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    initial_x: float = 0.0  # pelvis x at start [m]
    initial_y: float = 0.0  # pelvis y at start [m]
    dt_nominal_s: float = 0.001  # sensor period [s]
    max_gap_s: float = 0.1  # longer sensor gaps reset the base velocity [s]
    # Joint-velocity low-pass cutoff [Hz], 0 = pass-through (module docstring, item 4: the sim's
    # 5e-3 rad/s rate noise does not justify the lag of a filter).
    joint_velocity_cutoff_hz: float = 0.0
    # Standing-still test for the gyro-bias aid: both feet in contact, every leg joint slower
    # than still_joint_rate [rad/s], | |f| - g | < still_accel [m/s^2], |omega| < still_gyro [rad/s].
    still_joint_rate: float = 0.05
    still_accel: float = 0.3
    still_gyro: float = 0.03
    imu_invalid_q_scale: float = 100.0  # process-noise inflation without an accelerometer sample
    # a live IMU always has noise: gyro and accelerometer repeating bit for bit for this many
    # samples mean a frozen IMU, whose readings are then not used until they change [ticks]
    imu_frozen_ticks: int = 5
    quat_norm_tol: float = 0.05  # |‖quat‖ - 1| above this: the IMU quaternion is invalid
    degraded_hold_s: float = 0.1  # a problem keeps status "degraded" this long [s]
    # after a sensor gap the predicted base velocity is poor: no foot is called slipping for this
    # many ticks (module docstring, item 3) [ticks]
    gap_slip_holdoff_ticks: int = 50
    # Stationary point of a stance foot (module docstring): its centre of pressure from the ankle F/T
    # (c = (-My, Mx) / Fz in the sole frame, clipped to the sole) when the foot carries more than
    # cop_min_fz, else the sole centre. A foot rolling on its heel or toe (II-E) keeps its CoP still,
    # not its sole centre: 4.6 mm against 31 mm RMSE on a 0.8 m heel-toe walk; as good either way on
    # flat-footed walks (False: the sole centre).
    anchor_at_cop: bool = True
    cop_min_fz: float = 50.0  # [N]
    # Compiled kernels (fast.py) for the attitude filter, the Kalman predict / update, the leg
    # kinematics and the quaternions; False: filterpy and pinocchio (the reference; the same
    # estimates to round-off, tests/estimator/test_estimator_fast.py).
    fast_path: bool = True

    def __post_init__(self):
        if self.dt_nominal_s <= 0 or self.max_gap_s <= self.dt_nominal_s:
            raise ValueError(f"EstimatorConfig: dt_nominal_s={self.dt_nominal_s} s, "
                             f"max_gap_s={self.max_gap_s} s")
        if self.joint_velocity_cutoff_hz < 0:
            raise ValueError(f"EstimatorConfig: joint_velocity_cutoff_hz={self.joint_velocity_cutoff_hz} < 0")


def estimator_config(**overrides) -> EstimatorConfig:
    """EstimatorConfig from keyword overrides, where the sub-configs (attitude, base, contact) may be
    given as dicts of their fields: estimator_config(anchor_at_cop=True, base={"sigma_p": 0.001}).
    Unknown fields and wrong types raise ConfigError naming them (services.common.overrides.merge)."""
    return merge(EstimatorConfig(), overrides)


@dataclass
class EstimatorStatus:
    status: int  # 0 ok, 1 degraded, 2 error
    message: str
    compute_us: float  # compute time of this step [us] (wall clock, for the monitor only)
    counters: dict[str, int]
    utime: int = 0


@dataclass
class SensorSample:
    """One sensors_t sample as numpy arrays (field names and units as in lcmtypes/sensors_t.lcm)."""

    utime: int
    tick: int
    num_joints: int
    q_measured: np.ndarray  # [rad]
    v_measured: np.ndarray  # [rad/s]
    tau_measured: np.ndarray  # [N m]
    quat_world_imu: np.ndarray  # x y z w
    angular_velocity_imu: np.ndarray  # [rad/s], pelvis frame
    linear_acceleration_imu: np.ndarray  # specific force [m/s^2], pelvis frame
    wrench_foot_ft: np.ndarray  # (2, 6) force [N], torque [N m], foot frame

    @classmethod
    def from_any(cls, s) -> SensorSample:
        """From a sensors_t message, sim.core.Sensors (fields q, v, tau), or any object with the
        sensors_t attribute names. Raises ValueError/TypeError/AttributeError if unusable."""
        if isinstance(s, SensorSample):
            return s
        f = np.asarray
        q = s.q_measured if hasattr(s, "q_measured") else s.q
        v = s.v_measured if hasattr(s, "v_measured") else s.v
        tau = s.tau_measured if hasattr(s, "tau_measured") else s.tau
        return cls(
            utime=int(s.utime), tick=int(s.tick), num_joints=int(getattr(s, "num_joints", len(q))),
            q_measured=f(q, dtype=float), v_measured=f(v, dtype=float), tau_measured=f(tau, dtype=float),
            quat_world_imu=f(s.quat_world_imu, dtype=float),
            angular_velocity_imu=f(s.angular_velocity_imu, dtype=float),
            linear_acceleration_imu=f(s.linear_acceleration_imu, dtype=float),
            wrench_foot_ft=f(s.wrench_foot_ft, dtype=float),
        )


class Estimator:
    """Floating-base state estimator (module docstring). One instance per sensor stream."""

    def __init__(self, config: EstimatorConfig = EstimatorConfig()):
        self.config = config
        self.model = load_model()
        self.data = self.model.createData()
        self.sole_ids = sole_frame_ids()
        self.mass = float(pin.computeTotalMass(self.model))  # [kg]
        self.attitude = AttitudeFilter(config.attitude, fast=config.fast_path)
        self.base = BaseKF(config.base, fast=config.fast_path)
        self._legs_fk = LegKinematics(self.model, self.sole_ids) if config.fast_path else None
        if config.fast_path:
            kernels.warm_up()  # compile / load the kernels now, not in the first ticks
        self._imu_prev = np.full(6, np.nan)  # last gyro + accelerometer sample (frozen-IMU check)
        self._imu_repeats = 0
        self._R_meas = np.eye(3)  # fast_path buffers: this tick's measured orientation,
        self._Rp = np.zeros((2, 3))  # R p_P_anchor_i [m], R v_P_anchor_i [m/s] (rows),
        self._Rv = np.zeros((2, 3))
        self._speed = np.zeros(2)  # the anchor points' predicted world speeds [m/s]
        self.feet = [FootContact(config.contact) for _ in range(2)]
        self.leg_joints = [
            np.array([i for i, n in enumerate(am.JOINT_NAMES) if n.startswith(side)])
            for side in ("l_leg_", "r_leg_")
        ]
        self._legs = np.concatenate(self.leg_joints)
        self.counters = {k: 0 for k in COUNTER_NAMES}
        self.initialized = False
        self.last_utime: int | None = None
        self.last_state: RobotState | None = None
        self.q_joints = am.joint_vector(am.nominal_standing_q())  # last good joint angles [rad]
        self.v_joints = np.zeros(NUM_JOINTS)  # last good joint rates [rad/s]
        self.v_joints_filtered = np.zeros(NUM_JOINTS)
        self.p_W_foot = np.zeros((2, 3))  # remembered stationary point (CoP or sole centre) of each foot [m]
        self.p_P_sole = np.zeros((2, 3))  # sole centre in the pelvis frame [m]
        self.R_P_sole = np.tile(np.eye(3), (2, 1, 1))  # sole orientation in the pelvis frame
        self.c_anchor = np.zeros((2, 3))  # anchor point in the sole frame (CoP, z = 0) [m]
        self._half_sole = np.array([0.5 * am.FOOT_SOLE.length, 0.5 * am.FOOT_SOLE.width])
        self._r_P = np.zeros((2, 3))  # anchor_at_cop: sole centre -> anchor point, pelvis frame [m]
        self._cop = np.zeros(3)  # anchor_at_cop: one foot's CoP in its sole frame [m]
        self._P_anchor, self._V_anchor = np.zeros((2, 3)), np.zeros((2, 3))  # fast path's anchor rows
        self._ft_ok, self._anchored = np.zeros(2, dtype=np.bool_), np.zeros(2, dtype=np.bool_)
        self.v_P_sole = np.zeros((2, 3))  # sole velocity relative to the pelvis, pelvis frame [m/s]
        self.w_P_sole = np.zeros((2, 3))  # foot angular velocity omega + J_w qdot, pelvis frame [rad/s]
        self.still = False
        self._q_fk = pin.neutral(self.model)
        self._v_fk = np.zeros(self.model.nv)
        self._last_problem_utime = -(10**18)
        self._message = "waiting for the first sensor sample"
        self._problems: list[str] = []
        self._error = False
        self._lp_dt = None
        self._lp_alpha = 1.0
        self._f_total_z = self.mass * GRAVITY_MPS2  # last total vertical ground force [N]
        self._slip_holdoff = 0  # ticks left without slip detection (after a sensor gap)
        self._still_rate_error = np.zeros(3)  # for the attitude's standing-still aid [rad/s]

    # ------------------------------------------------------------------------------ helpers
    def _imu_frozen(self, gyro: np.ndarray, f_imu: np.ndarray) -> bool:
        """True once gyro and accelerometer have repeated bit for bit for imu_frozen_ticks samples."""
        prev = self._imu_prev
        if gyro[0] == prev[0] and (gyro == prev[:3]).all() and (f_imu == prev[3:]).all():
            self._imu_repeats += 1
        else:
            self._imu_repeats = 0
            prev[:3] = gyro
            prev[3:] = f_imu
        return self._imu_repeats >= self.config.imu_frozen_ticks

    def _problem(self, counter: str | None, text: str) -> None:
        if counter is not None:
            self.counters[counter] += 1
        self._problems.append(text)

    def _status(self, utime: int, t0: float) -> EstimatorStatus:
        if self._problems:
            self._message = "; ".join(self._problems)
            self._last_problem_utime = utime
        if not self.initialized or self._error:
            level = SERVICE_ERROR
        elif utime - self._last_problem_utime <= self.config.degraded_hold_s * 1e6:
            level = SERVICE_DEGRADED
        else:
            level = SERVICE_OK
            self._message = "ok"
        compute_us = (time.perf_counter() - t0) * 1e6
        return EstimatorStatus(level, self._message, compute_us, dict(self.counters), utime)

    def _kinematics(self, omega: np.ndarray, qdot: np.ndarray) -> None:
        """One forward kinematics, pelvis at the identity: sole positions and velocities (pelvis frame)."""
        if self._legs_fk is not None:
            self._legs_fk(self.q_joints, qdot, omega, self.p_P_sole, self.R_P_sole, self.v_P_sole,
                          self.w_P_sole)
            return
        self._q_fk[7:] = self.q_joints
        self._v_fk[3:6] = omega
        self._v_fk[6:] = qdot
        pin.forwardKinematics(self.model, self.data, self._q_fk, self._v_fk)
        for i, fid in enumerate(self.sole_ids):
            pin.updateFramePlacement(self.model, self.data, fid)
            self.p_P_sole[i] = self.data.oMf[fid].translation
            self.R_P_sole[i] = self.data.oMf[fid].rotation
            m = pin.getFrameVelocity(self.model, self.data, fid, LWA)
            self.v_P_sole[i] = m.linear
            self.w_P_sole[i] = m.angular

    def _output(self, utime: int, tick: int) -> RobotState:
        R = self.attitude.R_world_pelvis
        q = np.empty(NQ)
        v = np.empty(NV)
        l, r = self.feet
        if self.config.fast_path:
            total = kernels.fill_state(self.base.kf.x, R, self.attitude.omega, self.q_joints,
                                       self.v_joints_filtered, q, v)
        else:
            q[0:3] = self.base.p_W
            q[3:7] = matrix_to_quat(R)
            q[7:] = self.q_joints
            v[0:3] = R.T @ self.base.v_W
            v[3:6] = self.attitude.omega
            v[6:] = self.v_joints_filtered
            total = q.sum() + v.sum()
        st = RobotState(utime=utime, tick=tick, q=q, v=v, contact=np.array([l.contact, r.contact]),
                        force_z=np.array([l.force_z, r.force_z]), source="estimated")
        if not math.isfinite(total + l.force_z + r.force_z):
            self._problem("output_nonfinite", f"non-finite output at tick {tick}: last good state held")
            self._error = True
            if self.last_state is None:
                raise RuntimeError(f"estimator: non-finite first state at tick {tick}")
            self._recover()
            last = self.last_state
            st = RobotState(utime=utime, tick=tick, q=last.q.copy(), v=last.v.copy(),
                            contact=last.contact.copy(), force_z=last.force_z.copy(), source="estimated")
        self.last_state = st
        self.counters["published"] += 1
        return st

    def _recover(self) -> None:
        """Reset the filters to the last good state after a non-finite result (should not happen)."""
        last = self.last_state
        self.attitude.reset(quat_to_matrix(last.q[3:7]), np.zeros(3))
        R = self.attitude.R_world_pelvis
        self.base.reset(last.q[0:3], R @ last.v[0:3])
        self.v_joints_filtered[:] = last.v[6:]

    # ------------------------------------------------------------------------------ step
    def step(self, sensors) -> tuple[RobotState | None, EstimatorStatus]:
        """Estimate the state for one sensor sample (sensors_t or SensorSample)."""
        t0 = time.perf_counter()
        self._problems = []
        self._error = False
        self.counters["ticks"] += 1
        try:
            s = SensorSample.from_any(sensors)
        except (ValueError, TypeError, AttributeError) as e:
            self._problem("rejected_malformed", f"malformed sensor message: {e}")
            return None, self._status(self.last_utime or 0, t0)
        utime, tick = s.utime, s.tick
        if (utime == self.last_utime and self.last_state is not None and tick == self.last_state.tick
                and self.last_state.utime == utime):
            # the same tick again (the sim republishes tick 0 until its first command arrives):
            # answer it again with the same state, so a consumer that missed it is not stalled
            self.counters["repeated"] += 1
            return self.last_state, self._status(utime, t0)
        if self.last_utime is not None and utime <= self.last_utime:
            self._problem("rejected_stale", f"stale sensor sample utime {utime} <= last {self.last_utime}")
            return None, self._status(self.last_utime, t0)

        n = NUM_JOINTS
        if s.num_joints != n or any(a.shape != (n,) for a in (s.q_measured, s.v_measured, s.tau_measured)):
            self._problem("rejected_joint_count", f"tick {tick}: num_joints={s.num_joints}, arrays "
                          f"{s.q_measured.shape} {s.v_measured.shape} {s.tau_measured.shape}, expected {n}")
            return self._dead_reckon(utime, tick), self._status(utime, t0)
        if s.quat_world_imu.shape != (4,) or s.angular_velocity_imu.shape != (3,) or \
                s.linear_acceleration_imu.shape != (3,) or s.wrench_foot_ft.shape != (2, 6):
            self._problem("rejected_malformed", f"tick {tick}: IMU or F/T array of the wrong shape")
            return self._dead_reckon(utime, tick), self._status(utime, t0)

        # ---- validity of each sensor group (one sum tells whether everything is finite)
        quat, gyro, f_imu = s.quat_world_imu, s.angular_velocity_imu, s.linear_acceleration_imu
        if self.config.fast_path:
            all_finite, qn2 = kernels.sensor_checks(s.q_measured, s.v_measured, quat, gyro, f_imu,
                                                    s.wrench_foot_ft)
        else:
            all_finite = math.isfinite(s.q_measured.sum() + s.v_measured.sum() + quat.sum() + gyro.sum()
                                       + f_imu.sum() + s.wrench_foot_ft.sum())
            qn2 = float(quat @ quat)
        quat_ok = math.isfinite(qn2) and abs(math.sqrt(qn2) - 1.0) < self.config.quat_norm_tol
        if not all_finite:
            gyro = gyro if math.isfinite(gyro.sum()) else None
            f_imu = f_imu if math.isfinite(f_imu.sum()) else None
        if gyro is not None and f_imu is not None and self._imu_frozen(gyro, f_imu):
            # the frozen rate and specific force are not integrated; the frozen orientation stays a
            # measurement (over a short freeze it is closer than the last rate dead-reckoned)
            self._problem("imu_frozen", f"tick {tick}: IMU gyro and accelerometer repeat bit for bit")
            gyro, f_imu = None, None
        if not quat_ok or gyro is None or f_imu is None:
            bad = [nm for nm, ok in (("quaternion", quat_ok), ("gyro", gyro is not None),
                                     ("accelerometer", f_imu is not None)) if not ok]
            self._problem("imu_invalid", f"tick {tick}: IMU {', '.join(bad)} invalid")
        joints_ok = all_finite or math.isfinite(s.q_measured.sum() + s.v_measured.sum())
        if not joints_ok:
            q_ok = np.isfinite(s.q_measured)
            v_ok = np.isfinite(s.v_measured)
            bad = [am.JOINT_NAMES[i] for i in np.flatnonzero(~(q_ok & v_ok))]
            self._problem("joint_invalid", f"tick {tick}: non-finite encoder values for {', '.join(bad[:4])}")
            leg_ok = [bool(q_ok[ix].all() and v_ok[ix].all()) for ix in self.leg_joints]
            self.q_joints[q_ok] = s.q_measured[q_ok]
            self.v_joints[v_ok] = s.v_measured[v_ok]
        else:
            leg_ok = [True, True]
            self.q_joints[:] = s.q_measured
            self.v_joints[:] = s.v_measured
        ft_ok = []
        for i, foot in enumerate(self.feet):
            side = ("left", "right")[i]
            ok = foot.check(s.wrench_foot_ft[i])
            if not ok:
                if foot.stuck:
                    self._problem(f"ft_stuck_{side}", f"{side} foot F/T sensor stuck (identical readings)")
                else:
                    self._problem(f"ft_invalid_{side}", f"{side} foot F/T sensor non-finite")
            ft_ok.append(ok)

        if not self.initialized:
            if not (quat_ok and all(leg_ok)):
                self._problem(None, f"tick {tick}: cannot initialize without a valid IMU quaternion "
                              "and leg joint angles")
                return None, self._status(utime, t0)
            self._initialize(s, quat, gyro, ft_ok)
            self.last_utime = utime
            return self._output(utime, tick), self._status(utime, t0)

        # ---- time step
        c = self.config
        dt = (utime - self.last_utime) * 1e-6
        self.last_utime = utime
        if dt > 1.5 * c.dt_nominal_s:
            self._slip_holdoff = c.gap_slip_holdoff_ticks
            missed = int(round(dt / c.dt_nominal_s)) - 1
            self.counters["missed_ticks"] += missed
            self._problem("sensor_gaps", f"tick {tick}: {missed} sensor samples missing "
                          f"({dt * 1e3:.1f} ms gap)")
        if dt > c.max_gap_s:
            self._problem("resets", f"tick {tick}: gap {dt:.3f} s > max_gap_s: base velocity reset")
            self.base.reset(self.base.p_W.copy(), np.zeros(3), self.base.b_a.copy())
            dt = c.dt_nominal_s

        # ---- 1. attitude (after a sensor gap the measured orientation replaces the one-sample
        # integration of the gyro over the whole gap)
        if not quat_ok:
            R_meas = None
        elif self.config.fast_path:
            R_meas = self._R_meas
            kernels.quat_to_matrix(quat, R_meas)
        else:
            R_meas = quat_to_matrix(quat)
        self.attitude.step(dt, gyro, R_meas, still=self.still, rate_error=self._still_rate_error)
        if self._slip_holdoff == c.gap_slip_holdoff_ticks and R_meas is not None:
            self.attitude.R_world_pelvis[:] = R_meas
        R = self.attitude.R_world_pelvis
        omega = self.attitude.omega

        # ---- joint-velocity filter
        self._filter_joint_velocities(dt)

        # ---- 3a. predict the base
        self.base.predict(dt, R, f_imu, q_scale=1.0 if f_imu is not None else c.imu_invalid_q_scale)

        # ---- kinematics (one FK) and 2. contacts
        self._kinematics(omega, self.v_joints)
        if gyro is None:
            omega = self._kinematic_rate(omega, leg_ok)
        if f_imu is not None:
            self._f_total_z = self.mass * (kernels.row_dot(R, 2, f_imu) if self.config.fast_path
                                           else float(R[2] @ f_imu))
        fz = [float(s.wrench_foot_ft[i, 2]) if ft_ok[i] else None for i in range(2)]
        for i in range(2):
            if fz[i] is None:  # bad sensor: total vertical force from the accelerometer minus the other foot
                other = fz[1 - i]
                fz[i] = max(0.0, self._f_total_z - other if other is not None else 0.5 * self._f_total_z)
        p_W = self.base.p_W
        v_W = self.base.v_W
        if self.config.anchor_at_cop and self.config.fast_path:
            P_anchor, V_anchor = self._P_anchor, self._V_anchor
            self._ft_ok[0], self._ft_ok[1] = ft_ok[0], ft_ok[1]
            self._anchored[0], self._anchored[1] = self.feet[0].anchored, self.feet[1].anchored
            kernels.anchor_points(R, self.R_P_sole, self.p_P_sole, self.v_P_sole, self.w_P_sole,
                                  s.wrench_foot_ft, self._ft_ok, self._anchored, self.config.cop_min_fz,
                                  self._half_sole, self.c_anchor, self.p_W_foot, P_anchor, V_anchor)
        elif self.config.anchor_at_cop:  # anchor points: the CoP of a loaded foot, else the sole centre
            r_P, cop, hs = self._r_P, self._cop, self._half_sole
            for i in range(2):
                cop[:] = 0.0
                w6 = s.wrench_foot_ft[i]
                if ft_ok[i] and w6[2] > self.config.cop_min_fz:
                    cop[0] = min(max(-w6[4] / w6[2], -hs[0]), hs[0])
                    cop[1] = min(max(w6[3] / w6[2], -hs[1]), hs[1])
                np.dot(self.R_P_sole[i], cop, out=r_P[i])
                if self.feet[i].anchored:  # a flat foot: the remembered point moves with the anchor
                    self.p_W_foot[i] += R @ (self.R_P_sole[i] @ (cop - self.c_anchor[i]))
                self.c_anchor[i] = cop
            P_anchor = self.p_P_sole + r_P  # rows: anchor points, pelvis frame [m]
            V_anchor = self.v_P_sole + np.cross(self.w_P_sole, r_P)  # their omega x p_P + J qdot [m/s]
        else:
            P_anchor, V_anchor = self.p_P_sole, self.v_P_sole  # sole centres [m], [m/s]
        if self.config.fast_path:
            Rp, Rv, speed = self._Rp, self._Rv, self._speed
            kernels.soles_world(R, P_anchor, V_anchor, v_W, Rp, Rv, speed)
        else:
            Rp = P_anchor @ R.T  # rows: R p_P_anchor_i [m]
            Rv = V_anchor @ R.T  # rows: R (omega x p_P_anchor_i + J_i qdot) [m/s]
            # predicted world speed of each anchor point [m/s]
            speed = [math.sqrt(float(d @ d)) for d in (v_W + Rv[0], v_W + Rv[1])]
        for i, foot in enumerate(self.feet):
            was_anchored = foot.anchored
            if foot.update(fz[i]):
                self.counters[TOUCHDOWN_COUNTERS[i]] += 1
            if foot.update_anchor(float(speed[i]), allow_slip=self._slip_holdoff == 0) == "slip":
                self.counters[SLIP_COUNTERS[i]] += 1
            # not (yet) a stationary point: its foothold follows the kinematics; with anchor_at_cop also
            # on the tick it anchors, so that it is the point of this tick's CoP (which chatters by cm
            # while a foot settles)
            if not foot.anchored or (not was_anchored and self.config.anchor_at_cop):
                self.p_W_foot[i] = p_W + Rp[i]

        # ---- 3b. kinematic measurement from the anchored feet, weighted by their normal forces
        w = [max(f.force_z, 1.0) if f.anchored and leg_ok[i] else 0.0 for i, f in enumerate(self.feet)]
        w_sum = w[0] + w[1]
        if w_sum > 0.0:
            a, b = w[0] / w_sum, w[1] / w_sum
            self.base.update_stance(self.p_W_foot, Rp, Rv, a, b)
        else:
            self.counters["no_stance_ticks"] += 1
            w = [max(f.force_z, 1.0) if f.contact and leg_ok[i] else 0.0 for i, f in enumerate(self.feet)]
            w_sum = w[0] + w[1]
            if w_sum > 0.0:  # touching but not yet anchored feet: their velocity only
                self.base.update_velocity(-(w[0] * Rv[0] + w[1] * Rv[1]) / w_sum)
        if self._slip_holdoff > 0:
            self._slip_holdoff -= 1

        # ---- standing-still test for the next attitude step
        self.still = (all(f.contact for f in self.feet) and joints_ok and gyro is not None
                      and f_imu is not None)
        if self.still and self.config.fast_path:
            leg_rate, f_norm, w_max = kernels.still_inputs(self.v_joints_filtered, self._legs, f_imu, omega)
            self.still = (leg_rate < c.still_joint_rate and abs(f_norm - GRAVITY_MPS2) < c.still_accel
                          and w_max < c.still_gyro)
        elif self.still:
            self.still = bool(
                np.abs(self.v_joints_filtered[self._legs]).max() < c.still_joint_rate
                and abs(math.sqrt(float(f_imu @ f_imu)) - GRAVITY_MPS2) < c.still_accel
                and np.abs(omega).max() < c.still_gyro
            )
        if self.still:  # the planted feet's apparent rotation rate = omega - true pelvis rate
            if self.config.fast_path:
                kernels.row_mean(self.w_P_sole, self._still_rate_error)
            else:
                self._still_rate_error = 0.5 * (self.w_P_sole[0] + self.w_P_sole[1])
        return self._output(utime, tick), self._status(utime, t0)

    def _kinematic_rate(self, omega: np.ndarray, leg_ok: list[bool]) -> np.ndarray:
        """Without a gyro sample: the pelvis rate from the anchored feet's leg kinematics (a stance
        foot does not turn, so the pelvis turns at omega - w_P_sole = -J_w qdot), not the last rate
        held, which while walking soon makes a planted foot look as if it slid and releases its
        anchor; the sole velocities are recomputed with it. Without an anchored foot the held rate
        stays."""
        w = [max(f.force_z, 1.0) if f.anchored and leg_ok[i] else 0.0 for i, f in enumerate(self.feet)]
        w_sum = w[0] + w[1]
        if w_sum <= 0.0:
            return omega
        rate = omega - (w[0] * self.w_P_sole[0] + w[1] * self.w_P_sole[1]) / w_sum
        self.attitude.omega[:] = rate
        self._kinematics(self.attitude.omega, self.v_joints)
        return self.attitude.omega

    def _filter_joint_velocities(self, dt: float) -> None:
        fc = self.config.joint_velocity_cutoff_hz
        if fc <= 0.0:
            self.v_joints_filtered[:] = self.v_joints
            return
        if dt != self._lp_dt:
            self._lp_alpha = 1.0 - np.exp(-2.0 * np.pi * fc * dt)
            self._lp_dt = dt
        self.v_joints_filtered += self._lp_alpha * (self.v_joints - self.v_joints_filtered)

    def _initialize(self, s: SensorSample, quat: np.ndarray, gyro, ft_ok: list[bool]) -> None:
        """First state: standing on z = 0 at (initial_x, initial_y) (module docstring)."""
        R = quat_to_matrix(quat)
        self.attitude.reset(R, np.zeros(3))
        if gyro is not None:
            self.attitude.omega = gyro.copy()
        self.v_joints_filtered[:] = self.v_joints
        self._kinematics(self.attitude.omega, self.v_joints)
        stance = []
        for i, foot in enumerate(self.feet):
            foot.reset(float(s.wrench_foot_ft[i, 2]) if ft_ok[i] else 0.0)
            if foot.contact:
                stance.append(i)
        if not stance:
            stance = [0, 1]
            for foot in self.feet:
                foot.contact = foot.anchored = True
        p_W_sole_rel = self.p_P_sole @ R.T  # R p_P_sole for each foot, rows
        z = -float(np.mean([p_W_sole_rel[i, 2] for i in stance]))
        p_W = np.array([self.config.initial_x, self.config.initial_y, z])
        self.base.reset(p_W, np.zeros(3), np.zeros(3))
        self.p_W_foot[:] = p_W + p_W_sole_rel
        self.c_anchor[:] = 0.0  # the sole centres; the first step moves them to the CoPs
        self.initialized = True

    def _dead_reckon(self, utime: int, tick: int) -> RobotState | None:
        """State for a rejected but new tick: constant-velocity prediction, joints held."""
        if not self.initialized:
            return None
        dt = min((utime - self.last_utime) * 1e-6, self.config.max_gap_s)
        self.last_utime = utime
        R = self.attitude.R_world_pelvis
        self.attitude.step(dt, None, None)
        self.base.predict(dt, R, None, q_scale=self.config.imu_invalid_q_scale)
        return self._output(utime, tick)
