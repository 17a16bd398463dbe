"""Synthetic lockstep logs with known timing, for the tools' tests and the monitor benchmark.

`lockstep_events(n_ticks, ...)` yields (wall timestamp [us], channel, bytes) as lcm-logger would
record a lockstep run of the sim answered by stand_pd (real commands from its core), plus a
CONTROLLER_STATUS per tick, a WALKING_PLAN every `replan_every` ticks, status channels and one
channel of a type the project does not know -- with exactly known rates, latencies and misses.
"""

from __future__ import annotations

import numpy as np

from services.common import atlas_model, lcm_util
from services.common.constants import GRAVITY_MPS2
from services.common.state import NQ, NUM_JOINTS, NV, RobotState
from services.common.status import MODE_BALANCE, SERVICE_OK


def standing_state(tick: int, z: float = 0.853, sway_m: float = 0.0) -> RobotState:
    names = atlas_model.JOINT_NAMES
    nominal = atlas_model.nominal_standing_q()
    q = np.zeros(NQ)
    q[0:3] = (sway_m * np.sin(2 * np.pi * tick * 1e-3), 0.0, z)
    q[6] = 1.0  # quaternion x y z w
    q[7:] = [nominal.get(n, 0.0) for n in names]
    return RobotState(utime=tick * 1000, tick=tick, q=q, v=np.zeros(NV), contact=np.array([True, True]),
                      force_z=np.array([900.0, 900.0]), source="ground_truth")  # fmt: skip


def ground_truth_msg(tick: int, sway_m: float = 0.0):
    from atlas_lcm import ground_truth_t

    st = standing_state(tick, sway_m=sway_m)
    m = ground_truth_t()
    m.utime, m.tick = st.utime, tick
    m.state = lcm_util.state_to_msg(st)
    y = 0.11
    m.p_world_com = [st.q[0] + 0.02, 0.0, 1.0]
    m.v_world_com = [0.0, 0.0, 0.0]
    m.p_world_foot = [[0.0, y, 0.0], [0.0, -y, 0.0]]
    m.quat_world_foot = [[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]]
    # CoP of each foot at x = +0.02 (torque about y = -x fz) and y = 0 of the sole centre
    m.wrench_world_foot = [[0.0, 0.0, 900.0, 0.0, -0.02 * 900.0, 0.0] for _ in range(2)]
    m.foot_contact = [True, True]
    m.non_foot_contact = False
    m.pelvis_height_above_ground_m = 0.853
    m.external_force_world = [0.0, 0.0, 0.0]
    return m


def sensors_msg(tick: int):
    from atlas_lcm import sensors_t

    m = sensors_t()
    m.utime, m.tick, m.num_joints = tick * 1000, tick, NUM_JOINTS
    m.q_measured = [0.0] * NUM_JOINTS
    m.v_measured = [0.0] * NUM_JOINTS
    m.tau_measured = [0.0] * NUM_JOINTS
    m.quat_world_imu = [0.0, 0.0, 0.0, 1.0]
    m.angular_velocity_imu = [0.0, 0.0, 0.0]
    m.linear_acceleration_imu = [0.0, 0.0, GRAVITY_MPS2]
    m.wrench_foot_ft = [[0.0, 0.0, 900.0, 0.0, 0.0, 0.0] for _ in range(2)]
    return m


def stand_pd_command(gt) -> bytes:
    """What stand_pd answers to this ground truth (its real core and message builder)."""
    from services.stand_pd.core import StandPD
    from services.stand_pd.node import command_msg

    st = lcm_util.state_from_msg(gt.state)
    return command_msg(StandPD().step(st), st.utime, st.tick, "stand_pd").encode()


def controller_status_msg(tick: int, tick_us: float):
    from atlas_lcm import controller_status_t

    m = controller_status_t()
    m.utime, m.sensor_tick, m.solver, m.qp_status_text = tick * 1000, tick, "synthetic", "ok"
    m.mode = MODE_BALANCE
    m.tick_us = tick_us
    m.plan_replan_index = -1
    m.touchdown_foot = -1
    m.p_world_com_desired = [0.02, 0.0, 1.0]
    m.p_world_com_measured = [0.02, 0.0, 1.0]
    return m


def walking_plan_msg(tick: int, solve_ms: float, index: int):
    from atlas_lcm import walking_plan_t

    m = walking_plan_t()
    m.utime, m.t0_utime, m.replan_index, m.solve_ms = tick * 1000, tick * 1000, index, solve_ms
    return m


def status_msg(channel_service: str, tick: int, compute_us: float, counters: dict | None = None):
    return lcm_util.status_msg(channel_service, tick * 1000, SERVICE_OK, "", compute_us, counters or {})


def lockstep_events(n_ticks: int, rtf: float = 2.0, latency_us=300, controller_tick_us=None,
                    replan_every: int = 100, replan_ms=None, unknown_every: int = 10,
                    sway_m: float = 0.0):  # fmt: skip
    """Events of a lockstep run. Tick k's SENSORS is received at wall k * 1000 / rtf us, its
    GROUND_TRUTH 10 us later, its COMMAND latency_us(k) after SENSORS, then CONTROLLER_STATUS.
    latency_us, controller_tick_us (default 200 us) and replan_ms (default 20 ms) may be
    callables of the tick (or replan index)."""

    def val(f, k, default):
        if f is None:
            return default
        return f(k) if callable(f) else f

    period_us = 1000.0 / rtf
    n_replans = 0
    for k in range(n_ticks):
        t = k * period_us
        gt = ground_truth_msg(k, sway_m)
        events = [(t, lcm_util.SENSORS, sensors_msg(k).encode()),
                  (t + 10, lcm_util.GROUND_TRUTH, gt.encode())]  # fmt: skip
        lat = val(latency_us, k, 300)
        events.append((t + lat, lcm_util.COMMAND, stand_pd_command(gt)))
        events.append((t + lat + 5, lcm_util.CONTROLLER_STATUS,
                       controller_status_msg(k, val(controller_tick_us, k, 200.0)).encode()))  # fmt: skip
        if replan_every and k % replan_every == 0:
            ms = val(replan_ms, n_replans, 20.0)
            events.append((t + lat + 6, lcm_util.WALKING_PLAN, walking_plan_msg(k, ms, n_replans).encode()))
            n_replans += 1
        if k % 100 == 0:
            est = status_msg("estimator", k, 100.0)
            sim = status_msg("sim", k, 400.0, {"lockstep_timeouts": 0, "ticks": k})
            events.append((t + lat + 7, lcm_util.ESTIMATOR_STATUS, est.encode()))
            events.append((t + lat + 8, lcm_util.SIM_STATUS, sim.encode()))
        if unknown_every and k % unknown_every == 0:
            events.append((t + lat + 9, "SOMEONE_ELSES", b"\x01\x02\x03\x04not an atlas type at all"))
        for e in sorted(events, key=lambda e: e[0]):
            yield (int(round(e[0])), e[1], e[2])
