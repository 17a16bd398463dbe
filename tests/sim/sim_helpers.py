"""Scripted command publisher for the simulator tests: a joint PD that holds the nominal posture,
computed from ATLAS_GROUND_TRUTH, answering every tick (optionally with scripted faults)."""

from __future__ import annotations

import math

import numpy as np
from atlas_lcm import ground_truth_t, joint_command_t

from services.common import atlas_model as am
from services.common import lcm_util

Q_NOMINAL = am.nominal_configuration()[7:]
_LEGS_BACK = np.array([("_leg_" in n or n.startswith("back")) for n in am.JOINT_NAMES])
_HANDS = np.array(["wry2" in n for n in am.JOINT_NAMES])
# The sim applies kp and kd explicitly, so the light joints stay inside explicit stability at 1 ms
# (kd dt / I < 1, kp dt^2 / I < 1): effective inertia ~3e-3 kg m^2 at the wrists, 1e-4 at the hands.
KP = np.where(_LEGS_BACK, 2000.0, np.where(_HANDS, 5.0, 300.0))  # [N m / rad]
KD = np.where(_LEGS_BACK, 100.0, np.where(_HANDS, 0.05, 1.0))  # [N m s / rad]


def stand_command(tick: int, q_joints: np.ndarray, v_joints: np.ndarray) -> joint_command_t:
    """Pure torque command (kp = kd = 0 in the message) of a joint PD on the nominal posture,
    computed here from the ground-truth joint state (so it matters that the sim applies tau)."""
    msg = joint_command_t()
    msg.utime = tick * 1000
    msg.sensor_tick = tick
    msg.num_joints = am.NUM_JOINTS
    msg.tau_commanded = (KP * (Q_NOMINAL - q_joints) - KD * v_joints).tolist()
    msg.kp = [0.0] * am.NUM_JOINTS
    msg.kd = [0.0] * am.NUM_JOINTS
    msg.q_desired = Q_NOMINAL.tolist()
    msg.v_desired = [0.0] * am.NUM_JOINTS
    msg.source = "test_stand"
    return msg


def corrupt(msg: joint_command_t, fault: str) -> bytes:
    """Encoded command with one fault: nan, inf, wrong_size, stale, future, malformed."""
    if fault == "nan":
        msg.tau_commanded[3] = math.nan
    elif fault == "inf":
        msg.q_desired[20] = math.inf
    elif fault == "wrong_size":
        msg.num_joints = am.NUM_JOINTS - 1
        for name in ("tau_commanded", "kp", "kd", "q_desired", "v_desired"):
            setattr(msg, name, getattr(msg, name)[:-1])
    elif fault == "stale":
        msg.sensor_tick -= 5
    elif fault == "future":
        msg.sensor_tick += 3
    elif fault == "malformed":
        return msg.encode()[:-17]
    else:
        raise ValueError(fault)
    # A huge torque: if any of these were applied, the robot would visibly jerk.
    if fault in ("stale", "future"):
        msg.tau_commanded = [500.0] * am.NUM_JOINTS
    return msg.encode()


class StandCommander:
    """Subscribes to ATLAS_GROUND_TRUTH on `lc` and answers each tick with stand_command.

    faults: tick -> fault name, sent *before* the good answer for that tick (so the good one
    still arrives and the tick is not a timeout). stop_after: no answers for ticks > this.
    """

    def __init__(self, lc, faults: dict[int, str] | None = None, stop_after: int | None = None):
        self.lc = lc
        self.faults = faults or {}
        self.stop_after = stop_after
        self.ground_truth: list[bytes] = []
        self.last: ground_truth_t | None = None
        self.sent: list[int] = []
        self._sub = lc.subscribe(lcm_util.GROUND_TRUTH, self._on_gt)

    def _on_gt(self, channel: str, data: bytes) -> None:
        gt = ground_truth_t.decode(data)
        if self.last is not None and gt.tick == self.last.tick:
            return  # tick 0 republished during startup
        self.ground_truth.append(data)
        self.last = gt
        if self.stop_after is not None and gt.tick > self.stop_after:
            return
        q = np.asarray(gt.state.q[7:])
        v = np.asarray(gt.state.v[6:])
        fault = self.faults.get(gt.tick)
        if fault is not None:
            self.lc.publish(lcm_util.COMMAND, corrupt(stand_command(gt.tick, q, v), fault))
        self.lc.publish(lcm_util.COMMAND, stand_command(gt.tick, q, v).encode())
        self.sent.append(gt.tick)

    def close(self) -> None:
        self.lc.unsubscribe(self._sub)
