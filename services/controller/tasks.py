"""The cost blocks and wrench constraints of paper Section III-B/C, and the desired accelerations of
Section IV, as small pure functions (each unit-tested on a case with a known answer).

Wrench convention: a foot's wrench is [fx fy fz mx my mz], the force the ground applies to the
foot and its moment about the sole centre, both in the sole frame (x forward, z up out of the sole).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from services.common.constants import GRAVITY_MPS2


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x such that skew(v) @ w = v x w."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def skew_times(r: np.ndarray, R: np.ndarray) -> np.ndarray:
    """skew(r) @ R on floats (the same products, summed in the same order)."""
    x, y, z = r.tolist()
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = R.tolist()
    return np.array([[-z * b0 + y * c0, -z * b1 + y * c1, -z * b2 + y * c2],
                     [z * a0 - x * c0, z * a1 - x * c1, z * a2 - x * c2],
                     [-y * a0 + x * b0, -y * a1 + x * b1, -y * a2 + x * b2]])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross costs ~100 us per tick in this loop)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def cartesian_rows(J: np.ndarray, a_bias: np.ndarray, a_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1): Acart = J, bcart = x** - J'v (rows on qdd)."""
    return J, a_star - a_bias


def point_rows(J6: np.ndarray, a_bias6: np.ndarray, w: np.ndarray, r_W: np.ndarray):
    """Linear acceleration rows of a point fixed to a body at world offset r_W from the frame origin:
    a_point = (J_lin - [r]x J_ang) qdd + a_lin + alpha_bias x r + w x (w x r) (classical)."""
    S = skew(r_W)
    J = J6[:3] - S @ J6[3:]
    bias = a_bias6[:3] - S @ a_bias6[3:] + cross(w, cross(w, r_W))
    return J, bias


def com_force_rows(R_W_feet: list[np.ndarray], mass: float, comdd_star: np.ndarray):
    """AcomF / bcomF (III-B.2): sum_i R_i f_i = m (x**_com + [0 0 g]) (rows on F)."""
    A = np.zeros((3, 6 * len(R_W_feet)))
    for i, R in enumerate(R_W_feet):
        A[:, 6 * i : 6 * i + 3] = R
    return A, mass * (comdd_star + np.array([0.0, 0.0, GRAVITY_MPS2]))


def com_torque_rows(R_W_feet: list[np.ndarray], p_W_feet: list[np.ndarray], p_W_com: np.ndarray,
                    kdot_star: np.ndarray):
    """AcomTau / bcomTau (III-B.2): sum_i [R_i m_i + (p_i - x_com) x R_i f_i] = desired rate of the
    centroidal angular momentum (the paper's I w*_com) (rows on F)."""
    A = np.zeros((3, 6 * len(R_W_feet)))
    for i, (R, p) in enumerate(zip(R_W_feet, p_W_feet, strict=True)):
        A[:, 6 * i : 6 * i + 3] = skew(p - p_W_com) @ R
        A[:, 6 * i + 3 : 6 * i + 6] = R
    return A, np.asarray(kdot_star, dtype=float)


def cop_rows(cop_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Acop (III-B.3) for one foot, wrench in the sole frame (so the paper's R is identity here):
    p*_x Fz + My = 0 and p*_y Fz - Mx = 0, i.e. CoP = (-My/Fz, Mx/Fz) = p*."""
    A = np.array([[0.0, 0.0, cop_star[0], 0.0, 1.0, 0.0], [0.0, 0.0, cop_star[1], -1.0, 0.0, 0.0]])
    return A, np.zeros(2)


def weight_rows(w_left: float) -> tuple[np.ndarray, np.ndarray]:
    """Aw (III-B.4) for two feet [left, right]: (1 - w*) Fz_l - w* Fz_r = 0, w* = Fz_l / (Fz_l + Fz_r)."""
    A = np.zeros((1, 12))
    A[0, 2] = 1.0 - w_left
    A[0, 8] = -w_left
    return A, np.zeros(1)


def corner_wrench_generators(length: float, width: float, mu: float, x_centre: float = 0.0) -> np.ndarray:
    """(16, 6) wrenches (fx fy fz Mx My Mz, about the sole centre, sole frame) of unit normal force
    at each corner of a length x width rectangle centred x_centre along the sole's x axis (the whole
    sole, or the strip of it that touches), along each vertex of its friction polygon: a square with
    its vertices on the sole's axes at mu ((+-mu, 0, 1), (0, +-mu, 1)). Every wrench the rectangle
    can exert touching at its corners is a non-negative combination of these."""
    gens = []
    for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
        p = np.array([x_centre + 0.5 * sx * length, 0.5 * sy * width, 0.0])
        for f in ((mu, 0.0, 1.0), (-mu, 0.0, 1.0), (0.0, mu, 1.0), (0.0, -mu, 1.0)):
            f = np.array(f)
            gens.append(np.concatenate([f, np.cross(p, f)]))
    return np.array(gens)


def contact_wrench_cone(length: float, width: float, mu: float, tol: float = 1e-9,
                        x_centre: float = 0.0) -> np.ndarray:
    """Face form G of the contact wrench cone of a length x width rectangle centred x_centre on the
    sole's x axis (wrenches about the sole centre): w is a non-negative combination of
    corner_wrench_generators iff G w <= 0 (rows of unit norm, one per face).

    Every generator has fz = 1, so the cone's faces are the facets of the generators' convex hull
    in the fz = 1 slice (5-D: fx fy Mx My Mz): a y + b <= 0 there is a w' + b fz <= 0 for the cone.
    Qhull triangulates facets; the simplices of one facet share its plane and are merged."""
    from scipy.spatial import ConvexHull

    gens = corner_wrench_generators(length, width, mu, x_centre)
    slice_pts = gens[:, [0, 1, 3, 4, 5]]
    eq = ConvexHull(slice_pts).equations  # (a_fx a_fy a_Mx a_My a_Mz, b): a y + b <= 0 inside
    rows = np.column_stack([eq[:, 0], eq[:, 1], eq[:, 5], eq[:, 2], eq[:, 3], eq[:, 4]])
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    faces: list[np.ndarray] = []
    for r in rows:
        if not any(np.max(np.abs(r - f)) < 1e-6 for f in faces):
            faces.append(r)
    G = np.array(faces)
    assert np.all(G @ gens.T <= tol), "every generator must lie inside the cone"
    return G


# Rows of wrench_constraints that the contact decisions rewrite each tick (per foot).
ROW_FZ = 0  # fz_min <= fz <= fz_max
ROW_COP_X_MAX = 1  # CoP x <= d+x
ROW_COP_X_MIN = 2  # CoP x >= d-x
ROW_COP_Y_MAX = 3  # CoP y <= d+y
ROW_COP_Y_MIN = 4  # CoP y >= d-y


def wrench_constraints(cone: np.ndarray, fz_min: float, fz_max: float, d_lo: np.ndarray,
                       d_hi: np.ndarray):
    """III-C for one foot, as l <= C F <= u on the sole-frame wrench: fz_min <= fz <= fz_max; CoP
    d- <= (-My/Fz, Mx/Fz) <= d+; the friction of the sole as its contact wrench cone, cone F <= 0
    (contact_wrench_cone: friction, CoP and yaw moment of the four corners' forces together)."""
    inf = np.inf
    C = np.vstack([np.array([
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],  # fz_min <= fz <= fz_max
        [0.0, 0.0, d_hi[0], 0.0, 1.0, 0.0],  # -My <= d+x fz  ->  My + d+x fz >= 0
        [0.0, 0.0, d_lo[0], 0.0, 1.0, 0.0],  # -My >= d-x fz  ->  My + d-x fz <= 0
        [0.0, 0.0, -d_hi[1], 1.0, 0.0, 0.0],  # Mx <= d+y fz
        [0.0, 0.0, -d_lo[1], 1.0, 0.0, 0.0],  # Mx >= d-y fz
    ]), cone])
    n = cone.shape[0]
    lo = np.concatenate([[fz_min, 0.0, -inf, -inf, 0.0], np.full(n, -inf)])
    hi = np.concatenate([[fz_max, inf, 0.0, 0.0, inf], np.zeros(n)])
    return C, lo, hi


def joint_limit_acc(q: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray, gain: float = 10.0,
                    margin: float = 0.1, max_acc: float = 200.0) -> tuple[np.ndarray, np.ndarray]:
    """IV-F: qdd* = -gain tan(pi ((q - q_lower) / (q_upper - q_lower) - 0.5)) near the limits.

    Returns (qdd*, active): active where the normalised position s is within `margin` of either end
    (or beyond it). So that the term switches on continuously, the paper's curve is shifted by its
    value at the margin (zero push at s = margin, growing as tan towards the limit); s is clipped
    inside (0, 1) so that past a limit the push keeps its direction, and the result is clipped to
    +-max_acc [rad/s^2]."""
    s = (q - q_lower) / (q_upper - q_lower)
    active = (s < margin) | (s > 1.0 - margin)
    sc = np.clip(s, 1e-3, 1.0 - 1e-3)
    edge = np.tan(np.pi * (0.5 - margin))  # tan value at s = 1 - margin (and minus it at s = margin)
    acc = -gain * (np.tan(np.pi * (sc - 0.5)) - np.sign(sc - 0.5) * edge)
    acc = np.clip(acc, -max_acc, max_acc)
    return np.where(active, acc, 0.0), active


def orientation_pd(R: np.ndarray, w: np.ndarray, R_star: np.ndarray, w_star: np.ndarray,
                   wd_star: np.ndarray, kp: float, kd: float) -> np.ndarray:
    """Desired angular acceleration (world axes): wd* + kp log(R* R^T) + kd (w* - w) (IV-B/IV-C).

    On Python floats (the numpy form, orientation_pd_reference, costs ~3x more per call)."""
    e0, e1, e2 = log3_product(R_star, R)
    w0, w1, w2 = w.tolist()
    s0, s1, s2 = w_star.tolist()
    a0, a1, a2 = wd_star.tolist()
    return np.array([a0 + kp * e0 + kd * (s0 - w0), a1 + kp * e1 + kd * (s1 - w1),
                     a2 + kp * e2 + kd * (s2 - w2)])


def orientation_pd_reference(R, w, R_star, w_star, wd_star, kp: float, kd: float) -> np.ndarray:
    """orientation_pd with numpy and pinocchio's log3 (the plain reference)."""
    return wd_star + kp * pin.log3(R_star @ R.T) + kd * (w_star - w)


def log3_product(A: np.ndarray, B: np.ndarray) -> tuple[float, float, float]:
    """log(A B^T) as a rotation vector (pin.log3 of the product), on floats; near theta = pi, where
    the axis comes from the symmetric part, it defers to pin.log3."""
    a, b = A.tolist(), B.tolist()
    a0, a1, a2 = a
    b0, b1, b2 = b
    # E = A B^T: E[i][j] = a_i . b_j
    e00 = a0[0] * b0[0] + a0[1] * b0[1] + a0[2] * b0[2]
    e11 = a1[0] * b1[0] + a1[1] * b1[1] + a1[2] * b1[2]
    e22 = a2[0] * b2[0] + a2[1] * b2[1] + a2[2] * b2[2]
    e01 = a0[0] * b1[0] + a0[1] * b1[1] + a0[2] * b1[2]
    e10 = a1[0] * b0[0] + a1[1] * b0[1] + a1[2] * b0[2]
    e02 = a0[0] * b2[0] + a0[1] * b2[1] + a0[2] * b2[2]
    e20 = a2[0] * b0[0] + a2[1] * b0[1] + a2[2] * b0[2]
    e12 = a1[0] * b2[0] + a1[1] * b2[1] + a1[2] * b2[2]
    e21 = a2[0] * b1[0] + a2[1] * b1[1] + a2[2] * b1[2]
    c = min(max(0.5 * (e00 + e11 + e22 - 1.0), -1.0), 1.0)
    th = math.acos(c)
    if th > math.pi - 1e-2:
        v = pin.log3(np.array([[e00, e01, e02], [e10, e11, e12], [e20, e21, e22]]))
        return float(v[0]), float(v[1]), float(v[2])
    s = math.sin(th)
    k = 0.5 * th / s if th > 1e-4 else 0.5 * (1.0 + th * th / 6.0)  # theta / (2 sin theta), Taylor near 0
    return k * (e21 - e12), k * (e02 - e20), k * (e10 - e01)


def linear_pd(p: np.ndarray, v: np.ndarray, p_star: np.ndarray, v_star: np.ndarray, a_star: np.ndarray,
              kp: float, kd: float) -> np.ndarray:
    """IV-B: x** = -Kp (x - x*) - Kd (x' - x'*) + x''*."""
    return a_star - kp * (p - p_star) - kd * (v - v_star)
