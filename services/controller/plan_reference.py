"""A WalkingPlan (services.common.walking_plan) as the controller's TickReference (paper IV-B, II-E).

  * desired COM acceleration: the planner's local policy u = u0 - K (X - Xp) through the point-mass
    dynamics (`WalkingPlan.com_policy`), evaluated at the measured COM state X;
  * swing foot: the quintic sample (p, v, a) and the slerped orientation, tracked by PD in the core;
  * upper-torso orientation: the plan's slerp (IV-C);
  * contact schedule, desired CoP per foot (`cop_foot_at`), heel-strike and toe-off cues.
"""

from __future__ import annotations

import numpy as np

from services.common.walking_plan import WalkingPlan, quat_to_matrix
from services.controller.references import SwingSample, TickReference, weight_share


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

    def evaluate(self, t: float, kin, gains) -> TickReference:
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
            mode=2, support=support, comdd=np.asarray(comdd, dtype=float), p_com=np.asarray(p_com),
            R_torso=quat_to_matrix(q_t), swing=swing, swing_progress=progress, cop=cop, weight_left=weight,
            heel_strike=(bool(self.heel[k, 0]), bool(self.heel[k, 1])),
            toe_off=(bool(self.toe[k, 0]), bool(self.toe[k, 1])),
            liftoff_in_s=self.next_liftoff[k] - tp, replan_index=int(plan.replan_index),
            w_torso=np.asarray(w_t, dtype=float), wd_torso=np.asarray(wd_t, dtype=float))
