"""Simulator timing: per-tick cost of the parts (stepSimulation, state read, command, messages)
and steps/s, standing under a joint PD; flat and rough terrain; and the LCM node in lockstep
with an in-process commander (memq://). Timings in microseconds (p50/p99/max)."""

from __future__ import annotations

import time

import numpy as np
import pybullet as pb

from services.common import atlas_model as am

TICKS = 1500


def _stats(samples_s: list[float]) -> dict:
    a = np.asarray(samples_s) * 1e6
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _stand(sim):
    from sim.core import JointCommand

    legs = np.array([("_leg_" in n or n.startswith("back")) for n in am.JOINT_NAMES])
    kp = np.where(legs, 2000.0, 300.0)
    z = np.zeros(am.NUM_JOINTS)
    return JointCommand(z.copy(), kp, 0.05 * kp, am.nominal_configuration()[7:].copy(), z.copy())


def _bench_core(terrain: str) -> dict:
    from sim.core import AtlasSim, SimConfig
    from sim.messages import ground_truth_to_msg, sensors_to_msg

    sim = AtlasSim(SimConfig(terrain=terrain))
    cmd = _stand(sim)
    step, bare, read, msgs = [], [], [], []
    real_step, real_read = pb.stepSimulation, sim._read_state

    def timed_step(*args, **kwargs):  # stepSimulation timed inside the real tick
        t = time.perf_counter()
        real_step(*args, **kwargs)
        bare.append(time.perf_counter() - t)

    def timed_read():
        t = time.perf_counter()
        real_read()
        read.append(time.perf_counter() - t)

    pb.stepSimulation, sim._read_state = timed_step, timed_read
    try:
        for _ in range(TICKS):
            t0 = time.perf_counter()
            sim.set_command(cmd)
            sim.step()
            t1 = time.perf_counter()
            sensors_to_msg(sim.sensors()).encode()
            ground_truth_to_msg(sim.ground_truth()).encode()
            t2 = time.perf_counter()
            step.append(t1 - t0)
            msgs.append(t2 - t1)
    finally:
        pb.stepSimulation = real_step
        sim.close()
    total = np.asarray(step) + np.asarray(msgs)
    overhead = total - np.asarray(bare)
    return {
        "tick_us": _stats(list(total)),
        "stepSimulation_us": _stats(bare),
        "python_overhead_us": _stats(list(overhead)),
        "read_state_us": _stats(read),
        "messages_us": _stats(msgs),
        "steps_per_s": float(1.0 / np.median(total)),
        "python_overhead_fraction": float(np.median(overhead / total)),
    }


def _bench_node() -> dict:
    import lcm

    from services.common import lcm_util
    from sim.core import AtlasSim, SimConfig
    from sim.messages import command_to_msg
    from sim.node import NodeOptions, SimNode

    lc = lcm.LCM("memq://")
    sim = AtlasSim(SimConfig())
    cmd = _stand(sim)

    def answer(channel, data):
        from atlas_lcm import ground_truth_t

        cmd.sensor_tick = ground_truth_t.decode(data).tick
        lc.publish(lcm_util.COMMAND, command_to_msg(cmd).encode())

    lc.subscribe(lcm_util.GROUND_TRUTH, answer)
    node = SimNode(sim, lc, NodeOptions(duration_s=TICKS * 1e-3, startup_timeout_s=5.0))
    t0 = time.perf_counter()
    node.run()
    wall = time.perf_counter() - t0
    sim.close()
    return {"lockstep_ticks_per_s": TICKS / wall, "realtime_factor": TICKS * 1e-3 / wall}


def run() -> dict:
    return {"flat": _bench_core("flat"), "rough": _bench_core("rough"), "node_memq": _bench_node()}


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
