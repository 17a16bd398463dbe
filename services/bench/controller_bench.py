"""Controller tick timing and solver comparison on recorded states (make bench, --only controller).

States are recorded once from an in-process closed loop (PyBullet, ground truth, no noise) with
contact changes: a weight shift onto the left foot and a 5 cm lift of the right foot, then saved
under build/ (not git). They are replayed through a fresh Controller per (solver, form): tick time
p50/p99/max split into model update (pinocchio), QP assembly (references, contacts, cost blocks,
constraints, form) and solve; and each solver's torques against daqp/reduced on the same states.
Also the QP built by the plain numpy formulation (daqp_reduced_plain_formulation: IdProblem.reduced
instead of the compiled kernel; what the kernel saves, same torques) and the node's LCM decode /
encode per tick. Budget (docs/CONTRACTS.md): 0.5 ms per tick.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from services.common.state import RobotState
from services.common.status import QP_OK
from services.controller.config import load_config
from services.controller.core import Controller
from services.controller.qp import SOLVERS, available_solvers
from services.controller.references import BalanceTarget

STATES = Path("build/bench/controller_states.npz")
TARGET = BalanceTarget(one_foot=0, lift_height_m=0.05, shift_s=1.0, lift_s=0.5)
SECONDS = 2.0
BUDGET_US = 500.0


def record(path: Path = STATES, seconds: float = SECONDS) -> Path:
    """Closed loop in PyBullet; saves utime, tick, q, v, contact, force_z of every tick."""
    from sim.core import AtlasSim, JointCommand, NoiseConfig, SimConfig

    sim = AtlasSim(SimConfig(noise=NoiseConfig.off()))
    sim.reset()
    ctrl = Controller(load_config())
    rec = {k: [] for k in ("utime", "tick", "q", "v", "contact", "force_z")}
    try:
        for _ in range(int(seconds * 1000)):
            gt = sim.ground_truth()
            st = RobotState(gt.utime, gt.tick, gt.q, gt.v, gt.foot_contact, gt.wrench_world_foot[:, 2])
            cmd, _ = ctrl.step(st, TARGET)
            for k, val in (("utime", st.utime), ("tick", st.tick), ("q", st.q), ("v", st.v),
                           ("contact", st.contact), ("force_z", st.force_z)):
                rec[k].append(np.copy(val))
            sim.set_command(JointCommand(cmd.tau, cmd.kp, cmd.kd, cmd.q_d, cmd.v_d, cmd.sensor_tick, "bench"))
            sim.step()
            if gt.fell:
                raise RuntimeError(f"recording run fell at t = {gt.utime * 1e-6:.3f} s")
    finally:
        sim.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{k: np.array(v) for k, v in rec.items()})
    return path


def load_states(path: Path = STATES) -> list[RobotState]:
    if not path.exists():
        record(path)
    d = np.load(path)
    return [RobotState(int(d["utime"][i]), int(d["tick"][i]), d["q"][i], d["v"][i], d["contact"][i],
                       d["force_z"][i]) for i in range(len(d["tick"]))]


def _stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}


def replay(states: list[RobotState], solver: str, form: str, plain: bool = False):
    ctrl = Controller(load_config(solver={"name": solver, "form": form}))
    ctrl.use_plain_formulation = plain  # the plain numpy formulation, for before/after
    rows = np.zeros((len(states), 4))
    taus = np.zeros((len(states), ctrl.na))
    fails = 0
    for i, st in enumerate(states):
        t0 = time.perf_counter()
        cmd, s = ctrl.step(st, TARGET)
        rows[i] = ((time.perf_counter() - t0) * 1e6, s.model_us, s.assembly_us, s.solve_us)
        taus[i] = cmd.tau
        fails += s.qp_status != QP_OK
    return rows, taus, fails


def run() -> dict:
    states = load_states()
    out: dict = {"states": len(states), "budget_us": BUDGET_US, "configs": {}}
    ref_taus = None
    for form in ("reduced", "full"):
        for solver in SOLVERS:  # daqp first: the reference
            if solver not in available_solvers():
                continue
            rows, taus, fails = replay(states, solver, form)
            if ref_taus is None:
                ref_taus = taus  # daqp / reduced: the reference
            diff = np.max(np.abs(taus - ref_taus), axis=1)
            out["configs"][f"{solver}_{form}"] = _row(rows, diff, fails)
    # The plain formulation (IdProblem.reduced) on the default back-end:
    # what the fast path saves, and that it gives the same torques.
    rows, taus, fails = replay(states, "daqp", "reduced", plain=True)
    diff = np.max(np.abs(taus - ref_taus), axis=1)
    out["configs"]["daqp_reduced_plain_formulation"] = _row(rows, diff, fails)
    out["node_codec_us"] = _codec_times(states)
    return out


def _row(rows: np.ndarray, diff: np.ndarray, fails: int) -> dict:
    return {"tick_us": _stats(rows[:, 0]), "model_us": _stats(rows[:, 1]), "assembly_us": _stats(rows[:, 2]),
            "solve_us": _stats(rows[:, 3]), "tau_diff_vs_daqp_reduced_Nm": _stats(diff),
            "qp_failures": int(fails), "over_budget_ticks": int(np.sum(rows[:, 0] > BUDGET_US))}


def _codec_times(states: list[RobotState], n: int = 500) -> dict:
    """The node's LCM work per tick: decode a ground_truth_t state, encode the command and the status."""
    from atlas_lcm import ground_truth_t

    from services.common import lcm_util
    from services.controller import node

    ctrl = Controller(load_config())
    out = {"decode_state": [], "encode_command": [], "encode_status": []}
    for st in states[:n]:
        gt = ground_truth_t()
        gt.utime, gt.tick, gt.state = st.utime, st.tick, lcm_util.state_to_msg(st)
        data = gt.encode()
        t0 = time.perf_counter()
        node.decode_state(data, True)
        t1 = time.perf_counter()
        cmd, status = ctrl.step(st, TARGET)
        t2 = time.perf_counter()
        node.encode_command(cmd)
        t3 = time.perf_counter()
        node.encode_status(status)
        t4 = time.perf_counter()
        for k, dt in (("decode_state", t1 - t0), ("encode_command", t3 - t2), ("encode_status", t4 - t3)):
            out[k].append(dt * 1e6)
    return {k: _stats(v) for k, v in out.items()}


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
