"""The gait rules: the walking gait a footstep plan needs, derived from its footsteps (issue 16).

The paper's controller takes "a desired sequence of foot steps" from a planner or an operator and
walks it with "very simple rules" for heel-strike and toe-off (II-E). These are ours, in one
place: the planner reads the footholds of each footstep plan it is given, classifies the walk,
and plans it with the schedule and the planner settings below. Nobody else picks them: a scenario,
the gait sweep and an operator's FOOTSTEP_PLAN all send footsteps only.

What the footholds say (consecutive footholds i-1 -> i, i.e. from the stance foot's foothold to
the landing one, and each foothold's own pitch and roll):

* **long strides**: a footstep lands at least `long_stride.min_advance_m` ahead of the previous one
  along its heading. Low hips in the double supports with a higher mid-stance (the COM height arc),
  heel strike and toe push-off (II-E), a late swing descent, a longer DDP horizon, a shorter double
  support and a longer final one.
* **stairs**: a height change of at least `stairs.min_rise_m` between two level footholds. An early
  swing apex a little above the higher tread, and a longer double support that moves the weight
  onto the upper tread before the trailing foot lifts off.
* **ramp**: consecutive footholds on one incline of at least `ramp.min_pitch_rad` (the same pitch
  within `ramp.same_plane_rad`) over at least `ramp.min_run_m`: the swing follows the chord between
  them and the COM walks lower, so the swing leg reaches the lower foothold going down.
* **uneven**: any other foothold tilted or raised by more than `uneven.min_tilt_rad` /
  `uneven.min_height_m` relative to its predecessor: a higher swing clearance.

A plan can be several of these at once (a long stride onto a ramp); the settings are applied in
that order, so a later class's setting of the same field wins. Level, short footsteps get the
planner's own settings. The heel strike and the double support of the message are requests: a
FOOTSTEP_PLAN with heel_toe set always gets it, and one with a positive double_support_s keeps
its own; heel_toe false and double_support_s 0 leave both to these rules.

Where each value comes from (the rounds that measured them): docs/GAIT.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class LongStride:
    """Footsteps of at least min_advance_m: the settings the 0.8 m steps of paper V-A walk with."""

    min_advance_m: float = 0.5
    double_support_s: float = 0.10
    com_height_m: float = 0.82  # the COM height arc's peak, at mid-stance [m]
    # The arc's low point, in the double supports [m]: None, by the plan's longest stride from
    # double_support_heights (`double_support_height`); a number, that height whatever the stride.
    com_height_double_support_m: float | None = None
    # (stride [m], COM height in the double supports [m]), linear in between, held beyond the ends:
    # longer strides need lower hips for the legs to reach both feet (docs/GAIT.md)
    double_support_heights: tuple[tuple[float, float], ...] = ((0.5, 0.78), (0.7, 0.74), (0.8, 0.70))
    horizon_steps: int = 5  # with 3 the window's end (coming to rest) slowed the third step
    swing_apex_fraction: float = 0.5
    swing_descent_fraction: float = 0.8  # the foot stays high while the hips catch up
    swing_clearance_m: float = 0.15
    heel_strike_pitch_rad: float = 0.2
    final_double_support_s: float = 1.5  # stopping from ~1 m/s in 1.0 s ran the COM past the feet

    def double_support_height(self, stride_m: float) -> float:
        """The COM height in the double supports of a plan whose longest stride is stride_m [m]:
        double_support_heights interpolated (0.78 m at 0.5 m, 0.74 m at 0.7 m, 0.70 m at 0.8 m), or
        the fixed com_height_double_support_m."""
        if self.com_height_double_support_m is not None:
            return self.com_height_double_support_m
        strides, heights = zip(*self.double_support_heights, strict=True)
        return float(np.interp(stride_m, strides, heights))  # held beyond the ends

    def planner(self, stride_m: float) -> dict:
        return {"com_height_m": self.com_height_m,
                "com_height_double_support_m": self.double_support_height(stride_m),
                "horizon_steps": self.horizon_steps, "swing_apex_fraction": self.swing_apex_fraction,
                "swing_descent_fraction": self.swing_descent_fraction,
                "swing_clearance_m": self.swing_clearance_m,
                "heel_strike_pitch_rad": self.heel_strike_pitch_rad, "heel_toe_cop_reference": True,
                "final_double_support_s": self.final_double_support_s}  # fmt: skip


@dataclass(frozen=True)
class Stairs:
    """A rise of at least min_rise_m between two level footholds (treads)."""

    min_rise_m: float = 0.08
    level_rad: float = 0.02  # a foothold this little tilted is a tread
    double_support_s: float = 0.25
    swing_clearance_m: float = 0.07  # above the higher tread: a higher apex folds the swing knee to its limit
    swing_apex_fraction: float = 0.35  # up early, so the trailing toe does not drag over the nosing
    swing_descent_fraction: float = 0.6
    # a footstep down holds the apex longer: at 0.6 the heel came down on the edge of the upper tread
    step_down_descent_fraction: float = 0.8
    # a footstep down lowers the COM during its single support: with the COM kept above the upper
    # tread the swing leg cannot reach 0.2 m down
    step_down_com_share: float = 1.0
    # a footstep up lifts the foot straight up over the first 12 % of its swing: a toe 2 cm from the
    # riser (0.3 m treads) caught the nosing when the foot moved forward while it rose
    step_up_lift_fraction: float = 0.12

    def planner(self) -> dict:
        return {"swing_clearance_m": self.swing_clearance_m, "swing_apex_fraction": self.swing_apex_fraction,
                "swing_descent_fraction": self.swing_descent_fraction,
                "swing_step_down_descent_fraction": self.step_down_descent_fraction,
                "com_step_down_share": self.step_down_com_share,
                "swing_step_up_lift_fraction": self.step_up_lift_fraction}


@dataclass(frozen=True)
class Ramp:
    """Two consecutive footholds on one incline."""

    min_pitch_rad: float = 0.05
    same_plane_rad: float = 0.01
    # the run of footholds on the incline spans at least this along the heading [m]: longer than a
    # rough field's 0.5 m block, on which two footholds can share one tilt
    min_run_m: float = 0.6
    com_height_m: float = 0.72

    def planner(self) -> dict:
        return {"swing_height_profile": "chord", "com_height_m": self.com_height_m}


@dataclass(frozen=True)
class Uneven:
    """Footholds tilted or raised relative to each other, short of a ramp or a stair."""

    min_tilt_rad: float = 0.01
    min_height_m: float = 0.01
    swing_clearance_m: float = 0.15  # the heel clears a higher block behind a lower target

    def planner(self) -> dict:
        return {"swing_clearance_m": self.swing_clearance_m}


@dataclass(frozen=True)
class GaitRules:
    """The rules of this module (PlannerConfig.gait). enabled=False: every plan walks with the
    planner's own settings and the message's timing, as the paper's planner does."""

    enabled: bool = True
    double_support_s: float = 0.15  # level, short footsteps, when the message leaves it to the rules
    long_stride: LongStride = field(default_factory=LongStride)
    stairs: Stairs = field(default_factory=Stairs)
    ramp: Ramp = field(default_factory=Ramp)
    uneven: Uneven = field(default_factory=Uneven)


@dataclass(frozen=True)
class Gait:
    """What the rules chose for one footstep plan: the classes (in the order applied), why, and the
    planner settings that go with them."""

    classes: tuple[str, ...] = ()
    reasons: tuple[str, ...] = ()
    heel_toe: bool = False
    double_support_s: float = 0.15
    planner: tuple[tuple[str, object], ...] = ()  # PlannerConfig overrides, (field, value)

    @property
    def name(self) -> str:
        return "+".join(self.classes) or "level"

    def describe(self) -> str:
        return f"{self.name} ({'; '.join(self.reasons)})" if self.reasons else self.name


def _heading_advance(a, b) -> float:
    """Advance of foothold b ahead of foothold a along b's heading [m]."""
    d = b.p - a.p
    return float(math.cos(b.yaw) * d[0] + math.sin(b.yaw) * d[1])


def _ramp_runs(steps, rp: Ramp) -> list[tuple[float, float]]:
    """(incline [rad], extent [m]) of each run of consecutive footholds that share one pitch of at
    least rp.min_pitch_rad and span at least rp.min_run_m along the heading: one plane, longer than a
    rough field's block, on which two feet can stand with one pitch."""
    out, i = [], 0
    while i < len(steps):
        p0 = steps[i].pitch
        j = i
        while (j + 1 < len(steps) and abs(p0) >= rp.min_pitch_rad
               and abs(steps[j + 1].pitch - p0) <= rp.same_plane_rad):
            j += 1
        extent = abs(_heading_advance(steps[i], steps[j])) if j > i else 0.0
        if extent >= rp.min_run_m:
            out.append((abs(p0), extent))
        i = j + 1
    return out


def classify(steps, rules: GaitRules) -> Gait:
    """The gait of the footsteps `steps` (planner Footsteps, in walking order) by the rules above.
    Only the footholds' own geometry counts (the first footstep is compared with none)."""
    classes, reasons, planner = [], [], {}
    adv = [_heading_advance(a, b) for a, b in zip(steps, steps[1:], strict=False)]
    rise = [float(b.p[2] - a.p[2]) for a, b in zip(steps, steps[1:], strict=False)]
    tilt = [math.hypot(s.pitch, s.roll) for s in steps]
    ls, st, rp, un = rules.long_stride, rules.stairs, rules.ramp, rules.uneven
    if adv and max(adv) >= ls.min_advance_m:
        classes.append("long_stride")
        reasons.append(f"a footstep {max(adv):.2f} m ahead of the previous one (>= {ls.min_advance_m} m)")
        planner.update(ls.planner(max(adv)))
    stair = [abs(r) for i, r in enumerate(rise) if tilt[i] <= st.level_rad and tilt[i + 1] <= st.level_rad]
    if stair and max(stair) >= st.min_rise_m:
        classes.append("stairs")
        reasons.append(f"a {max(stair):.2f} m rise between level footholds (>= {st.min_rise_m} m)")
        planner.update(st.planner())
    ramp = _ramp_runs(steps, rp)
    if ramp:
        classes.append("ramp")
        reasons.append(f"footholds over {max(ramp)[1]:.2f} m of a {max(ramp)[0]:.2f} rad incline"
                       f" (>= {rp.min_pitch_rad} rad over >= {rp.min_run_m} m)")
        planner.update(rp.planner())
    if not set(classes) & {"stairs", "ramp"}:
        bumps = [abs(r) for r in rise]
        if (tilt and max(tilt) > un.min_tilt_rad) or (bumps and max(bumps) > un.min_height_m):
            classes.append("uneven")
            reasons.append(f"footholds tilted up to {max(tilt):.3f} rad, height changes up to"
                           f" {max(bumps, default=0.0):.3f} m")
            planner.update(un.planner())
    if "long_stride" in classes:
        ds = ls.double_support_s
    elif "stairs" in classes:
        ds = st.double_support_s
    else:
        ds = rules.double_support_s
    return Gait(tuple(classes), tuple(reasons), "long_stride" in classes, ds, tuple(planner.items()))


def apply(fplan, rules: GaitRules):
    """`fplan` (planner FootstepPlan) with its gait: the heel strike and the double support the
    rules give where the message left them to the rules (heel_toe false, double_support_s <= 0),
    and `gait` set (Planner.config_for reads its planner settings). Disabled rules: the message's
    timing, a double support of 0 replaced by the rules' level one, no planner settings."""
    if fplan.gait is not None:
        return fplan
    if not rules.enabled:
        gait = Gait(("off",), (), bool(fplan.heel_toe), rules.double_support_s, ())
    else:
        gait = classify(fplan.steps, rules)
    ds = fplan.double_support_s if fplan.double_support_s > 0 else gait.double_support_s
    return dataclasses.replace(fplan, heel_toe=bool(fplan.heel_toe or gait.heel_toe), double_support_s=ds,
                               gait=gait)

