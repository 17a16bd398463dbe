"""Estimator compute time per 1 kHz tick: `run() -> dict` (p50/p99/max in microseconds).

Two numbers, on synthetic standing data with the simulator's default noise levels (both feet in
stance, so every tick runs the full path: attitude filter, filterpy predict + update, one
pinocchio forward kinematics, contacts):
  * core: Estimator.step alone (SensorSample in, RobotState out);
  * node: the LCM handler (sensors_t decode, step, robot_state_t + service_status_t encode and
    publish on memq://), i.e. what the estimator adds to the 1 kHz loop it shares with the
    controller. Budget to aim for: well under 0.3 ms.
The machine is shared and noisy: compare ratios between runs, not absolutes.
"""

from __future__ import annotations

import time

import numpy as np

N_TICKS = 5000
WARMUP = 200


def _stats(us: np.ndarray) -> dict:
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
            linear_acceleration_imu=np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.03, 3), wrench_foot_ft=w))
    return out


def run() -> dict:
    import lcm
    from atlas_lcm import sensors_t

    from services.common import lcm_util
    from services.estimator.core import Estimator
    from services.estimator.node import EstimatorNode

    samples = _samples(N_TICKS + WARMUP)
    est = Estimator()
    core_us = []
    for k, s in enumerate(samples):
        t0 = time.perf_counter()
        est.step(s)
        if k >= WARMUP:
            core_us.append((time.perf_counter() - t0) * 1e6)

    lc = lcm.LCM("memq://")
    node = EstimatorNode(lc)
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
    node_us = []
    for k, data in enumerate(datas):
        t0 = time.perf_counter()
        node.on_sensors(lcm_util.SENSORS, data)
        if k >= WARMUP:
            node_us.append((time.perf_counter() - t0) * 1e6)
        while lc.handle_timeout(0) > 0:  # drain memq (nobody subscribes; keeps the queue empty)
            pass
    return {
        "core_step_us": _stats(np.array(core_us)),
        "node_tick_us": _stats(np.array(node_us)),
        "budget_us": 300.0,
        "counters": {k: v for k, v in est.counters.items() if v},
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
