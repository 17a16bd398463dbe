"""The pure core of the COM planner (paper Section II and IV-A): footsteps -> WalkingPlan.

`Planner.plan()` takes a footstep plan, the index of the next footstep to take, the current COM
state and foot poses, and returns a `WalkingPlan`:

1. uniform timing and the contact schedule (II, II-E): an initial double support (the weight shift
   from standing, or the short double support after a touchdown when replanning), then per step a
   single support (split in two phases at the swing apex) and a short double support; after the
   last footstep a final double support where the COM comes to rest between the feet. Only the next
   `horizon_steps` (3) footsteps are optimised (IV-A); a truncated window ends with one double
   support ramping to the middle of the feet.
2. references (II-A): X* a square wave over the footsteps -- the COM over the stance sole at
   `com_height_m` above it with zero velocity -- ramping linearly across each double support from
   the trailing foot to the next stance foot (from the middle of the feet when starting from
   standing; to the middle at the end); u* = (CoP under X*, m g).
3. DDP (`services.planner.ddp`) from the LQR initialisation at the last (X*, u*) or a warm start.
4. swing-foot quintics, foot and torso orientations, heel-strike / toe-off cues.

Nothing here touches LCM.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.common.constants import GRAVITY_MPS2
from services.common.overrides import merge
from services.common.status import PLAN_INVALID_FOOTSTEPS, PLAN_OK, PLAN_SOLVER_FAILURE, SUPPORT_DOUBLE
from services.common.support import convex_hull, halfplanes, sole_corners_world
from services.common.walking_plan import (
    WalkingPhase,
    WalkingPlan,
    ds_ramp_endpoints,
    mean_yaw,
    quat_from_rpy,
    quat_mul,
    quat_to_matrix,
    quintic_boundary,
    quintic_eval,
    quintic_rest_to_rest,
    quintic_shift,
    quintic_to_speed,
    slerp,
    support_height_of,
    yaw_of_quat,
)
from services.planner import gait as gait_rules
from services.planner.config import PlannerConfig
from services.planner.ddp import (
    DDP,
    CopBounds,
    FootholdParameter,
    Policy,
    Problem,
    Solution,
    backward_param,
    backward_param_compiled,
)

HeightFn = Callable[[float, float], float]


def _knot_slices(phases: list[WalkingPhase], t: np.ndarray) -> list[int]:
    """Knot index bounds of the phases at the knot times t: the knots of phase i are
    bounds[i]:bounds[i + 1] (t_start <= t < t_end; the last phase also holds the knots after it)."""
    starts = np.array([p.t_start_s for p in phases])
    idx = np.clip(np.searchsorted(starts, t + 1e-9, side="right") - 1, 0, len(phases) - 1)
    return np.searchsorted(idx, np.arange(len(phases) + 1)).tolist()


class FootstepError(ValueError):
    """A footstep plan the planner refuses (too long, too high, out of order, NaN, ...)."""


@dataclass(frozen=True)
class Footstep:
    """One foothold (footstep_t): foot 0 left / 1 right, sole centre [m], yaw/pitch/roll [rad]."""

    foot: int
    p_world_sole: tuple[float, float, float]
    yaw: float
    pitch: float = 0.0
    roll: float = 0.0

    @property
    def p(self) -> np.ndarray:
        return np.asarray(self.p_world_sole, dtype=float)


@dataclass(frozen=True)
class FootstepPlan:
    """footstep_plan_t without LCM."""

    steps: tuple[Footstep, ...]
    step_period_s: float = 0.8  # single + double support of one step [s]
    double_support_s: float = 0.15  # [s]
    torso_pitch: float = 0.0  # task-specific torso pitch [rad]
    heel_toe: bool = False
    plan_id: int = 0
    utime: int = 0
    # the gait the planner's rules chose for these footsteps (services/planner/gait.py; Planner.prepare),
    # None until then; not part of the message
    gait: object = field(default=None, compare=False)

    @classmethod
    def from_lcm(cls, msg) -> FootstepPlan:
        steps = tuple(Footstep(int(s.foot), tuple(float(v) for v in s.p_world_sole), float(s.yaw),
                               float(s.pitch), float(s.roll)) for s in msg.steps)
        return cls(steps, float(msg.step_period_s), float(msg.double_support_s), float(msg.torso_pitch),
                   bool(msg.heel_toe), int(msg.plan_id), int(msg.utime))

    def to_lcm(self):
        from atlas_lcm import footstep_plan_t, footstep_t

        m = footstep_plan_t()
        m.utime = int(self.utime)
        m.plan_id = int(self.plan_id)
        m.step_period_s = float(self.step_period_s)
        m.double_support_s = float(self.double_support_s)
        m.torso_pitch = float(self.torso_pitch)
        m.heel_toe = bool(self.heel_toe)
        m.num_steps = len(self.steps)
        m.steps = []
        for s in self.steps:
            f = footstep_t()
            f.foot = int(s.foot)
            f.p_world_sole = [float(v) for v in s.p_world_sole]
            f.yaw, f.pitch, f.roll = float(s.yaw), float(s.pitch), float(s.roll)
            m.steps.append(f)
        return m


@dataclass
class ComFeetState:
    """What the planner needs of the robot: COM state X0 = (x y z [m], xd yd zd [m/s]) and the sole
    centre [m] and orientation (x y z w) of each foot, at sim time utime [us]."""

    utime: int
    X: np.ndarray
    p_world_foot: np.ndarray  # (2, 3)
    quat_world_foot: np.ndarray  # (2, 4)


@dataclass
class PlanResult:
    plan: WalkingPlan
    solution: Solution | None = None
    problem: Problem | None = None
    footstep_ref: np.ndarray | None = None  # (N+1, 3) CoP reference points incl. pz, for plots
    timings_ms: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------------

def validate_footsteps(fplan: FootstepPlan, next_step: int, feet: np.ndarray, config: PlannerConfig,
                       feet_yaw=None) -> None:
    """Raise FootstepError with a reason unless steps[next_step:] can be walked from feet (2, 3).

    Checks: timing (finite, min_step_period <= T <= max_step_period, min_double_support <= Tds < T),
    every number finite, foot 0 or 1, feet alternate (two steps in a row by one foot are "out of
    order"), reach (horizontal distance from the landing foothold to the stance foot it steps from
    <= max_step_reach_m), height change <= max_step_height_m, no crossing (the landing foot lies
    on its own side of the stance foot, in the stance foot's heading frame), the feet's relative
    yaw within the hip-yaw joints' range, and the footstep's mean COM speed within the walking
    (Froude) bound (FootstepLimits). The stance sole's yaw for the relative-yaw check is that of
    the plan's own earlier footstep of that foot, else feet_yaw (2,) [rad] when given, else the
    check skips that footstep."""
    lim = config.limits
    yaw_lo, yaw_hi = lim.feet_relative_yaw_range_rad
    v_max = math.sqrt(lim.max_froude * GRAVITY_MPS2 * config.com_height_m)
    placed_yaw = [None if feet_yaw is None else float(feet_yaw[0]),
                  None if feet_yaw is None else float(feet_yaw[1])]
    for s in fplan.steps[:next_step]:
        if s.foot in (0, 1) and math.isfinite(s.yaw):
            placed_yaw[s.foot] = float(s.yaw)
    T, Tds = fplan.step_period_s, fplan.double_support_s
    if not (math.isfinite(T) and math.isfinite(Tds) and math.isfinite(fplan.torso_pitch)):
        raise FootstepError(f"non-finite timing: step period {T} s, double support {Tds} s")
    if not lim.min_step_period_s <= T <= lim.max_step_period_s:
        raise FootstepError(f"step period {T:.3f} s outside"
                            f" [{lim.min_step_period_s}, {lim.max_step_period_s}] s")
    if not (lim.min_double_support_s <= Tds < T):
        raise FootstepError(f"double support {Tds:.3f} s must be in [{lim.min_double_support_s}, {T:.3f}) s")
    if not np.all(np.isfinite(feet)):
        raise FootstepError("current foot positions are not finite")
    pos = [np.asarray(feet[0], dtype=float), np.asarray(feet[1], dtype=float)]
    yaw_of = [None, None]
    prev_foot = None
    for i in range(next_step, len(fplan.steps)):
        s = fplan.steps[i]
        if s.foot not in (0, 1):
            raise FootstepError(f"footstep {i}: foot {s.foot} is not 0 (left) or 1 (right)")
        vals = list(s.p_world_sole) + [s.yaw, s.pitch, s.roll]
        if len(s.p_world_sole) != 3 or not all(math.isfinite(v) for v in vals):
            raise FootstepError(f"footstep {i}: non-finite or malformed value {vals}")
        if prev_foot is not None and s.foot == prev_foot:
            raise FootstepError(f"footstep {i}: out of order, foot {s.foot} steps twice in a row")
        stance = 1 - s.foot
        d = s.p - pos[stance]
        reach = float(np.hypot(d[0], d[1]))
        if reach > lim.max_step_reach_m:
            raise FootstepError(f"footstep {i}: too long, {reach:.3f} m from the stance foot"
                                f" (limit {lim.max_step_reach_m} m)")
        if abs(d[2]) > lim.max_step_height_m:
            raise FootstepError(f"footstep {i}: too high, height change {d[2]:+.3f} m"
                                f" (limit {lim.max_step_height_m} m)")
        syaw = yaw_of[stance] if yaw_of[stance] is not None else s.yaw
        lateral = -math.sin(syaw) * d[0] + math.cos(syaw) * d[1]
        side = 1.0 if s.foot == 0 else -1.0
        if side * lateral < lim.min_lateral_separation_m:
            raise FootstepError(f"footstep {i}: foot {s.foot} crosses the stance foot"
                                f" (lateral offset {lateral:+.3f} m)")
        if placed_yaw[stance] is not None:
            rel = s.yaw - placed_yaw[stance]
            rel = math.atan2(math.sin(rel), math.cos(rel))
            left_minus_right = rel if s.foot == 0 else -rel
            if not yaw_lo <= left_minus_right <= yaw_hi:
                kind = "toe-in" if left_minus_right < 0 else "toe-out"
                limit = -yaw_lo if left_minus_right < 0 else yaw_hi
                raise FootstepError(f"footstep {i}: feet yawed {abs(rel):.3f} rad apart ({kind}), beyond"
                                    f" the {limit:.3f} rad the hip yaw joints reach")
        travel = float(np.hypot(*(s.p - pos[s.foot])[:2]))
        v = travel / (2.0 * T)
        if v > v_max:
            raise FootstepError(f"footstep {i}: too fast, mean COM speed {v:.2f} m/s (swing foot"
                                f" {travel:.2f} m in {T:.2f} s) beyond the walking limit"
                                f" sqrt({lim.max_froude:g} g h) = {v_max:.2f} m/s")
        pos[s.foot] = s.p
        yaw_of[s.foot] = s.yaw
        placed_yaw[s.foot] = s.yaw
        prev_foot = s.foot


def gait_config(base: PlannerConfig, fplan: FootstepPlan) -> PlannerConfig:
    """`base` with the planner settings of `fplan`'s gait (gait.apply; `fplan` prepared or not)."""
    g = gait_rules.apply(fplan, base.gait).gait
    return merge(base, dict(g.planner), "gait") if g.planner else base


def prepared_for_validation(fplan: FootstepPlan, base: PlannerConfig) -> tuple[FootstepPlan, PlannerConfig]:
    """(`fplan` with its gait, the configuration it is planned with): what validate_footsteps checks
    a footstep plan against before any Planner exists (the scenario command's up-front check)."""
    fp = gait_rules.apply(fplan, base.gait)
    return fp, gait_config(base, fp)


# --------------------------------------------------------------------------------------------------
# the planner
# --------------------------------------------------------------------------------------------------

class Planner:
    """Footsteps + current state -> WalkingPlan (Section II), warm-started across replans (IV-A)."""

    _gc_frozen = False  # gc.freeze() once per process, after the first warm-up

    def __init__(self, config: PlannerConfig | None = None, height_fn: HeightFn | None = None):
        # base_config: as configured; config: the one in force, base_config with the gait settings of
        # the footstep plan being planned (config_for), set by plan() and replan_in_swing()
        self.base_config = self.config = config or PlannerConfig()
        self.height_fn = height_fn
        self.ddp = DDP(self.config.solver)
        self._gait_configs: dict = {}
        self.warm_up()

    def prepare(self, fplan: FootstepPlan) -> FootstepPlan:
        """`fplan` with the gait the rules give its footsteps (gait.apply: heel strike, double support,
        the planner settings of `config_for`); a prepared plan is returned as it is."""
        return gait_rules.apply(fplan, self.base_config.gait)

    def config_for(self, fplan: FootstepPlan) -> PlannerConfig:
        """The configuration `fplan` is planned with: base_config with its gait's planner settings."""
        fplan = self.prepare(fplan)
        cfg = self._gait_configs.get(fplan.gait.planner)
        if cfg is None:
            cfg = self._gait_configs[fplan.gait.planner] = gait_config(self.base_config, fplan)
        return cfg

    def warm_up(self) -> None:
        """Do ahead of the first replan what would otherwise land in it: the compiled DDP kernels are
        loaded (`DDP()`); a three-knot problem at rest at the terminal COM height of every plan
        (the final double support's) caches the terminal LQR's DARE solution (II-B, ~5-10 ms); and
        one plan from standing plus one warm-started heel-toe replan run the whole pipeline once
        (the status is not checked: a configuration that refuses these footsteps skips that part).

        Then, once per process, gc.freeze(): numpy, scipy and numba's compiler leave ~100k
        long-lived objects that every full cyclic collection would scan again (~65-80 ms, inside
        whichever replan it interrupts, every ~15 replans as the plans' lists accumulate); frozen,
        a full collection takes ~0.2 ms."""
        cfg = self.config
        h = cfg.com_height_m if cfg.com_height_double_support_m is None else cfg.com_height_double_support_m
        N = 3
        Xref = np.zeros((N + 1, 6))
        Xref[:, 2] = h
        uref = np.zeros((N, 3))
        uref[:, 2] = cfg.mass_kg * GRAVITY_MPS2
        self.ddp.solve(Problem(Xref[0].copy(), Xref, uref, np.zeros(N + 1), cfg.dt_s, cfg.mass_kg,
                               cfg.weights.Q(), cfg.weights.R()))
        w = 0.1
        fplan = FootstepPlan((Footstep(0, (0.2, w, 0.0), 0.0), Footstep(1, (0.2, -w, 0.0), 0.0)), 0.8, 0.15,
                             heel_toe=True)
        state = ComFeetState(0, np.array([0.0, 0.0, cfg.com_height_m, 0.0, 0.0, 0.0]),
                             np.array([[0.0, w, 0.0], [0.0, -w, 0.0]]), np.array([[0.0, 0.0, 0.0, 1.0]] * 2))
        first = self.plan(fplan, 0, state).plan
        if first.status == PLAN_OK:
            self.plan(fplan, 1, state, from_standing=False, previous=first)
        if not Planner._gc_frozen:
            gc.collect()
            gc.freeze()
            Planner._gc_frozen = True

    # ---------------------------------------------------------------- orientations
    def _foot_quat(self, step: Footstep, prev_p: np.ndarray) -> np.ndarray:
        """Foot orientation of a footstep (Section II, IV-D): yaw from the footstep; with
        foot_pitch_source 'height_change' zero roll and pitch from the height change from the
        previous footstep along the heading (toe up when climbing), else the footstep's terrain
        pitch and roll."""
        if self.config.foot_pitch_source == "height_change":
            d = step.p - prev_p
            run = math.cos(step.yaw) * d[0] + math.sin(step.yaw) * d[1]
            pitch = -math.atan2(d[2], abs(run)) if abs(run) > 1e-3 else 0.0
            return quat_from_rpy(0.0, pitch, step.yaw)
        return quat_from_rpy(step.roll, step.pitch, step.yaw)

    def _heel_strike(self, step: Footstep, stance_p: np.ndarray) -> bool:
        """II-E 1 for one footstep of a heel_toe plan: a heel strike when it lands at least
        heel_strike_min_advance_m ahead of the stance foot at stance_p (along the footstep's heading)."""
        d = step.p - stance_p
        advance = math.cos(step.yaw) * d[0] + math.sin(step.yaw) * d[1]
        return advance >= self.config.heel_strike_min_advance_m

    def _torso_quat(self, yaw: float, pitch: float) -> np.ndarray:
        return quat_from_rpy(0.0, pitch, yaw)

    def _apex(self, pa: np.ndarray, pb: np.ndarray) -> float:
        """Swing apex height [m]: clearance above the higher foothold and the terrain between."""
        top = max(pa[2], pb[2])
        if self.height_fn is not None:
            n = max(2, self.config.terrain_samples)
            for s in np.linspace(0.0, 1.0, n):
                h = self.height_fn(float(pa[0] + s * (pb[0] - pa[0])), float(pa[1] + s * (pb[1] - pa[1])))
                if h is not None and math.isfinite(h):
                    top = max(top, float(h))
        return top + self.config.swing_clearance_m

    def _chord_swing_z(self, pa: np.ndarray, qa: np.ndarray, pb: np.ndarray, qb: np.ndarray, Tss: float
                       ) -> tuple[np.ndarray, np.ndarray]:
        """Swing height quintics of the two halves for swing_height_profile "chord" (Section II's
        quintic spline, shaped for ramps): the straight line from pa to pb with the horizontal
        quintic's timing (the foot moves along the chord) plus a rest-to-rest bump B shape(t), shape
        0 -> 1 at mid-swing -> 0, ending swing_land_depth_m below pb. Quintics, so the sum is one per
        half. The terrain under the swing is taken as the two footholds' planes (through pa, pb with
        the soles' orientations) meeting at their intersection (exact across one edge of a ramp,
        convex or concave), or the height function when one is given; B is the smallest
        bump that keeps the foot swing_clearance_m shape(t) above it (at least swing_clearance_m)."""
        cfg = self.config
        half = 0.5 * Tss
        line = quintic_rest_to_rest(pa[2], pb[2], Tss)
        sx = quintic_rest_to_rest(0.0, 1.0, Tss)  # horizontal progress along the chord
        up = quintic_rest_to_rest(0.0, 1.0, half)
        def plane(p: np.ndarray, q: np.ndarray) -> Callable[[float, float], float]:
            n = quat_to_matrix(q)[:, 2]
            nz = max(float(n[2]), 0.2)
            return lambda x, y: float(p[2] - (n[0] * (x - p[0]) + n[1] * (y - p[1])) / nz)

        plane_a, plane_b = plane(pa, qa), plane(pb, qb)
        # the planes meet (the terrain's edge) at chord fraction s_edge: plane a before, plane b after
        d0 = plane_a(pa[0], pa[1]) - plane_b(pa[0], pa[1])
        d1 = plane_a(pb[0], pb[1]) - plane_b(pb[0], pb[1])
        s_edge = float(np.clip(d0 / (d0 - d1), 0.0, 1.0)) if abs(d0 - d1) > 1e-9 else 0.5
        bump = cfg.swing_clearance_m
        for t in np.linspace(0.0, Tss, 41)[1:-1]:
            shape = quintic_eval(up, t if t <= half else Tss - t)[0]
            if shape < 0.2:  # near lift-off and touchdown the foot is on its own foothold's plane
                continue
            sv = quintic_eval(sx, t)[0]
            x, y = pa[0] + sv * (pb[0] - pa[0]), pa[1] + sv * (pb[1] - pa[1])
            z_line = quintic_eval(line, t)[0]
            if self.height_fn is not None:
                h = self.height_fn(float(x), float(y))
                ground = [float(h)] if h is not None and math.isfinite(h) else []
            else:
                ground = [plane_a(x, y) if sv < s_edge else plane_b(x, y)]
            for g in ground:
                bump = max(bump, cfg.swing_clearance_m + (g - z_line) / shape)
        z_up = line + quintic_rest_to_rest(0.0, bump, half)
        z_dn = quintic_shift(line, half) + quintic_rest_to_rest(bump, -cfg.swing_land_depth_m, half)
        return z_up, z_dn

    # ---------------------------------------------------------------- schedule
    def build_phases(self, fplan: FootstepPlan, next_step: int, state: ComFeetState, from_standing: bool
                     ) -> tuple[list[WalkingPhase], int]:
        """The contact schedule with swing splines and orientations (II, II-E).
        Returns (phases, number of footsteps in the window)."""
        cfg = self.config
        T, Tds = fplan.step_period_s, fplan.double_support_s
        Tss = T - Tds
        heel_toe = fplan.heel_toe
        L = cfg.foot_length_m
        heel_cop = np.array([-0.5 * L + cfg.heel_toe_margin_m, 0.0])
        toe_cop = np.array([0.5 * L - cfg.heel_toe_margin_m, 0.0])
        heel_pt = np.array([-0.5 * L, 0.0, 0.0])
        n_total = len(fplan.steps)
        window = list(range(next_step, min(n_total, next_step + cfg.horizon_steps)))
        final = (next_step + len(window)) >= n_total

        cur_p = np.array(state.p_world_foot, dtype=float).reshape(2, 3)
        cur_q = np.array(state.quat_world_foot, dtype=float).reshape(2, 4)
        yaws = [yaw_of_quat(cur_q[0]), yaw_of_quat(cur_q[1])]
        torso = self._torso_quat(mean_yaw(*yaws), fplan.torso_pitch)
        phases: list[WalkingPhase] = []
        t = 0.0

        # initial double support: weight shift from standing, or the double support after touchdown
        d0 = max(cfg.first_double_support_s, Tds) if from_standing else Tds
        ph0 = WalkingPhase(t, t + d0, SUPPORT_DOUBLE, -1, window[0] if window else n_total,
                           cur_p.copy(), cur_q.copy(), cur_p.copy(), cur_q.copy())
        ph0.quat_world_torso_start = torso.copy()
        ph0.quat_world_torso_end = torso.copy()
        if heel_toe and not from_standing and next_step > 0 and window:
            landed = fplan.steps[next_step - 1]
            prev_p = fplan.steps[next_step - 2].p if next_step >= 2 else cur_p[1 - landed.foot]
            ph0.cop_foot[1 - landed.foot] = toe_cop
            ph0.toe_off = True
            if self._heel_strike(landed, prev_p):
                ph0.quat_world_foot_end[landed.foot] = self._foot_quat(landed, prev_p)
                ph0.cop_foot[landed.foot] = heel_cop
                # the landed foot rolls flat about its heel (II-E 1): plan from that flat pose, not from
                # the measured pitched one (whose sole centre is raised and would lift the COM reference)
                lf = landed.foot
                heel_w = cur_p[lf] + quat_to_matrix(cur_q[lf]) @ heel_pt
                cur_q[lf] = ph0.quat_world_foot_end[lf]
                cur_p[lf] = heel_w - quat_to_matrix(cur_q[lf]) @ heel_pt
                ph0.p_world_foot_end[lf] = cur_p[lf]
        phases.append(ph0)
        t += d0

        for gi in window:
            step = fplan.steps[gi]
            f = step.foot
            s = 1 - f
            pa, qa = cur_p[f].copy(), cur_q[f].copy()
            qb = self._foot_quat(step, cur_p[s])
            pb = step.p
            heel = heel_toe and self._heel_strike(step, cur_p[s])
            if heel:
                q_land = quat_mul(qb, quat_from_rpy(0.0, -cfg.heel_strike_pitch_rad, 0.0))
                c = pb + quat_to_matrix(qb) @ heel_pt - quat_to_matrix(q_land) @ heel_pt
            else:
                q_land, c = qb, pb
            half = 0.5 * Tss
            # a footstep up lifts the foot straight up first: its toe may stand 2 cm from the riser
            up = c[2] > pa[2] + cfg.step_height_change_m and cfg.swing_height_profile != "chord"
            lift = cfg.swing_step_up_lift_fraction * Tss if up else 0.0
            cx = quintic_rest_to_rest(pa[0], c[0], Tss - lift)  # from t + lift
            cy = quintic_rest_to_rest(pa[1], c[1], Tss - lift)
            t_app, z_app = Tss, None  # the soft landing's approach: from t + t_app, z_app (coefficients)
            if cfg.swing_height_profile == "chord":
                z_up, z_dn = self._chord_swing_z(pa, qa, c, q_land, Tss)
                z_ap = quintic_eval(z_dn, 0.0)[0]
                t_up = t_dn = half
            else:
                z_ap = self._apex(pa, c)
                # lift to the apex by t_up, hold it until t_dn, descend to the touchdown (half and half
                # by default, no hold): a late descent keeps the foot high while the hips catch up with
                # a long step, so the stretched swing leg does not bring the foot down early and short
                t_up = max(cfg.swing_apex_fraction * Tss, 2.0 * lift)
                descent = cfg.swing_descent_fraction
                if cfg.swing_step_down_descent_fraction and c[2] < pa[2] - cfg.step_height_change_m:
                    descent = max(descent, cfg.swing_step_down_descent_fraction)
                t_dn = max(t_up, descent * Tss)
                z_up = quintic_rest_to_rest(pa[2], z_ap, t_up)
                v_land, h_land = cfg.swing_landing_speed_mps, cfg.swing_landing_height_m
                if v_land > 0.0 and h_land > 0.0 and z_ap - c[2] > h_land:
                    t_len = min(h_land / v_land, 0.5 * (Tss - t_dn))
                    t_app = Tss - t_len
                    z_dn = quintic_to_speed(z_ap, c[2] + v_land * t_len, -v_land, t_app - t_dn)
                    z_app = np.array([c[2] + v_land * t_len, -v_land, 0.0, 0.0, 0.0, 0.0])
                else:
                    z_dn = quintic_rest_to_rest(z_ap, c[2], Tss - t_dn)
            p_up = np.array([quintic_eval(cx, t_up - lift)[0], quintic_eval(cy, t_up - lift)[0], z_ap])
            p_dn = np.array([quintic_eval(cx, t_dn - lift)[0], quintic_eval(cy, t_dn - lift)[0], z_ap])
            q_mid = slerp(qa, q_land, 0.5)
            torso_end = self._torso_quat(mean_yaw(step.yaw, yaw_of_quat(cur_q[s])), fplan.torso_pitch)
            torso_mid = slerp(torso, torso_end, 0.5)
            support = s + 1
            segments = []
            if lift > 0.0:  # straight up, x and y held
                share = lift / t_up
                p_lift = np.array([pa[0], pa[1], quintic_eval(z_up, lift)[0]])
                q_lift, torso_lift = slerp(qa, q_mid, share), slerp(torso, torso_mid, share)
                hold_x, hold_y = np.array([pa[0], 0, 0, 0, 0, 0.0]), np.array([pa[1], 0, 0, 0, 0, 0.0])
                segments.append((t, t + lift, pa, qa, p_lift, q_lift, torso, torso_lift,
                                 (hold_x, hold_y, z_up)))
                segments.append((t + lift, t + t_up, p_lift, q_lift, p_up, q_mid, torso_lift, torso_mid,
                                 (cx, cy, quintic_shift(z_up, lift))))
            else:
                segments.append((t, t + t_up, pa, qa, p_up, q_mid, torso, torso_mid, (cx, cy, z_up)))
            descent_k = len(segments)  # the index of the segment after the apex (and its hold)
            held = t_dn > t_up + 1e-9
            if held:  # the hold at the apex
                z_hold = np.array([z_ap, 0.0, 0.0, 0.0, 0.0, 0.0])
                segments.append((t + t_up, t + t_dn, p_up, q_mid, p_dn, q_mid, torso_mid, torso_mid,
                                 (quintic_shift(cx, t_up - lift), quintic_shift(cy, t_up - lift), z_hold)))
                descent_k += 1
            if z_app is None:
                segments.append((t + t_dn, t + Tss, p_dn, q_mid, c, q_land, torso_mid, torso_end,
                                 (quintic_shift(cx, t_dn - lift), quintic_shift(cy, t_dn - lift), z_dn)))
            else:  # the descent to the approach point, then the constant-speed approach (q_land held)
                p_app = np.array([quintic_eval(cx, t_app - lift)[0], quintic_eval(cy, t_app - lift)[0],
                                  z_app[0]])
                segments.append((t + t_dn, t + t_app, p_dn, q_mid, p_app, q_land, torso_mid, torso_end,
                                 (quintic_shift(cx, t_dn - lift), quintic_shift(cy, t_dn - lift), z_dn)))
                segments.append((t + t_app, t + Tss, p_app, q_land, c, q_land, torso_end, torso_end,
                                 (quintic_shift(cx, t_app - lift), quintic_shift(cy, t_app - lift), z_app)))
            n_seg = len(segments)
            landing_k = n_seg - 2 if z_app is not None else n_seg - 1  # the descent's segment
            for k, (ts, te, p0, q0, p1, q1, tq0, tq1, coeffs) in enumerate(segments):
                ph = WalkingPhase(ts, te, support, f, gi, cur_p.copy(), cur_q.copy(), cur_p.copy(),
                                  cur_q.copy())
                ph.p_world_foot[f] = p0
                ph.quat_world_foot[f] = q0
                ph.p_world_foot_end[f] = p1
                ph.quat_world_foot_end[f] = q1
                ph.swing_coeffs = np.array(coeffs)
                ph.quat_world_torso_start = tq0
                ph.quat_world_torso_end = tq1
                ph.heel_strike = bool(heel and k >= landing_k)  # the descent (and the approach)
                if heel_toe and held and k == descent_k:
                    # with a hold at the apex the stance foot's CoP cue rolls to its toe over the hold
                    # and stays there during the descent (heel-off before the toe push-off, II-E 2)
                    ph.cop_foot[s] = toe_cop
                phases.append(ph)
            t += Tss
            torso = torso_end
            # double support after this step (its touchdown); the last one of the plan is the final one
            last_of_plan = gi == n_total - 1
            # the final double support: the CoP reference ramps to the middle of the feet over its
            # first half, then holds there so that the COM comes to rest
            dur = max(Tds, 0.5 * cfg.final_double_support_s) if last_of_plan else Tds
            nxt = gi + 1 if not last_of_plan else n_total
            ds = WalkingPhase(t, t + dur, SUPPORT_DOUBLE, -1, nxt, cur_p.copy(), cur_q.copy(), cur_p.copy(),
                              cur_q.copy())
            ds.p_world_foot[f] = c
            ds.quat_world_foot[f] = q_land
            ds.p_world_foot_end[f] = pb
            ds.quat_world_foot_end[f] = qb
            ds.quat_world_torso_start = torso.copy()
            ds.quat_world_torso_end = torso.copy()
            if heel_toe:
                if heel:
                    ds.cop_foot[f] = heel_cop
                if not last_of_plan:
                    ds.cop_foot[s] = toe_cop
                    ds.toe_off = True
            phases.append(ds)
            t += dur
            cur_p[f] = pb
            cur_q[f] = qb
            rest = cfg.final_double_support_s - dur
            if last_of_plan and rest > 1e-9:
                hold = WalkingPhase(t, t + rest, SUPPORT_DOUBLE, -1, n_total, cur_p.copy(), cur_q.copy(),
                                    cur_p.copy(), cur_q.copy())
                hold.quat_world_torso_start = torso.copy()
                hold.quat_world_torso_end = torso.copy()
                phases.append(hold)
                t += rest
        if not window and final:
            # nothing left to step: come to rest between the feet
            ph0.t_end_s = max(ph0.t_end_s, cfg.final_double_support_s)
        if cfg.cop_offset_x_m:
            for ph in phases:  # flat stance feet: the controller's CoP target is the same point
                for f in (0, 1):
                    if not ph.cop_foot[f].any():
                        ph.cop_foot[f] = (cfg.cop_offset_x_m, 0.0)
        return phases, len(window)

    def _cop_offset(self, quat_world_foot) -> np.ndarray:
        """World xy of the CoP reference offset (cop_offset_x_m along the foot's heading) [m]."""
        d = self.config.cop_offset_x_m
        if d == 0.0:
            return np.zeros(2)
        yaw = yaw_of_quat(quat_world_foot)
        return d * np.array([math.cos(yaw), math.sin(yaw)])

    def _com_height(self, phases: list[WalkingPhase], t: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """COM height reference above the support at the knot times t [m]: com_height_m, or with
        com_height_double_support_m set, that height in the double supports rising to com_height_m at
        the middle of each single support (sin^2 of the share of the step's single support).
        Returns the height, its rate and its acceleration (for u*'s Fz) on the knots."""
        cfg = self.config
        h_ds = cfg.com_height_double_support_m
        hd, hdd = np.zeros(t.shape), np.zeros(t.shape)
        if h_ds is None:
            return np.full(t.shape, cfg.com_height_m), hd, hdd
        h = np.full(t.shape, float(h_ds))
        i = 0
        while i < len(phases):
            if phases[i].stance_foot < 0:
                i += 1
                continue
            j = i  # the single-support phases of one step: i..j
            while j + 1 < len(phases) and phases[j + 1].stance_foot == phases[i].stance_foot \
                    and phases[j + 1].step_index == phases[i].step_index:
                j += 1
            ta, tb = phases[i].t_start_s, phases[j].t_end_s
            sel = (t >= ta) & (t < tb)
            if tb > ta and sel.any():
                # H sin^2(pi s) = H (1 - cos(2 pi s)) / 2, s = (t - ta) / T, and its time derivatives
                H, w = cfg.com_height_m - h_ds, 2.0 * np.pi / (tb - ta)
                ph = w * (t[sel] - ta)
                h[sel] += 0.5 * H * (1.0 - np.cos(ph))
                hd[sel] = 0.5 * H * w * np.sin(ph)
                hdd[sel] = 0.5 * H * w * w * np.cos(ph)
            i = j + 1
        return h, hd, hdd

    def _step_down_offset(self, phases: list[WalkingPhase], t: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """COM height offset for footsteps down (onto a foothold at least step_height_change_m
        below the stance foot) [m], its rate and acceleration on the knots t: the COM comes down by
        com_step_down_share of the drop d over the step's single support (a quintic smoothstep), so
        that the swing leg reaches the lower foothold, and the offset returns to 0 over the double
        support after it, where the support height itself ramps down by d (WalkingPlan.support_height).
        With the share 1 the COM reaches its height above the lower foothold at the touchdown."""
        cfg = self.config
        o, od, odd = np.zeros(t.shape), np.zeros(t.shape), np.zeros(t.shape)
        share = cfg.com_step_down_share
        if share <= 0.0:
            return o, od, odd

        def ramp(ta: float, tb: float, a: float, b: float) -> None:
            # o from a to b over [ta, tb), zero rate and acceleration at both ends
            sel = (t >= ta) & (t < tb)
            if tb <= ta or not sel.any():
                return
            T = tb - ta
            s = (t[sel] - ta) / T
            o[sel] = a + (b - a) * s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
            od[sel] = (b - a) * 30.0 * s * s * (1.0 - s) ** 2 / T
            odd[sel] = (b - a) * 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (T * T)

        i = 0
        while i < len(phases):
            ph = phases[i]
            if ph.stance_foot < 0:
                i += 1
                continue
            j = i  # the single-support phases of one step: i..j
            while j + 1 < len(phases) and phases[j + 1].stance_foot == ph.stance_foot \
                    and phases[j + 1].step_index == ph.step_index:
                j += 1
            f = 1 - ph.stance_foot
            d = float(ph.p_world_foot[ph.stance_foot][2] - phases[j].p_world_foot_end[f][2])
            if d >= cfg.step_height_change_m:
                D = share * d
                ramp(ph.t_start_s, phases[j].t_end_s, 0.0, -D)
                if j + 1 < len(phases) and phases[j + 1].stance_foot < 0:
                    ds = phases[j + 1]
                    ramp(ds.t_start_s, ds.t_end_s, -D, 0.0)
            i = j + 1
        return o, od, odd

    # ---------------------------------------------------------------- references
    def references(self, phases: list[WalkingPhase], N: int, from_standing: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """X* (N+1, 6), u* (N, 3), pz (N+1,) and the CoP reference points (N+1, 3) on the knots."""
        cfg = self.config
        dt = cfg.dt_s
        m = cfg.mass_kg
        t = np.arange(N + 1) * dt
        bounds = _knot_slices(phases, t)
        pts = np.empty((N + 1, 3))
        pz = np.empty(N + 1)
        cues = cfg.heel_toe_cop_reference and any(p.heel_strike or p.toe_off for p in phases)
        for i, ph in enumerate(phases):
            if bounds[i] == bounds[i + 1]:
                continue
            sel = slice(bounds[i], bounds[i + 1])
            s = ph.stance_foot
            if s >= 0:
                pts[sel, :2] = ph.p_world_foot[s][:2] + self._cop_offset(ph.quat_world_foot[s])
                if cues:
                    tau = np.clip((t[sel] - ph.t_start_s) / ph.duration, 0.0, 1.0) if ph.duration > 0 else 0.0
                    c1 = phases[i + 1].cop_foot[s] if i + 1 < len(phases) else ph.cop_foot[s]
                    cx = ph.cop_foot[s][0] + tau * (c1[0] - ph.cop_foot[s][0])
                    cy = ph.cop_foot[s][1] + tau * (c1[1] - ph.cop_foot[s][1])
                    R = quat_to_matrix(ph.quat_world_foot[s])
                    pts[sel, :2] = ph.p_world_foot[s][:2] + np.outer(cx, R[:2, 0]) + np.outer(cy, R[:2, 1])
                pz[sel] = ph.p_world_foot[s][2]
                continue
            a, b = ds_ramp_endpoints(phases, i)
            feet = ph.p_world_foot_end.copy()
            for f in (0, 1):
                if cues:  # the trailing foot's CoP at the start, the landing foot's at the end (II-E)
                    c = ph.cop_foot[f] if f == a else (phases[i + 1].cop_foot[f] if i + 1 < len(phases)
                                                       else ph.cop_foot[f])
                    R = quat_to_matrix(ph.quat_world_foot_end[f])
                    feet[f, :2] += c[0] * R[:2, 0] + c[1] * R[:2, 1]
                else:
                    feet[f, :2] += self._cop_offset(ph.quat_world_foot_end[f])
            # between the soles (standing start, final rest): the sole centres' midpoint, no offset
            mid = 0.5 * (ph.p_world_foot_end[0] + ph.p_world_foot_end[1])
            pa = mid if (a is None or (i == 0 and from_standing)) else feet[a]
            pb = mid if b is None else feet[b]
            T = ph.duration
            tau = np.clip((t[sel] - ph.t_start_s) / T, 0.0, 1.0) if T > 0 else np.ones(sel.stop - sel.start)
            pts[sel, :2] = pa[:2] + tau[:, None] * (pb[:2] - pa[:2])
            # pz: the shared rule of WalkingPlan.support_height (same endpoints, same ramp)
            za = support_height_of(phases, i, ph.t_start_s)
            zb = support_height_of(phases, i, ph.t_end_s)
            pz[sel] = za + tau * (zb - za)
        pts[:, 2] = pz
        Xref = np.zeros((N + 1, 6))
        Xref[:, :2] = pts[:, :2]
        h, hd, hdd = self._com_height(phases, t)
        o, od, odd = self._step_down_offset(phases, t)
        h, hd, hdd = h + o, hd + od, hdd + odd
        Xref[:, 2] = pz + h
        Xref[:, 5] = hd
        uref = np.empty((N, 3))
        uref[:, :2] = pts[:N, :2]
        uref[:, 2] = m * (GRAVITY_MPS2 + hdd[:N])  # the Fz of the height reference (m g if constant)
        return Xref, uref, pz, pts

    def cop_bounds(self, phases: list[WalkingPhase], N: int) -> CopBounds | None:
        """The DDP's CoP bounds (ddp.CopBounds) on the knots 0..N-1: per phase, the convex hull of the
        soles in contact (both in double support, the stance sole in single support), at their
        poses at the phase's end, cop_bound_margin_m inside. None when weights.w_cop_bound is 0."""
        cfg = self.config
        w = float(cfg.weights.w_cop_bound)
        if w <= 0.0:
            return None
        M = 8  # the hull of two rectangles has at most 8 edges
        A = np.zeros((N, M, 2))
        b = np.ones((N, M))
        sl = _knot_slices(phases, np.arange(N) * cfg.dt_s)
        for i, ph in enumerate(phases):
            if sl[i] == sl[i + 1]:
                continue
            corners = [sole_corners_world(ph.p_world_foot_end[f], quat_to_matrix(ph.quat_world_foot_end[f]),
                                          cfg.foot_length_m, cfg.foot_width_m)
                       for f in (0, 1) if ph.in_contact(f)]
            Ah, bh = halfplanes(convex_hull(np.vstack(corners)), cfg.cop_bound_margin_m)
            A[sl[i]:sl[i + 1], :len(bh)] = Ah
            b[sl[i]:sl[i + 1], :len(bh)] = bh
        return CopBounds(A, b, w)

    @staticmethod
    def _set_param(prob: Problem, prm: FootholdParameter | None, bounds: CopBounds | None) -> None:
        """Put the footstep parameter on the problem (None: take it off) with the CoP bounds: with a
        parameter only on the knots whose support e does not move (G_t = 0), so that the bounds' cost
        stays independent of e."""
        prob.param = prm
        if prm is None or bounds is None:
            prob.cop_bounds = bounds
            return
        moved = np.any(prm.G[:-1] != 0.0, axis=(1, 2))
        A, b = bounds.A.copy(), bounds.b.copy()
        A[moved] = 0.0
        b[moved] = 1.0
        prob.cop_bounds = CopBounds(A, b, bounds.w)

    # ---------------------------------------------------------------- warm start
    def warm_policy(self, prev: WalkingPlan | None, next_step: int, N: int) -> Policy | None:
        """The previous solution shifted in time (IV-A): the new plan's t = 0 is aligned with
        the start of the previous plan's double support before footstep `next_step`."""
        if (prev is None or prev.status != PLAN_OK or prev.num_knots < 2
                or abs(prev.dt - self.config.dt_s) > 1e-12):
            return None
        t_shift = None
        for ph in prev.phases:
            if ph.support == SUPPORT_DOUBLE and ph.step_index == next_step and ph.t_start_s > 0:
                t_shift = ph.t_start_s
                break
        if t_shift is None:
            return None
        k0 = int(round(t_shift / prev.dt))
        M = min(prev.num_knots - 1 - k0, N)
        if M < 1:
            return None
        return Policy(prev.com_state[k0:k0 + M + 1], prev.com_control[k0:k0 + M], prev.com_gain[k0:k0 + M])

    # ---------------------------------------------------------------- footstep adjustment (VI)
    def _adjustable(self, fplan: FootstepPlan, next_step: int, state: ComFeetState) -> bool:
        """The next footstep may move (StepAdjustSettings): on flat ground only, a level foothold
        (zero pitch and roll, at the stance sole's height) with no terrain height function."""
        if self.height_fn is not None:
            return False
        st = fplan.steps[next_step]
        stance_z = float(np.asarray(state.p_world_foot, dtype=float).reshape(2, 3)[1 - st.foot, 2])
        return (abs(st.pitch) < 1e-9 and abs(st.roll) < 1e-9
                and abs(st.p[2] - stance_z) <= self.config.step_adjust.flat_tolerance_m)

    def _moved(self, fplan: FootstepPlan, i: int, p) -> FootstepPlan:
        """`fplan` with steps[i]'s sole centre at p; with step_adjust.shift_following, the level
        footsteps after it (zero pitch and roll, at its height within flat_tolerance_m, up to the
        first that is not) moved by the same horizontal offset."""
        steps = list(fplan.steps)
        d = np.asarray(p, dtype=float) - steps[i].p
        steps[i] = dataclasses.replace(steps[i], p_world_sole=tuple(float(v) for v in p))
        cfg = self.config.step_adjust
        if cfg.shift_following:
            z = float(steps[i].p[2])
            for j in range(i + 1, len(steps)):
                st = steps[j]
                if abs(st.pitch) > 1e-9 or abs(st.roll) > 1e-9 or abs(st.p[2] - z) > cfg.flat_tolerance_m:
                    break
                steps[j] = dataclasses.replace(
                    st, p_world_sole=(float(st.p[0] + d[0]), float(st.p[1] + d[1]), float(st.p[2])))
        return dataclasses.replace(fplan, steps=tuple(steps))

    def foothold_parameter(self, fplan: FootstepPlan, next_step: int, state: ComFeetState,
                           from_standing: bool, phases: list[WalkingPhase], N: int) -> FootholdParameter:
        """The footstep steps[next_step] as the DDP parameter e (FootholdParameter): G_t, the motion
        of the CoP reference points (II-A) per unit e, and the viable box. The references are linear
        in the foothold's x, y (the stance sole, the double-support ramps between soles), so G is
        their exact difference for unit moves of the foothold along its heading and to its left."""
        cfg = self.config
        st = fplan.steps[next_step]
        pts0 = self.references(phases, N, from_standing)[3][:, :2]
        c, s_ = math.cos(st.yaw), math.sin(st.yaw)
        G = np.empty((N + 1, 2, 2))
        for j, axis in enumerate(((c, s_), (-s_, c))):
            p = st.p + np.array([axis[0], axis[1], 0.0])
            ph = self.build_phases(self._moved(fplan, next_step, p), next_step, state, from_standing)[0]
            G[:, :, j] = self.references(ph, N, from_standing)[3][:, :2] - pts0
        lo, hi = cfg.step_adjust.box(st.foot)
        return FootholdParameter(G, lo, hi, np.full(2, cfg.step_adjust.w_step))

    def swing_remaining(self, plan: WalkingPlan, state: ComFeetState) -> tuple[int, float] | None:
        """(footstep index, time to its planned touchdown [s]) when the plan is in the single support of
        the first footstep it plans (the one a tube replan may move), else None."""
        origin = getattr(plan, "_origin", None)
        t = plan.rel_time(state.utime)
        ph = plan.phase_at(t)
        if origin is None or ph is None or ph.swing_foot < 0 or ph.step_index != origin[1]:
            return None
        t_td = max(p.t_end_s for p in plan.phases if p.swing_foot >= 0 and p.step_index == ph.step_index)
        return ph.step_index, t_td - t

    def replan_in_swing(self, previous: WalkingPlan, state: ComFeetState, replan_index: int = 0
                        ) -> PlanResult | None:
        """Replan from `state` in the middle of the single support of the plan's first footstep (the
        COM has left its tube: the controller's request, walking_plan.TubeSettings): the same
        footsteps, schedule and references as the
        plan in force (rebuilt from its request, its time origin moved to now: the phase in progress
        starts in the past), the DDP from the measured COM state, warm-started from the plan's knots
        from now; with step_adjust on, the footstep in flight is the parameter (FootholdParameter,
        its box around the nominal foothold) and the swing spline's x, y are retargeted from the
        current spline sample (position, velocity, acceleration) to the adjusted foothold at the
        planned touchdown time (quintic_boundary). None if the plan is not in such a swing."""
        tic = time.perf_counter()
        origin = getattr(previous, "_origin", None)
        rem = self.swing_remaining(previous, state)
        if origin is None or rem is None or previous.status != PLAN_OK:
            return None
        fplan, ns, st0, from_standing, t_off = origin
        cfg = self.config = self.config_for(fplan)
        t_now = previous.rel_time(state.utime)
        T0 = t_off + t_now  # now on the time axis of the footsteps' first plan (st0)
        base = fplan
        e_prev = np.zeros(2)
        st_ns = fplan.steps[ns]
        if previous.adjusted_step_index == ns:
            base = self._moved(fplan, ns, previous.p_world_sole_adjusted)
            d = previous.p_world_sole_adjusted - st_ns.p
            c_, s_ = math.cos(st_ns.yaw), math.sin(st_ns.yaw)
            e_prev = np.array([c_ * d[0] + s_ * d[1], -s_ * d[0] + c_ * d[1]])

        def schedule(fp: FootstepPlan) -> list[WalkingPhase]:
            out = []
            for ph in self.build_phases(fp, ns, st0, from_standing)[0]:
                if ph.t_end_s - T0 <= 1e-9:
                    continue
                ph.t_start_s -= T0
                ph.t_end_s -= T0
                out.append(ph)
            return out

        phases = schedule(base)
        N = max(1, int(round(phases[-1].t_end_s / cfg.dt_s)))
        Xref, uref, pz, pts = self.references(phases, N, False)
        X0 = np.asarray(state.X, dtype=float)
        if not np.all(np.isfinite(X0)) or float(X0[2] - pz[0]) < 0.3:
            return None
        bounds = self.cop_bounds(phases, N)
        prob = Problem(X0, Xref, uref, pz, cfg.dt_s, cfg.mass_kg, cfg.weights.Q(), cfg.weights.R(),
                       cop_bounds=bounds)
        k = int(round(t_now / previous.dt))
        M = min(previous.num_knots - 1 - k, N)
        warm = None
        if M >= 1:
            warm = Policy(previous.com_state[k:k + M + 1], previous.com_control[k:k + M],
                          previous.com_gain[k:k + M])
        # the tube is the gate here: the whole deviation from the plan in force counts (no dead band)
        adjust = cfg.step_adjust.enabled and self._adjustable(fplan, ns, state)
        X_expected = np.asarray(previous.com_reference(t_now), dtype=float)
        if adjust:
            pts0 = pts[:, :2]
            c_, s_ = math.cos(st_ns.yaw), math.sin(st_ns.yaw)
            G = np.empty((N + 1, 2, 2))
            for j, axis in enumerate(((c_, s_), (-s_, c_))):
                moved = self._moved(base, ns, base.steps[ns].p + np.array([axis[0], axis[1], 0.0]))
                G[:, :, j] = self.references(schedule(moved), N, False)[3][:, :2] - pts0
            lo, hi = cfg.step_adjust.box(st_ns.foot)
            prm = FootholdParameter(G, lo - e_prev, hi - e_prev, np.full(2, cfg.step_adjust.w_step))
            prm.c = self._nominal_gradient(prob, prm, X_expected, warm, bounds)
            self._set_param(prob, prm, bounds)
        sol = self.ddp.solve(prob, warm)
        if not math.isfinite(sol.cost):
            return None
        adjusted = None
        if adjust:
            adjusted = self._adjusted_plan(base, ns, state, sol.e)
            if adjusted is None and np.any(sol.e):
                self._set_param(prob, None, bounds)
                sol = self.ddp.solve(prob, warm)
            elif adjusted is not None:
                phases = schedule(adjusted)
        # the swing in flight goes on from the plan in force's spline sample (the same quintic when
        # the foothold did not move)
        self._retarget_swing(phases, ns, previous.swing_reference(t_now))
        plan = self._walking_plan(fplan, state, replan_index, sol, prob, Xref, phases,
                                  previous.num_steps_remaining)
        if adjust or previous.adjusted_step_index == ns:
            plan.adjusted_step_index = ns
            plan.p_world_sole_nominal = st_ns.p.copy()
            plan.p_world_sole_adjusted = (adjusted or base).steps[ns].p.copy()
            plan._footsteps = self._walked_footsteps(adjusted or base)
        plan._origin = (fplan, ns, st0, from_standing, T0)
        plan._in_swing = True
        plan.solve_ms = (time.perf_counter() - tic) * 1e3
        return PlanResult(plan, sol, prob, pts)

    def _walked_footsteps(self, moved: FootstepPlan | None) -> FootstepPlan | None:
        """The footsteps a plan walks when they differ from its request's: the moved footstep plan,
        which the walk session adopts (WalkSession.accept) when the footsteps after the moved one
        moved with it (step_adjust.shift_following); None otherwise (the request's footsteps)."""
        return moved if moved is not None and self.config.step_adjust.shift_following else None

    @staticmethod
    def _retarget_swing(phases: list[WalkingPhase], step: int, sample) -> None:
        """The swing phases of footstep `step`, the first starting in the past (t_start_s < 0 <= now):
        their x, y quintics replaced from now by one quintic_boundary from the spline sample at now
        (p, v, a of the plan in force) to the phases' landing point at rest at the touchdown time;
        the height quintics stay (flat ground: the clearance does not change)."""
        sw = [p for p in phases if p.swing_foot >= 0 and p.step_index == step]
        if not sw or sample is None:
            return
        f = sw[0].swing_foot
        t_td = sw[-1].t_end_s
        target = sw[-1].p_world_foot_end[f]
        for ax in range(2):
            c = quintic_boundary(float(sample.p[ax]), float(sample.v[ax]), float(sample.a[ax]),
                                 float(target[ax]), t_td)
            for ph in sw:
                ph.swing_coeffs[ax] = quintic_shift(c, ph.t_start_s)
                ph.p_world_foot[f][ax] = quintic_eval(c, max(ph.t_start_s, 0.0))[0]
                ph.p_world_foot_end[f][ax] = quintic_eval(c, ph.t_end_s)[0]

    def _expected_state(self, previous: WalkingPlan | None, state: ComFeetState) -> np.ndarray | None:
        """The COM state the footstep adjustment answers to: the one the plan in force expected at
        this state's time (its knots), moved toward the measured one by the dead band -- the
        deviation d = X - X_expected counts only beyond deadband_m of its capture-point error
        |d_xy + d_vxy / omega| (omega = sqrt(g / com_height_m)), d scaled by 1 - deadband / |.|.
        None (no adjustment: the nominal foothold, the plain DDP) inside the dead band, without a
        plan in force (a walk's first plan) or past its horizon."""
        if previous is None or previous.status != PLAN_OK or previous.num_knots < 2:
            return None
        t = previous.rel_time(state.utime)
        if not 0.0 <= t <= (previous.num_knots - 1) * previous.dt:
            return None
        X = np.asarray(state.X, dtype=float)
        d = X - np.asarray(previous.com_reference(t), dtype=float)
        omega = math.sqrt(GRAVITY_MPS2 / self.config.com_height_m)
        n = float(np.hypot(d[0] + d[3] / omega, d[1] + d[4] / omega))
        band = self.config.step_adjust.deadband_m
        if n <= band:
            return None
        return X - (1.0 - band / n) * d

    def _nominal_gradient(self, prob: Problem, prm: FootholdParameter, X_expected: np.ndarray,
                          warm: Policy | None, bounds: CopBounds | None = None) -> np.ndarray:
        """c of FootholdParameter: the gradient in e, at the nominal foothold (e = 0), of the optimal
        cost from the expected COM state (the trajectory optimised with the nominal footholds from
        there, then one backward pass of the augmented state). With it the nominal foothold is the
        optimum when the COM is where the walk expected it."""
        expected = dataclasses.replace(prob, X0=np.asarray(X_expected, dtype=float), param=None)
        self._set_param(expected, None, bounds)
        sol = self.ddp.solve(expected, warm)
        if not math.isfinite(sol.cost):
            return np.zeros(2)
        self._set_param(expected, dataclasses.replace(prm, c=np.zeros(2)), bounds)
        backward = backward_param_compiled if self.ddp.compiled else backward_param
        bw = backward(expected, sol.X, sol.u, np.zeros(2), sol.P, 0.0, self.config.solver.second_order)
        return np.zeros(2) if bw is None else np.asarray(bw[4], dtype=float)

    def _adjusted_plan(self, fplan: FootstepPlan, next_step: int, state: ComFeetState, e
                       ) -> FootstepPlan | None:
        """The footstep plan with steps[next_step] moved by the optimised e (heading frame), or None
        when e is zero or the moved footstep fails the footstep checks (the nominal one is kept)."""
        if e is None or not np.any(e):
            return None
        st = fplan.steps[next_step]
        c, s_ = math.cos(st.yaw), math.sin(st.yaw)
        p = st.p + np.array([c * e[0] - s_ * e[1], s_ * e[0] + c * e[1], 0.0])
        moved = self._moved(fplan, next_step, p)
        quats = np.asarray(state.quat_world_foot, dtype=float).reshape(2, 4)
        try:
            validate_footsteps(moved, next_step, np.asarray(state.p_world_foot, dtype=float), self.config,
                               [yaw_of_quat(q) for q in quats])
        except FootstepError:
            return None
        return moved

    # ---------------------------------------------------------------- plan
    def _walking_plan(self, fplan: FootstepPlan, state: ComFeetState, replan_index: int, sol, prob, Xref,
                      phases: list[WalkingPhase], n_remaining: int) -> WalkingPlan:
        """The WALKING_PLAN of a DDP solution from `state`: X*, u*, K of every knot, the last knot
        carrying the terminal LQR policy (II-B), held after the horizon."""
        cfg = self.config
        u_last = prob.u_terminal - sol.K_lqr @ (sol.X[-1] - Xref[-1])
        return WalkingPlan(
            utime=state.utime, plan_id=fplan.plan_id, replan_index=replan_index, status=PLAN_OK,
            status_reason="" if sol.converged else f"not converged in {sol.iterations} it. ({sol.status})",
            iterations=sol.iterations, cost=sol.cost, t0_utime=state.utime, dt=cfg.dt_s, mass_kg=cfg.mass_kg,
            com_state=sol.X, com_control=np.vstack([sol.u, u_last]),
            com_gain=np.concatenate([sol.K, sol.K_lqr[None]], axis=0), phases=phases,
            num_steps_remaining=n_remaining,
        )

    def recovery_footsteps(self, state: ComFeetState, plan_id: int) -> FootstepPlan:
        """The recovery step of a standing robot pushed beyond its feet (RecoveryStepSettings): the
        stepping foot lands where the capture point xi will be at its touchdown, xi(T) = p + (xi0 - p)
        exp(omega T) over the single support, p the CoP on the stance sole as near xi0 as the sole
        allows (cop_reach of its half length and width, in the feet's heading frame), beyond_m
        further on, within reach; the other foot then comes beside it, square to the feet's heading.
        Flat ground only (FootstepError otherwise, or for a state that is not finite)."""
        cfg = self.config.recovery_step
        X = np.asarray(state.X, dtype=float)
        feet = np.asarray(state.p_world_foot, dtype=float).reshape(2, 3)
        quats = np.asarray(state.quat_world_foot, dtype=float).reshape(2, 4)
        if self.height_fn is not None:
            raise FootstepError("recovery steps are planned on flat ground only")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(feet)) and np.all(np.isfinite(quats))):
            raise FootstepError("the state is not finite")
        z = float(np.mean(feet[:, 2]))
        yaw = mean_yaw(yaw_of_quat(quats[0]), yaw_of_quat(quats[1]))
        c, s_ = math.cos(yaw), math.sin(yaw)
        omega = math.sqrt(GRAVITY_MPS2 / max(float(X[2]) - z, 0.3))
        xi0 = X[:2] + X[3:5] / omega
        grow = math.exp(omega * (cfg.step_period_s - cfg.double_support_s))
        mid = 0.5 * (feet[0, :2] + feet[1, :2])
        lateral = -s_ * (xi0[0] - mid[0]) + c * (xi0[1] - mid[1])
        half = 0.5 * abs(-s_ * (feet[0, 0] - feet[1, 0]) + c * (feet[0, 1] - feet[1, 1]))
        candidates = [0 if lateral > 0 else 1] if abs(lateral) > half else [0, 1]
        best = None
        hl = cfg.cop_reach * 0.5 * self.config.foot_length_m
        hw = cfg.cop_reach * 0.5 * self.config.foot_width_m
        for foot in candidates:
            ps = feet[1 - foot, :2]
            f0 = min(hl, max(-hl, c * (xi0[0] - ps[0]) + s_ * (xi0[1] - ps[1])))
            l0 = min(hw, max(-hw, -s_ * (xi0[0] - ps[0]) + c * (xi0[1] - ps[1])))
            p = ps + np.array([c * f0 - s_ * l0, s_ * f0 + c * l0])  # the CoP on the stance sole
            xi = p + (xi0 - p) * grow
            d = xi - p
            n = math.hypot(d[0], d[1])
            if n > 1e-9:
                xi = xi + cfg.beyond_m * d / n
            fwd = c * (xi[0] - ps[0]) + s_ * (xi[1] - ps[1])
            left = -s_ * (xi[0] - ps[0]) + c * (xi[1] - ps[1])
            fwd = min(cfg.max_forward_m, max(-cfg.max_backward_m, fwd))
            side = 1.0 if foot == 0 else -1.0
            left = side * min(cfg.step_width_m + cfg.max_outward_m, max(0.75 * cfg.step_width_m, side * left))
            length = math.hypot(fwd, left - side * cfg.step_width_m)
            if best is None or length < best[0]:
                best = (length, foot, ps[0] + c * fwd - s_ * left, ps[1] + s_ * fwd + c * left)
        _, foot, x, y = best
        side = 1.0 if foot == 0 else -1.0
        bx, by = x + s_ * side * cfg.step_width_m, y - c * side * cfg.step_width_m  # the other foot beside
        steps = (Footstep(foot, (float(x), float(y), z), yaw),
                 Footstep(1 - foot, (float(bx), float(by), z), yaw))
        return FootstepPlan(steps, cfg.step_period_s, cfg.double_support_s, plan_id=plan_id,
                            utime=state.utime)

    def refuse(self, fplan: FootstepPlan | None, state_utime: int, reason: str,
               status: int = PLAN_INVALID_FOOTSTEPS, replan_index: int = 0) -> WalkingPlan:
        """A plan with status != 0 and the reason (the controller keeps its previous plan)."""
        return WalkingPlan(utime=state_utime, plan_id=fplan.plan_id if fplan else -1,
                           replan_index=replan_index,
                           status=status, status_reason=reason, t0_utime=state_utime, dt=self.config.dt_s,
                           mass_kg=self.config.mass_kg)

    def plan(self, fplan: FootstepPlan, next_step: int, state: ComFeetState, from_standing: bool = True,
             previous: WalkingPlan | None = None, replan_index: int = 0) -> PlanResult:
        """Plan steps[next_step : next_step + horizon_steps] from `state` (Section II, IV-A).

        from_standing: the first plan of a walk (a long weight-shift double support); else the plan
        starts at a touchdown with the short double support. `previous`: the last good plan, for the
        warm start. Invalid footsteps give a plan with status 1 and the reason (never an exception)."""
        tic = time.perf_counter()
        fplan = self.prepare(fplan)
        cfg = self.config = self.config_for(fplan)
        X0 = np.asarray(state.X, dtype=float)
        try:
            if not np.all(np.isfinite(X0)) or X0.shape != (6,):
                raise FootstepError(f"COM state {X0} is not a finite 6-vector")
            quats = np.asarray(state.quat_world_foot, dtype=float).reshape(2, 4)
            feet_yaw = [yaw_of_quat(q) for q in quats] if np.all(np.isfinite(quats)) else None
            validate_footsteps(fplan, next_step, np.asarray(state.p_world_foot, dtype=float), cfg, feet_yaw)
            if not np.all(np.isfinite(state.quat_world_foot)):
                raise FootstepError("current foot orientations are not finite")
        except FootstepError as e:
            res = PlanResult(self.refuse(fplan, state.utime, str(e), replan_index=replan_index))
            res.plan.solve_ms = (time.perf_counter() - tic) * 1e3
            return res
        phases, n_window = self.build_phases(fplan, next_step, state, from_standing)
        horizon = phases[-1].t_end_s
        N = max(1, int(round(horizon / cfg.dt_s)))
        Xref, uref, pz, pts = self.references(phases, N, from_standing)
        above = float(X0[2] - pz[0])
        if above < 0.3:
            return PlanResult(self.refuse(fplan, state.utime, f"COM only {above:.3f} m above the support",
                                          replan_index=replan_index))
        bounds = self.cop_bounds(phases, N)
        prob = Problem(X0, Xref, uref, pz, cfg.dt_s, cfg.mass_kg, cfg.weights.Q(), cfg.weights.R(),
                       cop_bounds=bounds)
        adjust = n_window > 0 and cfg.step_adjust.enabled and self._adjustable(fplan, next_step, state)
        t_ref = time.perf_counter()
        warm = self.warm_policy(previous, next_step, N) if not from_standing else None
        X_expected = self._expected_state(previous, state) if adjust else None
        adjust = adjust and X_expected is not None
        if adjust:
            prm = self.foothold_parameter(fplan, next_step, state, from_standing, phases, N)
            self._set_param(prob, None, bounds)
            prm.c = self._nominal_gradient(prob, prm, X_expected, warm, bounds)
            self._set_param(prob, prm, bounds)
        sol = self.ddp.solve(prob, warm)
        t_ddp = time.perf_counter()
        adjusted = None
        if adjust and math.isfinite(sol.cost):
            adjusted = self._adjusted_plan(fplan, next_step, state, sol.e)
            if adjusted is None and np.any(sol.e):  # moved beyond the footstep checks: keep the nominal
                self._set_param(prob, None, bounds)
                sol = self.ddp.solve(prob, warm)
            elif adjusted is not None:
                phases = self.build_phases(adjusted, next_step, state, from_standing)[0]
                _, _, _, pts = self.references(phases, N, from_standing)
        n_remaining = max(0, len(fplan.steps) - next_step - 1)
        if not math.isfinite(sol.cost):
            res = PlanResult(self.refuse(fplan, state.utime, f"DDP failed: {sol.status}",
                                         PLAN_SOLVER_FAILURE, replan_index), sol, prob)
            return res
        plan = self._walking_plan(fplan, state, replan_index, sol, prob, Xref, phases, n_remaining)
        if adjust:
            plan.adjusted_step_index = next_step
            plan.p_world_sole_nominal = fplan.steps[next_step].p.copy()
            plan.p_world_sole_adjusted = (adjusted or fplan).steps[next_step].p.copy()
        plan._footsteps = self._walked_footsteps(adjusted)
        plan._origin = (fplan, next_step, state, from_standing, 0.0)  # for replan_in_swing
        toc = time.perf_counter()
        plan.solve_ms = (toc - tic) * 1e3
        return PlanResult(plan, sol, prob, pts, {"schedule_ms": (t_ref - tic) * 1e3,
                                                  "ddp_ms": (t_ddp - t_ref) * 1e3, "total_ms": plan.solve_ms})
