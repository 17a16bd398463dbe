"""Estimator compute time per 1 kHz tick: `run() -> dict` (p50/p99/max in microseconds).

On synthetic standing data with the simulator's default noise levels (both feet in stance, so
every tick runs the full path: attitude filter, Kalman predict + update, leg kinematics, contacts),
each measured for the fast path (EstimatorConfig.fast_path, compiled kernels) and the reference
(filterpy + pinocchio), interleaved tick by tick so that the shared machine's noise hits both alike:
  * core_step / core_step_reference: Estimator.step alone (SensorSample in, RobotState out);
  * node_tick / node_tick_reference: the LCM handler (sensors_t decode, step, robot_state_t encode and
    publish on memq://, ESTIMATOR_STATUS every 10th tick as the node's --status-every default):
    EstimatorNode's codecs and fast core, against lcm-gen's decode / encode and the reference core.
    What the estimator adds to the 1 kHz loop it shares with the controller.
speedup_p50: reference p50 / fast p50. The machine is shared and noisy: compare ratios.
"""

from __future__ import annotations

import time

import numpy as np

from services.common.constants import GRAVITY_MPS2

N_TICKS = 5000
WARMUP = 200


def _stats(us) -> dict:
    us = np.asarray(us)
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
            "n": int(len(us))}


def _samples(n: int, seed: int = 0):
    import pinocchio as pin

    from services.common import atlas_model as am
    from services.estimator.attitude import matrix_to_quat
    from services.estimator.core import SensorSample

    rng = np.random.default_rng(seed)
    q0 = am.nominal_configuration()
    out = []
    for k in range(n):
        w = np.zeros((2, 6))
        w[:, 2] = 850.0 + rng.normal(0, 2.0, 2)
        out.append(SensorSample(
            utime=k * 1000, tick=k, num_joints=am.NUM_JOINTS,
            q_measured=q0[7:] + rng.normal(0, 2e-4, am.NUM_JOINTS),
            v_measured=rng.normal(0, 5e-3, am.NUM_JOINTS), tau_measured=np.zeros(am.NUM_JOINTS),
            quat_world_imu=matrix_to_quat(pin.exp3(rng.normal(0, 1e-3, 3))),
            angular_velocity_imu=rng.normal(0, 2e-3, 3),
            linear_acceleration_imu=np.array([0.0, 0.0, GRAVITY_MPS2]) + rng.normal(0, 0.03, 3),
            wrench_foot_ft=w))
    return out


def _encoded(samples) -> list[bytes]:
    from atlas_lcm import sensors_t

    datas = []
    for s in samples:
        m = sensors_t()
        m.utime, m.tick, m.num_joints = s.utime, s.tick, s.num_joints
        m.q_measured, m.v_measured, m.tau_measured = s.q_measured.tolist(), s.v_measured.tolist(), \
            s.tau_measured.tolist()
        m.quat_world_imu = s.quat_world_imu.tolist()
        m.angular_velocity_imu = s.angular_velocity_imu.tolist()
        m.linear_acceleration_imu = s.linear_acceleration_imu.tolist()
        m.wrench_foot_ft = s.wrench_foot_ft.tolist()
        datas.append(m.encode())
    return datas


class _ReferenceNode:
    """The handler before the fast path: lcm-gen decode and encode around the reference core."""

    def __init__(self, lc, status_every: int):
        from services.estimator.core import Estimator, estimator_config

        self.lc, self.status_every, self.handled = lc, status_every, 0
        self.core = Estimator(estimator_config(fast_path=False))

    def on_sensors(self, channel: str, data: bytes) -> None:
        from atlas_lcm import sensors_t

        from services.common import lcm_util

        t0 = time.perf_counter()
        state, status = self.core.step(sensors_t.decode(data))
        self.lc.publish(lcm_util.STATE, lcm_util.state_to_msg(state).encode())
        self.handled += 1
        if (self.handled - 1) % self.status_every == 0:
            us = (time.perf_counter() - t0) * 1e6
            msg = lcm_util.status_msg("estimator", status.utime, status.status, status.message, us,
                                      status.counters)
            self.lc.publish(lcm_util.ESTIMATOR_STATUS, msg.encode())


def run() -> dict:
    import lcm

    from services.common import lcm_util
    from services.estimator.core import Estimator, estimator_config
    from services.estimator.node import EstimatorNode

    samples = _samples(N_TICKS + WARMUP)
    ests = {"core_step": Estimator(estimator_config(fast_path=True)),
            "core_step_reference": Estimator(estimator_config(fast_path=False))}
    times = {k: [] for k in ests}
    for k, s in enumerate(samples):
        for name, est in ests.items():
            t0 = time.perf_counter()
            est.step(s)
            if k >= WARMUP:
                times[name].append((time.perf_counter() - t0) * 1e6)

    lc = lcm.LCM("memq://")
    nodes = {"node_tick": EstimatorNode(lc, status_every=10), "node_tick_reference": _ReferenceNode(lc, 10)}
    for name in nodes:
        times[name] = []
    for k, data in enumerate(_encoded(samples)):
        for name, node in nodes.items():
            t0 = time.perf_counter()
            node.on_sensors(lcm_util.SENSORS, data)
            if k >= WARMUP:
                times[name].append((time.perf_counter() - t0) * 1e6)
        while lc.handle_timeout(0) > 0:  # drain memq (nobody subscribes; keeps the queue empty)
            pass
    out = {f"{name}_us": _stats(t) for name, t in times.items()}
    out["speedup_p50"] = {
        "core": out["core_step_reference_us"]["p50"] / out["core_step_us"]["p50"],
        "node": out["node_tick_reference_us"]["p50"] / out["node_tick_us"]["p50"],
    }
    out["budget_us"] = 300.0
    out["counters"] = {k: v for k, v in ests["core_step"].counters.items() if v}
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
