"""Conversion between AtlasSim's dataclasses and the LCM types (sensors_t, ground_truth_t,
joint_command_t). Decoding a command validates it and raises CommandRejected with a reason that
names the RejectCounter bucket ("malformed", "nonfinite", "wrong_size")."""

from __future__ import annotations

import math

import numpy as np
from atlas_lcm import ground_truth_t, joint_command_t, sensors_t

from services.common.lcm_util import state_to_msg
from services.common.state import NUM_JOINTS, RobotState
from sim.core import GroundTruth, JointCommand, Sensors


class CommandRejected(ValueError):
    """A command that must not be applied; `reason` is the counter name, str(self) the detail."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


def sensors_to_msg(s: Sensors) -> sensors_t:
    msg = sensors_t()
    msg.utime = int(s.utime)
    msg.tick = int(s.tick)
    msg.num_joints = NUM_JOINTS
    msg.q_measured = s.q.tolist()
    msg.v_measured = s.v.tolist()
    msg.tau_measured = s.tau.tolist()
    msg.quat_world_imu = s.quat_world_imu.tolist()
    msg.angular_velocity_imu = s.angular_velocity_imu.tolist()
    msg.linear_acceleration_imu = s.linear_acceleration_imu.tolist()
    msg.wrench_foot_ft = s.wrench_foot_ft.tolist()
    return msg


def ground_truth_to_msg(g: GroundTruth) -> ground_truth_t:
    msg = ground_truth_t()
    msg.utime = int(g.utime)
    msg.tick = int(g.tick)
    fz = g.wrench_world_foot[:, 2]
    msg.state = state_to_msg(
        RobotState(
            utime=g.utime,
            tick=g.tick,
            q=g.q,
            v=g.v,
            contact=g.foot_contact,
            force_z=fz,
            source="ground_truth",
        )
    )
    msg.p_world_com = g.p_world_com.tolist()
    msg.v_world_com = g.v_world_com.tolist()
    msg.p_world_foot = g.p_world_foot.tolist()
    msg.quat_world_foot = g.quat_world_foot.tolist()
    msg.wrench_world_foot = g.wrench_world_foot.tolist()
    msg.foot_contact = [bool(c) for c in g.foot_contact]
    msg.non_foot_contact = bool(g.non_foot_contact)
    msg.pelvis_height_above_ground_m = float(g.pelvis_height_m)
    msg.external_force_world = g.external_force_world.tolist()
    return msg


def command_to_msg(cmd: JointCommand, utime: int | None = None) -> joint_command_t:
    msg = joint_command_t()
    msg.sensor_tick = int(cmd.sensor_tick)
    msg.utime = int(cmd.sensor_tick * 1000 if utime is None else utime)
    msg.num_joints = len(cmd.tau)
    msg.tau_commanded = np.asarray(cmd.tau, dtype=float).tolist()
    msg.kp = np.asarray(cmd.kp, dtype=float).tolist()
    msg.kd = np.asarray(cmd.kd, dtype=float).tolist()
    msg.q_desired = np.asarray(cmd.q_desired, dtype=float).tolist()
    msg.v_desired = np.asarray(cmd.v_desired, dtype=float).tolist()
    msg.source = cmd.source
    return msg


def decode_command(data: bytes) -> JointCommand:
    """joint_command_t bytes -> validated JointCommand; CommandRejected(reason) if unusable."""
    try:
        msg = joint_command_t.decode(data)
    except Exception as e:  # lcm raises ValueError on a bad fingerprint, struct.error on short data
        raise CommandRejected("malformed", f"command of {len(data)} bytes does not decode: {e!r}") from None
    tick = int(msg.sensor_tick)
    if msg.num_joints != NUM_JOINTS:
        raise CommandRejected(
            "wrong_size",
            f"command tick {tick} from {msg.source!r}: num_joints={msg.num_joints}, expected {NUM_JOINTS}",
        )
    arrays = {}
    for name in ("tau_commanded", "kp", "kd", "q_desired", "v_desired"):
        values = getattr(msg, name)
        for j, x in enumerate(values):
            if not math.isfinite(x):
                raise CommandRejected(
                    "nonfinite", f"command tick {tick} from {msg.source!r}: {name}[{j}] = {x}"
                )
        arrays[name] = np.array(values, dtype=float)
    return JointCommand(
        arrays["tau_commanded"],
        arrays["kp"],
        arrays["kd"],
        arrays["q_desired"],
        arrays["v_desired"],
        sensor_tick=tick,
        source=msg.source,
    )
