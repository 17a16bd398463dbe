"""Terrain geometry shared by the simulator and the footstep planner (pure numpy, no pybullet).

A terrain is a list of solid boxes (centre [m], half-extents [m], roll/pitch/yaw [rad]). The
simulator builds exactly these boxes as static collision bodies in PyBullet; the planner queries
`height_at(x, y)` / `normal_at(x, y)`, which cast a vertical ray down onto the same boxes, so both
see the same surface (tests/sim/test_terrain.py checks it against PyBullet ray casts).

Rotation convention (same as pybullet.getQuaternionFromEuler): R = Rz(yaw) Ry(pitch) Rx(roll).

Every terrain starts flat (top at z = 0) around the origin, so the robot starts on flat ground;
the feature (ramp, stairs, rough blocks) begins at `start_x` [m] ahead of the origin along +x.

Terrains (make_terrain(name, **opts)):
  flat   : one floor box.
  slope  : ramp up at `angle` [rad] over `ramp_length` [m], flat top landing of `landing_length` [m],
           ramp down at the same angle, then the floor again.
  stairs : `count` steps of rise `height` [m] and run `run` [m] up, then a top landing of
           `landing_length` [m] (0: none; the floor continues after it at z = 0).
  rough  : seeded random blocks over `length` [m] (default 12 m, in the spirit of the DARPA VRC
           rough-terrain task): a grid of `cell` [m] square blocks whose mean height follows a
           bounded random walk along x, with per-block height jitter and random roll/pitch tilts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Floor: one big box whose top face is z = 0 [m].
FLOOR_HALF_EXTENTS = (50.0, 50.0, 0.5)  # [m]
FLOOR_CENTRE_X = 20.0  # [m], floor spans x in [-30, 70] m, y in [-50, 50] m

# A ray starts this high above everything (m) and anything below this counts as "no ground".
_RAY_TOP_Z = 100.0
_GRID_M = 0.25  # spatial-hash cell for scalar queries [m]
_BIG_BOX_M = 5.0  # boxes wider than this (the floor) are candidates everywhere [m]


def rotation_rpy(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (pybullet's Euler convention), rpy [rad] -> 3x3."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quat_from_rpy(rpy) -> tuple[float, float, float, float]:
    """Quaternion x y z w of rotation_rpy(rpy) (equals pybullet.getQuaternionFromEuler)."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


@dataclass(frozen=True)
class Box:
    """A static solid box: centre [m] (world), half-extents [m] (box frame), rpy [rad]."""

    centre: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def rotation(self) -> np.ndarray:
        return rotation_rpy(self.rpy)

    @property
    def quat(self) -> tuple[float, float, float, float]:
        return quat_from_rpy(self.rpy)


@dataclass
class Terrain:
    """Static boxes + vertical ray queries. `params` records the options that built it."""

    name: str
    boxes: list[Box]
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.boxes:
            raise ValueError(f"terrain {self.name!r}: no boxes")
        self._c = np.array([b.centre for b in self.boxes], dtype=float)  # (B, 3)
        self._h = np.array([b.half_extents for b in self.boxes], dtype=float)  # (B, 3)
        if np.any(self._h <= 0.0):
            raise ValueError(f"terrain {self.name!r}: half-extents must be > 0")
        self._R = np.array([b.rotation for b in self.boxes])  # (B, 3, 3) box -> world
        self._r_xy = np.linalg.norm(self._h, axis=1)  # (B,) bounding radius in xy [m] (conservative)
        # Scalar queries (the sim, every tick) use a grid hash of candidate boxes and a pure-Python
        # slab test: ~10 us instead of ~100 us for the vectorised path.
        self._boxes_py = [
            (tuple(c.tolist()), tuple(h.tolist()), tuple(map(tuple, R.tolist())))
            for c, h, R in zip(self._c, self._h, self._R, strict=True)
        ]
        self._big = [i for i in range(len(self.boxes)) if self._r_xy[i] > _BIG_BOX_M]
        self._grid: dict[tuple[int, int], list[int]] = {}
        for i in range(len(self.boxes)):
            if self._r_xy[i] > _BIG_BOX_M:
                continue
            r = self._r_xy[i]
            for gx in range(self._cell_of(self._c[i, 0] - r), self._cell_of(self._c[i, 0] + r) + 1):
                for gy in range(self._cell_of(self._c[i, 1] - r), self._cell_of(self._c[i, 1] + r) + 1):
                    self._grid.setdefault((gx, gy), []).append(i)

    @staticmethod
    def _cell_of(v: float) -> int:
        return math.floor(v / _GRID_M)

    def _cast_down_scalar(self, x: float, y: float):
        """One vertical ray (same maths as _cast_down): (z [m] or nan, normal tuple)."""
        best_t, best_n = math.inf, (math.nan, math.nan, math.nan)
        o = (x, y, _RAY_TOP_Z)
        for i in self._big + self._grid.get((self._cell_of(x), self._cell_of(y)), []):
            c, h, R = self._boxes_py[i]
            t_near, t_far, axis = -math.inf, math.inf, -1
            for k in range(3):
                o_k = R[0][k] * (o[0] - c[0]) + R[1][k] * (o[1] - c[1]) + R[2][k] * (o[2] - c[2])
                d_k = -R[2][k]
                if abs(d_k) < 1e-12:
                    if abs(o_k) > h[k]:
                        t_near = math.inf
                        break
                    continue
                t1, t2 = (-h[k] - o_k) / d_k, (h[k] - o_k) / d_k
                lo, hi = (t1, t2) if t1 < t2 else (t2, t1)
                if lo > t_near:
                    t_near, axis = lo, k
                t_far = min(t_far, hi)
            if t_near <= t_far and t_far >= 0.0 and t_near < best_t:
                sign = 1.0 if R[2][axis] > 0 else -1.0  # -sign(d_k)
                best_t, best_n = t_near, (R[0][axis] * sign, R[1][axis] * sign, R[2][axis] * sign)
        return (_RAY_TOP_Z - best_t if best_t < math.inf else math.nan), best_n

    def _cast_down(self, x, y):
        """Vertical ray down at each (x, y): (z of the highest box top hit [m] (nan if none),
        world unit normal of the face hit (N, 3)). Slab method in each box frame."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        x, y = np.broadcast_arrays(x, y)
        shape = x.shape
        pts = np.stack([x.ravel(), y.ravel(), np.full(x.size, _RAY_TOP_Z)], axis=1)  # (N, 3)
        c, h, R = self._c, self._h, self._R
        # Ray origin and direction (0, 0, -1) in each box frame: o_l = R^T (o - c), d_l = -R^T e_z.
        o_l = np.einsum("bji,nbj->nbi", R, pts[:, None, :] - c[None, :, :])  # (N, B, 3)
        d_l = -R[:, 2, :]  # (B, 3): row 2 of R = R^T e_z
        parallel = np.abs(d_l) < 1e-12  # (B, 3)
        d_safe = np.where(parallel, 1.0, d_l)
        t1 = (-h[None] - o_l) / d_safe[None]
        t2 = (h[None] - o_l) / d_safe[None]
        t_lo = np.minimum(t1, t2)
        t_hi = np.maximum(t1, t2)
        inside = np.abs(o_l) <= h[None]
        t_lo = np.where(parallel[None], np.where(inside, -np.inf, np.inf), t_lo)
        t_hi = np.where(parallel[None], np.where(inside, np.inf, -np.inf), t_hi)
        t_near = t_lo.max(axis=2)  # (N, B)
        t_far = t_hi.min(axis=2)
        hit = (t_near <= t_far) & (t_far >= 0.0)
        t_near = np.where(hit, t_near, np.inf)
        best = np.argmin(t_near, axis=1)  # the first box hit from above = the highest surface
        n_idx = np.arange(pts.shape[0])
        t_best = t_near[n_idx, best]
        z = np.where(np.isfinite(t_best), _RAY_TOP_Z - t_best, np.nan)
        axis = np.argmax(t_lo[n_idx, best], axis=1)  # slab the ray entered through
        sign = -np.sign(d_l[best, axis])  # local face normal points against the ray
        normal = R[best, :, axis] * sign[:, None]
        normal[~np.isfinite(z)] = np.nan
        return z.reshape(shape), normal.reshape(shape + (3,))

    def height_at(self, x, y):
        """Terrain height z [m] at world (x, y) [m]: top of the highest box there (nan if none).
        Scalars in -> float out; arrays in -> array out."""
        if isinstance(x, float | int) and isinstance(y, float | int) or (np.ndim(x) == 0 and np.ndim(y) == 0):
            return self._cast_down_scalar(float(x), float(y))[0]
        return self._cast_down(x, y)[0]

    def normal_at(self, x, y):
        """Upward unit normal (3,) of the surface at world (x, y) [m] (nan if no ground).
        Arrays in -> (..., 3) out."""
        if np.ndim(x) == 0 and np.ndim(y) == 0:
            return np.array(self._cast_down_scalar(float(x), float(y))[1])
        return self._cast_down(x, y)[1]

    @property
    def start_height(self) -> float:
        """Height of the start surface at the origin [m] (0 for every built-in terrain)."""
        return self.height_at(0.0, 0.0)


def _floor() -> Box:
    hx, hy, hz = FLOOR_HALF_EXTENTS
    return Box((FLOOR_CENTRE_X, 0.0, -hz), (hx, hy, hz))


def flat() -> Terrain:
    return Terrain("flat", [_floor()], {})


def slope(
    angle: float = 0.1,
    start_x: float = 1.0,
    ramp_length: float = 3.0,
    landing_length: float = 1.5,
    width: float = 3.0,
    thickness: float = 0.3,
) -> Terrain:
    """Ramp up at `angle` [rad] over `ramp_length` [m] (horizontal), a flat landing of
    `landing_length` [m], a ramp down at `angle`, then the floor. `width` [m] across y,
    `thickness` [m] of the ramp slabs (their lower parts are buried in the floor/landing)."""
    if not 0.0 < angle < 0.6:
        raise ValueError(f"slope angle {angle} rad: expected 0 < angle < 0.6")
    rise = ramp_length * math.tan(angle)
    slant = ramp_length / math.cos(angle)  # length along the ramp surface [m]
    boxes = [_floor()]
    hw = 0.5 * width
    for direction, x_lo in ((+1, start_x), (-1, start_x + ramp_length + landing_length)):
        # Top-face centre of the ramp, then step half a thickness into the slab along -normal.
        pitch = -direction * angle  # rotation about +y: a negative pitch raises the +x end
        n = rotation_rpy((0.0, pitch, 0.0))[:, 2]
        top_centre = np.array([x_lo + 0.5 * ramp_length, 0.0, 0.5 * rise])
        c = top_centre - 0.5 * thickness * n
        boxes.append(Box(tuple(c), (0.5 * slant, hw, 0.5 * thickness), (0.0, pitch, 0.0)))
    # Landing: a solid block from below the floor top up to the ramp height.
    bottom = -0.1
    boxes.append(
        Box(
            (start_x + ramp_length + 0.5 * landing_length, 0.0, 0.5 * (rise + bottom)),
            (0.5 * landing_length, hw, 0.5 * (rise - bottom)),
        )
    )
    params = dict(
        angle=angle,
        start_x=start_x,
        ramp_length=ramp_length,
        landing_length=landing_length,
        width=width,
        rise=rise,
    )
    return Terrain("slope", boxes, params)


def stairs(
    height: float = 0.15,
    run: float = 0.3,
    count: int = 4,
    start_x: float = 1.0,
    landing_length: float = 1.0,
    width: float = 3.0,
    descend: bool = False,
) -> Terrain:
    """`count` steps up, each of rise `height` [m] and run `run` [m], starting at `start_x` [m],
    then a top landing of `landing_length` [m] (0: none). With `descend`, the same `count` risers
    lead down again after the landing to the floor. Each step is a solid block."""
    if height <= 0 or run <= 0 or count < 1:
        raise ValueError(f"stairs: height {height} m, run {run} m, count {count} must be positive")
    if descend and landing_length <= 0:
        raise ValueError("stairs: descending needs a top landing (landing_length > 0)")
    bottom = -0.1
    hw = 0.5 * width
    boxes = [_floor()]

    def block(x_lo: float, length: float, top: float) -> None:
        centre = (x_lo + 0.5 * length, 0.0, 0.5 * (top + bottom))
        boxes.append(Box(centre, (0.5 * length, hw, 0.5 * (top - bottom))))

    for i in range(count):
        length = run if (i < count - 1 or landing_length <= 0) else run + landing_length
        block(start_x + i * run, length, (i + 1) * height)
    if descend:  # treads at (count-1) h ... h, then the floor
        x_down = start_x + count * run + landing_length
        for j in range(count - 1):
            block(x_down + j * run, run, (count - 1 - j) * height)
    params = dict(
        height=height, run=run, count=count, start_x=start_x, landing_length=landing_length, width=width,
        descend=descend,
    )
    return Terrain("stairs", boxes, params)


def rough(
    seed: int = 0,
    start_x: float = 1.0,
    length: float = 12.0,
    width: float = 2.0,
    cell: float = 0.5,
    max_height: float = 0.15,
    height_step: float = 0.04,
    jitter: float = 0.015,
    max_tilt: float = 0.08,
    overlap: float = 0.03,
) -> Terrain:
    """Seeded rough terrain: rows of `cell` x `cell` [m] blocks from `start_x` over `length` [m].
    The row mean height is a random walk (steps uniform in +-`height_step` [m], kept in
    [0, `max_height`] [m]); each block adds uniform +-`jitter` [m] and random roll and pitch
    uniform in +-`max_tilt` [rad]. The first rows rise gradually from the floor. Blocks are
    `overlap` [m] wider than their cell on each side so tilted neighbours leave no gaps."""
    rng = np.random.default_rng(seed)
    n_rows = max(1, int(round(length / cell)))
    n_cols = max(1, int(round(width / cell)))
    bottom = -0.1
    boxes = [_floor()]
    mean = 0.0
    for i in range(n_rows):
        mean = float(
            np.clip(
                mean + rng.uniform(-height_step, height_step) + 0.5 * height_step * (i < 3), 0.0, max_height
            )
        )
        for j in range(n_cols):
            top = max(0.01, mean + rng.uniform(-jitter, jitter))
            roll, pitch = rng.uniform(-max_tilt, max_tilt, size=2)
            cx = start_x + (i + 0.5) * cell
            cy = -0.5 * width + (j + 0.5) * cell
            boxes.append(
                Box(
                    (cx, cy, 0.5 * (top + bottom)),
                    (0.5 * cell + overlap, 0.5 * cell + overlap, 0.5 * (top - bottom)),
                    (float(roll), float(pitch), 0.0),
                )
            )
    params = dict(
        seed=seed,
        start_x=start_x,
        length=length,
        width=width,
        cell=cell,
        max_height=max_height,
        height_step=height_step,
        jitter=jitter,
        max_tilt=max_tilt,
        overlap=overlap,
    )
    return Terrain("rough", boxes, params)


TERRAINS = {"flat": flat, "slope": slope, "stairs": stairs, "rough": rough}


def make_terrain(name: str = "flat", **opts) -> Terrain:
    """Build a named terrain; options are the keyword arguments of the builder (None = default)."""
    try:
        builder = TERRAINS[name]
    except KeyError:
        raise ValueError(f"unknown terrain {name!r}; expected one of {sorted(TERRAINS)}") from None
    return builder(**{k: v for k, v in opts.items() if v is not None})
