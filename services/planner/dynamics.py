"""The paper's 3D point-mass COM model (Section II), discretised, with analytic derivatives.

State X = (x, y, z, xd, yd, zd) [m, m/s], control u = (px, py, Fz) [m, m, N].
Continuous model, with the CoP on a support surface at height pz [m] (a known function of time
from the contact schedule, `WalkingPlan.support_height`; pz = 0 gives the paper's equation):

    xdd = (x - px) Fz / (m (z - pz)),   ydd = (y - py) Fz / (m (z - pz)),   zdd = Fz / m - g.

Discretisation: semi-implicit (symplectic) Euler with step dt [s],

    v+ = v + a(X, u) dt,   p+ = p + v+ dt = p + v dt + a dt^2,

so f_X = [[I, dt I], [0, I]] + [dt^2 a_X; dt a_X], f_u = [dt^2 a_u; dt a_u], and the second
derivatives of f are dt^2 (position rows) and dt (velocity rows) times those of a. Only ax and ay
are nonlinear (in x, y, z, px, py, Fz); az is linear. Everything is vectorised over knots.
"""

from __future__ import annotations

import numpy as np

from services.common.constants import GRAVITY_MPS2

NX = 6
NU = 3


def acceleration(X: np.ndarray, u: np.ndarray, pz: np.ndarray, m: float) -> np.ndarray:
    """COM acceleration (..., 3) [m/s^2] of the point mass for X (..., 6), u (..., 3), pz (...)."""
    w = u[..., 2] / (m * (X[..., 2] - pz))
    return np.stack([(X[..., 0] - u[..., 0]) * w, (X[..., 1] - u[..., 1]) * w,
                     u[..., 2] / m - GRAVITY_MPS2], axis=-1)


def step(X: np.ndarray, u: np.ndarray, pz, dt: float, m: float) -> np.ndarray:
    """X_{t+1} = f(X_t, u_t): one symplectic-Euler step of dt [s] (vectorised over leading axes)."""
    a = acceleration(X, u, pz, m)
    v = X[..., 3:] + a * dt
    return np.concatenate([X[..., :3] + v * dt, v], axis=-1)


def accel_jacobians(X: np.ndarray, u: np.ndarray, pz: np.ndarray, m: float) -> tuple[np.ndarray, np.ndarray]:
    """a_X (N, 3, 6) and a_u (N, 3, 3) of the continuous acceleration."""
    N = X.shape[0]
    zz = X[:, 2] - pz
    Fz = u[:, 2]
    w = Fz / (m * zz)
    dx = X[:, 0] - u[:, 0]
    dy = X[:, 1] - u[:, 1]
    aX = np.zeros((N, 3, 6))
    au = np.zeros((N, 3, 3))
    aX[:, 0, 0] = w
    aX[:, 0, 2] = -dx * w / zz
    aX[:, 1, 1] = w
    aX[:, 1, 2] = -dy * w / zz
    au[:, 0, 0] = -w
    au[:, 0, 2] = dx / (m * zz)
    au[:, 1, 1] = -w
    au[:, 1, 2] = dy / (m * zz)
    au[:, 2, 2] = 1.0 / m
    return aX, au


def jacobians(X: np.ndarray, u: np.ndarray, pz: np.ndarray, dt: float, m: float) -> np.ndarray:
    """F = [f_X | f_u] (N, 6, 9) of the discrete step at each knot."""
    aX, au = accel_jacobians(X, u, pz, m)
    N = X.shape[0]
    F = np.zeros((N, NX, NX + NU))
    F[:, :, :NX] = np.eye(NX)
    F[:, 0:3, 3:6] += dt * np.eye(3)
    F[:, 0:3, :NX] += dt * dt * aX
    F[:, 3:6, :NX] += dt * aX
    F[:, 0:3, NX:] = dt * dt * au
    F[:, 3:6, NX:] = dt * au
    return F


def accel_hessians(X: np.ndarray, u: np.ndarray, pz: np.ndarray, m: float) -> tuple[np.ndarray, np.ndarray]:
    """Second derivatives of ax and ay with respect to w = (X, u): two (N, 9, 9) symmetric arrays.

    With d = x - px, zz = z - pz: ax = d Fz / (m zz); nonzero entries (indices x 0, z 2, px 6, Fz 8):
    ax_xz = -Fz/(m zz^2), ax_xFz = 1/(m zz), ax_zz = 2 d Fz/(m zz^3), ax_zpx = Fz/(m zz^2),
    ax_zFz = -d/(m zz^2), ax_pxFz = -1/(m zz); likewise ay with y 1 and py 7.
    """
    N = X.shape[0]
    zz = X[:, 2] - pz
    Fz = u[:, 2]
    inv = 1.0 / (m * zz)
    out = []
    for i, (xi, pi) in enumerate(((0, 6), (1, 7))):
        d = X[:, i] - u[:, i]
        H = np.zeros((N, 9, 9))
        vals = (
            (xi, 2, -Fz * inv / zz),
            (xi, 8, inv),
            (2, 2, 2.0 * d * Fz * inv / (zz * zz)),
            (2, pi, Fz * inv / zz),
            (2, 8, -d * inv / zz),
            (pi, 8, -inv),
        )
        for a, b, v in vals:
            H[:, a, b] = v
            H[:, b, a] = v
        out.append(H)
    return out[0], out[1]
