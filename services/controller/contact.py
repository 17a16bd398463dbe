"""Contact switching: the plan's schedule confirmed by measured foot force, with force ramps.

Rules (paper IV-D, II-E, and the brief's early/late touchdown):
  * touchdown: a foot not in contact becomes a QP contact when its measured Fz exceeds
    `touchdown_fz` and either the schedule says it supports, or (early touchdown) its swing is past
    `early_touchdown_fraction`. A scheduled contact that is not measured is late: the foot keeps
    reaching down (handled by the core) and is forced into contact after `late_touchdown_timeout_s`.
  * lift-off: a foot in contact leaves the QP when the schedule says it swings (and it has not
    touched down early in the same swing), but never while the other foot is not in contact: a late
    touchdown would otherwise leave the robot with no support when the next swing starts; nor in the
    tick the other foot touches down (the lift-off is the old plan's; the touchdown's replan decides).
  * ramps: a new contact's Fz upper bound rises from fz_min to the robot's weight over `ramp_s` (then
    to its full value); before a scheduled lift-off it falls from the foot's QP force at the start of
    the ramp to fz_min over `liftoff_ramp_s`. No step change of the feasible wrench set, so
    no torque spike; the wFd / wTaud penalties smooth the rest.
  * landing foot (IV-D): while lightly loaded it keeps tracking the landing orientation; once Fz
    exceeds `landing_release_fz` orientation tracking is released (zero angular acceleration, or free
    pitch while a heel strike settles).
  * heel strike / toe off (II-E): the foot reference point and desired CoP move from the heel to the
    middle after a heel strike, and to the toe during a toe push-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.common.constants import GRAVITY_MPS2
from services.controller.config import ContactConfig
from services.controller.references import TickReference

HOLD, TRACK, FREE_PITCH, TOE = "hold", "track", "free_pitch", "toe"
# The part of the sole in contact: all of it, or the toe / heel strip the foot pitches on (II-E).
SOLE, TOE_STRIP, HEEL_STRIP = 0, 1, 2


@dataclass
class FootDecision:
    in_contact: bool = False
    fz_max: float = 0.0  # [N]
    angular: str = HOLD  # stance-task angular rows: hold | track | free_pitch | toe
    ref_x: float = 0.0  # reference point on the sole x axis [m]
    cop: np.ndarray | None = None  # desired CoP in the sole frame [m]
    track_blend: float = 1.0  # TRACK: share of the landing-orientation PD in the angular target [0, 1]
    late: bool = False  # scheduled contact not yet measured: reach down
    liftoff_held: bool = False  # scheduled lift-off refused: the other foot is not in contact
    touchdown: bool = False  # touchdown detected at this tick
    cop_x_min: float = -np.inf  # lower bound of the CoP x in the sole frame [m] (set by ContactManager)
    cop_x_max: float = np.inf  # upper bound of the CoP x in the sole frame [m] (heel-strike support)
    cop_y_abs_max: float = np.inf  # bound on |CoP y| in the sole frame [m] (toe push-off support)
    support: int = SOLE  # the part of the sole that touches: SOLE, TOE_STRIP or HEEL_STRIP


class ContactManager:
    def __init__(self, cfg: ContactConfig, mass: float, sole_length: float):
        self.cfg = cfg
        self.fz_full = cfg.fz_max_factor * mass * GRAVITY_MPS2
        self.weight = mass * GRAVITY_MPS2
        self.fz_ramp_start = np.full(2, np.nan)  # QP Fz when the lift-off ramp started [N]
        self.x_toe = 0.5 * sole_length - cfg.cop_margin_m
        self.x_heel = -0.5 * sole_length + cfg.cop_margin_m
        # support polygon's back edge: the sole's, or the toe strip during a toe push-off (II-E 2)
        toe_strip = cfg.toe_support_length_m
        self.x_min_toe = self.x_toe - toe_strip if toe_strip > 0 else self.x_heel
        # heel strike: the support polygon's front edge while the landing foot rolls on its heel
        heel_strip = cfg.heel_support_length_m
        self.x_max_heel = self.x_heel + heel_strip if heel_strip > 0 else self.x_toe
        self.in_contact = np.zeros(2, dtype=bool)
        self.t_touchdown = np.full(2, -np.inf)
        self.t_loaded = np.full(2, np.inf)
        self.t_late = np.full(2, np.inf)
        self.heel = np.zeros(2, dtype=bool)
        self.touchdown_count = 0
        self.initialised = False

    def _start(self, ref: TickReference, force_z: np.ndarray) -> None:
        """First tick: contacts from the schedule, or from force if the schedule is silent."""
        for i in range(2):
            self.in_contact[i] = bool(ref.support[i]) or force_z[i] > self.cfg.touchdown_fz
        self.initialised = True

    def update(self, t: float, ref: TickReference, force_z: np.ndarray,
               fz_qp_prev: np.ndarray | None = None) -> list[FootDecision]:
        """Decide the contacts of this tick. force_z: measured normal force per foot [N];
        fz_qp_prev: each foot's Fz in the last QP solution [N] (start of a lift-off ramp)."""
        self._fz_prev = np.zeros(2) if fz_qp_prev is None else fz_qp_prev
        cfg = self.cfg
        if not self.initialised:
            self._start(ref, force_z)
        out = []
        touched = [False, False]  # touched down at this tick
        for i in range(2):
            d = FootDecision()
            measured = force_z[i] > cfg.touchdown_fz
            early_ok = ref.swing_progress[i] >= cfg.early_touchdown_fraction
            if not self.in_contact[i]:
                if ref.support[i]:
                    if not math.isfinite(self.t_late[i]):
                        self.t_late[i] = t
                    timed_out = t - self.t_late[i] >= cfg.late_touchdown_timeout_s
                    if measured or timed_out:
                        self._touchdown(i, t, ref)
                        d.touchdown = touched[i] = True
                    else:
                        d.late = True
                elif early_ok and measured:
                    self._touchdown(i, t, ref)
                    d.touchdown = touched[i] = True
            elif not ref.support[i] and not early_ok:
                # not in the tick the other foot lands: after a late touchdown the schedule that lifts
                # this foot is the old plan's, and the touchdown's replan starts with a double support
                if self.in_contact[1 - i] and not touched[1 - i]:
                    self.in_contact[i] = False  # scheduled lift-off
                    self.t_loaded[i] = np.inf
                    self.fz_ramp_start[i] = np.nan
                else:
                    d.liftoff_held = True  # the other foot has not landed: never lift the only support
            if self.in_contact[i]:
                self.t_late[i] = np.inf
                self._stance(i, t, ref, force_z[i], d)
            out.append(d)
        return out

    def _touchdown(self, i: int, t: float, ref: TickReference) -> None:
        self.in_contact[i] = True
        self.t_touchdown[i] = t
        self.t_loaded[i] = np.inf
        self.t_late[i] = np.inf
        self.heel[i] = bool(ref.heel_strike[i])
        self.touchdown_count += 1

    def _stance(self, i: int, t: float, ref: TickReference, fz: float, d: FootDecision) -> None:
        cfg = self.cfg
        d.in_contact = True
        fz_max = self.fz_full
        if cfg.ramp_s > 0 and t - self.t_touchdown[i] < cfg.ramp_s:
            fz_max = cfg.fz_min + (self.weight - cfg.fz_min) * (t - self.t_touchdown[i]) / cfg.ramp_s
        # The lift-off ramp unloads a foot only if the other foot carries the robot.
        if (math.isfinite(ref.liftoff_in_s[i]) and ref.liftoff_in_s[i] <= cfg.liftoff_ramp_s
                and self.in_contact[1 - i]):
            if math.isnan(self.fz_ramp_start[i]):
                self.fz_ramp_start[i] = max(float(self._fz_prev[i]), cfg.fz_min)
            s = min(max(float(ref.liftoff_in_s[i]) / max(cfg.liftoff_ramp_s, 1e-9), 0.0), 1.0)
            fz_max = min(fz_max, cfg.fz_min + (self.fz_ramp_start[i] - cfg.fz_min) * s)
        else:
            self.fz_ramp_start[i] = np.nan
        d.fz_max = fz_max
        cop = np.array(ref.cop[i], dtype=float)
        since = t - self.t_touchdown[i]
        if fz > cfg.landing_release_fz and not math.isfinite(self.t_loaded[i]):
            self.t_loaded[i] = t
        landing = math.isfinite(self.t_touchdown[i]) and since < cfg.foot_settle_s + cfg.ramp_s
        d.cop_x_min = self.x_heel
        d.support = SOLE
        if ref.toe_off[i]:
            d.angular = FREE_PITCH if cfg.toe_off_free_pitch else TOE
            d.ref_x = self.x_toe
            d.cop_x_min = self.x_min_toe
            d.support = TOE_STRIP if cfg.toe_support_length_m > 0 else SOLE
            if cfg.toe_support_half_width_m > 0:
                d.cop_y_abs_max = cfg.toe_support_half_width_m
            cop[0] = self.x_toe
        elif self.heel[i] and since < cfg.heel_to_mid_s and cfg.heel_support_length_m > 0:
            # Heel-strike support (II-E 1): the foot touches with its heel edge only and rolls flat
            # about it, so the QP holds the heel point (pitch free) and keeps the CoP on the heel strip.
            cop[0] = self.x_heel
            d.ref_x = self.x_heel
            d.cop_x_max = self.x_max_heel
            d.support = HEEL_STRIP
            d.angular = FREE_PITCH
        elif self.heel[i] and since < cfg.heel_to_mid_s:
            s = since / cfg.heel_to_mid_s
            x = self.x_heel + s * (cop[0] - self.x_heel)
            cop[0] = x
            d.ref_x = x
            d.angular = FREE_PITCH if math.isfinite(self.t_loaded[i]) else TRACK
        elif landing and not math.isfinite(self.t_loaded[i]):
            d.angular = TRACK  # lightly loaded landing foot keeps its orientation tracking (IV-D)
        elif landing and cfg.ramp_s > 0 and t - self.t_loaded[i] < cfg.ramp_s:
            # Released once loaded, but blended out over ramp_s so the angular target does not jump.
            d.angular = TRACK
            d.track_blend = 1.0 - (t - self.t_loaded[i]) / cfg.ramp_s
        else:
            d.angular = HOLD
        d.cop = cop
