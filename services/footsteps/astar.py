"""A* footstep planner over a terrain (ours; the paper uses an A* planner [15] on the VRC terrain).

Search space: stances (left foothold, right foothold, which foot moves next), footholds on a
lattice of `res` [m] in x and y, yaw fixed along +x (the rough-terrain task is a traversal).
A successor places the moving foot relative to the standing one at a forward offset in
[-back, reach] and a lateral spacing from `widths`. Each candidate foothold is checked against
the terrain under the whole sole (a grid of height samples, AStarConfig.samples): it is refused when the sole
would straddle a height change (plane-fit residual > `max_residual`), tilt more than `max_tilt`,
or rise/drop more than `max_step_height` from the standing foot.

Cost of a step: 1 + w_dz |dz| + w_tilt tilt + w_res residual + w_lat |lateral - nominal|
(edge costs >= 1); heuristic: remaining x distance of the rear foot over `reach` (a step moves a foot
at most `reach` past the other, so at least that many steps remain), inflated by
`heuristic_weight` (weighted A*: the plan costs at most that factor more than the optimum).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from services.common.atlas_model import FOOT_SOLE
from services.footsteps.core import Footstep, FootstepError, surface_rpy


@dataclass(frozen=True)
class AStarConfig:
    res: float = 0.05  # lattice spacing [m]
    reach: float = 0.45  # max forward offset of the moving foot ahead of the standing foot [m]
    back: float = 0.0  # max offset behind [m]
    widths: tuple = (0.20, 0.25, 0.30)  # lateral sole-centre spacings [m] (multiples of res)
    nominal_width: float = 0.20  # [m]
    max_residual: float = 0.012  # sole plane-fit residual [m]
    max_tilt: float = 0.45  # [rad] (the 0.4 rad slope must pass)
    max_step_height: float = 0.22  # [m]
    # sampled patch [m]: the whole sole plus 5 cm at heel and toe, so no part of the foot hangs over
    # an edge and the footholds on stair treads sit mid-tread, not with the heel at the edge
    sole_length: float = field(default_factory=lambda: FOOT_SOLE.length + 0.10)
    sole_width: float = field(default_factory=lambda: FOOT_SOLE.width)
    # height samples over the patch along x, y [-]: a 3 x 3 grid (0.18 m apart along the foot) missed
    # block edges 12-21 mm proud under the rough-terrain soles, which landed tilted and fell
    samples: tuple = (9, 5)
    w_dz: float = 2.0
    w_tilt: float = 2.0
    w_res: float = 20.0
    w_lat: float = 2.0
    corridor: float = 0.30  # |y| of a sole centre stays within this of the path (y = 0) [m]
    max_expansions: int = 60000
    square_up: bool = True  # end with the feet side by side (else: as soon as the front foot is there)
    heuristic_weight: float = 2.0  # weighted A* (>1: faster, within this factor of the optimum)


class FootholdEvaluator:
    """Cached sole-patch analysis on the lattice: (ok, z, roll, pitch, tilt, residual)."""

    def __init__(self, terrain, cfg: AStarConfig):
        self.terrain, self.cfg = terrain, cfg
        hl, hw = 0.5 * cfg.sole_length, 0.5 * cfg.sole_width
        gx, gy = np.meshgrid(np.linspace(-hl, hl, cfg.samples[0]), np.linspace(-hw, hw, cfg.samples[1]),
                             indexing="ij")  # fmt: skip
        self.offsets = np.stack([gx.ravel(), gy.ravel()], axis=1)  # yaw 0
        self.A = np.column_stack([self.offsets, np.ones(len(self.offsets))])
        self.cache: dict[tuple[int, int], tuple] = {}

    def at(self, ix: int, iy: int):
        key = (ix, iy)
        hit = self.cache.get(key)
        if hit is not None:
            return hit
        x, y = ix * self.cfg.res, iy * self.cfg.res
        z = self.terrain.height_at(x + self.offsets[:, 0], y + self.offsets[:, 1])
        if not np.all(np.isfinite(z)):
            out = (False, math.nan, 0.0, 0.0, 0.0, math.inf)
        else:
            coef, *_ = np.linalg.lstsq(self.A, z, rcond=None)
            resid = float(np.max(np.abs(self.A @ coef - z)))
            n = np.array([-coef[0], -coef[1], 1.0])
            n /= np.linalg.norm(n)
            tilt = math.acos(min(1.0, n[2]))
            roll, pitch = surface_rpy(n, 0.0)
            zc = float(coef[2])
            ok = resid <= self.cfg.max_residual and tilt <= self.cfg.max_tilt
            out = (ok, zc, roll, pitch, tilt, resid)
        self.cache[key] = out
        return out


def plan_footsteps(
    terrain,
    start_left: tuple[float, float],
    start_right: tuple[float, float],
    goal_x: float,
    cfg: AStarConfig = AStarConfig(),
    first_foot: int = 1,
) -> list[Footstep]:
    """Footsteps from the start stance until both feet stand at x >= goal_x, side by side (or, with
    cfg.square_up False, until the front foot stands at x >= goal_x)."""
    r = cfg.res
    L0 = (round(start_left[0] / r), round(start_left[1] / r))
    R0 = (round(start_right[0] / r), round(start_right[1] / r))
    ev = FootholdEvaluator(terrain, cfg)
    gx = goal_x / r
    max_fwd = round(cfg.reach / r)
    max_back = round(cfg.back / r)
    widths = sorted({round(w / r) for w in cfg.widths})
    nominal = cfg.nominal_width / r
    corridor = round(cfg.corridor / r)

    def h(state):
        lx, rx = state[0][0], state[1][0]
        rear = min(lx, rx)
        return max(0.0, gx - rear) / max_fwd

    start = (L0, R0, first_foot)
    g = {start: 0.0}
    parent: dict = {start: None}
    openq = [(h(start), 0, start)]
    counter = 0
    expansions = 0
    while openq:
        _, _, s = heapq.heappop(openq)
        (lx, ly), (rx, ry), mover = s
        if (min(lx, rx) >= gx and abs(lx - rx) <= 1) if cfg.square_up else max(lx, rx) >= gx:
            return _unwind(s, parent, ev, r)
        expansions += 1
        if expansions > cfg.max_expansions:
            break
        stand = (lx, ly) if mover == 1 else (rx, ry)
        z_stand = ev.at(*stand)[1]
        for dx in range(-max_back, max_fwd + 1):
            for w in widths:
                nx = stand[0] + dx
                ny = stand[1] - w if mover == 1 else stand[1] + w
                if abs(ny) > corridor or (ny > 0) != (mover == 0):  # left foot stays left of the path
                    continue
                ok, z, _roll, _pitch, tilt, resid = ev.at(nx, ny)
                if not ok or abs(z - z_stand) > cfg.max_step_height:
                    continue
                if mover == 1:
                    ns = ((lx, ly), (nx, ny), 0)
                else:
                    ns = ((nx, ny), (rx, ry), 1)
                if ns[0] == s[0] and ns[1] == s[1]:
                    continue
                cost = (1.0 + cfg.w_dz * abs(z - z_stand) + cfg.w_tilt * tilt + cfg.w_res * resid
                        + cfg.w_lat * abs(w - nominal) * r)  # fmt: skip
                ng = g[s] + cost
                if ng < g.get(ns, math.inf):
                    g[ns] = ng
                    parent[ns] = s
                    counter += 1
                    heapq.heappush(openq, (ng + cfg.heuristic_weight * h(ns), counter, ns))
    raise FootstepError(
        f"A*: no footstep path to x >= {goal_x:.2f} m after {expansions} expansions "
        f"(terrain {getattr(terrain, 'name', '?')})"
    )


def _unwind(s, parent, ev, r) -> list[Footstep]:
    chain = []
    while parent[s] is not None:
        chain.append((parent[s], s))
        s = parent[s]
    steps = []
    for prev, cur in reversed(chain):
        mover = prev[2]
        ix, iy = cur[1] if mover == 1 else cur[0]
        _, z, roll, pitch, _, _ = ev.at(ix, iy)
        steps.append(Footstep(mover, ix * r, iy * r, z, 0.0, pitch, roll))
    return steps
