"""Pure core of the joint-PD stand service.

Holds the model's nominal standing posture with joint-space PD, computed by the simulator from
the gains in the command (tau = kp (q_d - q) + kd (v_d - v)), plus a constant feedforward that
holds the nominal posture against gravity in double support (static_double_support_torques).
It only proves the process plumbing; the paper's balance comes from the QP controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.common import atlas_model
from services.common.state import NUM_JOINTS, RobotState


@dataclass(frozen=True)
class StandPDGains:
    kp_leg: float = 3000.0  # [N m / rad]
    kd_leg: float = 60.0  # [N m s / rad]
    kp_upper: float = 3000.0  # back, neck, arms [N m / rad]
    kd_upper: float = 30.0  # [N m s / rad]


@dataclass
class JointCommand:
    """Arrays in JOINT_NAMES order (N m, N m/rad, N m s/rad, rad, rad/s)."""

    tau: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    q_desired: np.ndarray
    v_desired: np.ndarray


def static_double_support_torques(q: np.ndarray) -> np.ndarray:
    """Joint torques that hold configuration q at rest on both soles.

    Static floating-base dynamics g(q) = S^T tau + J_c^T F (paper Sec. III-A with qdd = v = 0):
    the 6 base rows fix the total contact wrench; we take the minimum-norm F that meets them
    (an even split between the feet in the nominal posture), then tau from the 30 joint rows.
    """
    import pinocchio as pin

    from services.common import pin_model

    model = pin_model.load_model()
    data = model.createData()
    g = pin.computeGeneralizedGravity(model, data, q)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = np.vstack([
        pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        for fid in pin_model.sole_frame_ids()
    ])  # fmt: skip
    F = np.linalg.lstsq(J[:, :6].T, g[:6], rcond=None)[0]
    return g[6:] - J[:, 6:].T @ F


class StandPD:
    def __init__(self, gains: StandPDGains = StandPDGains()):
        names = atlas_model.JOINT_NAMES
        assert len(names) == NUM_JOINTS
        nominal = atlas_model.nominal_standing_q()
        self.q_desired = np.array([nominal.get(n, 0.0) for n in names])
        is_leg = np.array([("_leg_" in n) for n in names])
        self.kp = np.where(is_leg, gains.kp_leg, gains.kp_upper)
        self.kd = np.where(is_leg, gains.kd_leg, gains.kd_upper)
        self.v_desired = np.zeros(NUM_JOINTS)
        self.tau_ff = static_double_support_torques(atlas_model.nominal_configuration())

    def step(self, state: RobotState) -> JointCommand:
        state.validate()
        return JointCommand(self.tau_ff, self.kp, self.kd, self.q_desired, self.v_desired)
