"""The 1 kHz QP inverse-dynamics controller (paper Sections III and IV), free of LCM.

    ctrl = Controller(config)                      # Atlas from services.common by default
    command, status = ctrl.step(state, reference)  # reference: WalkingPlan | BalanceTarget | None

One tick: validate the state -> pinocchio quantities once (Kinematics.update) -> references
(COM policy or balance PD, swing spline PD, torso orientation, joint-limit push-back) -> contact
decisions (schedule + measured force + ramps) -> cost blocks and constraints (IdProblem) -> QP
(reduced or full form, any back-end) -> checks (solver status, finite, EOM residual, torque
limits) -> command. Bad state: hold the last safe command. Failed QP: fallback command
(contact-aware gravity compensation plus joint damping). Never raises on bad input, never NaN.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from services.controller import kernels, tasks
from services.controller.config import ControllerConfig
from services.controller.contact import FREE_PITCH, HOLD, TOE, ContactManager, FootDecision
from services.controller.formulation import CompiledReducedForm, IdProblem, ReducedForm
from services.controller.qp import QpResult, make_solver
from services.controller.references import BalanceReference, BalanceTarget, SwingSample, TickReference
from services.controller.robot import Kinematics, RobotModel, atlas_robot_model

MODE_HOLD, MODE_BALANCE, MODE_WALK, MODE_FALLBACK = 0, 1, 2, 3
QP_OK, QP_BAD_STATE, QP_FAILED, QP_CHECK_FAILED = 0, 1, 2, 3
# Feet in contact (left, right) -> indices of the contact wrenches in the QP.
_CONTACT_IDX = {(True, True): (0, 1), (True, False): (0,), (False, True): (1,), (False, False): ()}
_SUPPORT = {(True, True): 0, (True, False): 1, (False, True): 2, (False, False): 3}  # Status.support


@dataclass
class Command:
    """Joint-level command (joint_command_t): tau = tau + kp (q_d - q) + kd (v_d - v), JOINT order."""

    utime: int
    sensor_tick: int
    tau: np.ndarray  # [N m]
    kp: np.ndarray  # [N m / rad]
    kd: np.ndarray  # [N m s / rad]
    q_d: np.ndarray  # [rad]
    v_d: np.ndarray  # [rad/s]


@dataclass
class Status:
    """Mirrors controller_status_t."""

    utime: int = 0
    sensor_tick: int = 0
    mode: int = MODE_HOLD
    support: int = 0  # 0 double, 1 left, 2 right (3: none)
    contact: tuple[bool, bool] = (False, False)
    touchdown_count: int = 0
    touchdown_foot: int = -1
    plan_replan_index: int = -1
    qp_status: int = QP_OK
    qp_status_text: str = ""
    solver: str = ""
    tick_us: float = 0.0
    model_us: float = 0.0
    assembly_us: float = 0.0
    solve_us: float = 0.0
    fallback_count: int = 0
    rejected_state_count: int = 0
    stale_state_count: int = 0  # set by the node: states skipped for a newer queued one
    p_world_com_desired: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p_world_com_measured: np.ndarray = field(default_factory=lambda: np.zeros(3))
    a_world_com_desired: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p_world_swing_desired: np.ndarray = field(default_factory=lambda: np.zeros(3))
    eom_residual: float = 0.0  # relative residual of the equations of motion (not in the message)


class Controller:
    def __init__(self, config: ControllerConfig | None = None, robot: RobotModel | None = None):
        self.cfg = (config or ControllerConfig()).validate()
        self.robot = robot or atlas_robot_model()
        r = self.robot
        self.kin = Kinematics(r, self.cfg.gains.joint_damping_comp)
        self.w2 = self.cfg.weights.squared()  # the paper stacks w_k A_k: residuals weighted by w_k^2
        self.nv, self.na = r.nv, r.na
        sc = self.cfg.solver
        self.form = sc.form
        self.solver = make_solver(sc.name, sc.eps_abs, sc.eps_rel, sc.max_iter, sc.warm_start)
        self.contacts = ContactManager(self.cfg.contact, r.mass, r.sole_length)
        self.mass = r.mass
        m = self.cfg.contact.cop_margin_m
        self.d_lo = np.array([-0.5 * r.sole_length + m, -0.5 * r.sole_width + m])
        self.d_hi = -self.d_lo
        self.tau_max = r.effort_limit.copy()
        self.leg_masks = [r.leg_joint_mask(0), r.leg_joint_mask(1)]
        legs = self._legs = self.leg_masks[0] | self.leg_masks[1]
        self._kp_posture = np.where(legs, self.cfg.gains.kp_posture_legs, self.cfg.gains.kp_posture)
        self._balance: BalanceReference | None = None
        self._balance_key = None
        self._plan_ref = None
        self._plan_obj = None
        self.tau_prev: np.ndarray | None = None
        self.F_prev = np.zeros((2, 6))
        self.R_landing = [None, None]  # last swing-reference orientation of each foot
        self._last_swing: list[SwingSample | None] = [None, None]  # last swing sample of each foot
        # Lift-off blend: contact flag of the last tick, and per foot (t_liftoff, dp, dr) or None.
        self._was_in_contact = [True, True]
        self._liftoff: list[tuple | None] = [None, None]
        self.last_command: Command | None = None
        self.fallback_count = 0
        self.rejected_count = 0
        # For tests and benchmarks. Its arrays are the controller's per-tick buffers (M, h, Jc, A_q, b_q,
        # qdd*, F*, tau*, ...): valid until the next step, like the QpProblem solved.
        self.last_problem: IdProblem | None = None
        self.last_solution: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.last_reference: TickReference | None = None
        self._zeros = np.zeros(self.na)
        # Preallocated per-tick buffers and constants of the assembly.
        w2 = self.w2
        self._struct: dict = {}
        self._Aq = np.zeros((18, self.nv))  # COM 3 + torso 3 + two feet x 6
        self._bq = np.zeros(18)
        self._wq = np.zeros(18)
        self._wq[0:3] = w2.w_comdd
        self._wq[3:6] = w2.w_utorso_wd
        self._wq_diag = np.full(self.nv, w2.w_qdd)
        self._wq_diag[:6] = w2.w_base_qdd
        self._wq_diag[6:][self._legs] = w2.w_qdd_legs
        self._wq_diag.flags.writeable = False  # shared by every tick's IdProblem unless a joint limit is near
        # Fast path (`_assemble`): task-row weights per contact flags, b_q / x** / qdd* / tau* buffers.
        self._wq_std = {}
        for flags in _CONTACT_IDX:
            wq = np.empty(18)
            wq[0:3], wq[3:6] = w2.w_comdd, w2.w_utorso_wd
            for i in range(2):
                wq[6 + 6 * i : 12 + 6 * i] = w2.w_stance_footdd if flags[i] else w2.w_footdd
            wq.flags.writeable = False
            self._wq_std[flags] = wq
        self._x_task = np.zeros(18)
        self._bq_std = np.zeros(18)
        self._qdd_star = np.zeros(self.nv)
        self._tmp_na = np.zeros(self.na)
        self._tau_star = np.zeros(self.na)
        self._tau_min = -self.tau_max
        # joint-limit push-back (IV-F) limits; the knees' lower one raised to gains.knee_soft_limit_rad
        self._q_lo_push = r.q_lower.copy()
        for i, name in enumerate(r.joint_names):
            if name.endswith("_leg_kny"):
                self._q_lo_push[i] = max(r.q_lower[i], self.cfg.gains.knee_soft_limit_rad)
        self._q_range = r.q_upper - self._q_lo_push
        self._cop_tpl = tasks.cop_rows(np.zeros(2))[0]
        self._reduced_form = ReducedForm()
        self._compiled_form = CompiledReducedForm()
        self._x_kkt: dict[int, np.ndarray] = {}
        self.kkt_ticks = 0  # ticks solved by the equality-only KKT fast path (no inequality active)
        if self.cfg.solver.compiled:
            kernels.warm_up()
        self.use_reference_assembly = False  # tests: build with _assemble_reference + IdProblem.build
        # Checks and command, per contact flags: the torque rejection threshold, stance-leg damping
        # (IV-E) and the swing-leg mask of the friction feed-forward (None: no swing leg).
        self._tau_reject = self.tau_max + 1e-6 * np.maximum(1.0, self.tau_max)
        self._kd_stance, self._swing_mask = {}, {}
        for flags in _CONTACT_IDX:
            kd = self._zeros.copy()
            swing = np.zeros(self.na, dtype=bool)
            for i in range(2):
                if flags[i] and self.cfg.gains.stance_leg_kd > 0.0:
                    kd[self.leg_masks[i]] = self.cfg.gains.stance_leg_kd
                if not flags[i]:
                    swing |= self.leg_masks[i]
            kd.flags.writeable = False
            swing.flags.writeable = False
            self._kd_stance[flags] = kd
            self._swing_mask[flags] = swing if swing.any() else None
        self._q_nom_j = self.robot.q_nominal[7:].copy()
        self._wtau = np.full(self.na, w2.w_regTau + w2.w_Taud)
        self._tau_star_scale = w2.w_Taud / (w2.w_regTau + w2.w_Taud)
        self._F_star_scale = w2.w_Fd / (w2.w_regF + w2.w_Fd)
        self._z3 = np.zeros(3)
        self._g_vec = np.array([0.0, 0.0, tasks.GRAVITY])
        # Wrench constraint template (III-C), the same for each foot except the Fz upper bound.
        cc = self.cfg.contact
        self._C1, self._l1, self._u1 = tasks.wrench_constraints(
            cc.mu, cc.fz_min, 1.0, self.d_lo, self.d_hi, cc.mu * cc.torsion_radius_m)

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        self.__init__(self.cfg, self.robot)

    def _late_landing_targets(self, ref, decisions) -> None:
        """Late touchdown (IV-D): once the schedule has moved past a swing, the reference has no swing
        sample for that foot; a foot still reaching for its contact then keeps the last sample of its
        swing (the planned foothold and landing orientation, at rest) as its target, so it goes on
        reaching down there instead of being left without a task (it used to drift, and its leg was
        pulled by the other tasks). Remembers every tick's swing sample per foot."""
        for i in range(2):
            s = ref.swing[i]
            if s is not None:
                self._last_swing[i] = s
            elif decisions[i].late and self._last_swing[i] is not None:
                last = self._last_swing[i]
                ref.swing[i] = SwingSample(last.p, self._z3, self._z3, last.R, self._z3, self._z3)
            elif decisions[i].in_contact:
                self._last_swing[i] = None

    def _liftoff_blend(self, t: float, ref: TickReference, decisions) -> None:
        """Swing start from the measured pose (gains.liftoff_blend_s): at the tick a foot leaves its
        contact with a swing scheduled, the offsets dp = p - p*, dr = log(R R*^T) (world) between the
        measured sole pose and the spline sample are stored; for the next T seconds the sample becomes
        p* + b dp, R* <- exp(b dr) R*, with b = 1 - s(tau), s the rest-to-rest quintic, tau = (t -
        t_lo) / T, and its derivatives b', b'' added to the velocities and accelerations."""
        T = self.cfg.gains.liftoff_blend_s
        if T <= 0.0:
            return
        for i in range(2):
            d = decisions[i]
            s = ref.swing[i]
            if d.in_contact or s is None:
                if d.in_contact:
                    self._liftoff[i] = None
                self._was_in_contact[i] = bool(d.in_contact)
                continue
            if self._was_in_contact[i]:
                kin = self.kin
                dr = pin.log3(kin.R_W_foot[i] @ s.R.T)
                self._liftoff[i] = (t, kin.p_W_foot[i] - s.p, dr)
            self._was_in_contact[i] = False
            lo = self._liftoff[i]
            if lo is None:
                continue
            tau = (t - lo[0]) / T
            if tau >= 1.0:
                self._liftoff[i] = None
                continue
            t2 = tau * tau
            b = 1.0 - t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
            bd = -30.0 * t2 * (1.0 - tau) ** 2 / T
            bdd = -60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (T * T)
            dp, dr = lo[1], lo[2]
            E = pin.exp3(b * dr)
            w_rot = bd * dr
            w = w_rot + E @ s.w
            wd = bdd * dr + E @ s.wd + tasks.cross(w_rot, E @ s.w)
            ref.swing[i] = SwingSample(s.p + b * dp, s.v + bd * dp, s.a + bdd * dp, E @ s.R, w, wd)

    def step(self, state, reference=None) -> tuple[Command, Status]:
        t_start = time.perf_counter()
        st = Status(solver=self.solver.name, utime=int(getattr(state, "utime", 0)),
                    sensor_tick=int(getattr(state, "tick", 0)))
        err = self._check_state(state)
        if err:
            self.rejected_count += 1
            st.mode, st.qp_status, st.qp_status_text = MODE_HOLD, QP_BAD_STATE, err
            st.rejected_state_count, st.fallback_count = self.rejected_count, self.fallback_count
            cmd = self._held_command(st.utime, st.sensor_tick)
            st.tick_us = (time.perf_counter() - t_start) * 1e6
            return cmd, st
        q, v = state.q, state.v
        t = state.utime * 1e-6
        force_z = np.asarray(state.force_z, dtype=float)
        kin = self.kin
        kin.update(q, v)
        t_model = time.perf_counter()
        st.model_us = (t_model - t_start) * 1e6
        try:
            ref = self._reference(reference, t)
            decisions = self.contacts.update(t, ref, force_z, self.F_prev[:, 2])
            self._late_landing_targets(ref, decisions)
            self._liftoff_blend(t, ref, decisions)
            compiled = False
            if self.use_reference_assembly:
                prob = self._assemble_reference(q, v, ref, decisions)
                qp = prob.build(self.form)
            else:
                prob = self._assemble(q, v, ref, decisions)
                if self.form != "reduced":
                    qp = prob.full()
                elif self.cfg.solver.compiled:
                    qp, compiled = self._compiled_form.build(prob), True
                else:
                    qp = self._reduced_form.build(prob)
        except Exception as e:  # noqa: BLE001 - never crash the 1 kHz loop; report and fall back
            cmd = self._fallback(q, v, st, f"assembly error: {type(e).__name__}: {e}", [])
            st.tick_us = (time.perf_counter() - t_start) * 1e6
            return cmd, st
        t_asm = time.perf_counter()
        st.assembly_us = (t_asm - t_model) * 1e6
        res = None
        if compiled and self.cfg.solver.equality_fast_path:
            x = self._x_kkt.get(qp.n)
            if x is None:
                x = self._x_kkt[qp.n] = np.zeros(qp.n)
            try:
                flag = kernels.solve_equality_kkt(qp.H, qp.g, qp.A, qp.l, qp.u, qp.n_eq, x,
                                                  self.cfg.solver.equality_fast_path_tol)
            except Exception:  # noqa: BLE001 - the back-end below answers this tick
                flag = -2
            if flag == 1:
                res = QpResult(x.copy(), 0, "solved (no inequality active)")
                self.kkt_ticks += 1
        if res is None:
            try:
                res = self.solver.solve(qp)
            except Exception as e:  # noqa: BLE001
                res = QpResult(None, 500, f"solver exception: {type(e).__name__}: {e}")
        t_solve = time.perf_counter()
        st.solve_us = (t_solve - t_asm) * 1e6
        self.last_problem = prob
        self.last_reference = ref
        d0, d1 = decisions
        contact_idx = list(prob.contacts)
        st.mode = ref.mode
        st.plan_replan_index = ref.replan_index
        st.contact = (bool(d0.in_contact), bool(d1.in_contact))
        st.support = _SUPPORT[st.contact]
        st.touchdown_count = self.contacts.touchdown_count
        st.touchdown_foot = 0 if d0.touchdown else (1 if d1.touchdown else -1)
        st.p_world_com_desired = ref.p_com
        st.p_world_com_measured = kin.p_W_com.copy()
        st.a_world_com_desired = ref.comdd
        sw = ref.swing[0] if ref.swing[0] is not None else ref.swing[1]
        st.p_world_swing_desired = sw.p.copy() if sw is not None else np.zeros(3)
        if not res.ok:
            cmd = self._fallback(q, v, st, f"QP {res.text} (code {res.status})", contact_idx)
        else:
            if compiled:
                x = res.x
                qdd, F, tau = x[: self.nv], x[self.nv :], np.empty(self.na)
                Jc = prob.Jc if prob.Jc.flags.c_contiguous else np.ascontiguousarray(prob.Jc)
                st.eom_residual = kernels.split_reduced(prob.M, prob.h, Jc, x, tau)
            else:
                qdd, tau, F = prob.split(res.x, self.form)
                st.eom_residual = prob.eom_residual(qdd, tau, F)
            # A non-finite sum means a non-finite torque; a finite torque whose sum overflows is far
            # beyond the limits and rejected by the next test with the same message.
            if (not math.isfinite(tau.sum()) or st.eom_residual > self.cfg.solver.check_residual
                    or (np.abs(tau) > self._tau_reject).any()):
                cmd = self._fallback(q, v, st, f"QP solution rejected: EOM residual {st.eom_residual:.2e}, "
                                     f"max |tau|/limit {np.max(np.abs(tau) / self.tau_max):.3f}", contact_idx)
            else:
                self.last_solution = (qdd, tau, F)
                st.qp_status, st.qp_status_text = QP_OK, "solved"
                cmd = self._command(state, qdd, self._clip_tau(tau), st.contact)
                self.tau_prev = cmd.tau.copy()
                self.F_prev[:] = 0.0
                self._structure(prob.contacts)["F_prev"][:] = F
                self.last_command = cmd
        st.fallback_count, st.rejected_state_count = self.fallback_count, self.rejected_count
        st.tick_us = (time.perf_counter() - t_start) * 1e6
        return cmd, st

    # ------------------------------------------------------------------ pieces
    def _check_state(self, state) -> str:
        try:
            q = np.asarray(state.q, dtype=float)
            v = np.asarray(state.v, dtype=float)
            fz = np.asarray(state.force_z, dtype=float)
        except (AttributeError, TypeError, ValueError) as e:
            return f"state unreadable: {e}"
        m = self.robot.model
        if q.shape != (m.nq,) or v.shape != (m.nv,):
            tick = getattr(state, "tick", "?")
            return f"state tick {tick}: q{q.shape} v{v.shape}, expected ({m.nq},) ({m.nv},)"
        if fz.shape != (2,):
            return f"state tick {state.tick}: force_z shape {fz.shape}, expected (2,)"
        # A finite sum means finite values; only a non-finite sum (NaN, inf, or an overflow of finite
        # values) needs the element-wise test.
        if not math.isfinite(q.sum() + v.sum() + fz.sum()) and not (
                np.all(np.isfinite(q)) and np.all(np.isfinite(v)) and np.all(np.isfinite(fz))):
            return f"state tick {state.tick}: non-finite value in q, v or force_z"
        quat = q[3:7]
        n = math.sqrt(quat @ quat)  # = np.linalg.norm
        if abs(n - 1.0) > 1e-3:
            return f"state tick {state.tick}: base quaternion norm {n:.6f}"
        return ""

    def _reference(self, reference, t: float) -> TickReference:
        kin = self.kin
        if reference is None or isinstance(reference, BalanceTarget):
            target = reference or BalanceTarget()
            if self._balance is None or self._balance_key is not target:
                self._balance = BalanceReference(target, t, kin.p_W_com, kin.p_W_foot, kin.R_W_foot)
                self._balance_key = target
            return self._balance.evaluate(t, kin.p_W_com, kin.v_W_com, kin.p_W_foot, self.cfg.gains)
        # A WalkingPlan (services.common.walking_plan): adapter bound per plan object.
        from services.controller.plan_reference import PlanReference

        if self._plan_obj is not reference:
            self._plan_ref = PlanReference(reference)
            self._plan_obj = reference
        return self._plan_ref.evaluate(t, kin, self.cfg.gains)

    def _structure(self, contact_idx: tuple) -> dict:
        """Per contact configuration, built once: F-block templates, constraint rows and patterns."""
        key = contact_idx
        if key in self._struct:
            return self._struct[key]
        w = self.w2
        nc = len(contact_idx)
        nF = 6 * nc
        r1 = self._C1.shape[0]
        C_F = np.zeros((r1 * nc, nF))
        pat = np.zeros((r1 * nc, nF), dtype=bool)
        for k in range(nc):
            C_F[r1 * k : r1 * k + r1, 6 * k : 6 * k + 6] = self._C1
            pat[r1 * k : r1 * k + r1, 6 * k : 6 * k + 6] = True
        # F rows: AcomF (3), AcomTau (3), Acop (2 per foot), Aw (1 in double support).
        n_rows = (6 + 2 * nc + (1 if nc == 2 else 0)) if nc else 0
        A_F = np.zeros((n_rows, nF))
        w_F = np.zeros(n_rows)
        if nc:
            w_F[0:3] = w.w_comF
            w_F[3:6] = w.w_comTau
            w_F[6 : 6 + 2 * nc] = w.w_cop
            if nc == 2:
                w_F[-1] = w.w_w
        st = dict(C_F=C_F, pat=pat, l_F=np.tile(self._l1, nc), u_F=np.tile(self._u1, nc), A_F=A_F,
                  b_F=np.zeros(n_rows), w_F=w_F, wF_diag=np.full(nF, w.w_regF + w.w_Fd), nF=nF,
                  idx=np.array(contact_idx, dtype=int))
        # Fast path: views of the stacked contact Jacobians and last wrenches (contacts in order, so
        # the fancy index of the reference is a plain view), and per-tick buffers.
        J, Fp = self.kin.J_local_foot, self.F_prev
        if contact_idx == (0, 1):
            st["Jc"], st["F_prev"] = J.reshape(12, self.nv), Fp.reshape(12)
        elif nc == 1:
            st["Jc"], st["F_prev"] = J[contact_idx[0]], Fp[contact_idx[0]]
        else:
            st["Jc"], st["F_prev"] = J[:0].reshape(0, self.nv), Fp[:0].reshape(0)
        st["F_star"] = np.zeros(nF)
        st["u_F_tick"] = st["u_F"].copy()
        self._struct[key] = st
        return st

    def _assemble(self, q, v, ref: TickReference, dec: list[FootDecision]) -> IdProblem:
        """Cost blocks (III-B) and constraints (III-C) of this tick, written into preallocated buffers.

        The same numbers as `_assemble_reference` (same floating-point operations in the same order),
        with fewer numpy calls: on the usual tick every foot is a 6-row task (stance foot held, toe-off
        or landing-orientation tracking about the sole centre; swing foot on its spline), and then the
        stacked qdd rows are Kinematics.J_task as it is and b_q = x** - a_task in one subtraction."""
        kin, cfg = self.kin, self.cfg
        w, g = self.w2, cfg.gains
        d0, d1 = dec
        flags = (bool(d0.in_contact), bool(d1.in_contact))
        contact_idx = _CONTACT_IDX[flags]
        nc = len(contact_idx)
        S = self._structure(contact_idx)
        standard = True
        for i in range(2):
            d = dec[i]
            if d.in_contact:
                if d.ref_x != 0.0 or d.angular == FREE_PITCH:
                    standard = False
            elif ref.swing[i] is None:
                standard = False
        if standard:
            A_q, b_q, w_q = self._task_rows_standard(ref, dec, flags)
        else:
            A_q, b_q, w_q = self._task_rows_general(ref, dec)

        # Direct joint tracking (Astate): posture PD, plus the joint-limit push-back (IV-F).
        qj, vj = q[7:], v[6:]
        qdd_star, tmp = self._qdd_star, self._tmp_na
        qs = qdd_star[6:]
        np.subtract(self._q_nom_j, qj, out=tmp)
        np.multiply(self._kp_posture, tmp, out=qs)
        np.multiply(g.kd_posture, vj, out=tmp)
        qs -= tmp
        wq_diag = self._wq_diag
        # The push-back is active where the normalised position s is within the margin of a limit:
        # the same test as tasks.joint_limit_acc (min(s) < margin or max(s) > 1 - margin is any(s < margin
        # or s > 1 - margin)), which is only evaluated when a joint is active.
        np.subtract(qj, self._q_lo_push, out=tmp)
        tmp /= self._q_range
        if tmp.min() < g.joint_limit_margin or tmp.max() > 1.0 - g.joint_limit_margin:
            rb = self.robot
            push, active = tasks.joint_limit_acc(qj, self._q_lo_push, rb.q_upper, g.joint_limit_gain,
                                                 g.joint_limit_margin, g.joint_limit_max_acc)
            # Combine the two quadratic terms on the active joints: weights add, targets average.
            wq_diag = self._wq_diag.copy()
            wj = wq_diag[6:]
            tot = wj + active * w.w_joint_limit
            qdd_star[6:] = (wj * qdd_star[6:] + active * w.w_joint_limit * push) / tot
            wq_diag[6:] = tot

        # Wrench blocks: AcomF, AcomTau, Acop, Aw; regularisation + wFd on the diagonal.
        A_F, b_F = S["A_F"], S["b_F"]
        if nc:
            c = kin.p_W_com
            cop_tpl = self._cop_tpl
            for k, i in enumerate(contact_idx):
                R = kin.R_W_foot[i]
                c6 = 6 * k
                A_F[0:3, c6 : c6 + 3] = R  # AcomF
                A_F[3:6, c6 : c6 + 3] = tasks.skew_times(kin.p_W_foot[i] - c, R)  # AcomTau
                A_F[3:6, c6 + 3 : c6 + 6] = R
                # Acop (sole frame), tasks.cop_rows: p*_x Fz + My = 0, p*_y Fz - Mx = 0.
                A_F[6 + 2 * k : 8 + 2 * k, c6 : c6 + 6] = cop_tpl
                cop = dec[i].cop
                A_F[6 + 2 * k, c6 + 2] = cop[0]
                A_F[7 + 2 * k, c6 + 2] = cop[1]
            np.add(ref.comdd, self._g_vec, out=b_F[0:3])
            b_F[0:3] *= self.mass
            np.multiply(-g.kd_angular_momentum, kin.k_com, out=b_F[3:6])
            if nc == 2:
                wl = 0.5 if ref.weight_left is None else ref.weight_left
                A_F[-1, 2], A_F[-1, 8] = 1.0 - wl, -wl
                S["w_F"][-1] = 0.0 if ref.weight_left is None else w.w_w
        F_star = S["F_star"]
        np.multiply(self._F_star_scale, S["F_prev"], out=F_star)
        if self.tau_prev is None:
            self.tau_prev = self._gravity_torque(q, list(contact_idx))
        tau_star = self._tau_star
        np.multiply(self._tau_star_scale, self.tau_prev, out=tau_star)
        u_F = S["u_F_tick"]
        r1 = self._C1.shape[0]
        C_F = S["C_F"]
        for k, i in enumerate(contact_idx):
            u_F[r1 * k + 4] = dec[i].fz_max  # Fz upper bound (ramps)
            C_F[r1 * k + 6, 6 * k + 2] = max(self.d_lo[0], dec[i].cop_x_min)  # CoP x >= (toe push-off)
            C_F[r1 * k + 5, 6 * k + 2] = min(self.d_hi[0], dec[i].cop_x_max)  # CoP x <= (heel strike)
        return IdProblem(M=kin.M, h=kin.h, Jc=S["Jc"], A_q=A_q, b_q=b_q, w_q=w_q, wq_diag=wq_diag,
                         qdd_star=qdd_star, A_F=A_F, b_F=b_F, w_F=S["w_F"], wF_diag=S["wF_diag"],
                         F_star=F_star, wtau=self._wtau, tau_star=tau_star, tau_min=self._tau_min,
                         tau_max=self.tau_max, C_F=S["C_F"], l_F=S["l_F"], u_F=u_F, C_F_pattern=S["pat"],
                         contacts=contact_idx)

    def _task_rows_standard(self, ref: TickReference, dec: list[FootDecision], flags: tuple):
        """Acceleration rows on qdd (III-B.1, IV-B..D) when every foot is a 6-row task (or none is in
        the way): A_q = Kinematics.J_task, b_q = x** - a_task, w_q cached per contact flags."""
        kin, g = self.kin, self.cfg.gains
        x = self._x_task
        x[0:3] = ref.comdd  # COM acceleration (III-B.1 with Jcom)
        x[3:6] = tasks.orientation_pd(kin.R_W_torso, kin.w_W_torso, ref.R_torso, ref.w_torso,  # IV-C
                                      ref.wd_torso, g.kp_torso, g.kd_torso)
        for i in range(2):
            d = dec[i]
            r = 6 + 6 * i
            v6, R = kin.v_W_foot[i], kin.R_W_foot[i]
            if d.in_contact:
                # Stance foot: zero acceleration of the sole centre, heavy soft cost (III-B.1).
                if d.angular == HOLD:
                    np.multiply(-g.kd_stance_foot, v6, out=x[r : r + 6])
                    continue
                np.multiply(-g.kd_stance_foot, v6[:3], out=x[r : r + 3])
                if d.angular == TOE:
                    x[r + 3 : r + 6] = R @ np.array([0.0, g.toe_off_pitch_acc, 0.0])
                else:  # TRACK: lightly loaded landing foot keeps its landing orientation (IV-D)
                    R_star = self.R_landing[i] if self.R_landing[i] is not None else R
                    wd = tasks.orientation_pd(R, v6[3:], R_star, self._z3, self._z3, g.kp_swing, g.kd_swing)
                    hold = -g.kd_stance_foot * v6[3:]
                    x[r + 3 : r + 6] = d.track_blend * wd + (1.0 - d.track_blend) * hold
            else:
                s = ref.swing[i]
                p_star, v_star, a_star = s.p, s.v, s.a
                if d.late:
                    # Late touchdown: keep reaching down from where the foot is, at late_reach_velocity.
                    v_star = np.array([0.0, 0.0, -self.cfg.contact.late_reach_velocity])
                    p_star = np.array([s.p[0], s.p[1], kin.p_W_foot[i][2]])
                    a_star = self._z3
                x[r : r + 3] = tasks.linear_pd(kin.p_W_foot[i], v6[:3], p_star, v_star, a_star,
                                               g.kp_swing, g.kd_swing)
                x[r + 3 : r + 6] = tasks.orientation_pd(R, v6[3:], s.R, s.w, s.wd, g.kp_swing, g.kd_swing)
                self.R_landing[i] = s.R
        bq = self._bq_std
        np.subtract(x, kin.a_task, out=bq)
        wq = base = self._wq_std[flags]
        if self.cfg.gains.swing_orientation_ramp > 0.0:
            for i in range(2):
                f = self._swing_ang_factor(ref, dec, i)
                if f < 1.0:
                    if wq is base:
                        wq = base.copy()  # the cached weights are read-only
                    wq[9 + 6 * i : 12 + 6 * i] *= f
        return kin.J_task, bq, wq

    def _swing_ang_factor(self, ref: TickReference, dec: list[FootDecision], i: int) -> float:
        """Share of w_footdd on the swing foot i's angular rows (gains.swing_orientation_ramp)."""
        ramp = self.cfg.gains.swing_orientation_ramp
        if ramp <= 0.0 or dec[i].in_contact or ref.swing[i] is None or dec[i].late:
            return 1.0
        return min(1.0, float(ref.swing_progress[i]) / ramp)

    def _task_rows_general(self, ref: TickReference, dec: list[FootDecision]):
        """Acceleration rows on qdd for any foot task (sole reference point off centre, free pitch, no
        task), row by row into the (18, nv) buffer, as `_assemble_reference` does."""
        kin, cfg = self.kin, self.cfg
        w, g = self.w2, cfg.gains
        Aq, bq, wq = self._Aq, self._bq, self._wq
        Aq[0:3] = kin.J_com
        bq[0:3] = ref.comdd - kin.a_bias_com
        wd_torso = tasks.orientation_pd(kin.R_W_torso, kin.w_W_torso, ref.R_torso, ref.w_torso,
                                        ref.wd_torso, g.kp_torso, g.kd_torso)
        Aq[3:6] = kin.J_W_torso_ang
        bq[3:6] = wd_torso - kin.a_bias_W_torso_ang
        r = 6
        for i in range(2):
            J6, b6, v6, R = kin.J_W_foot[i], kin.a_bias_W_foot[i], kin.v_W_foot[i], kin.R_W_foot[i]
            d = dec[i]
            if d.in_contact:
                w6 = w.w_stance_footdd
                if d.ref_x != 0.0:
                    r_W = R[:, 0] * d.ref_x
                    Jp, bp = tasks.point_rows(J6, b6, v6[3:], r_W)
                    v_point = v6[:3] + tasks.cross(v6[3:], r_W)
                else:
                    Jp, bp, v_point = J6[:3], b6[:3], v6[:3]
                Aq[r : r + 3] = Jp
                bq[r : r + 3] = -g.kd_stance_foot * v_point - bp
                wq[r : r + 3] = w6
                r += 3
                if d.angular == HOLD:
                    Aq[r : r + 3] = J6[3:]
                    bq[r : r + 3] = -g.kd_stance_foot * v6[3:] - b6[3:]
                    wq[r : r + 3] = w6
                    r += 3
                elif d.angular == TOE:
                    Aq[r : r + 3] = J6[3:]
                    bq[r : r + 3] = R @ np.array([0.0, g.toe_off_pitch_acc, 0.0]) - b6[3:]
                    wq[r : r + 3] = w6
                    r += 3
                elif d.angular == FREE_PITCH:
                    Rt = R.T[[0, 2]]
                    Aq[r : r + 2] = Rt @ J6[3:]
                    bq[r : r + 2] = -Rt @ b6[3:]
                    wq[r : r + 2] = w6
                    r += 2
                else:  # TRACK
                    R_star = self.R_landing[i] if self.R_landing[i] is not None else R
                    wd = tasks.orientation_pd(R, v6[3:], R_star, self._z3, self._z3, g.kp_swing, g.kd_swing)
                    hold = -g.kd_stance_foot * v6[3:]
                    Aq[r : r + 3] = J6[3:]
                    bq[r : r + 3] = d.track_blend * wd + (1.0 - d.track_blend) * hold - b6[3:]
                    wq[r : r + 3] = w6
                    r += 3
            else:
                s = ref.swing[i]
                if s is None:
                    continue  # neither scheduled to swing nor in contact (flight): no foot task
                p_star, v_star, a_star = s.p, s.v, s.a
                if d.late:
                    v_star = np.array([0.0, 0.0, -cfg.contact.late_reach_velocity])
                    p_star = np.array([s.p[0], s.p[1], kin.p_W_foot[i][2]])
                    a_star = self._z3
                Aq[r : r + 6] = J6
                bq[r : r + 3] = tasks.linear_pd(kin.p_W_foot[i], v6[:3], p_star, v_star, a_star,
                                                g.kp_swing, g.kd_swing) - b6[:3]
                bq[r + 3 : r + 6] = tasks.orientation_pd(R, v6[3:], s.R, s.w, s.wd, g.kp_swing,
                                                         g.kd_swing) - b6[3:]
                wq[r : r + 3] = w.w_footdd
                wq[r + 3 : r + 6] = w.w_footdd * self._swing_ang_factor(ref, dec, i)
                self.R_landing[i] = s.R
                r += 6
        return Aq[:r], bq[:r], wq[:r]

    def _assemble_reference(self, q, v, ref: TickReference, dec: list[FootDecision]) -> IdProblem:
        """Cost blocks (III-B) and constraints (III-C) of this tick, plainly (the slow reference of
        `_assemble`; used by the tests and when `use_reference_assembly` is set)."""
        kin, cfg = self.kin, self.cfg
        w, g = self.w2, cfg.gains
        contact_idx = tuple(i for i in range(2) if dec[i].in_contact)
        nc = len(contact_idx)
        S = self._structure(contact_idx)
        Aq, bq, wq = self._Aq, self._bq, self._wq
        # COM acceleration (III-B.1 with Jcom): x**_com from the plan's policy or the balance PD.
        Aq[0:3] = kin.J_com
        bq[0:3] = ref.comdd - kin.a_bias_com
        # Upper-torso orientation (IV-C).
        wd_torso = tasks.orientation_pd(kin.R_W_torso, kin.w_W_torso, ref.R_torso, ref.w_torso,
                                        ref.wd_torso, g.kp_torso, g.kd_torso)
        Aq[3:6] = kin.J_W_torso_ang
        bq[3:6] = wd_torso - kin.a_bias_W_torso_ang
        r = 6
        for i in range(2):
            J6, b6, v6, R = kin.J_W_foot[i], kin.a_bias_W_foot[i], kin.v_W_foot[i], kin.R_W_foot[i]
            d = dec[i]
            if d.in_contact:
                # Stance foot: zero acceleration of its reference point, heavy soft cost (III-B.1).
                w6 = w.w_stance_footdd
                if d.ref_x != 0.0:
                    r_W = R[:, 0] * d.ref_x
                    Jp, bp = tasks.point_rows(J6, b6, v6[3:], r_W)
                    v_point = v6[:3] + tasks.cross(v6[3:], r_W)
                else:
                    Jp, bp, v_point = J6[:3], b6[:3], v6[:3]
                Aq[r : r + 3] = Jp
                bq[r : r + 3] = -g.kd_stance_foot * v_point - bp
                wq[r : r + 3] = w6
                r += 3
                if d.angular == HOLD:
                    Aq[r : r + 3] = J6[3:]
                    bq[r : r + 3] = -g.kd_stance_foot * v6[3:] - b6[3:]
                    wq[r : r + 3] = w6
                    r += 3
                elif d.angular == TOE:
                    Aq[r : r + 3] = J6[3:]
                    bq[r : r + 3] = R @ np.array([0.0, g.toe_off_pitch_acc, 0.0]) - b6[3:]
                    wq[r : r + 3] = w6
                    r += 3
                elif d.angular == FREE_PITCH:
                    # Angular rows about the sole x and z axes only: pitch left to the ground.
                    Rt = R.T[[0, 2]]
                    Aq[r : r + 2] = Rt @ J6[3:]
                    bq[r : r + 2] = -Rt @ b6[3:]
                    wq[r : r + 2] = w6
                    r += 2
                else:  # TRACK: lightly loaded landing foot keeps its landing orientation (IV-D)
                    R_star = self.R_landing[i] if self.R_landing[i] is not None else R
                    wd = tasks.orientation_pd(R, v6[3:], R_star, self._z3, self._z3, g.kp_swing, g.kd_swing)
                    hold = -g.kd_stance_foot * v6[3:]
                    Aq[r : r + 3] = J6[3:]
                    bq[r : r + 3] = d.track_blend * wd + (1.0 - d.track_blend) * hold - b6[3:]
                    wq[r : r + 3] = w6
                    r += 3
            else:
                s = ref.swing[i]
                if s is None:
                    continue  # neither scheduled to swing nor in contact (flight): no foot task
                p_star, v_star, a_star = s.p, s.v, s.a
                if d.late:
                    # Late touchdown: keep reaching down from where the foot is, at late_reach_velocity.
                    v_star = np.array([0.0, 0.0, -cfg.contact.late_reach_velocity])
                    p_star = np.array([s.p[0], s.p[1], kin.p_W_foot[i][2]])
                    a_star = self._z3
                Aq[r : r + 6] = J6
                bq[r : r + 3] = tasks.linear_pd(kin.p_W_foot[i], v6[:3], p_star, v_star, a_star,
                                                g.kp_swing, g.kd_swing) - b6[:3]
                bq[r + 3 : r + 6] = tasks.orientation_pd(R, v6[3:], s.R, s.w, s.wd, g.kp_swing,
                                                         g.kd_swing) - b6[3:]
                wq[r : r + 3] = w.w_footdd
                wq[r + 3 : r + 6] = w.w_footdd * self._swing_ang_factor(ref, dec, i)
                self.R_landing[i] = s.R
                r += 6

        # Direct joint tracking (Astate): posture PD, plus the joint-limit push-back (IV-F).
        qj, vj = q[7:], v[6:]
        qdd_star = np.zeros(self.nv)
        qdd_star[6:] = self._kp_posture * (self._q_nom_j - qj) - g.kd_posture * vj
        wq_diag = self._wq_diag.copy()
        push, active = tasks.joint_limit_acc(qj, self._q_lo_push, self.robot.q_upper, g.joint_limit_gain,
                                             g.joint_limit_margin, g.joint_limit_max_acc)
        if active.any():
            # Combine the two quadratic terms on the active joints: weights add, targets average.
            wj = wq_diag[6:]
            tot = wj + active * w.w_joint_limit
            qdd_star[6:] = (wj * qdd_star[6:] + active * w.w_joint_limit * push) / tot
            wq_diag[6:] = tot

        # Wrench blocks: AcomF, AcomTau, Acop, Aw; regularisation + wFd on the diagonal.
        A_F, b_F = S["A_F"], S["b_F"]
        if nc:
            c = kin.p_W_com
            for k, i in enumerate(contact_idx):
                R = kin.R_W_foot[i]
                cols = slice(6 * k, 6 * k + 6)
                A_F[0:3, 6 * k : 6 * k + 3] = R  # AcomF
                A_F[3:6, 6 * k : 6 * k + 3] = tasks.skew(kin.p_W_foot[i] - c) @ R  # AcomTau
                A_F[3:6, 6 * k + 3 : 6 * k + 6] = R
                A1, _ = tasks.cop_rows(dec[i].cop)  # Acop (sole frame)
                A_F[6 + 2 * k : 8 + 2 * k, cols] = A1
            b_F[0:3] = self.mass * (ref.comdd + self._g_vec)
            b_F[3:6] = -g.kd_angular_momentum * kin.k_com
            if nc == 2:
                wl = 0.5 if ref.weight_left is None else ref.weight_left
                A_F[-1, 2], A_F[-1, 8] = 1.0 - wl, -wl
                S["w_F"][-1] = 0.0 if ref.weight_left is None else w.w_w
        F_star = self._F_star_scale * self.F_prev[S["idx"]].reshape(-1)
        if self.tau_prev is None:
            self.tau_prev = self._gravity_torque(q, list(contact_idx))
        tau_star = self._tau_star_scale * self.tau_prev
        u_F = S["u_F"].copy()
        for k, i in enumerate(contact_idx):
            u_F[self._C1.shape[0] * k + 4] = dec[i].fz_max  # Fz upper bound (ramps)
            S["C_F"][self._C1.shape[0] * k + 6, 6 * k + 2] = max(self.d_lo[0], dec[i].cop_x_min)
            S["C_F"][self._C1.shape[0] * k + 5, 6 * k + 2] = min(self.d_hi[0], dec[i].cop_x_max)
        nF = S["nF"]
        Jc = kin.J_local_foot[S["idx"]].reshape(nF, self.nv)
        return IdProblem(M=kin.M, h=kin.h, Jc=Jc, A_q=Aq[:r], b_q=bq[:r], w_q=wq[:r], wq_diag=wq_diag,
                         qdd_star=qdd_star, A_F=A_F, b_F=b_F, w_F=S["w_F"], wF_diag=S["wF_diag"],
                         F_star=F_star, wtau=self._wtau, tau_star=tau_star, tau_min=-self.tau_max,
                         tau_max=self.tau_max, C_F=S["C_F"], l_F=S["l_F"], u_F=u_F, C_F_pattern=S["pat"],
                         contacts=contact_idx)

    def _clip_tau(self, tau: np.ndarray) -> np.ndarray:
        """np.clip(tau, -tau_max, tau_max), without np.clip's Python-level overhead (same min(max()))."""
        return np.minimum(np.maximum(tau, self._tau_min), self.tau_max)

    def _command(self, state, qdd, tau, contact: tuple[bool, bool]) -> Command:
        """QP torque, plus explicit stance-leg damping about the QP's planned velocity (IV-E)."""
        kd = self._kd_stance[contact].copy()
        vj = state.v[6:]
        g = self.cfg.gains
        if g.swing_friction_comp > 0.0:
            # Swing-leg joints carry torques of the order of the plant's dry friction: feed it forward
            # in the direction of the planned motion so the spline is tracked (not in the paper).
            swing = self._swing_mask[contact]
            if swing is not None:
                v_plan = vj + qdd[6:] * g.friction_comp_horizon_s
                tau = tau + swing * (g.swing_friction_comp * np.tanh(v_plan / g.friction_comp_vel_eps))
                tau = self._clip_tau(tau)
        return Command(int(state.utime), int(state.tick), tau, self._zeros.copy(), kd,
                       state.q[7:].copy(), vj + qdd[6:] * self.cfg.dt)

    def _gravity_torque(self, q, contact_idx) -> np.ndarray:
        """Contact-aware gravity compensation: S^T tau + Jc^T F = g(q) with the minimum-norm wrench
        that balances the floating-base rows; clipped to the torque limits."""
        gq = self.kin.gravity(q)
        if contact_idx:
            Jc = self.kin.J_local_foot[contact_idx].reshape(6 * len(contact_idx), self.nv)
            F = np.linalg.lstsq(Jc[:, :6].T, gq[:6], rcond=None)[0]
            tau = gq[6:] - Jc[:, 6:].T @ F
        else:
            tau = gq[6:]
        tau = np.nan_to_num(tau, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(tau, -self.tau_max, self.tau_max)

    def _fallback(self, q, v, st: Status, why: str, contact_idx) -> Command:
        """Written fallback: gravity compensation plus joint damping, never NaN."""
        self.fallback_count += 1
        st.mode, st.qp_status, st.qp_status_text = MODE_FALLBACK, QP_FAILED, why
        try:
            tau = self._gravity_torque(q, contact_idx)
        except Exception:  # noqa: BLE001
            tau = self._zeros.copy()
        kd = np.full(self.na, self.cfg.fallback_kd)
        cmd = Command(st.utime, st.sensor_tick, tau, self._zeros.copy(), kd, q[7:].copy(), self._zeros.copy())
        self.tau_prev = tau.copy()
        self.solver.reset()
        st.fallback_count = self.fallback_count
        return cmd

    def _held_command(self, utime: int, tick: int) -> Command:
        """Bad state: repeat the last safe command (or pure damping if there is none yet)."""
        c = self.last_command
        if c is None:
            return Command(utime, tick, self._zeros.copy(), self._zeros.copy(),
                           np.full(self.na, self.cfg.fallback_kd), self._zeros.copy(), self._zeros.copy())
        # q_d / v_d of the held command are kept; with kp = 0 only the damping about v_d acts.
        return Command(utime, tick, c.tau.copy(), c.kp.copy(), c.kd.copy(), c.q_d.copy(), c.v_d.copy())
