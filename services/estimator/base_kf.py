"""Kalman filter for the pelvis position and velocity (filterpy.kalman.KalmanFilter).

The base-state estimator of ref. [14] (Xinjilefu et al.) / Bloesch et al. 2012, in its simplest
decoupled form: the orientation comes from the attitude filter, so the translational part is a
linear time-varying Kalman filter.

State (9): x = [p_W (3) m, v_W (3) m/s, b_a (3) m/s^2]
    p_W, v_W: pelvis (= IMU) position and velocity in the world frame;
    b_a: accelerometer bias in the pelvis frame.

Process model (predict, every tick, dt = 1 ms nominal), input u = R f + g:
    a_W   = R (f - b_a) + g            f: accelerometer specific force (pelvis frame) [m/s^2],
                                       R = R_world_pelvis from the attitude filter, g = (0, 0, -9.81)
    p_W' = p_W + dt v_W + dt^2/2 a_W
    v_W' = v_W + dt a_W
    b_a' = b_a
so  F = [[I, dt I, -dt^2/2 R], [0, I, -dt R], [0, 0, I]],  B = [[dt^2/2 I], [dt I], [0]].
Process noise: the acceleration error (accelerometer noise, the pelvis vibrating against the
rigid-body model, attitude error times g) as discrete white noise of std sigma_a per axis,
    Q_pv = sigma_a^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]],
and a bias random walk Q_b = sigma_ba^2 dt I. sigma_a = 0.5 m/s^2 by default: larger than the
accelerometer's white noise (~0.05 m/s^2 per sample), because the dominant error is the
non-rigid vibration of the pelvis at impacts; sigma_ba = 0.01 m/s^2/sqrt(s) lets the bias adapt in
seconds without following the walking accelerations.

Measurement model (update, when at least one foot is a stance foot), z = [p_W, v_W] (6),
H = [[I, 0, 0], [0, I, 0]]. For a stance foot i whose sole centre was at p_W_foot_i when it
touched down (it is assumed not to move while in contact):
    position  p_W = p_W_foot_i - R p_P_sole_i(q)                  (forward kinematics, pelvis frame)
    velocity  v_W = -R (omega x p_P_sole_i(q) + J_i(q) qdot)       (zero foot velocity)
Both anchored stance feet are blended, weighted by their normal forces (a lightly loaded foot is the one
about to lift or just touching). Measurement noise R_meas = diag(sigma_p^2 I, sigma_v^2 I):
sigma_p = 1 mm (encoder noise ~1e-3 rad over a ~1 m leg and an attitude error ~1 mrad times the leg
length; 5 mm, which would also cover sole compliance, let the filter's position lag the anchored
kinematics through each stride's bounce, and every new anchor inherited the lag: the height estimate
drifted down ~0.5 mm a footstep on 0.8 m steps); sigma_v = 0.03 m/s (joint-rate noise
~0.005-0.05 rad/s through a ~1 m lever, gyro noise times the leg length, and impact transients).
When no foot is an anchor but some foot touches the ground, only the velocity row is used
(update_velocity, H_v = [0, I, 0], std sigma_v_unanchored = 0.1 m/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from services.common.constants import GRAVITY_MPS2
from services.estimator import fast as kernels

GRAVITY_W = np.array([0.0, 0.0, -GRAVITY_MPS2])  # [m/s^2]


@dataclass(frozen=True)
class BaseKFConfig:
    sigma_a: float = 0.5  # acceleration process noise std [m/s^2]
    sigma_ba: float = 0.01  # accelerometer-bias random walk [m/s^2/sqrt(s)]
    sigma_p: float = 0.001  # kinematic position measurement std [m]
    sigma_v: float = 0.03  # kinematic velocity measurement std [m/s]
    # velocity-only measurement of a foot in contact but not (yet) an anchor [m/s] (core module
    # docstring: without it a wrong velocity after a sensor gap would keep every foot unanchored)
    sigma_v_unanchored: float = 0.1
    sigma_p0: float = 0.002  # initial position std [m] (the soles are on z = 0 at start)
    sigma_v0: float = 0.05  # initial velocity std [m/s] (the robot starts at rest)
    sigma_ba0: float = 0.2  # initial accelerometer-bias std [m/s^2]


class BaseKF:
    """filterpy KalmanFilter with the models of the module docstring; matrices built once.

    fast: predict / update do filterpy's algebra in compiled kernels (fast.kf_predict_imu,
    kf_update, kf_update_stance) on the KalmanFilter's own x and P, in place; False: filterpy's
    predict / update (the reference)."""

    def __init__(self, config: BaseKFConfig = BaseKFConfig(), fast: bool = False):
        self.config = config
        self.fast = fast
        kf = KalmanFilter(dim_x=9, dim_z=6, dim_u=3)
        kf.H = np.zeros((6, 9))
        kf.H[:, :6] = np.eye(6)
        kf.R = np.diag([config.sigma_p**2] * 3 + [config.sigma_v**2] * 3)
        self.kf = kf
        self._H_v = np.zeros((3, 9))
        self._H_v[:, 3:6] = np.eye(3)
        self._R_v = np.eye(3) * config.sigma_v_unanchored**2
        self._z_v = np.zeros((3, 1))
        self._F = np.eye(9)
        self._B = np.zeros((9, 3))
        self._Q = np.zeros((9, 9))
        self._u = np.zeros((3, 1))
        self._z = np.zeros((6, 1))
        self._W = np.zeros((9, 9))  # fast: work matrix of kf_predict_imu
        self._dt = None
        self.reset(np.zeros(3))

    def reset(self, p_W: np.ndarray, v_W: np.ndarray | None = None, b_a: np.ndarray | None = None) -> None:
        c = self.config
        x = np.zeros((9, 1))
        x[0:3, 0] = p_W
        if v_W is not None:
            x[3:6, 0] = v_W
        if b_a is not None:
            x[6:9, 0] = b_a
        self.kf.x = x
        self.kf.P = np.diag([c.sigma_p0**2] * 3 + [c.sigma_v0**2] * 3 + [c.sigma_ba0**2] * 3)

    def _set_dt(self, dt: float, q_scale: float) -> None:
        if dt == self._dt and q_scale == 1.0:
            return
        c = self.config
        I3 = np.eye(3)
        self._B[0:3] = 0.5 * dt * dt * I3
        self._B[3:6] = dt * I3
        sa2 = c.sigma_a**2 * q_scale
        self._Q[0:3, 0:3] = sa2 * dt**4 / 4 * I3
        self._Q[0:3, 3:6] = self._Q[3:6, 0:3] = sa2 * dt**3 / 2 * I3
        self._Q[3:6, 3:6] = sa2 * dt * dt * I3
        self._Q[6:9, 6:9] = c.sigma_ba**2 * dt * I3
        self._F[0:3, 3:6] = dt * I3
        self._dt = dt if q_scale == 1.0 else None

    def predict(self, dt: float, R_world_pelvis: np.ndarray, f_pelvis: np.ndarray | None,
                q_scale: float = 1.0) -> None:
        """Propagate by dt [s] with the specific force f [m/s^2] (pelvis frame).

        f = None (accelerometer invalid): constant-velocity prediction with the process noise
        scaled by q_scale, and the bias is left out of the model for this step.
        """
        self._set_dt(dt, q_scale)
        F = self._F
        if self.fast:
            has_f = f_pelvis is not None
            kernels.kf_predict_imu(self.kf.x, self.kf.P, F, self._B, self._Q, self._W, R_world_pelvis,
                                   f_pelvis if has_f else GRAVITY_W, has_f, dt, GRAVITY_W)
            return
        if f_pelvis is None:
            F[0:3, 6:9] = 0.0
            F[3:6, 6:9] = 0.0
            self._u[:, 0] = 0.0
        else:
            F[0:3, 6:9] = -0.5 * dt * dt * R_world_pelvis
            F[3:6, 6:9] = -dt * R_world_pelvis
            self._u[:, 0] = R_world_pelvis @ f_pelvis + GRAVITY_W
        self.kf.predict(u=self._u, B=self._B, F=F, Q=self._Q)

    def update(self, p_W_meas: np.ndarray, v_W_meas: np.ndarray) -> None:
        """Kinematic measurement of the pelvis position [m] and velocity [m/s] (world frame)."""
        self._z[0:3, 0] = p_W_meas
        self._z[3:6, 0] = v_W_meas
        if self.fast:
            kernels.kf_update(self.kf.x, self.kf.P, self._z, self.kf.H, self.kf.R)
        else:
            self.kf.update(self._z, H=self.kf.H)  # H given: filterpy skips reshaping z

    def update_stance(self, p_W_foot: np.ndarray, Rp: np.ndarray, Rv: np.ndarray, a: float, b: float) -> None:
        """update() with the two feet's measurements blended by weights a + b = 1 (module docstring):
        p_W = a (p_W_foot_0 - R p_0) + b (p_W_foot_1 - R p_1), v_W = -(a R v_0 + b R v_1); the rows of
        Rp and Rv are R p_P_sole_i [m] and R (omega x p_P_sole_i + J_i qdot) [m/s]."""
        if self.fast:
            kf = self.kf
            kernels.kf_update_stance(kf.x, kf.P, self._z, kf.H, kf.R, p_W_foot, Rp, Rv, a, b)
            return
        self.update(a * (p_W_foot[0] - Rp[0]) + b * (p_W_foot[1] - Rp[1]), -(a * Rv[0] + b * Rv[1]))

    def update_velocity(self, v_W_meas: np.ndarray) -> None:
        """Velocity-only kinematic measurement [m/s] (world frame), std sigma_v_unanchored."""
        self._z_v[:, 0] = v_W_meas
        if self.fast:
            kernels.kf_update(self.kf.x, self.kf.P, self._z_v, self._H_v, self._R_v)
        else:
            self.kf.update(self._z_v, R=self._R_v, H=self._H_v)

    @property
    def p_W(self) -> np.ndarray:
        return self.kf.x[0:3, 0]

    @property
    def v_W(self) -> np.ndarray:
        return self.kf.x[3:6, 0]

    @property
    def b_a(self) -> np.ndarray:
        return self.kf.x[6:9, 0]
