"""Simulator timing: per-tick cost of the parts (stepSimulation, state read, sensors + ground truth,
encoding both messages) and steps/s, standing under a joint PD, on flat and rough terrain; and the
LCM node in lockstep with an in-process commander (memq://). Timings in microseconds (p50/p99/max).

`python -m services.bench.sim_bench --against-reference [--solver-iterations N]` runs the current
tick and the read path and lcm-gen encoding it replaced (tests/sim/reference_read.py) interleaved in
one process, so that the machine's load hits both alike (and the current tick with N solver
iterations, a physics change, as a third column)."""

from __future__ import annotations

import struct
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as pb

from services.common import atlas_model as am

TICKS = 1500
PARTS = ("tick", "stepSimulation", "read_state", "step", "sensors_ground_truth", "encode")


def _stats(samples_s) -> dict:
    a = np.asarray(samples_s) * 1e6
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _stand():
    from sim.core import JointCommand

    legs = np.array([("_leg_" in n or n.startswith("back")) for n in am.JOINT_NAMES])
    kp = np.where(legs, 2000.0, 300.0)
    z = np.zeros(am.NUM_JOINTS)
    kd = np.where(legs, 100.0, 1.0)  # explicit kd: light arm joints need kd dt / I < 1
    return JointCommand(z.copy(), kp, kd, am.nominal_configuration()[7:].copy(), z.copy())


class _TimedTick:
    """One sim with its encoders; `tick()` records the parts of one tick into self.t[part]."""

    def __init__(self, sim, encode_sensors, encode_ground_truth):
        self.sim, self.enc_s, self.enc_g = sim, encode_sensors, encode_ground_truth
        self.cmd = _stand()
        self.t = {p: [] for p in PARTS}
        read = sim._read_state

        def timed_read():
            t = time.perf_counter()
            read()
            self.t["read_state"].append(time.perf_counter() - t)

        sim._read_state = timed_read

    def tick(self) -> None:
        sim = self.sim
        t0 = time.perf_counter()
        sim.set_command(self.cmd)
        sim.step()
        t1 = time.perf_counter()
        s, g = sim.sensors(), sim.ground_truth()
        t2 = time.perf_counter()
        self.enc_s(s)
        self.enc_g(g)
        t3 = time.perf_counter()
        self.t["step"].append(t1 - t0)
        self.t["sensors_ground_truth"].append(t2 - t1)
        self.t["encode"].append(t3 - t2)
        self.t["tick"].append(t3 - t0)

    def result(self, skip: int = 100) -> dict:
        out = {f"{p}_us": _stats(v[skip:]) for p, v in self.t.items()}
        tick, bare = np.asarray(self.t["tick"][skip:]), np.asarray(self.t["stepSimulation"][skip:])
        out["python_overhead_us"] = _stats(tick - bare)
        out["steps_per_s"] = float(1.0 / np.median(tick))
        out["python_overhead_fraction"] = float(np.median((tick - bare) / tick))
        return out


def _run_interleaved(ticks: dict[str, _TimedTick], n: int) -> None:
    """n ticks of each, alternating the order, with stepSimulation timed inside the real tick."""
    real_step = pb.stepSimulation
    current: list = [None]

    def timed_step(*args, **kwargs):
        t = time.perf_counter()
        real_step(*args, **kwargs)
        current[0].t["stepSimulation"].append(time.perf_counter() - t)

    pb.stepSimulation = timed_step
    try:
        order = list(ticks.values())
        for k in range(n):
            for tt in order if k % 2 else order[::-1]:
                current[0] = tt
                tt.tick()
    finally:
        pb.stepSimulation = real_step
        for tt in ticks.values():
            tt.sim.close()


def _bench_core(terrain: str) -> dict:
    from sim.core import AtlasSim, SimConfig
    from sim.messages import encode_ground_truth, encode_sensors

    tt = _TimedTick(AtlasSim(SimConfig(terrain=terrain)), encode_sensors, encode_ground_truth)
    _run_interleaved({"now": tt}, TICKS)
    return tt.result()


def against_reference(terrain: str = "flat", n: int = 3000, solver_iterations: int | None = None) -> dict:
    """The current tick vs the replaced read path + lcm-gen encoding, interleaved in one process."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests" / "sim"))
    from reference_read import ReferenceAtlasSim

    from sim.core import AtlasSim, SimConfig
    from sim.messages import encode_ground_truth, encode_sensors, ground_truth_to_msg, sensors_to_msg

    ticks = {
        "reference": _TimedTick(
            ReferenceAtlasSim(SimConfig(terrain=terrain)),
            lambda s: sensors_to_msg(s).encode(),
            lambda g: ground_truth_to_msg(g).encode(),
        ),
        "now": _TimedTick(AtlasSim(SimConfig(terrain=terrain)), encode_sensors, encode_ground_truth),
    }
    if solver_iterations is not None:
        sim = AtlasSim(SimConfig(terrain=terrain, solver_iterations=solver_iterations))
        ticks[f"iterations_{solver_iterations}"] = _TimedTick(sim, encode_sensors, encode_ground_truth)
    _run_interleaved(ticks, n)
    return {k: v.result() for k, v in ticks.items()}


def _bench_node() -> dict:
    import lcm

    from services.common import lcm_util
    from sim.core import AtlasSim, SimConfig
    from sim.messages import command_to_msg
    from sim.node import NodeOptions, SimNode

    lc = lcm.LCM("memq://")
    sim = AtlasSim(SimConfig())
    cmd = _stand()
    template = command_to_msg(cmd).encode()  # sensor_tick 0; utime (bytes 8-16) and tick (16-24) patched

    def answer(channel, data):  # cheap, so that the numbers are the node's
        (tick,) = struct.unpack_from(">q", data, 16)  # ground_truth_t.tick
        lc.publish(lcm_util.COMMAND, template[:8] + struct.pack(">qq", tick * 1000, tick) + template[24:])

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

    if "--against-reference" in sys.argv:
        i = sys.argv.index("--solver-iterations") if "--solver-iterations" in sys.argv else None
        res = against_reference(solver_iterations=None if i is None else int(sys.argv[i + 1]))
        print(f"{'us':24s}" + "".join(f"{k + ' p50/p99/max':>26s}" for k in res))
        for key in [f"{p}_us" for p in PARTS] + ["python_overhead_us"]:
            cells = [r[key] for r in res.values()]
            print(f"{key:24s}" + "".join(f"{c['p50']:10.1f}{c['p99']:8.1f}{c['max']:8.0f}" for c in cells))
    else:
        print(json.dumps(run(), indent=2))
