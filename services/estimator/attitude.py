"""Base orientation and angular velocity from the pelvis IMU, with the gyro bias estimated.

Paper Section IV-G delegates the state estimate to ref. [14] (Xinjilefu et al.), where the base
orientation comes from the IMU. Atlas's IMU reports an orientation (quat_world_imu) and body
rates; the gyro carries a slowly varying bias b_gyro. This module fuses both with a nonlinear
complementary filter on SO(3) (the "explicit complementary filter" family, as in Bloesch et al.
2012 the attitude is propagated with the bias-corrected gyro):

    e          = log3(R_hat^T R_meas)                      orientation error in the pelvis frame [rad]
    omega_corr = omega_gyro - b_hat + k_p e                 [rad/s]
    R_hat     <- R_hat exp3(omega_corr dt)
    b_hat     <- b_hat - k_i e dt                            [rad/s]

Linearized, the error obeys delta'' + k_p delta' + k_i delta = (bias error); with the defaults
k_p = 2 1/s and k_i = 1 1/s^2 it is critically damped with a 1 rad/s natural frequency: the
orientation follows the gyro above ~0.3 Hz (so the white noise of the measured quaternion is
averaged away) and the measured quaternion below it (so the gyro bias cannot make it drift); the
bias converges in ~5 s.

Standing-still aid: when the caller says the robot is still (both feet loaded, joints at rest),
the true body rate is ~0, so the gyro reading itself is the bias; b_hat then also relaxes towards
omega_gyro with time constant tau_still (0.5 s by default), which makes the first second of a
standing start already bias-free. "Joints at rest" still allows a slow real rotation (measured:
the pelvis pitching at 0.03 rad/s while the robot settles after a walk, absorbed as bias and
giving a 12 mrad attitude error), so the estimator passes the true rate from the leg kinematics
(rate_error: the rate at which the planted feet appear to rotate, i.e. omega - true rate) and the
aid relaxes b_hat towards b_hat + rate_error.

The published angular velocity is omega_gyro - b_hat (pelvis frame): the k_p e term corrects the
attitude and is not a physical rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from services.estimator import fast as kernels


@dataclass(frozen=True)
class AttitudeConfig:
    k_p: float = 2.0  # orientation correction gain towards the measured quaternion [1/s]
    k_i: float = 1.0  # gyro-bias integral gain [1/s^2]
    tau_still_s: float = 0.5  # standing-still bias relaxation time constant [s]
    max_bias: float = 0.1  # clamp of the bias estimate per axis [rad/s]


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion given as x y z w, normalized here (measured quaternions; Eigen's
    formula, mirrored by fast.quat_to_matrix). Unit quaternions elsewhere: walking_plan.quat_to_matrix."""
    return pin.Quaternion(quat_xyzw).normalized().toRotationMatrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion x y z w of a rotation matrix (w >= 0)."""
    q = pin.Quaternion(R).normalized().coeffs()  # x y z w
    return -q if q[3] < 0 else q


class AttitudeFilter:
    """Complementary filter on SO(3) with gyro-bias estimation (equations in the module docstring).

    fast: step runs the compiled kernel fast.attitude_step in place on R_world_pelvis, b_gyro and
    omega; False: the numpy / pinocchio code below (the reference)."""

    def __init__(self, config: AttitudeConfig = AttitudeConfig(), fast: bool = False):
        self.config = config
        self.fast = fast
        self._none3 = np.zeros(3)  # fast: stands in for an absent sample
        self._none33 = np.eye(3)
        self.R_world_pelvis = np.eye(3)
        self.b_gyro = np.zeros(3)  # [rad/s], pelvis frame
        self.omega = np.zeros(3)  # bias-corrected body rate [rad/s], pelvis frame
        self.initialized = False
        self._steps = 0

    def reset(self, R_world_pelvis: np.ndarray, b_gyro: np.ndarray | None = None) -> None:
        self.R_world_pelvis = np.array(R_world_pelvis, dtype=float, order="C")
        if b_gyro is not None:
            self.b_gyro = np.array(b_gyro, dtype=float)
        self.initialized = True

    def step(self, dt: float, omega_gyro: np.ndarray | None, R_meas: np.ndarray | None,
             still: bool = False, rate_error: np.ndarray | None = None) -> None:
        """Advance by dt [s]. omega_gyro [rad/s] or R_meas may be None (sensor invalid).

        still: the standing-still aid (module docstring). rate_error [rad/s], pelvis frame: the
        leg kinematics' measure of (omega - true rate) (the planted feet's apparent rotation rate);
        the aid then relaxes b_hat towards b_hat + rate_error instead of towards omega_gyro, so a
        slow real rotation of a "still" robot is not taken for bias.

        Without a gyro sample the last corrected rate is held (dead reckoning); without an
        orientation sample the gyro is integrated open loop and the bias is not updated.
        """
        c = self.config
        if self.fast:
            self._steps += 1
            kernels.attitude_step(
                self.R_world_pelvis, self.b_gyro, self.omega, dt,
                self._none3 if omega_gyro is None else omega_gyro, omega_gyro is not None,
                self._none33 if R_meas is None else R_meas, R_meas is not None, still,
                self._none3 if rate_error is None else rate_error, rate_error is not None,
                c.k_p, c.k_i, c.tau_still_s, c.max_bias, self._steps % 256 == 0)
            return
        if omega_gyro is not None:
            self.omega = omega_gyro - self.b_gyro
        omega_corr = self.omega.copy()
        if R_meas is not None:
            e = pin.log3(self.R_world_pelvis.T @ R_meas)
            omega_corr += c.k_p * e
            if omega_gyro is not None:
                self.b_gyro -= c.k_i * dt * e
        if still and omega_gyro is not None:
            target = omega_gyro if rate_error is None else self.b_gyro + rate_error
            self.b_gyro += (min(dt / c.tau_still_s, 1.0)) * (target - self.b_gyro)
        if np.abs(self.b_gyro).max() > c.max_bias:
            np.clip(self.b_gyro, -c.max_bias, c.max_bias, out=self.b_gyro)
        if omega_gyro is not None:
            self.omega = omega_gyro - self.b_gyro
        R = self.R_world_pelvis @ pin.exp3(omega_corr * dt)
        self._steps += 1
        if self._steps % 256 == 0:  # re-orthonormalize against accumulated round-off
            R = quat_to_matrix(matrix_to_quat(R))
        self.R_world_pelvis = R
