"""Support-polygon geometry shared by the planner, the controller and the analysis tools.

The support polygon of a stance (Section II-E: the CoP must stay inside the feet in contact) is the
convex hull of the contact soles' corners projected on the ground plane. `convex_hull` computes it;
`halfplanes` writes it as rows a' p <= b, the form the DDP's CoP bound cost takes.
"""

from __future__ import annotations

import math

import numpy as np


def convex_hull(points) -> np.ndarray:
    """(k, 2) counter-clockwise convex hull of 2-D points (Andrew's monotone chain); collinear points
    on an edge are dropped."""
    pts = sorted({(float(p[0]), float(p[1])) for p in np.asarray(points, dtype=float)})
    if len(pts) <= 2:
        return np.asarray(pts, dtype=float).reshape(-1, 2)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def chain(seq):
        out: list = []
        for q in seq:
            while len(out) >= 2 and cross(out[-2], out[-1], q) <= 0.0:
                out.pop()
            out.append(q)
        return out[:-1]

    return np.asarray(chain(pts) + chain(pts[::-1]), dtype=float)


def sole_corners_world(p_sole, R_world_foot, length: float, width: float) -> np.ndarray:
    """(4, 2) ground-plane corners of a length x width sole centred at p_sole (3,) with orientation
    R_world_foot (3, 3): the corners in 3-D, projected by dropping z (a tilted sole projects shorter)."""
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[hl, hw, 0.0], [-hl, hw, 0.0], [-hl, -hw, 0.0], [hl, -hw, 0.0]])
    return (np.asarray(p_sole, dtype=float)[None, :] + local @ np.asarray(R_world_foot).T)[:, :2]


def halfplanes(poly: np.ndarray, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A counter-clockwise convex polygon (k, 2) as k rows A p <= b, each row's a the edge's unit outward
    normal, so that a' p - b is the signed distance [m] outside that edge; `margin` [m] moves every
    edge inward (b - margin)."""
    poly = np.asarray(poly, dtype=float)
    k = len(poly)
    A = np.empty((k, 2))
    b = np.empty(k)
    for i in range(k):
        p0, p1 = poly[i], poly[(i + 1) % k]
        ex, ey = p1[0] - p0[0], p1[1] - p0[1]
        n = math.hypot(ex, ey)
        A[i] = (ey / n, -ex / n)  # the CCW edge's right-hand normal points outward
        b[i] = A[i] @ p0 - margin
    return A, b
