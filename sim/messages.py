"""Conversion between AtlasSim's dataclasses and the LCM types (sensors_t, ground_truth_t,
joint_command_t). Decoding a command validates it and raises CommandRejected with a reason that
names the RejectCounter bucket ("malformed", "nonfinite", "wrong_size").

The 1 kHz path (encode_sensors, encode_ground_truth, decode_command) packs and unpacks the bytes
directly, a numpy call for the doubles instead of the lcm-gen classes' per-field Python; the bytes
and values are those of the generated encode / decode (tests/sim/test_messages.py)."""

from __future__ import annotations

import struct

import numpy as np
from atlas_lcm import ground_truth_t, joint_command_t, sensors_t

from services.common.lcm_util import state_to_msg
from services.common.state import NQ, NUM_JOINTS, NV, RobotState
from sim.core import GroundTruth, JointCommand, Sensors


class CommandRejected(ValueError):
    """A command that must not be applied; `reason` is the counter name, str(self) the detail."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


_SENSORS_HEAD = struct.Struct(">8sqqi")
_SENSORS_DOUBLES = 3 * NUM_JOINTS + 4 + 3 + 3 + 12
_GT_HEAD = struct.Struct(">8sqqqqii")  # fingerprint, utime, tick, then robot_state_t: utime tick nq nv
_GT_CONTACT = struct.Struct(">2b2d")  # state.contact, state.force_z_foot
_GT_SOURCE = struct.pack(">I", len("ground_truth") + 1) + b"ground_truth\0"
_GT_TAIL = struct.Struct(">2bbd3d")  # foot_contact, non_foot_contact, pelvis height, external force
_COMMAND_HEAD = struct.Struct(">8sqqi")
_FP_SENSORS = sensors_t._get_packed_fingerprint()
_FP_GT = ground_truth_t._get_packed_fingerprint()
_FP_COMMAND = joint_command_t._get_packed_fingerprint()
_COMMAND_ARRAYS = ("tau_commanded", "kp", "kd", "q_desired", "v_desired")


def encode_sensors(s: Sensors) -> bytes:
    """sensors_to_msg(s).encode(), the doubles packed big-endian in one numpy call."""
    doubles = np.concatenate(
        (s.q, s.v, s.tau, s.quat_world_imu, s.angular_velocity_imu, s.linear_acceleration_imu,
         s.wrench_foot_ft.ravel())
    )  # fmt: skip
    if doubles.size != _SENSORS_DOUBLES:
        raise ValueError(f"sensors of {doubles.size} values, expected {_SENSORS_DOUBLES}")
    head = _SENSORS_HEAD.pack(_FP_SENSORS, int(s.utime), int(s.tick), NUM_JOINTS)
    return head + doubles.astype(">f8").tobytes()


def encode_ground_truth(g: GroundTruth) -> bytes:
    """ground_truth_to_msg(g).encode(), the doubles packed big-endian in one numpy call."""
    doubles = np.concatenate(
        (g.q, g.v, g.p_world_com, g.v_world_com, g.p_world_foot.ravel(), g.quat_world_foot.ravel(),
         g.wrench_world_foot.ravel())
    ).astype(">f8").tobytes()  # fmt: skip
    if len(doubles) != 8 * (NQ + NV + 3 + 3 + 6 + 8 + 12):
        raise ValueError(f"ground truth of {len(doubles) // 8} values, expected {NQ + NV + 32}")
    utime, tick = int(g.utime), int(g.tick)
    c, w, f = g.foot_contact, g.wrench_world_foot, g.external_force_world
    n = 8 * (NQ + NV)
    return b"".join(
        (
            _GT_HEAD.pack(_FP_GT, utime, tick, utime, tick, NQ, NV),
            doubles[:n],
            _GT_CONTACT.pack(bool(c[0]), bool(c[1]), float(w[0, 2]), float(w[1, 2])),
            _GT_SOURCE,
            doubles[n:],
            _GT_TAIL.pack(bool(c[0]), bool(c[1]), bool(g.non_foot_contact), float(g.pelvis_height_m),
                          float(f[0]), float(f[1]), float(f[2])),
        )
    )  # fmt: skip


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
    """joint_command_t bytes -> validated JointCommand; CommandRejected(reason) if unusable.
    Reads what joint_command_t.decode reads (the five arrays in one np.frombuffer)."""
    try:
        fp, _utime, tick, n = _COMMAND_HEAD.unpack_from(data, 0)
        if fp != _FP_COMMAND:
            raise ValueError("Decode error")
        if n < 0:
            raise ValueError(f"num_joints {n}")
        off = _COMMAND_HEAD.size + 40 * n
        (n_src,) = struct.unpack_from(">I", data, off)
        values = np.frombuffer(data, ">f8", 5 * n, _COMMAND_HEAD.size).astype(np.float64).reshape(5, n)
    except Exception as e:  # a bad fingerprint, or data too short
        raise CommandRejected("malformed", f"command of {len(data)} bytes does not decode: {e!r}") from None
    source = data[off + 4 : off + 4 + n_src][:-1].decode("utf-8", "replace")
    if n != NUM_JOINTS:
        raise CommandRejected(
            "wrong_size", f"command tick {tick} from {source!r}: num_joints={n}, expected {NUM_JOINTS}"
        )
    finite = np.isfinite(values)
    if not finite.all():
        i, j = divmod(int(np.argmin(finite)), n)  # the first bad value, arrays in message order
        raise CommandRejected(
            "nonfinite", f"command tick {tick} from {source!r}: {_COMMAND_ARRAYS[i]}[{j}] = {values[i, j]}"
        )
    tau, kp, kd, q_desired, v_desired = values
    return JointCommand(tau, kp, kd, q_desired, v_desired, sensor_tick=tick, source=source)
