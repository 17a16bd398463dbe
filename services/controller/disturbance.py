"""The unmodelled wrench on the robot, estimated from its centroidal momentum (not in the paper).

The paper's Section VI names modelling error as its biggest concern for hardware. A robot heavier
than its model, or with its COM elsewhere, does not accelerate as the inverse dynamics expects: the
plan's feedback K (X - X*) then has to make up the difference, and lags. This observer is De Luca's
generalized-momentum residual applied to the centroidal momentum h_G = [m v_com; k_com] (both from
the controller's model and the estimated state):

    w_hat(t) = K_o ( h_G(t) - h_G(t0) - integral_t0^t ( W_contact + m g + w_hat ) dt )

W_contact is the wrench the QP asked the feet for on the last tick, summed about the COM in world
axes, m g the model's gravity force, K_o the observer's bandwidth [1/s]. w_hat converges to the
wrench the model misses (first order, time constant 1/K_o), in N and N m, about the model's COM.
The controller adds it to the equation of motion (Assembly: M qdd + h - J_com' f_hat - J_torso' n_hat
= S tau + J' F) and to the centroidal wrench targets, so the contact forces make up for it: integral
action on the COM, through the model."""

from __future__ import annotations

import numpy as np

from services.common.constants import GRAVITY_MPS2


class MomentumObserver:
    """First-order estimate of the unmodelled wrench [f (3) N; n (3) N m] about the COM, world axes."""

    def __init__(self, bandwidth: float, max_force: float, max_moment: float, compiled: bool = False):
        self.K = float(bandwidth)
        self.compiled = compiled  # kernels.observer_step instead of update_reference
        self.max_force, self.max_moment = float(max_force), float(max_moment)
        self.w_hat = np.zeros(6)
        self._h0 = np.zeros(6)  # h_G at the start of the integration
        self._integral = np.zeros(6)  # integral of (W_contact + m g + w_hat) since then
        self._h = np.zeros(6)
        self._W = np.zeros(6)
        self._F_zero = np.zeros((2, 6))
        self._started = False

    def reset(self) -> None:
        self.w_hat[:] = 0.0
        self._integral[:] = 0.0
        self._started = False

    def contact_wrench(self, F: np.ndarray, R_feet: np.ndarray, p_feet: np.ndarray,
                       p_com: np.ndarray) -> np.ndarray:
        """Sum over the feet of the sole wrenches F[i] = [f; n] (sole frame, about the sole origin):
        [sum R_i f_i; sum R_i n_i + (p_i - c) x R_i f_i] in world axes, about the COM c."""
        W = self._W
        W[:] = 0.0
        for i in range(2):
            fw = R_feet[i] @ F[i, :3]
            W[:3] += fw
            W[3:] += R_feet[i] @ F[i, 3:] + np.cross(p_feet[i] - p_com, fw)
        return W

    def step(self, mass: float, v_com: np.ndarray, k_com: np.ndarray, F: np.ndarray | None,
             R_feet: np.ndarray, p_feet: np.ndarray, p_com: np.ndarray, dt: float) -> np.ndarray:
        """One tick from the soles' wrenches F (2, 6) applied over the last dt (None: unknown; see
        update_reference): the compiled kernel, or contact_wrench + update_reference."""
        if not self.compiled:
            W = None if F is None else self.contact_wrench(F, R_feet, p_feet, p_com)
            return self.update_reference(mass, v_com, k_com, W, dt)
        from services.controller import kernels

        integrate = F is not None and self._started
        kernels.observer_step(self._F_zero if F is None else F, R_feet, p_feet, p_com, integrate, mass, v_com,
                              k_com, dt, self.K, self.max_force, self.max_moment, GRAVITY_MPS2, self._h0,
                              self._integral, self.w_hat, self._h, self._W)
        self._started = True
        return self.w_hat

    def update_reference(self, mass: float, v_com: np.ndarray, k_com: np.ndarray,
                         W_applied: np.ndarray | None, dt: float) -> np.ndarray:
        """One tick: h_G from the model's COM velocity and angular momentum, and the contact wrench
        applied over the last dt (None: unknown, e.g. after a fallback command; the estimate is held
        and the integration restarts from here). Returns w_hat (a view, updated in place). The plain
        numpy form of kernels.observer_step."""
        h = self._h
        h[:3] = mass * v_com
        h[3:] = k_com
        if not self._started or W_applied is None:
            # restart so that w_hat is continuous: h - h0 - integral = w_hat / K
            self._h0[:] = h
            self._integral[:] = -self.w_hat / self.K if self.K > 0.0 else 0.0
            self._started = True
            return self.w_hat
        self._integral += W_applied * dt
        self._integral[2] -= mass * GRAVITY_MPS2 * dt
        self._integral += self.w_hat * dt
        np.subtract(h, self._h0, out=self.w_hat)
        self.w_hat -= self._integral
        self.w_hat *= self.K
        _clip_norm(self.w_hat[:3], self.max_force)
        _clip_norm(self.w_hat[3:], self.max_moment)
        return self.w_hat


def _clip_norm(x: np.ndarray, limit: float) -> None:
    n = float(np.sqrt(x @ x))
    if n > limit:
        x *= limit / n
