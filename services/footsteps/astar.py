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
    reach_steep: float = 0.30  # ... onto a foothold tilted reach_tilt_steep or more [m]
    reach_tilt_from: float = 0.15  # [rad] (rough ground's blocks tilt up to 0.11)
    reach_tilt_steep: float = 0.4  # [rad]
    # a footstep down from a level foothold onto a level one (treads: tilt <= tread_tilt) by more than
    # tread_rise: at most reach_down ahead, so that the stance foot first comes up to the edge and
    # the swing leg reaches the lower tread close below the hips [m]
    reach_down: float = 0.30
    # a swing up from a level foothold onto a level one higher by more than tread_rise moves
    # the foot at most swing_up_max: from the last riser onto the landing, 0.9 m swings landed
    # short, the swing ankle on its limit (0.85 m ones walk) [m]
    swing_up_max: float = 0.85
    # ... and a swing down onto a tread more than tread_rise lower at most swing_down_max: a 0.6 m
    # swing down (from behind the standing foot) fell at the touchdown; step-to walks [m]
    swing_down_max: float = 0.45
    # a swing up onto the standing foot's level (the trailing foot joining it on a landing): at most
    # reach_join ahead of it; 0.45 m ahead, that swing landed 0.15-0.2 m short, toe first [m]
    reach_join: float = 0.30
    same_level: float = 0.02  # [m]
    tread_tilt: float = 0.02  # [rad]
    tread_rise: float = 0.08  # as the stairs gait rule's rise (rough ground's blocks step less)
    back: float = 0.0  # max offset behind [m]
    widths: tuple = (0.20, 0.25, 0.30)  # lateral sole-centre spacings [m] (multiples of res)
    nominal_width: float = 0.20  # [m]
    max_residual: float = 0.006  # sole plane-fit residual [m]: a flat patch, clear of block edges
    max_tilt: float = 0.45  # [rad] (the 0.4 rad slope must pass)
    max_step_height: float = 0.22  # [m]
    # sampled patch [m]: the whole sole plus `edge_margin` at heel and toe must be flat; a foothold
    # whose sole plus the wider `clear_margin` is flat too costs `w_edge` less, so that footholds on
    # stair treads sit mid-tread where the tread allows it (0.4 m), and a tread shorter than the
    # sole plus 2 x 5 cm (0.3, 0.35 m) still takes a foot with 1.5 cm or more to spare at each end
    sole_length: float = field(default_factory=lambda: FOOT_SOLE.length)
    sole_width: float = field(default_factory=lambda: FOOT_SOLE.width)
    edge_margin: float = 0.015  # [m]
    clear_margin: float = 0.05  # [m]
    w_edge: float = 2.0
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
        hw = 0.5 * cfg.sole_width
        # two patches: the sole plus the clear margin (preferred), the sole plus the edge margin (needed)
        self.patches = []
        for margin in (cfg.clear_margin, cfg.edge_margin):
            hl = 0.5 * cfg.sole_length + margin
            gx, gy = np.meshgrid(np.linspace(-hl, hl, cfg.samples[0]), np.linspace(-hw, hw, cfg.samples[1]),
                                 indexing="ij")  # fmt: skip
            offsets = np.stack([gx.ravel(), gy.ravel()], axis=1)  # yaw 0
            self.patches.append((offsets, np.column_stack([offsets, np.ones(len(offsets))])))
        self.cache: dict[tuple[int, int], tuple] = {}

    def _fit(self, x: float, y: float, patch: int):
        offsets, A = self.patches[patch]
        z = self.terrain.height_at(x + offsets[:, 0], y + offsets[:, 1])
        if not np.all(np.isfinite(z)):
            return (False, math.nan, 0.0, 0.0, 0.0, math.inf)
        coef, *_ = np.linalg.lstsq(A, z, rcond=None)
        resid = float(np.max(np.abs(A @ coef - z)))
        n = np.array([-coef[0], -coef[1], 1.0])
        n /= np.linalg.norm(n)
        tilt = math.acos(min(1.0, n[2]))
        roll, pitch = surface_rpy(n, 0.0)
        ok = resid <= self.cfg.max_residual and tilt <= self.cfg.max_tilt
        return (ok, float(coef[2]), roll, pitch, tilt, resid)

    def at(self, ix: int, iy: int):
        """(ok, z, roll, pitch, tilt, residual, clear): the foothold's plane from the wider patch
        where that one is flat (clear), else from the sole plus its edge margin."""
        key = (ix, iy)
        hit = self.cache.get(key)
        if hit is not None:
            return hit
        x, y = ix * self.cfg.res, iy * self.cfg.res
        out = self._fit(x, y, 0)
        clear = out[0]
        if not clear:
            out = self._fit(x, y, 1)
        out = (*out, clear)
        self.cache[key] = out
        return out

    def reach(self, tilt: float) -> float:
        """The longest forward footstep onto a foothold of this tilt [m]: `reach` up to
        `reach_tilt_from`, then shorter in proportion, down to `reach_steep` at `reach_tilt_steep`
        (a 0.45 m footstep up a 0.4 rad slope leaves the COM behind the stance heel)."""
        c = self.cfg
        f = min(1.0, max(0.0, (tilt - c.reach_tilt_from) / (c.reach_tilt_steep - c.reach_tilt_from)))
        return c.reach - f * (c.reach - c.reach_steep)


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
        # footsteps left at the reach of the rear foot's foothold (its tilt: ev.reach)
        rear = state[0] if state[0][0] <= state[1][0] else state[1]
        return max(0.0, gx - rear[0]) * r / ev.reach(ev.at(*rear)[4])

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
        move = (rx, ry) if mover == 1 else (lx, ly)
        stand_ev, move_ev = ev.at(*stand), ev.at(*move)
        z_stand, stand_level = stand_ev[1], stand_ev[4] <= cfg.tread_tilt
        z_move, move_level = move_ev[1], move_ev[4] <= cfg.tread_tilt
        for dx in range(-max_back, max_fwd + 1):
            for w in widths:
                nx = stand[0] + dx
                ny = stand[1] - w if mover == 1 else stand[1] + w
                if abs(ny) > corridor or (ny > 0) != (mover == 0):  # left foot stays left of the path
                    continue
                ok, z, _roll, _pitch, tilt, resid, clear = ev.at(nx, ny)
                if not ok or abs(z - z_stand) > cfg.max_step_height or dx * r > ev.reach(tilt) + 1e-9:
                    continue
                level = tilt <= cfg.tread_tilt
                if (z < z_stand - cfg.tread_rise and stand_level and level
                        and dx * r > cfg.reach_down + 1e-9):
                    continue
                if (z < z_move - cfg.tread_rise and move_level and level
                        and (nx - move[0]) * r > cfg.swing_down_max + 1e-9):
                    continue
                if z > z_move + cfg.tread_rise and move_level and level and (
                        (nx - move[0]) * r > cfg.swing_up_max + 1e-9
                        or (abs(z - z_stand) <= cfg.same_level and dx * r > cfg.reach_join + 1e-9)):
                    continue
                if mover == 1:
                    ns = ((lx, ly), (nx, ny), 0)
                else:
                    ns = ((nx, ny), (rx, ry), 1)
                if ns[0] == s[0] and ns[1] == s[1]:
                    continue
                cost = (1.0 + cfg.w_dz * abs(z - z_stand) + cfg.w_tilt * tilt + cfg.w_res * resid
                        + cfg.w_lat * abs(w - nominal) * r + (0.0 if clear else cfg.w_edge))  # fmt: skip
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
        _, z, roll, pitch, *_ = ev.at(ix, iy)
        steps.append(Footstep(mover, ix * r, iy * r, z, 0.0, pitch, roll))
    return steps
