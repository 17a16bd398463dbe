"""Recorded simulator runs for the estimator tests, cached under build/estimator_logs/ (not git).

Each log is an in-process `sim.core.AtlasSim` run (sensor noise ON, seeded) driven by a joint PD
on scripted setpoints, saved as an .npz of the sensor samples and the ground truth of every tick.
The cache key hashes the scenario parameters and the sources of the simulator and the model, so a
change there re-records the log.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from services.common import atlas_model as am

REPO = Path(__file__).resolve().parents[2]
CACHE = REPO / "build" / "estimator_logs"
LOG_VERSION = 1


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float = 10.0
    seed: int = 1
    sway_roll_rad: float = 0.0  # lateral sway amplitude: hip roll, undone at the ankle [rad]
    sway_hz: float = 0.5  # [Hz]
    bend_rad: float = 0.0  # knee-bend amplitude (hip -b, knee +2b, ankle -b) [rad]
    bend_hz: float = 0.3  # [Hz]
    push: str = ""  # 'T:FX,FY,FZ:DURATION' (s, N, s) pelvis push, "" none
    ramp_s: float = 1.0  # setpoint amplitudes ramp in over this time [s]


SCENARIOS = {
    "stand": Scenario("stand"),
    "sway": Scenario("sway", sway_roll_rad=0.06, bend_rad=0.08),
    # 250 / 125 N: on the 0.13 m wide sole the joint-PD stand tips over its front outer corner
    # after 300 / 150 N (the test asks for a motion, not for the largest push a PD stand survives)
    "push": Scenario("push", push="2.0:250,125,0:0.2"),
    # slow, wide weight shift: each foot unloads below the contact thresholds in turn (0.11 rad: a
    # wider shift carries the COM past the narrow sole's outer edge)
    "shift": Scenario("shift", sway_roll_rad=0.11, sway_hz=0.25, ramp_s=2.0),
}

KP_LEG, KD_LEG = 3000.0, 60.0  # [N m/rad], [N m s/rad]
KP_UPPER, KD_UPPER = 800.0, 20.0


def _source_hash() -> str:
    h = hashlib.sha1()
    for rel in ("sim/core.py", "services/common/atlas_model.py", "services/common/terrain.py"):
        p = REPO / rel
        h.update(p.read_bytes() if p.exists() else b"")
    return h.hexdigest()[:10]


def _setpoints(sc: Scenario, t: float, q_nom: np.ndarray) -> np.ndarray:
    ramp = min(1.0, t / sc.ramp_s) if sc.ramp_s > 0 else 1.0
    q = q_nom.copy()
    roll = ramp * sc.sway_roll_rad * math.sin(2 * math.pi * sc.sway_hz * t)
    bend = ramp * sc.bend_rad * 0.5 * (1 - math.cos(2 * math.pi * sc.bend_hz * t))
    for side in ("l", "r"):
        q[am.JOINT_INDEX[f"{side}_leg_hpx"]] += roll
        q[am.JOINT_INDEX[f"{side}_leg_akx"]] -= roll
        q[am.JOINT_INDEX[f"{side}_leg_hpy"]] -= bend
        q[am.JOINT_INDEX[f"{side}_leg_kny"]] += 2 * bend
        q[am.JOINT_INDEX[f"{side}_leg_aky"]] -= bend
    return q


def record(sc: Scenario) -> dict[str, np.ndarray]:
    """Run the simulator for one scenario and return the arrays (no caching)."""
    from sim.core import AtlasSim, JointCommand, Push, SimConfig

    pushes = (Push.parse(sc.push),) if sc.push else ()
    sim = AtlasSim(SimConfig(seed=sc.seed, pushes=pushes))
    q_nom = am.joint_vector(am.nominal_standing_q())
    is_leg = np.array(["_leg_" in n for n in am.JOINT_NAMES])
    # The upper body's gains within what the sim applies stably (the light wrists and hands); the
    # legs stand, and contact makes them far heavier than the free-floating bound assumes.
    kp_max, kd_max = sim.explicit_gain_limits()
    kp = np.where(is_leg, KP_LEG, np.minimum(KP_UPPER, kp_max))
    kd = np.where(is_leg, KD_LEG, np.minimum(KD_UPPER, kd_max))
    n = int(round(sc.duration_s / 0.001)) + 1
    out = {k: [] for k in ("utime", "tick", "q", "v", "tau", "quat", "gyro", "accel", "wrench",
                           "gt_q", "gt_v", "gt_contact", "gt_wrench", "gt_fell")}
    try:
        for k in range(n):
            s, g = sim.sensors(), sim.ground_truth()
            for key, val in (("utime", s.utime), ("tick", s.tick), ("q", s.q), ("v", s.v), ("tau", s.tau),
                             ("quat", s.quat_world_imu), ("gyro", s.angular_velocity_imu),
                             ("accel", s.linear_acceleration_imu), ("wrench", s.wrench_foot_ft),
                             ("gt_q", g.q), ("gt_v", g.v), ("gt_contact", g.foot_contact),
                             ("gt_wrench", g.wrench_world_foot), ("gt_fell", g.fell)):
                out[key].append(val)
            if k == n - 1:
                break
            z = np.zeros(am.NUM_JOINTS)
            q_d = _setpoints(sc, sim.t, q_nom)
            sim.set_command(JointCommand(z, kp, kd, q_d, z.copy(), sensor_tick=s.tick))
            sim.step()
    finally:
        sim.close()
    return {k: np.asarray(v) for k, v in out.items()}


LOG_KEYS = ("utime", "tick", "q", "v", "tau", "quat", "gyro", "accel", "wrench",
            "gt_q", "gt_v", "gt_contact", "gt_wrench", "gt_fell")
WALK_SOURCES = ("sim", "services/controller", "services/planner", "services/common", "services/footsteps",
                "services/scenario/inproc.py")


def record_walk(steps: int = 10, step_length_m: float = 0.45, seed: int = 1) -> dict[str, np.ndarray]:
    """A straight walk on flat ground (the flat scenario's footsteps: `steps` x `step_length_m`, 0.22 m
    wide, 0.8 s period) by the in-process lockstep harness services.scenario.inproc.run_walk, the
    controller on ground truth, sensor noise ON; the sensor sample and ground truth of every tick."""
    from services.common.pin_model import nominal_sole_xy
    from services.footsteps.core import straight
    from services.scenario.inproc import InprocWalk, run_walk

    left_x = float(nominal_sole_xy()[0][0])
    out = {k: [] for k in LOG_KEYS}

    def rec(s, g):
        for key, val in (("utime", s.utime), ("tick", s.tick), ("q", s.q), ("v", s.v), ("tau", s.tau),
                         ("quat", s.quat_world_imu), ("gyro", s.angular_velocity_imu),
                         ("accel", s.linear_acceleration_imu), ("wrench", s.wrench_foot_ft),
                         ("gt_q", g.q), ("gt_v", g.v), ("gt_contact", g.foot_contact),
                         ("gt_wrench", g.wrench_world_foot), ("gt_fell", g.fell)):
            out[key].append(np.array(val, copy=True) if isinstance(val, np.ndarray) else val)

    res = run_walk(InprocWalk(straight(steps, step_length_m, 0.22, start_x=left_x), noise=True, seed=seed,
                              stop_on_fall=True), record=rec)
    if res.fell:
        raise RuntimeError(f"the in-process walk fell at t = {res.fell_t} s: no walking log")
    return {k: np.asarray(v) for k, v in out.items()}


def _tree_hash(rels) -> str:
    h = hashlib.sha1()
    for rel in rels:
        p = REPO / rel
        files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
        for f in files:
            h.update(str(f.relative_to(REPO)).encode())
            h.update(f.read_bytes() if f.exists() else b"")
    return h.hexdigest()[:10]


def load_walk(steps: int = 10) -> dict[str, np.ndarray]:
    """The walking log of record_walk(steps), cached under build/estimator_logs/ by a hash of the
    simulator, controller, planner and harness sources (a change there re-records it)."""
    key = hashlib.sha1(json.dumps([steps, LOG_VERSION, _tree_hash(WALK_SOURCES)]).encode()).hexdigest()[:12]
    path = CACHE / f"walk{steps}-{key}.npz"
    if path.exists():
        with np.load(path) as f:
            return dict(f)
    data = record_walk(steps)
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **data)
    tmp.replace(path)
    return data


def load(name: str) -> dict[str, np.ndarray]:
    """The cached log of SCENARIOS[name], recorded on first use."""
    sc = SCENARIOS[name]
    key = hashlib.sha1(json.dumps([asdict(sc), LOG_VERSION, _source_hash()]).encode()).hexdigest()[:12]
    path = CACHE / f"{name}-{key}.npz"
    if path.exists():
        with np.load(path) as f:
            return dict(f)
    data = record(sc)
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **data)
    tmp.replace(path)
    return data


def samples(log: dict[str, np.ndarray]):
    """The log's sensor samples as services.estimator.core.SensorSample objects."""
    from services.estimator.core import SensorSample

    for k in range(len(log["utime"])):
        yield SensorSample(int(log["utime"][k]), int(log["tick"][k]), am.NUM_JOINTS, log["q"][k], log["v"][k],
                           log["tau"][k], log["quat"][k], log["gyro"][k], log["accel"][k], log["wrench"][k])


def run_estimator(log: dict[str, np.ndarray], estimator=None, corrupt=None) -> dict[str, np.ndarray]:
    """Run an Estimator over a log; return its states beside the ground truth.

    corrupt(k, sample) -> sample | None may alter or drop (None) sample k. Ticks without a state
    get NaN rows (and are listed in "missing").
    """
    from services.estimator.core import Estimator

    est = estimator or Estimator()
    n = len(log["utime"])
    q = np.full((n, 37), np.nan)
    v = np.full((n, 36), np.nan)
    contact = np.zeros((n, 2), dtype=bool)
    force_z = np.full((n, 2), np.nan)
    status = np.zeros(n, dtype=int)
    compute_us = np.zeros(n)
    statuses = []
    for k, s in enumerate(samples(log)):
        if corrupt is not None:
            s = corrupt(k, s)
            if s is None:
                continue
        st, stat = est.step(s)
        statuses.append(stat)
        status[k] = stat.status
        compute_us[k] = stat.compute_us
        if st is not None:
            q[k], v[k], contact[k], force_z[k] = st.q, st.v, st.contact, st.force_z
    return {"q": q, "v": v, "contact": contact, "force_z": force_z, "status": status,
            "compute_us": compute_us, "statuses": statuses, "estimator": est}


def world_velocity(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 3) pelvis velocity in the world frame from pinocchio q, v rows [m/s]."""
    from services.estimator.attitude import quat_to_matrix

    out = np.full((len(q), 3), np.nan)
    for k in range(len(q)):
        if np.isfinite(q[k, 3]):
            out[k] = quat_to_matrix(q[k, 3:7]) @ v[k, 0:3]
    return out


def load_lcm_log(path: str | Path) -> dict[str, np.ndarray]:
    """A log in the same format from an LCM log file (ATLAS_SENSORS + ATLAS_GROUND_TRUTH, e.g. the
    scenario command's lcm-logger output); ticks present on both channels, in tick order."""
    import lcm
    from atlas_lcm import ground_truth_t, sensors_t

    sensors, truth = {}, {}
    for ev in lcm.EventLog(str(path), "r"):
        if ev.channel == "ATLAS_SENSORS":
            m = sensors_t.decode(ev.data)
            sensors[m.tick] = m
        elif ev.channel == "ATLAS_GROUND_TRUTH":
            m = ground_truth_t.decode(ev.data)
            truth[m.tick] = m
    ticks = sorted(set(sensors) & set(truth))
    out = {k: [] for k in ("utime", "tick", "q", "v", "tau", "quat", "gyro", "accel", "wrench",
                           "gt_q", "gt_v", "gt_contact", "gt_wrench", "gt_fell")}
    for t in ticks:
        s, g = sensors[t], truth[t]
        for key, val in (("utime", s.utime), ("tick", s.tick), ("q", s.q_measured), ("v", s.v_measured),
                         ("tau", s.tau_measured), ("quat", s.quat_world_imu),
                         ("gyro", s.angular_velocity_imu),
                         ("accel", s.linear_acceleration_imu), ("wrench", s.wrench_foot_ft),
                         ("gt_q", g.state.q), ("gt_v", g.state.v), ("gt_contact", g.foot_contact),
                         ("gt_wrench", g.wrench_world_foot),
                         ("gt_fell", g.non_foot_contact or g.pelvis_height_above_ground_m < 0.55)):
            out[key].append(val)
    return {k: np.asarray(v) for k, v in out.items()}


def errors(log: dict[str, np.ndarray], res: dict[str, np.ndarray], skip: int = 0) -> dict[str, float]:
    """Estimate-vs-truth metrics over ticks >= skip (positions relative to the start) [m, m/s, rad]."""
    import pinocchio as pin

    from services.estimator.attitude import quat_to_matrix

    q, v, gq, gv = res["q"], res["v"], log["gt_q"], log["gt_v"]
    e_p = (q[:, :3] - q[0, :3]) - (gq[:, :3] - gq[0, :3])
    e_v = world_velocity(q, v) - world_velocity(gq, gv)
    att = np.array([np.linalg.norm(pin.log3(quat_to_matrix(q[k, 3:7]).T @ quat_to_matrix(gq[k, 3:7])))
                    for k in range(skip, len(q), 10)])
    sl = slice(skip, None)
    return {
        "drift_max_m": float(np.linalg.norm(e_p[sl], axis=1).max()),
        "horizontal_rmse_m": float(np.sqrt((e_p[sl, :2] ** 2).sum(1).mean())),
        "height_rmse_m": float(np.sqrt((e_p[sl, 2] ** 2).mean())),
        "height_abs_max_m": float(np.abs(q[sl, 2] - gq[sl, 2]).max()),
        "velocity_rmse_mps": float(np.sqrt((e_v[sl] ** 2).sum(1).mean())),
        "attitude_max_rad": float(att.max()),
        "omega_rmse_radps": float(np.sqrt(((v[sl, 3:6] - gv[sl, 3:6]) ** 2).sum(1).mean())),
        "joint_v_rmse_radps": float(np.sqrt(((v[sl, 6:] - gv[sl, 6:]) ** 2).mean())),
        "distance_m": float(np.linalg.norm(gq[-1, :2] - gq[0, :2])),
    }
