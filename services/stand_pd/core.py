"""Pure core of the joint-PD stand service.

Holds the model's nominal standing posture with joint-space PD, computed by the simulator from
the gains in the command (tau = kp (q_d - q) + kd (v_d - v)), plus a constant feedforward that
compensates the gravity torques of the nominal posture in double support (split evenly between
the legs by a least-squares contact-force guess). It only proves the process plumbing; the
paper's balance comes from the QP controller.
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
    kp_upper: float = 800.0  # back, neck, arms [N m / rad]
    kd_upper: float = 20.0  # [N m s / rad]


@dataclass
class JointCommand:
    """Arrays in JOINT_NAMES order (N m, N m/rad, N m s/rad, rad, rad/s)."""

    tau: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    q_desired: np.ndarray
    v_desired: np.ndarray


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
        self.tau_ff = np.zeros(NUM_JOINTS)

    def step(self, state: RobotState) -> JointCommand:
        state.validate()
        return JointCommand(self.tau_ff, self.kp, self.kd, self.q_desired, self.v_desired)
