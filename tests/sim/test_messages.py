"""sim.messages' 1 kHz codecs against the lcm-gen classes: encode_sensors / encode_ground_truth give
the very bytes of sensors_to_msg(...).encode() / ground_truth_to_msg(...).encode(), and
decode_command accepts and rejects (with the same reason) what the generated decode did."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from atlas_lcm import joint_command_t
from sim_helpers import Q_NOMINAL, corrupt, stand_command

from services.common import atlas_model as am
from sim.core import AtlasSim, GroundTruth, NoiseConfig, Push, Sensors, SimConfig
from sim.messages import (
    CommandRejected,
    decode_command,
    encode_ground_truth,
    encode_sensors,
    ground_truth_to_msg,
    sensors_to_msg,
)

SPECIAL = [0.0, -0.0, 1e-310, -1e300, math.inf, -math.inf, math.nan, 1.0 / 3.0]


def odd_values(a: np.ndarray, rng) -> np.ndarray:
    """a with random values, some of them signed zeros, denormals, infinities, nan."""
    out = rng.normal(size=a.shape) * 10.0
    flat = out.reshape(-1)
    flat[: len(SPECIAL)] = SPECIAL[: flat.size]
    return out


def test_encoders_give_the_lcm_gen_bytes():
    sim = AtlasSim(SimConfig(seed=2, pushes=(Push(0.0, (10.0, -5.0, 0.0), 1.0),)))
    try:
        for _ in range(5):
            sim.step()
        s, g = sim.sensors(), sim.ground_truth()
    finally:
        sim.close()
    assert encode_sensors(s) == sensors_to_msg(s).encode()
    assert encode_ground_truth(g) == ground_truth_to_msg(g).encode()
    rng = np.random.default_rng(0)
    for trial in range(20):
        names = [k for k in Sensors.__dataclass_fields__ if k not in ("utime", "tick")]
        s2 = Sensors(utime=trial * 1000 + 7, tick=trial, **{k: odd_values(getattr(s, k), rng) for k in names})
        assert encode_sensors(s2) == sensors_to_msg(s2).encode()
        arrays = {
            k: odd_values(getattr(g, k), rng)
            for k in ("q", "v", "p_world_com", "v_world_com", "p_world_foot", "quat_world_foot",
                      "wrench_world_foot", "external_force_world")
        }  # fmt: skip
        g2 = GroundTruth(
            utime=2**40 + trial, tick=-trial, foot_contact=np.array([trial % 2 == 0, trial % 3 == 0]),
            non_foot_contact=trial % 4 == 0, pelvis_height_m=float(rng.normal()), **arrays,
        )  # fmt: skip
        assert encode_ground_truth(g2) == ground_truth_to_msg(g2).encode()
    with pytest.raises(ValueError):
        encode_sensors(Sensors(**{**s.__dict__, "q": s.q[:29]}))


def reference_decode(data: bytes):
    """What decode_command did with the lcm-gen class: (reason, None) or (None, fields)."""
    try:
        msg = joint_command_t.decode(data)
    except Exception:
        return "malformed", None
    if msg.num_joints != am.NUM_JOINTS:
        return "wrong_size", None
    names = ("tau_commanded", "kp", "kd", "q_desired", "v_desired")
    if not all(math.isfinite(x) for name in names for x in getattr(msg, name)):
        return "nonfinite", None
    return None, (msg.sensor_tick, msg.source, [list(getattr(msg, name)) for name in names])


def check_decode(data: bytes) -> None:
    reason, fields = reference_decode(data)
    if reason is not None:
        with pytest.raises(CommandRejected) as e:
            decode_command(data)
        assert e.value.reason == reason, (len(data), str(e.value))
        return
    cmd = decode_command(data)
    got = [cmd.tau.tolist(), cmd.kp.tolist(), cmd.kd.tolist(), cmd.q_desired.tolist(), cmd.v_desired.tolist()]
    assert (cmd.sensor_tick, cmd.source, got) == fields
    assert all(a.dtype == np.float64 and a.flags.writeable for a in (cmd.tau, cmd.kp, cmd.kd))


def test_decode_command_accepts_and_rejects_as_the_generated_decode():
    q = Q_NOMINAL + 0.01
    good = stand_command(12, q, np.zeros(am.NUM_JOINTS))
    data = good.encode()
    check_decode(data)
    cmd = decode_command(data)
    assert cmd.sensor_tick == 12 and cmd.source == "test_stand"
    for fault in ("nan", "inf", "wrong_size", "stale", "future", "malformed"):
        check_decode(corrupt(stand_command(12, q, np.zeros(am.NUM_JOINTS)), fault))
    for n in range(len(data) + 3):  # every truncation, and trailing bytes
        check_decode(data[:n] if n <= len(data) else data + b"\1" * (n - len(data)))
    check_decode(b"\0" * 8 + data[8:])  # wrong fingerprint
    msg = stand_command(3, q, np.zeros(am.NUM_JOINTS))
    msg.kd[7] = math.nan
    msg.v_desired[2] = math.inf
    with pytest.raises(CommandRejected, match=r"kd\[7\] = nan"):
        decode_command(msg.encode())
    for n in (-1, 0, 31, 2**31 - 1):  # num_joints field (bytes 24-28) not matching the arrays
        check_decode(data[:24] + struct.pack(">i", n) + data[28:])


def test_quiet_sensors_encode_like_lcm_gen():
    sim = AtlasSim(SimConfig(noise=NoiseConfig.off()))
    try:
        s = sim.sensors()
        assert encode_sensors(s) == sensors_to_msg(s).encode()
    finally:
        sim.close()
