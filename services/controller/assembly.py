"""The inverse-dynamics QP of Section III assembled from a list of tasks.

Each term of the cost (III-B) is a task object that writes its own rows into a slice of
preallocated buffers; `Assembly.build` loops over the lists and hands the stacked blocks to the
formulation (formulation.IdProblem: reduced or full form, plain numpy or the compiled kernel).
Adding a task is one class here and one entry in a list.

    acceleration tasks, rows on qdd (A_q, b_q, w_q):   ComAcceleration, TorsoOrientation,
                                                       FootMotion(left), FootMotion(right)
    joint-space task, a diagonal on qdd:               JointSpace (posture PD, joint-limit push-back)
    wrench tasks, rows on F (A_F, b_F, w_F):           CentroidalForce, CentroidalTorque,
                                                       CenterOfPressure, WeightDistribution
    diagonals on F and tau:                            WrenchRegularisation, TorqueRegularisation
    constraints on F:                                  WrenchLimits (Fz bounds, CoP in the sole,
                                                       the sole's contact wrench cone)

Every task writes whole rows (or the same entries of a per-contact-structure buffer each tick), so
buffers are reused without clearing. A row's weight is the paper's w_k squared (config.Weights):
the cost is sum_k w_k^2 ||A_k X - b_k||^2.
"""

from __future__ import annotations

import numpy as np

from services.common.constants import GRAVITY_MPS2
from services.controller import kernels, tasks
from services.controller.contact import FREE_PITCH, HEEL_STRIP, HOLD, SOLE, TOE, TOE_STRIP, FootDecision
from services.controller.formulation import IdProblem
from services.controller.references import TickReference

# Feet in contact (left, right) -> indices of the contact wrenches in the QP.
CONTACT_IDX = {(True, True): (0, 1), (True, False): (0,), (False, True): (1,), (False, False): ()}
MAX_ACC_ROWS = 18  # COM 3 + torso 3 + two feet x 6


class Tick:
    """What the tasks read at one tick: the kinematics, the reference and the contact decisions
    (one instance, refilled every tick)."""

    __slots__ = ("kin", "ref", "dec", "q", "v", "contacts", "S", "w_dist")

    def __init__(self, kin):
        self.kin = kin
        self.ref: TickReference | None = None
        self.dec: list[FootDecision] = []
        self.q = self.v = None
        self.contacts: tuple = ()
        self.S: dict = {}  # the contact structure's buffers (Assembly.structure)
        self.w_dist: np.ndarray | None = None  # the unmodelled wrench [f; n] about the COM (disturbance.py)


# ---------------------------------------------------------------- acceleration tasks (rows on qdd)
class ComAcceleration:
    """III-B.1 with Jcom: J_com qdd = x**_com - Jcom' v (x**_com from the plan's policy or the
    balance PD), weight w_comdd."""

    name = "com_acceleration"

    def __init__(self, w2):
        self.w = w2.w_comdd

    def write(self, t: Tick, A, b, w) -> int:
        kin = t.kin
        A[0:3] = kin.J_com
        np.subtract(t.ref.comdd, kin.a_bias_com, out=b[0:3])
        w[0:3] = self.w
        return 3


class TorsoOrientation:
    """IV-C: the upper torso's angular acceleration = orientation PD on the plan's slerp."""

    name = "torso_orientation"

    def __init__(self, w2, gains):
        self.w, self.g = w2.w_utorso_wd, gains

    def write(self, t: Tick, A, b, w) -> int:
        kin, ref, g = t.kin, t.ref, self.g
        wd = tasks.orientation_pd(kin.R_W_torso, kin.w_W_torso, ref.R_torso, ref.w_torso, ref.wd_torso,
                                  g.kp_torso, g.kd_torso)
        A[0:3] = kin.J_W_torso_ang
        np.subtract(wd, kin.a_bias_W_torso_ang, out=b[0:3])
        w[0:3] = self.w
        return 3


class FootMotion:
    """One foot's acceleration rows (III-B.1, IV-B, IV-D, II-E).

    In contact: zero acceleration of the sole's reference point (its centre, or the heel / toe
    point on the sole x axis), the "heavy soft cost" w_stance_footdd, with angular rows that hold
    the foot (HOLD), roll it about its toe (TOE), keep the landing orientation while lightly loaded
    (TRACK, blended into HOLD), or leave its pitch free (FREE_PITCH, 2 rows). Swinging: PD on the
    spline sample (position and orientation), weight w_footdd, its angular rows ramped in over the
    first gains.swing_orientation_ramp of the swing. A late touchdown keeps reaching down. Neither
    (flight): no rows. Keeps the foot's last swing orientation as its landing target (R_landing)."""

    name = "foot_motion"

    def __init__(self, foot: int, w2, gains, late_reach_velocity: float, compiled: bool = False):
        self.foot = foot
        self.compiled = compiled  # kernels.stance_rows: a stance foot held (or on its toe) at the sole centre
        self.w_stance, self.w_swing = w2.w_stance_footdd, w2.w_footdd
        self.g = gains
        self.late_v = np.array([0.0, 0.0, -late_reach_velocity])
        self.toe_acc = np.array([0.0, gains.toe_off_pitch_acc, 0.0])
        self.slip_only = gains.stance_foot_damping == "slip"
        self.R_landing: np.ndarray | None = None
        self._z3 = np.zeros(3)

    def swing_angular_factor(self, ref: TickReference, d: FootDecision) -> float:
        """Share of w_footdd on the swing foot's angular rows (gains.swing_orientation_ramp)."""
        ramp = self.g.swing_orientation_ramp
        if ramp <= 0.0 or d.in_contact or ref.swing[self.foot] is None or d.late:
            return 1.0
        return min(1.0, float(ref.swing_progress[self.foot]) / ramp)

    def write(self, t: Tick, A, b, w) -> int:
        i, kin, g = self.foot, t.kin, self.g
        d = t.dec[i]
        J6, b6, v6, R = kin.J_W_foot[i], kin.a_bias_W_foot[i], kin.v_W_foot[i], kin.R_W_foot[i]
        if d.in_contact:
            ws = self.w_stance
            mode = _STANCE_MODES.get(d.angular) if self.compiled and d.ref_x == 0.0 else None
            if mode is not None:
                n = kernels.stance_rows(J6, b6, v6, R, mode, self.slip_only, g.kd_stance_foot,
                                        g.toe_off_pitch_acc, A, b)
                w[0:n] = ws
                return n
            if d.ref_x != 0.0:
                r_W = R[:, 0] * d.ref_x
                Jp, bp = tasks.point_rows(J6, b6, v6[3:], r_W)
                v_point = v6[:3] + tasks.cross(v6[3:], r_W)
            else:
                Jp, bp, v_point = J6[:3], b6[:3], v6[:3]
            A[0:3] = Jp
            if self.slip_only:  # damp the sole's slip only: sliding in its plane, spin about its normal
                n = R[:, 2]
                v_point = v_point - n * (n @ v_point)
            b[0:3] = -g.kd_stance_foot * v_point - bp
            w[0:3] = ws
            if d.angular == FREE_PITCH:  # angular rows about the sole x and z axes: pitch left to the ground
                Rt = R.T[[0, 2]]
                A[3:5] = Rt @ J6[3:]
                b[3:5] = -Rt @ b6[3:]
                if self.slip_only:  # and its spin about the sole normal damped (a toe or heel edge)
                    b[4] -= g.kd_stance_foot * (R[:, 2] @ v6[3:])
                w[3:5] = ws
                return 5
            A[3:6] = J6[3:]
            w_damp = v6[3:]
            if self.slip_only:
                w_damp = R[:, 2] * (R[:, 2] @ w_damp)
            if d.angular == HOLD:
                b[3:6] = -g.kd_stance_foot * w_damp - b6[3:]
            elif d.angular == TOE:
                b[3:6] = R @ self.toe_acc - b6[3:]
            else:  # TRACK: the lightly loaded landing foot keeps its landing orientation (IV-D)
                R_star = self.R_landing if self.R_landing is not None else R
                wd = tasks.orientation_pd(R, v6[3:], R_star, self._z3, self._z3, g.kp_swing, g.kd_swing)
                hold = -g.kd_stance_foot * w_damp
                b[3:6] = d.track_blend * wd + (1.0 - d.track_blend) * hold - b6[3:]
            w[3:6] = ws
            return 6
        s = t.ref.swing[i]
        if s is None:
            return 0  # neither scheduled to swing nor in contact (flight): no foot task
        p_star, v_star, a_star = s.p, s.v, s.a
        if d.late:  # late touchdown: keep reaching down from where the foot is
            v_star = self.late_v
            p_star = np.array([s.p[0], s.p[1], kin.p_W_foot[i][2]])
            a_star = self._z3
        A[0:6] = J6
        a_lin = tasks.linear_pd(kin.p_W_foot[i], v6[:3], p_star, v_star, a_star, g.kp_swing, g.kd_swing)
        b[0:3] = a_lin - b6[:3]
        b[3:6] = tasks.orientation_pd(R, v6[3:], s.R, s.w, s.wd, g.kp_swing, g.kd_swing) - b6[3:]
        w[0:3] = self.w_swing
        w[3:6] = self.w_swing * self.swing_angular_factor(t.ref, d)
        self.R_landing = s.R
        return 6


_STANCE_MODES = {HOLD: kernels.STANCE_HOLD, TOE: kernels.STANCE_TOE}  # the modes kernels.stance_rows takes


# ---------------------------------------------------------------- joint space (diagonal on qdd)
class JointSpace:
    """Astate: qdd_j* = kp (q_nom - q) - kd v on the joints (posture, weight w_qdd, w_qdd_legs; the
    floating base only regularised, w_base_qdd), plus the joint-limit push-back of IV-F on the
    joints near a limit: there the two quadratic terms combine (weights add, targets average)."""

    name = "joint_space"

    def __init__(self, robot, w2, gains, compiled: bool = False):
        nv = robot.nv
        legs = robot.leg_joint_mask(0) | robot.leg_joint_mask(1)
        self.g, self.w_limit = gains, w2.w_joint_limit
        self.kp = np.where(legs, gains.kp_posture_legs, gains.kp_posture)
        self.q_nom = robot.q_nominal[7:].copy()
        self.q_upper = robot.q_upper
        # the push-back's lower limits, the knees' raised to gains.knee_soft_limit_rad
        self.q_lo = robot.q_lower.copy()
        for j, name in enumerate(robot.joint_names):
            if name.endswith("_leg_kny"):
                self.q_lo[j] = max(robot.q_lower[j], gains.knee_soft_limit_rad)
        self.q_range = robot.q_upper - self.q_lo
        wq = np.full(nv, w2.w_qdd)
        wq[:6] = w2.w_base_qdd
        wq[6:][legs] = w2.w_qdd_legs
        wq.flags.writeable = False  # shared by every tick unless a joint limit is near
        self.wq_diag = wq
        self.qdd_star = np.zeros(nv)
        self._tmp = np.zeros(nv - 6)
        self._wq_near = np.zeros(nv)  # the compiled path's weights on a tick near a joint limit
        self.compiled = compiled  # kernels.posture_targets instead of the numpy form

    def write(self, t: Tick) -> tuple[np.ndarray, np.ndarray]:
        """(qdd*, wq_diag) of this tick."""
        g = self.g
        qj, vj = t.q[7:], t.v[6:]
        qs, tmp = self.qdd_star[6:], self._tmp
        # The push-back is active where the normalised position s is within the margin of a limit
        # (the test of tasks.joint_limit_acc, evaluated in full only then; the kernel does both).
        if self.compiled:
            try:
                near = kernels.posture_targets(t.q, t.v, self.q_nom, self.kp, g.kd_posture, self.q_lo,
                                               self.q_range, g.joint_limit_margin, g.joint_limit_gain,
                                               g.joint_limit_max_acc, self.w_limit, self.wq_diag, qs,
                                               self._wq_near)
                return self.qdd_star, (self._wq_near if near else self.wq_diag)
            except TypeError:  # arrays of another type than compiled for (read-only, other dtype)
                pass
        np.subtract(self.q_nom, qj, out=tmp)
        np.multiply(self.kp, tmp, out=qs)
        np.multiply(g.kd_posture, vj, out=tmp)
        qs -= tmp
        np.subtract(qj, self.q_lo, out=tmp)
        tmp /= self.q_range
        if not (tmp.min() < g.joint_limit_margin or tmp.max() > 1.0 - g.joint_limit_margin):
            return self.qdd_star, self.wq_diag
        push, active = tasks.joint_limit_acc(qj, self.q_lo, self.q_upper, g.joint_limit_gain,
                                             g.joint_limit_margin, g.joint_limit_max_acc)
        wq_diag = self.wq_diag.copy()
        wj = wq_diag[6:]
        tot = wj + active * self.w_limit
        qs[:] = (wj * qs + active * self.w_limit * push) / tot
        wq_diag[6:] = tot
        return self.qdd_star, wq_diag


# ---------------------------------------------------------------- wrench tasks (rows on F)
class CentroidalForce:
    """AcomF (III-B.2): sum_i R_i f_i = m (x**_com + g), weight w_comF."""

    name = "centroidal_force"

    def __init__(self, w2, mass: float):
        self.w, self.mass = w2.w_comF, mass
        self.g_vec = np.array([0.0, 0.0, GRAVITY_MPS2])

    def max_rows(self, nc: int) -> int:
        return 3 if nc else 0

    def write(self, t: Tick, A, b, w) -> int:
        if not t.contacts:
            return 0
        for k, i in enumerate(t.contacts):
            A[0:3, 6 * k : 6 * k + 3] = t.kin.R_W_foot[i]
        np.add(t.ref.comdd, self.g_vec, out=b[0:3])
        b[0:3] *= self.mass
        if t.w_dist is not None:  # the feet make up for the unmodelled force
            b[0:3] -= t.w_dist[:3]
        w[0:3] = self.w
        return 3


class CentroidalTorque:
    """AcomTau (III-B.2): sum_i [R_i m_i + (p_i - x_com) x R_i f_i] = -kd_angular_momentum k (the
    desired rate of the centroidal angular momentum, damping it), weight w_comTau."""

    name = "centroidal_torque"

    def __init__(self, w2, gains, compiled: bool = False):
        self.w, self.kd = w2.w_comTau, gains.kd_angular_momentum
        self.compiled = compiled  # kernels.centroidal_torque_rows instead of the numpy form

    def max_rows(self, nc: int) -> int:
        return 3 if nc else 0

    def write(self, t: Tick, A, b, w) -> int:
        if not t.contacts:
            return 0
        kin = t.kin
        if self.compiled:
            try:
                kernels.centroidal_torque_rows(kin.R_W_foot, kin.p_W_foot, kin.p_W_com, t.S["idx"], kin.k_com,
                                               self.kd, self.w, A, b, w)
                if t.w_dist is not None:
                    b[0:3] -= t.w_dist[3:]
                return 3
            except TypeError:  # arrays of another type than compiled for: the numpy form below
                pass
        c = kin.p_W_com
        for k, i in enumerate(t.contacts):
            R = kin.R_W_foot[i]
            A[0:3, 6 * k : 6 * k + 3] = tasks.skew_times(kin.p_W_foot[i] - c, R)
            A[0:3, 6 * k + 3 : 6 * k + 6] = R
        np.multiply(-self.kd, kin.k_com, out=b[0:3])
        if t.w_dist is not None:  # and for the unmodelled moment
            b[0:3] -= t.w_dist[3:]
        w[0:3] = self.w
        return 3


class CenterOfPressure:
    """Acop (III-B.3), per foot in contact, sole frame: p*_x Fz + My = 0, p*_y Fz - Mx = 0 (the
    desired CoP from the contact decision), weight w_cop."""

    name = "center_of_pressure"

    def __init__(self, w2):
        self.w = w2.w_cop
        self.tpl = tasks.cop_rows(np.zeros(2))[0]

    def max_rows(self, nc: int) -> int:
        return 2 * nc

    def write(self, t: Tick, A, b, w) -> int:
        for k, i in enumerate(t.contacts):
            c6, r = 6 * k, 2 * k
            A[r : r + 2, c6 : c6 + 6] = self.tpl
            cop = t.dec[i].cop
            A[r, c6 + 2] = cop[0]
            A[r + 1, c6 + 2] = cop[1]
            b[r : r + 2] = 0.0
            w[r : r + 2] = self.w
        return 2 * len(t.contacts)


class WeightDistribution:
    """Aw (III-B.4), double support: (1 - w*) Fz_l - w* Fz_r = 0, weight w_w; its weight is 0 when
    the reference leaves the distribution free (weight_left None)."""

    name = "weight_distribution"

    def __init__(self, w2):
        self.w = w2.w_w

    def max_rows(self, nc: int) -> int:
        return 1 if nc == 2 else 0

    def write(self, t: Tick, A, b, w) -> int:
        if len(t.contacts) != 2:
            return 0
        wl = t.ref.weight_left
        A[0, 2], A[0, 8] = (0.5, -0.5) if wl is None else (1.0 - wl, -wl)
        b[0] = 0.0
        w[0] = 0.0 if wl is None else self.w
        return 1


# ---------------------------------------------------------------- diagonals on F and tau
class WrenchRegularisation:
    """w_regF ||F||^2 + w_Fd ||F - F_prev||^2 as one diagonal term towards
    F* = w_Fd F_prev / (w_regF + w_Fd)."""

    name = "wrench_regularisation"

    def __init__(self, w2):
        self.w = w2.w_regF + w2.w_Fd
        self.scale = w2.w_Fd / (w2.w_regF + w2.w_Fd)

    def write(self, t: Tick, F_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        S = t.S
        np.multiply(self.scale, F_prev, out=S["F_star"])
        return S["F_star"], S["wF_diag"]


class TorqueRegularisation:
    """w_regTau ||tau||^2 + w_Taud ||tau - tau_prev||^2 as one diagonal term towards
    tau* = w_Taud tau_prev / (w_regTau + w_Taud)."""

    name = "torque_regularisation"

    def __init__(self, w2, na: int):
        self.wtau = np.full(na, w2.w_regTau + w2.w_Taud)
        self.scale = w2.w_Taud / (w2.w_regTau + w2.w_Taud)
        self.tau_star = np.zeros(na)

    def write(self, tau_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        np.multiply(self.scale, tau_prev, out=self.tau_star)
        return self.tau_star, self.wtau


# ---------------------------------------------------------------- constraints on F
class WrenchLimits:
    """III-C per foot in contact (tasks.wrench_constraints): fz_min <= Fz <= the contact decision's
    fz_max (the ramps), CoP inside the sole less cop_margin (its x range narrowed to the decision's
    heel-strike / toe-off strip, its y range on a toe push-off), and the contact wrench cone of the
    part of the sole that touches (its four corners' friction polygons at mu): the whole sole, or,
    with contact.strip_wrench_cone, while the foot pitches on its toe or heel (II-E) that strip
    only, so the QP does not ask a lifted heel or toe for a yaw moment or friction. The cones are
    computed once here."""

    name = "wrench_limits"

    def __init__(self, contact_cfg, d_lo: np.ndarray, d_hi: np.ndarray, sole_length: float,
                 sole_width: float):
        self.d_lo, self.d_hi = d_lo, d_hi
        cc = contact_cfg
        L, m = sole_length, cc.cop_margin_m
        # The strips as the contact decisions bound the CoP (contact.ContactManager), grown by the
        # CoP margin to the sole's edge: toe [L/2 - toe - 2m, L/2], heel [-L/2, -L/2 + heel + 2m].
        toe, heel = cc.toe_support_length_m + 2 * m, cc.heel_support_length_m + 2 * m
        self.cone = tasks.contact_wrench_cone(L, sole_width, cc.mu)
        self.cones = {SOLE: self.cone, TOE_STRIP: self.cone, HEEL_STRIP: self.cone}
        if cc.strip_wrench_cone:
            strips = {TOE_STRIP: (toe, 0.5 * (L - toe)), HEEL_STRIP: (heel, -0.5 * (L - heel))}
            for key, (length, xc) in strips.items():
                self.cones[key] = tasks.contact_wrench_cone(length, sole_width, cc.mu, x_centre=xc)
        assert len({c.shape for c in self.cones.values()}) == 1, "a strip's cone has the sole's face count"
        self.C1, self.l1, self.u1 = tasks.wrench_constraints(self.cone, cc.fz_min, 1.0, d_lo, d_hi)
        self.r1 = self.C1.shape[0]
        self.r_cone = self.r1 - self.cone.shape[0]  # the first cone row of a foot's block

    def write(self, t: Tick):
        S, r1 = t.S, self.r1
        u_F, C_F, support = S["u_F_tick"], S["C_F"], S["support"]
        for k, i in enumerate(t.contacts):
            d, r = t.dec[i], r1 * k
            if d.support != support[k]:  # the cone rows change only when the touching strip does
                C_F[r + self.r_cone : r + r1, 6 * k : 6 * k + 6] = self.cones[d.support]
                support[k] = d.support
            u_F[r + tasks.ROW_FZ] = d.fz_max
            C_F[r + tasks.ROW_COP_X_MIN, 6 * k + 2] = max(self.d_lo[0], d.cop_x_min)  # (toe push-off)
            C_F[r + tasks.ROW_COP_X_MAX, 6 * k + 2] = min(self.d_hi[0], d.cop_x_max)  # (heel strike)
            C_F[r + tasks.ROW_COP_Y_MAX, 6 * k + 2] = -min(self.d_hi[1], d.cop_y_abs_max)  # (toe push-off)
            C_F[r + tasks.ROW_COP_Y_MIN, 6 * k + 2] = -max(self.d_lo[1], -d.cop_y_abs_max)
        return C_F, S["l_F"], u_F, S["pat"]


class Assembly:
    """The task lists and the per-structure buffers; `build` writes one tick's IdProblem."""

    def __init__(self, robot, kin, cfg, w2, d_lo: np.ndarray, d_hi: np.ndarray, tau_max: np.ndarray):
        g = cfg.gains
        self.kin, self.nv, self.na = kin, robot.nv, robot.na
        self.tau_max, self.tau_min = tau_max, -tau_max
        self.tick = Tick(kin)
        self.feet = [FootMotion(i, w2, g, cfg.contact.late_reach_velocity, cfg.solver.compiled)
                     for i in range(2)]
        self.acceleration_tasks = [ComAcceleration(w2), TorsoOrientation(w2, g), *self.feet]
        self.joint_space = JointSpace(robot, w2, g, cfg.solver.compiled)
        self.wrench_tasks = [CentroidalForce(w2, robot.mass), CentroidalTorque(w2, g, cfg.solver.compiled),
                             CenterOfPressure(w2), WeightDistribution(w2)]
        self.wrench_reg = WrenchRegularisation(w2)
        self.torque_reg = TorqueRegularisation(w2, robot.na)
        self.wrench_limits = WrenchLimits(cfg.contact, d_lo, d_hi, robot.sole_length, robot.sole_width)
        self.wF_diag_value = w2.w_regF + w2.w_Fd
        self._A_q = np.zeros((MAX_ACC_ROWS, robot.nv))
        self._b_q = np.zeros(MAX_ACC_ROWS)
        self._w_q = np.zeros(MAX_ACC_ROWS)
        self._struct: dict = {}
        self._h_eff = np.zeros(robot.nv)
        self._h_tmp = np.zeros(robot.nv)

    def structure(self, contacts: tuple, F_prev: np.ndarray) -> dict:
        """Per contact configuration, built once: the wrench rows' buffers, the constraint rows and
        their pattern, views of the stacked sole Jacobians and of the last wrenches."""
        if contacts in self._struct:
            return self._struct[contacts]
        nc = len(contacts)
        nF = 6 * nc
        lim = self.wrench_limits
        r1 = lim.r1
        C_F = np.zeros((r1 * nc, nF))
        pat = np.zeros((r1 * nc, nF), dtype=bool)
        for k in range(nc):
            C_F[r1 * k : r1 * k + r1, 6 * k : 6 * k + 6] = lim.C1
            pat[r1 * k : r1 * k + r1, 6 * k : 6 * k + 6] = True
        kf = sum(task.max_rows(nc) for task in self.wrench_tasks)
        J = self.kin.J_local_foot
        if contacts == (0, 1):  # contacts in order: the stacked blocks are plain views
            Jc, Fp = J.reshape(12, self.nv), F_prev.reshape(12)
        elif nc == 1:
            Jc, Fp = J[contacts[0]], F_prev[contacts[0]]
        else:
            Jc, Fp = J[:0].reshape(0, self.nv), F_prev[:0].reshape(0)
        u_F = np.tile(lim.u1, nc)
        S = dict(C_F=C_F, pat=pat, support=[SOLE] * nc, l_F=np.tile(lim.l1, nc), u_F=u_F, u_F_tick=u_F.copy(),
                 A_F=np.zeros((kf, nF)), b_F=np.zeros(kf), w_F=np.zeros(kf),
                 wF_diag=np.full(nF, self.wF_diag_value), F_star=np.zeros(nF), nF=nF, Jc=Jc, F_prev=Fp,
                 idx=np.array(contacts, dtype=np.int64))
        self._struct[contacts] = S
        return S

    def build(self, q, v, ref: TickReference, dec: list[FootDecision], F_prev: np.ndarray,
              tau_prev: np.ndarray, w_dist: np.ndarray | None = None) -> IdProblem:
        """Cost blocks (III-B) and constraints (III-C) of this tick from the task lists. w_dist: an
        external wrench [f; n] (world axes, about the COM) the model does not have, or None."""
        t = self.tick
        t.ref, t.dec, t.q, t.v, t.w_dist = ref, dec, q, v, w_dist
        contacts = t.contacts = CONTACT_IDX[(bool(dec[0].in_contact), bool(dec[1].in_contact))]
        S = t.S = self.structure(contacts, F_prev)
        A_q, b_q, w_q = self._A_q, self._b_q, self._w_q
        r = 0
        for task in self.acceleration_tasks:
            r += task.write(t, A_q[r:], b_q[r:], w_q[r:])
        qdd_star, wq_diag = self.joint_space.write(t)
        A_F, b_F, w_F = S["A_F"], S["b_F"], S["w_F"]
        rf = 0
        for task in self.wrench_tasks:
            rf += task.write(t, A_F[rf:], b_F[rf:], w_F[rf:])
        F_star, wF_diag = self.wrench_reg.write(t, S["F_prev"])
        tau_star, wtau = self.torque_reg.write(tau_prev)
        C_F, l_F, u_F, pat = self.wrench_limits.write(t)
        h = self.kin.h if w_dist is None else self.external_wrench_h(w_dist)
        return IdProblem(M=self.kin.M, h=h, Jc=S["Jc"], A_q=A_q[:r], b_q=b_q[:r], w_q=w_q[:r],
                         wq_diag=wq_diag, qdd_star=qdd_star, A_F=A_F[:rf], b_F=b_F[:rf], w_F=w_F[:rf],
                         wF_diag=wF_diag, F_star=F_star, wtau=wtau, tau_star=tau_star,
                         tau_min=self.tau_min, tau_max=self.tau_max, C_F=C_F, l_F=l_F,
                         u_F=u_F, C_F_pattern=pat, contacts=contacts)

    def external_wrench_h(self, w_dist: np.ndarray) -> np.ndarray:
        """h - J_com' f - J_torso' n: the bias of M qdd + h = S tau + J' F with the wrench [f; n]
        acting on the robot, f spread over the links by their masses (through the COM Jacobian), n
        on the upper torso (its world angular Jacobian). Its floating-base rows are the centroidal
        dynamics with that wrench about the COM, whichever body n acts on."""
        kin, h, tmp = self.kin, self._h_eff, self._h_tmp
        np.matmul(kin.J_com.T, w_dist[:3], out=tmp)
        np.subtract(kin.h, tmp, out=h)
        np.matmul(kin.J_W_torso_ang.T, w_dist[3:], out=tmp)
        h -= tmp
        return h
