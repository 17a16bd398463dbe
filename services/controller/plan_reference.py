"""A WalkingPlan (services.common.walking_plan) as the controller's TickReference (paper IV-B, II-E).

  * desired COM acceleration: the planner's local policy u = u0 - K (X - Xp) through the point-mass
    dynamics (`WalkingPlan.com_policy`), evaluated at the measured COM state X;
  * swing foot: the quintic sample (p, v, a) and the slerped orientation, tracked by PD in the core;
  * upper-torso orientation: the plan's slerp (IV-C);
  * contact schedule, desired CoP per foot (`cop_foot_at`), heel-strike and toe-off cues.

StandFallback: the controller's own stop when the planner is dead (docs/FAULTS.md).
"""

from __future__ import annotations

import math

import numpy as np

from services.common.constants import GRAVITY_MPS2
from services.common.status import MODE_WALK
from services.common.walking_plan import WalkingPlan, quat_to_matrix, support_height_of
from services.controller import kernels as K
from services.controller.references import (
    BalanceTarget,
    SwingSample,
    TickReference,
    standing_target,
    weight_share,
)

REALTIME_LIFTOFF_MARGIN_S = 0.002  # real time: stand when the plan in force lifts a foot this soon [s]


class PlanReference:
    def __init__(self, plan: WalkingPlan):
        self.plan = plan
        ph = plan.phases
        n = len(ph)
        self.t0 = plan.t0_utime * 1e-6
        # Swing window (start of the first, end of the last consecutive phase swinging the same foot).
        self.swing_window = [(p.t_start_s, p.t_end_s) for p in ph]
        i = 0
        while i < n:
            j = i
            if ph[i].swing_foot >= 0:
                while j + 1 < n and ph[j + 1].swing_foot == ph[i].swing_foot and \
                        ph[j + 1].step_index == ph[i].step_index:
                    j += 1
                for k in range(i, j + 1):
                    self.swing_window[k] = (ph[i].t_start_s, ph[j].t_end_s)
            i = j + 1
        # Next lift-off time of each foot from each phase (inf if none ahead).
        self.next_liftoff = np.full((n, 2), np.inf)
        for k in range(n - 2, -1, -1):
            for f in range(2):
                nxt = ph[k + 1]
                if nxt.swing_foot == f and ph[k].swing_foot != f:
                    self.next_liftoff[k, f] = nxt.t_start_s
                elif ph[k].swing_foot != f:
                    self.next_liftoff[k, f] = self.next_liftoff[k + 1, f]
        # Heel strike: the landing foot of a heel_strike phase, also during the phase that follows.
        self.heel = np.zeros((n, 2), dtype=bool)
        for k, p in enumerate(ph):
            if p.heel_strike and p.swing_foot >= 0:
                self.heel[k, p.swing_foot] = True
                if k + 1 < n:
                    self.heel[k + 1, p.swing_foot] = True
        # Toe off: in a toe_off double support, the trailing foot (the next phase's swing foot).
        self.toe = np.zeros((n, 2), dtype=bool)
        for k, p in enumerate(ph):
            if p.toe_off and k + 1 < n and ph[k + 1].swing_foot >= 0:
                self.toe[k, ph[k + 1].swing_foot] = True
        self._phase_cache: list = [None] * n
        self.fast = True  # evaluate() uses the compiled kernel; evaluate_reference() is the plain one
        self._X = np.ascontiguousarray(plan.com_state, dtype=float)
        self._u = np.ascontiguousarray(plan.com_control, dtype=float)
        self._K = np.ascontiguousarray(plan.com_gain.reshape(-1, 18), dtype=float)

    def _phase(self, k: int):
        """Per-phase constants: (kernels.plan_sample's float64 row, support, pz constant or None, heel,
        toe), built once per phase."""
        c = self._phase_cache[k]
        if c is None:
            plan, ph = self.plan, self.plan.phases[k]
            nxt = plan.phases[k + 1] if k + 1 < len(plan.phases) else None
            cop1 = ph.cop_foot if (nxt is None or ph.duration <= 0) else nxt.cop_foot
            pc = np.zeros(K.PC_SIZE)
            pc[K.PC_T0], pc[K.PC_T1], pc[K.PC_SWING] = ph.t_start_s, ph.t_end_s, ph.swing_foot
            pc[K.PC_TORSO : K.PC_TORSO + 4] = ph.quat_world_torso_start
            pc[K.PC_TORSO + 4 : K.PC_TORSO + 8] = ph.quat_world_torso_end
            f = ph.swing_foot
            if f >= 0:
                pc[K.PC_FOOT : K.PC_FOOT + 4] = ph.quat_world_foot[f]
                pc[K.PC_FOOT + 4 : K.PC_FOOT + 8] = ph.quat_world_foot_end[f]
                pc[K.PC_COEFFS : K.PC_COEFFS + 18] = np.asarray(ph.swing_coeffs, dtype=float).reshape(18)
            pc[K.PC_COP0 : K.PC_COP0 + 4] = np.asarray(ph.cop_foot, dtype=float).reshape(4)
            pc[K.PC_COP1 : K.PC_COP1 + 4] = np.asarray(cop1, dtype=float).reshape(4)
            pc[K.PC_WINDOW : K.PC_WINDOW + 2] = self.swing_window[k]
            c = self._phase_cache[k] = (
                pc, (ph.in_contact(0), ph.in_contact(1)),
                float(ph.p_world_foot[ph.stance_foot][2]) if ph.stance_foot >= 0 else None,
                (bool(self.heel[k, 0]), bool(self.heel[k, 1])), (bool(self.toe[k, 0]), bool(self.toe[k, 1])))
        return c

    def evaluate(self, t: float, kin, gains) -> TickReference:
        """The TickReference at time t: the numbers of evaluate_reference (to rounding), computed by one
        compiled kernel (kernels.plan_sample) on per-phase constants cached."""
        if not self.fast:
            return self.evaluate_reference(t, kin, gains)
        plan = self.plan
        tp = t - self.t0
        k = plan.phase_index(tp)
        if k < 0:
            raise ValueError(f"walking plan {plan.replan_index} has no phases")
        pc, support, pz, heel, toe = self._phase(k)
        if pz is None:
            pz = support_height_of(plan.phases, k, tp)
        out = np.empty(K.OUT_SIZE)  # one buffer per tick: the reference's arrays are views of it
        K.plan_sample(self._X, self._u, self._K, plan.dt, tp, kin.p_W_com, kin.v_W_com, pz, plan.mass_kg,
                      GRAVITY_MPS2, pc, out, 2.0)
        p_com = out[K.OUT_PCOM : K.OUT_PCOM + 3]
        swing: list[SwingSample | None] = [None, None]
        progress = np.zeros(2)
        f = int(pc[K.PC_SWING])
        if f >= 0:
            swing[f] = SwingSample(out[K.OUT_P : K.OUT_P + 3], out[K.OUT_V : K.OUT_V + 3],
                                   out[K.OUT_A : K.OUT_A + 3], out[K.OUT_RF : K.OUT_RF + 9].reshape(3, 3),
                                   out[K.OUT_WF : K.OUT_WF + 3], out[K.OUT_WDF : K.OUT_WDF + 3])
            progress[f] = out[K.OUT_PROGRESS]
        weight = None
        if support[0] and support[1]:
            weight = weight_share(p_com, kin.p_W_foot[0], kin.p_W_foot[1])
        return TickReference(
            mode=MODE_WALK, support=support, comdd=out[K.OUT_COMDD : K.OUT_COMDD + 3], p_com=p_com,
            R_torso=out[K.OUT_RT : K.OUT_RT + 9].reshape(3, 3), swing=swing, swing_progress=progress,
            cop=out[K.OUT_COP : K.OUT_COP + 4].reshape(2, 2), weight_left=weight, heel_strike=heel,
            toe_off=toe, liftoff_in_s=self.next_liftoff[k] - tp, replan_index=int(plan.replan_index),
            w_torso=out[K.OUT_WT : K.OUT_WT + 3], wd_torso=out[K.OUT_WDT : K.OUT_WDT + 3])

    def evaluate_reference(self, t: float, kin, gains) -> TickReference:
        plan = self.plan
        tp = t - self.t0
        k = plan.phase_index(tp)
        if k < 0:
            raise ValueError(f"walking plan {plan.replan_index} has no phases")
        ph = plan.phases[k]
        X = np.concatenate([kin.p_W_com, kin.v_W_com])
        _u, comdd = plan.com_policy(tp, X)
        p_com = plan.com_reference(tp)[:3]
        q_t, w_t, wd_t = plan.torso_orientation(tp)
        swing: list[SwingSample | None] = [None, None]
        progress = np.zeros(2)
        sr = plan.swing_reference(tp)
        if sr is not None:
            f = sr.foot
            qf, wf, wdf = plan.foot_orientation(tp, f)
            swing[f] = SwingSample(sr.p, sr.v, sr.a, quat_to_matrix(qf), np.asarray(wf), np.asarray(wdf))
            t_a, t_b = self.swing_window[k]
            progress[f] = min(max((tp - t_a) / max(t_b - t_a, 1e-6), 0.0), 1.0)
        support = (ph.in_contact(0), ph.in_contact(1))
        weight = None
        if support[0] and support[1]:
            weight = weight_share(p_com, kin.p_W_foot[0], kin.p_W_foot[1])
        cop = np.array([plan.cop_foot_at(tp, 0), plan.cop_foot_at(tp, 1)])
        return TickReference(
            mode=MODE_WALK, support=support, comdd=np.asarray(comdd, dtype=float), p_com=np.asarray(p_com),
            R_torso=quat_to_matrix(q_t), swing=swing, swing_progress=progress, cop=cop, weight_left=weight,
            heel_strike=(bool(self.heel[k, 0]), bool(self.heel[k, 1])),
            toe_off=(bool(self.toe[k, 0]), bool(self.toe[k, 1])),
            liftoff_in_s=self.next_liftoff[k] - tp, replan_index=int(plan.replan_index),
            w_torso=np.asarray(w_t, dtype=float), wd_torso=np.asarray(wd_t, dtype=float))


class StandFallback:
    """The planner-dead rule of docs/FAULTS.md: the controller stops walking by itself.

    The planner answers every touchdown with a WALKING_PLAN computed from that tick. When no
    WALKING_PLAN at all comes after a touchdown -- in lockstep, until the node's bounded plan wait at the
    touchdown tick times out; in real time, until the next lift-off of the plan in force -- the planner
    is taken for dead (a plan that came but was rejected, corrupt or refused, says it lives: the plan
    in force then goes on, as before). The controller is then in the double support after the step it
    was in, and stands: a standing
    BalanceTarget (references.standing_target) that brings the COM to rest over the feet. A plan
    computed from a state at or after the stop resumes the walk (a restarted planner); an older one (an
    answer to a touchdown before the stop) is ignored.
    """

    def __init__(self, sole_length: float, sole_width: float):
        self.sole = (sole_length, sole_width)
        self.target: BalanceTarget | None = None  # the standing reference in force, None while walking
        self.stop_utime: int | None = None
        self.awaited_utime: int | None = None  # real time: the touchdown whose plan has not come yet
        self.plans_heard = 0  # WALKING_PLAN messages received, good or not (the planner's signs of life)
        self.counters = {"planner_dead": 0, "stand_refused": 0, "stale_plans_ignored": 0}
        self.last_reason = ""

    def stop(self, utime: int, kin, last_reference, why: str) -> bool:
        """The planner is dead (why): stand from the COM state in kin (the tick of utime). False when the
        standing reference is refused (the plan in force then stays; the next touchdown tries again)."""
        self.awaited_utime = None
        self.counters["planner_dead"] += 1
        pitch = 0.0
        if last_reference is not None:  # keep the plan's torso pitch (no jump of the torso task)
            R = last_reference.R_torso
            pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
        target, reason = standing_target(utime * 1e-6, kin.p_W_com, kin.v_W_com, kin.p_W_foot, kin.R_W_foot,
                                         *self.sole, torso_pitch=pitch)
        self.last_reason = f"{why}: " + (reason if target is not None else f"standing refused, {reason}")
        if target is None:
            self.counters["stand_refused"] += 1
            return False
        self.target, self.stop_utime = target, utime
        return True

    def accepts(self, plan: WalkingPlan) -> bool:
        """A plan that came while standing: computed at or after the stop resumes the walk."""
        if self.target is None:
            return True
        if plan.utime < self.stop_utime:
            self.counters["stale_plans_ignored"] += 1
            return False
        self.target = self.stop_utime = None
        return True

    def realtime_check(self, utime: int, touchdown: bool, walking: bool, last_reference) -> str:
        """Real time, once per answered tick: a reason when the planner is dead, else ''."""
        if self.target is not None or not walking:
            return ""
        if touchdown:
            self.awaited_utime = utime
            return ""
        if self.awaited_utime is None or last_reference is None:
            return ""
        if float(np.min(last_reference.liftoff_in_s)) <= REALTIME_LIFTOFF_MARGIN_S:
            return f"no WALKING_PLAN for the touchdown at utime {self.awaited_utime} by the next lift-off"
        return ""

    def heard(self) -> None:
        """A WALKING_PLAN message came (before it is decoded or checked): the planner lives."""
        self.plans_heard += 1
        self.awaited_utime = None
