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

from services.common.status import (
    MODE_FALLBACK,
    MODE_HOLD,
    QP_BAD_STATE,
    QP_FAILED,
    QP_OK,
    SUPPORT_DOUBLE,
    SUPPORT_LEFT,
    SUPPORT_NONE,
    SUPPORT_RIGHT,
)
from services.common.walking_plan import WalkingPlan, capture_point, min_jerk, tube_replan_due
from services.controller import kernels, tasks
from services.controller.assembly import CONTACT_IDX, Assembly
from services.controller.config import ControllerConfig
from services.controller.contact import ContactManager
from services.controller.disturbance import MomentumObserver
from services.controller.formulation import CompiledReducedForm, IdProblem, ReducedForm
from services.controller.qp import QpResult, make_solver
from services.controller.references import (
    BalanceReference,
    BalanceTarget,
    SwingSample,
    TickReference,
    polygon_margin,
    support_polygon,
)
from services.controller.robot import Kinematics, RobotModel, atlas_robot_model

_SUPPORT = {(True, True): SUPPORT_DOUBLE, (True, False): SUPPORT_LEFT, (False, True): SUPPORT_RIGHT,
            (False, False): SUPPORT_NONE}  # Status.support of the (left, right) contact flags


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
    replan_request: bool = False  # the COM left its plan's tube (ControllerConfig.tube_replan)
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
    disturbance_wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))  # MomentumObserver's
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
        self._balance: BalanceReference | None = None
        self._balance_key = None
        # step(state, None) stands on this one target: a new BalanceTarget each tick would restart the
        # balance reference (its start COM and clock) every tick
        self._stand_target = BalanceTarget()
        self._plan_ref = None
        self._plan_obj = None
        self.tau_prev: np.ndarray | None = None
        self.F_prev = np.zeros((2, 6))
        self._last_swing: list[SwingSample | None] = [None, None]  # last swing sample of each foot
        # Lift-off blend: contact flag of the last tick, and per foot (t_liftoff, dp, dr) or None.
        self._was_in_contact = [True, True]
        self._liftoff: list[tuple | None] = [None, None]
        self.last_command: Command | None = None
        self.fallback_count = 0
        self.rejected_count = 0
        self._tube_request_utime: int | None = None  # the last replan request (tube_replan)
        self._recovery_request_utime: int | None = None  # the last recovery step request (recovery)
        # The QP's task lists (assembly.py); the formulation turns their blocks into the solver's QP.
        self.assembly = Assembly(r, self.kin, self.cfg, self.w2, self.d_lo, self.d_hi, self.tau_max)
        # For tests and benchmarks. Its arrays are the controller's per-tick buffers (M, h, Jc, A_q, b_q,
        # qdd*, F*, tau*, ...): valid until the next step, like the QpProblem solved.
        self.last_problem: IdProblem | None = None
        self.last_solution: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.last_reference: TickReference | None = None
        self._zeros = np.zeros(self.na)
        self._tau_min = -self.tau_max
        self._reduced_form = ReducedForm()
        self._compiled_form = CompiledReducedForm()
        self._x_kkt: dict[int, np.ndarray] = {}
        self.kkt_ticks = 0  # ticks solved by the equality-only KKT fast path (no inequality active)
        self._kkt_wait = 0  # ticks left before the fast path is tried again after a miss
        if self.cfg.solver.compiled:
            kernels.warm_up()
        self.use_plain_formulation = False  # tests, bench: IdProblem.build (plain numpy) for the QP
        # Checks and command, per contact flags: the torque rejection threshold, stance-leg damping
        # (IV-E) and the swing-leg mask of the friction feed-forward (None: no swing leg).
        self._tau_reject = self.tau_max + 1e-6 * np.maximum(1.0, self.tau_max)
        self._kd_stance, self._swing_mask = {}, {}
        for flags in CONTACT_IDX:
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
        self._z3 = np.zeros(3)
        dc = self.cfg.disturbance
        # the unmodelled wrench (disturbance.py)
        self.observer = (MomentumObserver(dc.bandwidth, dc.max_force_n, dc.max_moment_nm,
                                          self.cfg.solver.compiled) if dc.enabled else None)
        self._applied_ok = False  # the last tick's command was the QP's (its F_prev was applied)
        self._obs_t = -math.inf  # sim time of the observer's last update [s]
        names = self.robot.joint_names
        self._aky = (names.index("l_leg_aky"), names.index("r_leg_aky"))  # the ankles' pitch joints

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
            s_mj, ds_mj, dds_mj = min_jerk(tau)
            b, bd, bdd = 1.0 - s_mj, -ds_mj / T, -dds_mj / (T * T)
            dp, dr = lo[1], lo[2]
            E = pin.exp3(b * dr)
            w_rot = bd * dr
            w = w_rot + E @ s.w
            wd = bdd * dr + E @ s.wd + tasks.cross(w_rot, E @ s.w)
            ref.swing[i] = SwingSample(s.p + b * dp, s.v + bd * dp, s.a + bdd * dp, E @ s.R, w, wd)

    def _swing_ankle_hold(self, q, ref: TickReference, decisions) -> None:
        """gains.swing_ankle_hold_rad: a swing foot whose ankle pitch (q, the configuration) is within
        that of its lower limit gets its measured orientation as the orientation target."""
        hold = self.cfg.gains.swing_ankle_hold_rad
        if hold <= 0.0:
            return
        for i in range(2):
            s = ref.swing[i]
            if s is None or decisions[i].in_contact:
                continue
            j = self._aky[i]
            if q[7 + j] < self.robot.q_lower[j] + hold:
                ref.swing[i] = SwingSample(s.p, s.v, s.a, self.kin.R_W_foot[i].copy(), s.w, s.wd)

    def _observe(self, t: float, applied: bool, ref: TickReference, decisions) -> np.ndarray:
        """One tick of the unmodelled-wrench observer (disturbance.py); its estimate for this QP. The
        integration restarts (the estimate held) after a command that was not the QP's, a gap in the
        states (real time: skipped ones), and through landings."""
        kin, obs = self.kin, self.observer
        dt = t - self._obs_t
        self._obs_t = t
        ok = applied and 0.0 < dt <= 5.0 * self.cfg.dt and not self._landing(t, ref, decisions)
        return obs.step(self.mass, kin.v_W_com, kin.k_com, self.F_prev if ok else None, kin.R_W_foot,
                        kin.p_W_foot, kin.p_W_com, dt)

    def _landing(self, t: float, ref: TickReference, decisions) -> bool:
        """A landing is under way (DisturbanceSettings): a swing near its end, or a touchdown just now."""
        dc = self.cfg.disturbance
        if t - float(self.contacts.t_touchdown.max()) < dc.hold_after_touchdown_s:
            return True
        return any(not decisions[i].in_contact and ref.swing_progress[i] >= dc.hold_from_swing_progress
                   for i in range(2))

    def _recovery_due(self, utime: int) -> bool:
        """Standing: the capture point beyond the soles' support polygon (RecoverySettings)."""
        cfg, kin, last = self.cfg.recovery, self.kin, self._recovery_request_utime
        if last is not None and utime - last < cfg.min_interval_s * 1e6:
            return False
        cp = capture_point(kin.p_W_com, kin.v_W_com, float(np.mean(kin.p_W_foot[:, 2])))
        r = self.robot
        poly = support_polygon(kin.p_W_foot, kin.R_W_foot, r.sole_length, r.sole_width)
        if -polygon_margin(poly, cp) <= cfg.margin_m:
            return False
        self._recovery_request_utime = utime
        return True

    def step(self, state, reference=None) -> tuple[Command, Status]:
        t_start = time.perf_counter()
        st = Status(solver=self.solver.name, utime=int(getattr(state, "utime", 0)),
                    sensor_tick=int(getattr(state, "tick", 0)))
        # the wrench of F_prev was applied since the last state only if that tick's command was the QP's
        applied, self._applied_ok = self._applied_ok, False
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
        if self.cfg.predict_ticks and self.last_solution is not None:
            q, v, t = self._predict(q, v, t)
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
            self._swing_ankle_hold(q, ref, decisions)
            if self.tau_prev is None:  # first tick: tau* from contact-aware gravity compensation
                self.tau_prev = self._gravity_torque(q, [i for i in range(2) if decisions[i].in_contact])
            w_dist = None
            if self.observer is not None:
                w_dist = self._observe(t, applied, ref, decisions)
            prob = self.assembly.build(q, v, ref, decisions, self.F_prev, self.tau_prev, w_dist)
            compiled = False
            if self.use_plain_formulation or self.form != "reduced":
                qp = prob.build(self.form)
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
        if compiled and self.cfg.solver.equality_fast_path and self._kkt_wait > 0:
            self._kkt_wait -= 1
        elif compiled and self.cfg.solver.equality_fast_path:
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
            else:
                self._kkt_wait = self.cfg.solver.equality_fast_path_retry_ticks - 1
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
        tube, recovery = self.cfg.tube_replan.enabled, self.cfg.recovery.enabled
        walking = (tube or recovery) and (isinstance(reference, WalkingPlan)
                                          and not reference.is_finished(reference.rel_time(st.utime)))
        if tube and walking and st.touchdown_foot < 0:
            st.replan_request = tube_replan_due(reference, st.utime, kin.p_W_com, kin.v_W_com,
                                                self.cfg.tube_replan, self._tube_request_utime)
            if st.replan_request:
                self._tube_request_utime = st.utime
        elif recovery and not walking and d0.in_contact and d1.in_contact:
            st.replan_request = self._recovery_due(st.utime)
        st.p_world_com_desired = ref.p_com
        st.p_world_com_measured = kin.p_W_com.copy()
        st.a_world_com_desired = ref.comdd
        sw = ref.swing[0] if ref.swing[0] is not None else ref.swing[1]
        st.p_world_swing_desired = sw.p.copy() if sw is not None else np.zeros(3)
        if self.observer is not None:
            st.disturbance_wrench = self.observer.w_hat.copy()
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
                cmd = self._command(state, q, v, qdd, self._clip_tau(tau), st.contact)
                self.tau_prev = cmd.tau.copy()
                self.F_prev[:] = 0.0
                self.assembly.structure(prob.contacts, self.F_prev)["F_prev"][:] = F
                self.last_command = cmd
                self._applied_ok = True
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
            target = self._stand_target if reference is None else reference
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

    def _clip_tau(self, tau: np.ndarray) -> np.ndarray:
        """np.clip(tau, -tau_max, tau_max), without np.clip's Python-level overhead (same min(max()))."""
        return np.minimum(np.maximum(tau, self._tau_min), self.tau_max)

    def _predict(self, q, v, t):
        """(q, v, t) predict_ticks ahead: v + h qdd*, q integrated with v + h qdd* / 2 (qdd* the last
        solution's, which the robot executes until this tick's command is applied)."""
        h = self.cfg.predict_ticks * self.cfg.dt
        qdd = self.last_solution[0]
        v_p = v + h * qdd
        q_p = pin.integrate(self.robot.model, q, h * (v + 0.5 * h * qdd))
        return q_p, v_p, t + h

    def _command(self, state, q, v, qdd, tau, contact: tuple[bool, bool]) -> Command:
        """QP torque, plus explicit stance-leg damping about the QP's planned velocity (IV-E).
        q, v: the state the QP was solved for (the measured one, or its prediction)."""
        kd = self._kd_stance[contact].copy()
        vj = v[6:]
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
                       q[7:].copy(), vj + qdd[6:] * self.cfg.dt)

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
