"""The robot as the controller sees it, and the pinocchio quantities of one tick.

`RobotModel` gathers what the QP needs from the model definition (frames, limits, sole size,
nominal posture); `Kinematics.update(q, v)` computes every pinocchio quantity of a tick exactly
once (computeAllTerms: M, nle, joint Jacobians, Jcom, Ag, and data.a with zero qdd, so the bias
accelerations J'v need no extra pass) into preallocated arrays.

Frames: p_W_* / R_W_* in the world; foot Jacobians both LOCAL (sole frame, for the wrenches
J^T F of Section III-A) and world-aligned (for Cartesian tasks, eq. (1)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
LOCAL = pin.ReferenceFrame.LOCAL


@dataclass
class RobotModel:
    model: pin.Model
    foot_frames: tuple[str, str]  # sole frames (left, right): origin at the sole centre, bottom face
    torso_frame: str  # upper torso (IV-C)
    pelvis_frame: str
    effort_limit: np.ndarray  # (na,) [N m]
    q_lower: np.ndarray  # (na,) [rad]
    q_upper: np.ndarray  # (na,) [rad]
    q_nominal: np.ndarray  # (nq,) nominal standing configuration
    sole_length: float  # [m] along the sole x axis
    sole_width: float  # [m] along the sole y axis
    joint_names: tuple[str, ...] = ()

    @property
    def nv(self) -> int:
        return self.model.nv

    @property
    def na(self) -> int:
        return self.model.nv - 6

    @property
    def mass(self) -> float:
        return float(sum(i.mass for i in self.model.inertias))

    def leg_joint_mask(self, foot: int) -> np.ndarray:
        """(na,) bool: actuated joints on the chain from the pelvis to the given foot's sole frame."""
        fid = self.model.getFrameId(self.foot_frames[foot])
        jid = self.model.frames[fid].parentJoint
        mask = np.zeros(self.model.nv, dtype=bool)
        while jid > 1:  # 0 universe, 1 free-flyer
            j = self.model.joints[jid]
            mask[j.idx_v : j.idx_v + j.nv] = True
            jid = self.model.parents[jid]
        return mask[6:]


def atlas_robot_model() -> RobotModel:
    """The project's Atlas (services.common.atlas_model / pin_model)."""
    from services.common import atlas_model as am
    from services.common import pin_model

    lower, upper = am.position_limits()
    return RobotModel(
        model=pin_model.load_model(),
        foot_frames=tuple(pin_model.SOLE_FRAMES),
        torso_frame=am.TORSO_LINK,
        pelvis_frame=am.PELVIS_LINK,
        effort_limit=am.effort_limits(),
        q_lower=lower,
        q_upper=upper,
        q_nominal=am.nominal_configuration(),
        sole_length=am.FOOT_SOLE.length,
        sole_width=am.FOOT_SOLE.width,
        joint_names=tuple(am.JOINT_NAMES),
    )


class Kinematics:
    """Per-tick pinocchio quantities. Call update(q, v) once per tick, then read the attributes.

    The Cartesian task Jacobians and their bias accelerations are stacked in one buffer each, in the
    order the QP stacks its acceleration rows (III-B.1): `J_task` (18, nv) = [J_com (3); upper-torso
    angular (3); left foot [linear; angular] (6); right foot (6)] and `a_task` (18,) likewise, so that
    the usual tick (every foot a 6-row task) uses them as they are. The named attributes (J_com,
    J_W_torso_ang, J_W_foot, a_bias_*) are views into these stacks: valid until the next update.
    """

    def __init__(self, robot: RobotModel, joint_damping_scale: float = 0.0):
        self.robot = robot
        m = robot.model
        self.model = m
        self.data = m.createData()
        self.foot_ids = tuple(m.getFrameId(f) for f in robot.foot_frames)
        self.torso_id = m.getFrameId(robot.torso_frame)
        nv = m.nv
        self.mass = robot.mass
        self.J_task = np.zeros((18, nv))
        self.a_task = np.zeros(18)
        # Feet (index 0 left, 1 right).
        self.R_W_foot = np.zeros((2, 3, 3))
        self.p_W_foot = np.zeros((2, 3))
        self.J_local_foot = np.zeros((2, 6, nv))  # sole-frame Jacobian (twist in the sole frame)
        self.J_W_foot = self.J_task[6:18].reshape(2, 6, nv)  # world-aligned: [linear; angular] in world axes
        self.a_bias_W_foot = self.a_task[6:18].reshape(2, 6)  # classical J'v, world axes
        self.v_W_foot = np.zeros((2, 6))  # [linear; angular] world axes
        # Upper torso.
        self.R_W_torso = np.eye(3)
        self.J_W_torso_ang = self.J_task[3:6]
        self.a_bias_W_torso_ang = self.a_task[3:6]
        self.w_W_torso = np.zeros(3)
        # COM and centroidal momentum.
        self.p_W_com = np.zeros(3)
        self.v_W_com = np.zeros(3)
        self.J_com = self.J_task[0:3]
        self.a_bias_com = self.a_task[0:3]
        self.k_com = np.zeros(3)  # centroidal angular momentum [N m s]
        self.M = np.zeros((nv, nv))
        self.h = np.zeros(nv)
        # Optionally the joints' viscous damping D (the model's <dynamics damping>, 0.1-0.2 N m s/rad)
        # enters the equation of motion M qdd + h = S tau + J^T F as part of h (h += scale D v). On a
        # swing foot (~0.01 kg m^2) the ankle's damping torque at a few rad/s is of the size of the whole
        # orientation-tracking torque: left out, it tilted the landing foot toe-up by 0.15 rad.
        self._damping = joint_damping_scale * np.asarray(self.model.damping, dtype=float)
        self._use_damping = joint_damping_scale != 0.0
        self._h_damp = np.zeros(nv)  # D v buffer (no allocation per tick)
        # Views used by update(): the world-aligned foot Jacobians are R @ (local linear, local angular),
        # computed for both feet and both halves in one batched product.
        self._R4 = self.R_W_foot[:, None]  # (2, 1, 3, 3)
        self._Jl4 = self.J_local_foot.reshape(2, 2, 3, nv)
        self._JW4 = self.J_task[6:18].reshape(2, 2, 3, nv)
        self._Jt = np.zeros((6, nv))
        # pinocchio's Data members as numpy views, fetched once: each attribute access (d.com[0],
        # d.oMf[id].rotation, ...) builds a new view, ~1-2 us apiece at 1 kHz; the views follow the
        # Data's storage, which pinocchio writes in place (tests/controller/test_tasks.py checks it)
        d = self.data
        self._d_M, self._d_nle, self._d_Jcom = d.M, d.nle, d.Jcom
        self._d_com, self._d_vcom, self._d_acom, self._d_k = d.com[0], d.vcom[0], d.acom[0], d.hg.angular
        self._d_R_foot = [d.oMf[fid].rotation for fid in self.foot_ids]
        self._d_p_foot = [d.oMf[fid].translation for fid in self.foot_ids]
        self._d_R_torso = d.oMf[self.torso_id].rotation

    def update(self, q: np.ndarray, v: np.ndarray) -> None:
        m, d = self.model, self.data
        pin.computeAllTerms(m, d, q, v)  # M, nle, J, Jcom, com, vcom, Ag, hg, data.a (qdd = 0)
        pin.updateFramePlacements(m, d)
        pin.centerOfMass(m, d, pin.KinematicLevel.ACCELERATION, False)  # acom with qdd = 0 (uses data.a)
        self.M[:] = self._d_M.T  # d.M is full, symmetric and column-major: its transpose is a plain copy
        self.h[:] = self._d_nle
        if self._use_damping:
            np.multiply(self._damping, v, out=self._h_damp)
            self.h += self._h_damp
        for i, fid in enumerate(self.foot_ids):
            self.R_W_foot[i] = self._d_R_foot[i]
            self.p_W_foot[i] = self._d_p_foot[i]
            self.J_local_foot[i] = pin.getFrameJacobian(m, d, fid, LOCAL)
            self.a_bias_W_foot[i] = pin.getFrameClassicalAcceleration(m, d, fid, LWA).vector
        np.matmul(self._R4, self._Jl4, out=self._JW4)  # J_W_foot = [R J_lin; R J_ang]
        np.matmul(self.J_W_foot, v, out=self.v_W_foot)
        self.R_W_torso[:] = self._d_R_torso
        self._Jt[:] = pin.getFrameJacobian(m, d, self.torso_id, LOCAL)
        np.matmul(self.R_W_torso, self._Jt[3:], out=self.J_W_torso_ang)
        self.a_bias_W_torso_ang[:] = pin.getFrameClassicalAcceleration(m, d, self.torso_id, LWA).angular
        np.dot(self.J_W_torso_ang, v, out=self.w_W_torso)
        self.p_W_com[:] = self._d_com
        self.v_W_com[:] = self._d_vcom
        self.J_com[:] = self._d_Jcom
        self.a_bias_com[:] = self._d_acom
        self.k_com[:] = self._d_k

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Generalized gravity g(q) (nv,). Separate pinocchio call: used by the fallback only."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()
