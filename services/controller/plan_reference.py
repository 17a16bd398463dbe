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
from services.common.walking_plan import (
    WalkingPlan,
    quat_to_matrix,
    slerp_motion_floats,
    support_height_of,
)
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
        self.fast = True  # evaluate() uses the scalar path; evaluate_reference() is the plain one

    def _phase(self, k: int):
        """Per-phase constants of the scalar path as Python floats (built once per phase)."""
        c = self._phase_cache[k]
        if c is None:
            plan, ph = self.plan, self.plan.phases[k]
            nxt = plan.phases[k + 1] if k + 1 < len(plan.phases) else None
            cop1 = ph.cop_foot if (nxt is None or ph.duration <= 0) else nxt.cop_foot
            c = self._phase_cache[k] = dict(
                t0=ph.t_start_s, t1=ph.t_end_s, swing=ph.swing_foot,
                support=(ph.in_contact(0), ph.in_contact(1)),
                torso=(tuple(map(float, ph.quat_world_torso_start)),
                       tuple(map(float, ph.quat_world_torso_end))),
                foot=[(tuple(map(float, ph.quat_world_foot[f])), tuple(map(float, ph.quat_world_foot_end[f])))
                      for f in range(2)],
                coeffs=[tuple(map(float, ph.swing_coeffs[a])) for a in range(3)],
                cop0=ph.cop_foot.tolist(), cop1=np.asarray(cop1).tolist(),
                pz_const=float(ph.p_world_foot[ph.stance_foot][2]) if ph.stance_foot >= 0 else None,
                heel=(bool(self.heel[k, 0]), bool(self.heel[k, 1])),
                toe=(bool(self.toe[k, 0]), bool(self.toe[k, 1])))
        return c

    def evaluate(self, t: float, kin, gains) -> TickReference:
        """The TickReference at time t: the same numbers as evaluate_reference (to rounding), computed
        on Python floats with per-phase constants cached (a third of the time)."""
        if not self.fast:
            return self.evaluate_reference(t, kin, gains)
        plan = self.plan
        tp = t - self.t0
        k = plan.phase_index(tp)
        if k < 0:
            raise ValueError(f"walking plan {plan.replan_index} has no phases")
        c = self._phase(k)
        # COM policy u = u0 - K (X - Xp) and the point-mass acceleration under it (IV-B, II-A).
        n = len(plan._Xl)
        x = tp / plan.dt
        if x <= 0.0:
            kk, a = 0, 0.0
        elif int(x) >= n - 1:
            kk, a = n - 1, 0.0
        else:
            kk = int(x)
            a = x - kk
        k1 = kk + 1 if a > 0.0 else kk
        b = 1.0 - a
        Xa, Xb, ua, ub = plan._Xl[kk], plan._Xl[k1], plan._ul[kk], plan._ul[k1]
        Ka, Kb = plan._Kl[kk], plan._Kl[k1]
        pc, vc = kin.p_W_com, kin.v_W_com
        X = pc.tolist() + vc.tolist()
        Xp = [b * Xa[i] + a * Xb[i] for i in range(6)]
        dX = [X[i] - Xp[i] for i in range(6)]
        u = [0.0, 0.0, 0.0]
        for r in range(3):
            acc = b * ua[r] + a * ub[r]
            o = 6 * r
            for j in range(6):
                acc -= (b * Ka[o + j] + a * Kb[o + j]) * dX[j]
            u[r] = acc
        pz = c["pz_const"] if c["pz_const"] is not None else support_height_of(plan.phases, k, tp)
        m = plan.mass_kg
        w = u[2] / (m * (X[2] - pz))
        comdd = np.array([(X[0] - u[0]) * w, (X[1] - u[1]) * w, u[2] / m - GRAVITY_MPS2])
        if a == 0.0:
            p_com = np.array(Xa[:3])
        else:
            p_com = np.array([Xa[i] + a * (Xb[i] - Xa[i]) for i in range(3)])
        q_t, w_t, wd_t = slerp_motion_floats(c["torso"][0], c["torso"][1], tp, c["t0"], c["t1"])
        swing: list[SwingSample | None] = [None, None]
        progress = np.zeros(2)
        f = c["swing"]
        if f >= 0:
            s = min(max(tp, c["t0"]), c["t1"]) - c["t0"]
            p, v, acc3 = [0.0] * 3, [0.0] * 3, [0.0] * 3
            for ax in range(3):
                c0, c1, c2, c3, c4, c5 = c["coeffs"][ax]
                p[ax] = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
                v[ax] = c1 + s * (2 * c2 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5)))
                acc3[ax] = 2 * c2 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5))
            if tp < c["t0"] or tp > c["t1"]:
                v, acc3 = [0.0] * 3, [0.0] * 3
            qf, wf, wdf = slerp_motion_floats(c["foot"][f][0], c["foot"][f][1], tp, c["t0"], c["t1"])
            swing[f] = SwingSample(np.array(p), np.array(v), np.array(acc3), quat_to_matrix(qf), np.array(wf),
                                   np.array(wdf))
            t_a, t_b = self.swing_window[k]
            progress[f] = min(max((tp - t_a) / max(t_b - t_a, 1e-6), 0.0), 1.0)
        support = c["support"]
        weight = None
        if support[0] and support[1]:
            weight = weight_share(p_com, kin.p_W_foot[0], kin.p_W_foot[1])
        if c["t1"] - c["t0"] > 0:
            tau = min(max((tp - c["t0"]) / (c["t1"] - c["t0"]), 0.0), 1.0)
        else:
            tau = 0.0
        c0, c1 = c["cop0"], c["cop1"]
        cop = np.array([[c0[i][j] + tau * (c1[i][j] - c0[i][j]) for j in range(2)] for i in range(2)])
        return TickReference(
            mode=MODE_WALK, support=support, comdd=comdd, p_com=p_com, R_torso=quat_to_matrix(q_t),
            swing=swing, swing_progress=progress, cop=cop, weight_left=weight, heel_strike=c["heel"],
            toe_off=c["toe"], liftoff_in_s=self.next_liftoff[k] - tp, replan_index=int(plan.replan_index),
            w_torso=np.array(w_t), wd_torso=np.array(wd_t))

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
