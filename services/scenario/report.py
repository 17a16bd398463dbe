"""The scenario JSON report of docs/CONTRACTS.md, computed from a run's LCM log.

Definitions (docs/CONTRACTS.md): `fell` -- a body other than the feet touched the terrain, or the
pelvis came within 0.55 m of the ground beneath it; `steps_completed` -- touchdowns within 5 cm
(horizontal) of the planned foothold (the foothold: the sole centre 0.1 s after contact onset, once
the foot has rolled flat; a touchdown the foot does not stay on, or that the log ends before, is
none); `distance_m` -- the pelvis's horizontal displacement from start to end; `avg_speed_mps` --
the pelvis's displacement from the first lift-off to the last touchdown over that time (none for a
run that fell); `max_step_length_m` -- the largest advance between consecutive footholds of the two
feet along their mean heading; RMSEs over the whole walk, desired from the plan (as the controller
reports it) and actual from ground truth. The estimator's position RMSE is relative to the start
(its initial error removed, issue 6; the absolute one is estimator_pos_rmse_abs_m), its velocity
RMSE absolute, both for the pelvis in the world frame.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.common import lcm_util
from services.common.status import (
    MODE_HOLD,
    MODE_WALK,
    PLAN_INVALID_FOOTSTEPS,
    PLAN_OK,
    SUPPORT_LEFT,
    SUPPORT_RIGHT,
)
from services.common.walking_plan import quat_to_matrix
from services.tools.lcmlog import LogError, read_events

FALL_PELVIS_HEIGHT_M = 0.55
FOOTHOLD_TOLERANCE_M = 0.05
QP_BUDGET_MS = 0.5
DDP_BUDGET_MS = 50.0

REPORT_KEYS = (
    "scenario", "terrain", "state_source", "sim_time_s", "wall_time_s", "fell", "steps_planned",
    "steps_completed", "distance_m", "avg_speed_mps", "max_step_length_m", "com_rmse_m",
    "swing_foot_rmse_m", "qp_tick_ms", "qp_deadline_misses", "ddp_solve_ms", "ddp_deadline_misses",
    "estimator_pos_rmse_m", "estimator_vel_rmse_mps", "lcm_log", "plots",
)  # fmt: skip


def stats_ms(values_ms) -> dict | None:
    if len(values_ms) == 0:
        return None
    a = np.asarray(values_ms, dtype=float)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


@dataclass
class LogData:
    """Time series decoded from a log (only what the report and plots need)."""

    gt_t: list = field(default_factory=list)
    gt_tick: list = field(default_factory=list)
    pelvis: list = field(default_factory=list)  # p_world_pelvis
    pelvis_v: list = field(default_factory=list)  # world-frame pelvis velocity
    com: list = field(default_factory=list)
    com_v: list = field(default_factory=list)
    feet: list = field(default_factory=list)  # (2, 3)
    feet_quat: list = field(default_factory=list)  # (2, 4) x y z w
    feet_fz: list = field(default_factory=list)  # (2,) world-z contact force on each foot [N]
    contact: list = field(default_factory=list)  # (2,)
    non_foot_contact: list = field(default_factory=list)
    pelvis_height: list = field(default_factory=list)
    yaw: list = field(default_factory=list)
    ctrl: dict = field(default_factory=dict)  # tick -> controller_status_t
    plans: list = field(default_factory=list)  # walking_plan_t
    footstep_plans: list = field(default_factory=list)
    est: dict = field(default_factory=dict)  # tick -> (p_world, v_world)
    timing: list = field(default_factory=list)
    sim_status: list = field(default_factory=list)
    unknown_channels: dict = field(default_factory=lambda: defaultdict(int))
    # messages that do not decode as their channel's type (a corrupt-link fault puts them on the wire)
    undecodable: dict = field(default_factory=lambda: defaultdict(int))
    planner_status: list = field(default_factory=list)


def read_log(path: str | Path) -> LogData:
    from atlas_lcm import ground_truth_t

    d = LogData()
    offset = 0
    try:
        for ev in read_events(path):  # raises LogError with the byte offset on a damaged log
            offset = ev.offset
            ch = ev.channel
            if ch != lcm_util.GROUND_TRUTH:
                try:
                    _read_event(d, ch, ev.data)
                except ValueError:  # counted, not fatal: the evaluation needs the ground truth only
                    d.undecodable[ch] += 1
                continue
            if ch == lcm_util.GROUND_TRUTH:
                m = ground_truth_t.decode(ev.data)
                if d.gt_tick and m.tick <= d.gt_tick[-1]:
                    continue  # tick 0 is republished while the sim waits for its first command
                q, v = m.state.q, m.state.v
                R = quat_to_matrix(q[3:7])
                d.gt_t.append(m.utime * 1e-6)
                d.gt_tick.append(m.tick)
                d.pelvis.append(q[0:3])
                d.pelvis_v.append(R @ np.asarray(v[0:3]))
                d.yaw.append(math.atan2(R[1, 0], R[0, 0]))
                d.com.append(m.p_world_com)
                d.com_v.append(m.v_world_com)
                d.feet.append(m.p_world_foot)
                d.feet_quat.append(m.quat_world_foot)
                d.feet_fz.append((m.wrench_world_foot[0][2], m.wrench_world_foot[1][2]))
                d.contact.append(m.foot_contact)
                d.non_foot_contact.append(m.non_foot_contact)
                d.pelvis_height.append(m.pelvis_height_above_ground_m)
    except ValueError as e:  # a ground-truth message that does not decode
        raise LogError(f"{path}: event at byte offset {offset} does not decode: {e}") from e
    return d


def _read_event(d: LogData, ch: str, data: bytes) -> None:
    """One logged message of a channel other than the ground truth into `d` (ValueError if it does not
    decode as its channel's type)."""
    from atlas_lcm import (
        controller_status_t,
        footstep_plan_t,
        robot_state_t,
        service_status_t,
        timing_report_t,
        walking_plan_t,
    )

    if ch == lcm_util.CONTROLLER_STATUS:
        m = controller_status_t.decode(data)
        d.ctrl[m.sensor_tick] = m
    elif ch == lcm_util.WALKING_PLAN:
        d.plans.append(walking_plan_t.decode(data))
    elif ch == lcm_util.FOOTSTEP_PLAN:
        d.footstep_plans.append(footstep_plan_t.decode(data))
    elif ch == lcm_util.STATE:
        m = robot_state_t.decode(data)
        if len(m.q) < 7 or len(m.v) < 3 or not np.isfinite(np.r_[m.q[0:7], m.v[0:3]]).all():
            raise ValueError("state with non-finite or missing base coordinates")
        R = quat_to_matrix(m.q[3:7])
        d.est[m.tick] = (np.asarray(m.q[0:3]), R @ np.asarray(m.v[0:3]))
    elif ch == lcm_util.TIMING_REPORT:
        d.timing.append(timing_report_t.decode(data))
    elif ch == lcm_util.SIM_STATUS:
        d.sim_status.append(service_status_t.decode(data))
    elif ch not in (lcm_util.SENSORS, lcm_util.COMMAND):
        if ch == lcm_util.PLANNER_STATUS:
            d.planner_status.append(service_status_t.decode(data))
        d.unknown_channels[ch] += 1  # channels the report's own numbers do not use


def walked_footsteps(d: LogData) -> list:
    """((plan_id, index), footstep_t) of the footsteps the run was asked to walk: those of its
    footstep plan; with several (an
    operator's, teleoperation: each replaces the footsteps at a touchdown), of each plan the ones
    walked before the next took over (as many as the WALKING_PLANs it got, one per footstep
    started), then all of the last plan's."""
    plans: dict = {}
    for m in d.footstep_plans:  # republished copies keep the first
        plans.setdefault(int(getattr(m, "plan_id", 0)), m)

    def of(pid: int, n: int | None = None) -> list:
        return [((pid, i), s) for i, s in enumerate(plans[pid].steps[:n])]

    ids = list(plans)
    if len(ids) <= 1:
        return of(ids[0]) if ids else []
    started: dict = defaultdict(int)
    for m in d.plans:
        if m.status == 0:
            started[int(m.plan_id)] += 1
    steps = []
    for pid in ids[:-1]:
        steps += of(pid, started[pid])
    return steps + of(ids[-1])


def planned_footholds(d: LogData) -> dict:
    """(plan_id, footstep index) -> the (x, y) the planner last sent for that footstep's touchdown
    [m], where it differs from the footstep plan's by more than 1 mm: the footsteps the step
    adjustment moved (PlannerConfig.step_adjust), and those moved with them."""
    given = {(int(getattr(m, "plan_id", 0)), i): np.asarray(s.p_world_sole[:2], dtype=float)
             for m in d.footstep_plans for i, s in enumerate(m.steps)}
    out = {}
    for m in d.plans:
        if m.status != 0:
            continue
        for ph in m.phases:  # a swing is two phases; the second ends at the touchdown
            key = (int(m.plan_id), int(ph.step_index))
            if ph.swing_foot >= 0 and key in given:
                p = np.asarray(ph.p_world_foot_end[ph.swing_foot][:2], dtype=float)
                if np.linalg.norm(p - given[key]) > 1e-3:
                    out[key] = p
                else:
                    out.pop(key, None)
    return out


SETTLE_S = 0.1  # a touchdown's foothold is where the sole is this long after contact onset [s]
MIN_AIR_S = 0.05  # a contact gap shorter than this is a scuff within one stance, not a step [s]


def _touchdowns(d: LogData):
    """(time, foot, foothold, settle tick) of every touchdown and (time, foot) of every lift-off,
    from ground truth contact. The foothold is the sole centre SETTLE_S after contact onset (a heel
    strike first touches with the foot still pitched, the foot then rolls flat onto its foothold);
    a touchdown whose foot is not in contact then, or that the log ends before, is not counted."""
    downs, ups = [], []
    c = np.asarray(d.contact, dtype=bool)
    feet = np.asarray(d.feet)
    t = np.asarray(d.gt_t)
    for f in (0, 1):
        k_up = None
        for k in range(1, len(c)):
            if c[k - 1, f] and not c[k, f]:
                k_up = k
            elif c[k, f] and not c[k - 1, f] and k_up is not None:
                if t[k] - t[k_up] >= MIN_AIR_S:
                    ups.append((t[k_up], f))
                    # a touchdown counts once the foot is still (or again) in contact SETTLE_S later
                    # within the log: a touch in the log's last ticks, or a bounce, is not a foothold
                    k_s = int(np.searchsorted(t, t[k] + SETTLE_S))
                    if k_s < len(t) and c[k_s, f]:
                        downs.append((t[k], f, feet[k_s, f], k_s))
                k_up = None
    downs.sort(key=lambda e: e[0])
    ups.sort(key=lambda e: e[0])
    return downs, ups


# Gait quality (issue 15), from ground truth: thresholds of a stance the foot holds.
SLIP_LIMIT_M = 0.01
YAW_DRIFT_LIMIT_DEG = 2.0
TOUCHDOWN_PEAK_LIMIT_BW = 2.0
FLAT_TILT_RAD = 0.05  # a stance tick counts for slip while the sole is within this of its settled tilt
TOUCHDOWN_WINDOW_S = 0.2  # the touchdown force peak is looked for this long after contact onset [s]
FORCE_MEAN_TICKS = 5  # the peak is of the 5 ms running mean (one tick: the LCP's impulse spikes)


def _stances(d: LogData):
    """(foot, k_start, k_end, from_touchdown) of every stance: contact intervals of ground truth,
    gaps shorter than MIN_AIR_S merged (a scuff within one stance)."""
    c = np.asarray(d.contact, dtype=bool)
    t = np.asarray(d.gt_t)
    out = []
    for f in (0, 1):
        k, n = 0, len(c)
        while k < n:
            if not c[k, f]:
                k += 1
                continue
            k0, from_td = k, k > 0
            while True:
                while k < n and c[k, f]:
                    k += 1
                j = k
                while j < n and not c[j, f]:
                    j += 1
                if j < n and t[j] - t[k - 1] < MIN_AIR_S:
                    k = j  # a short gap: the same stance goes on
                    continue
                break
            out.append((f, k0, k, from_td))
    return sorted(out, key=lambda s: s[1])


def gait_quality(d: LogData) -> dict | None:
    """Per stance, from ground truth: the sole centre's horizontal slip and its yaw drift from where
    it is SETTLE_S after contact onset (the landing settled) to lift-off, over the ticks where the
    sole lies as it settled (tilt within FLAT_TILT_RAD: a toe push-off's roll is not slip); and the
    peak of the 5 ms mean normal force in the first TOUCHDOWN_WINDOW_S of a touchdown, in body
    weights (the weight measured standing: the median total normal force in double support over
    the first second)."""
    if not d.gt_t or not d.feet_quat:
        return None
    t = np.asarray(d.gt_t)
    feet = np.asarray(d.feet)
    quat = np.asarray(d.feet_quat)
    fz = np.asarray(d.feet_fz)
    c = np.asarray(d.contact, dtype=bool)
    early = (t < t[0] + 1.0) & c[:, 0] & c[:, 1]
    weight = float(np.median(fz[early].sum(axis=1))) if early.any() else float("nan")
    win = FORCE_MEAN_TICKS
    stances = []
    for f, k0, k1, from_td in _stances(d):
        kr = int(np.searchsorted(t, t[k0] + SETTLE_S))
        row: dict = {"foot": f, "t_start_s": float(t[k0]), "t_end_s": float(t[k1 - 1])}
        if kr < k1:
            R = np.array([quat_to_matrix(q) for q in quat[kr:k1, f]])
            z_ref = R[0][:, 2]
            tilt = np.arccos(np.clip(R[:, :, 2] @ z_ref, -1.0, 1.0))
            flat = tilt < FLAT_TILT_RAD
            dp = np.linalg.norm(feet[kr:k1, f, :2] - feet[kr, f, :2], axis=1)
            yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
            dyaw = np.abs((yaw - yaw[0] + math.pi) % (2 * math.pi) - math.pi)
            row["slip_m"] = float(dp[flat].max())
            row["yaw_drift_deg"] = float(np.degrees(dyaw[flat].max()))
        if from_td and weight > 0:
            kw = int(np.searchsorted(t, t[k0] + TOUCHDOWN_WINDOW_S))
            seg = fz[k0 : max(kw, k0 + win), f]
            if len(seg) >= win:
                mean = np.convolve(seg, np.ones(win) / win, mode="valid")
                row["touchdown_peak_bw"] = float(mean.max() / weight)
        stances.append(row)

    def worst(key):
        vals = [s[key] for s in stances if key in s]
        return max(vals) if vals else None

    def over(key, limit):
        return sum(1 for s in stances if s.get(key, 0.0) > limit)

    return {
        "stances": len(stances),
        "body_weight_N": weight,
        "slip_max_m": worst("slip_m"),
        "yaw_drift_max_deg": worst("yaw_drift_deg"),
        "touchdown_peak_max_bw": worst("touchdown_peak_bw"),
        "stances_over_slip_limit": over("slip_m", SLIP_LIMIT_M),
        "stances_over_yaw_limit": over("yaw_drift_deg", YAW_DRIFT_LIMIT_DEG),
        "touchdowns_over_peak_limit": over("touchdown_peak_bw", TOUCHDOWN_PEAK_LIMIT_BW),
        "limits": {"slip_m": SLIP_LIMIT_M, "yaw_drift_deg": YAW_DRIFT_LIMIT_DEG,
                   "touchdown_peak_bw": TOUCHDOWN_PEAK_LIMIT_BW},
        "per_stance": stances,
    }


def compute_report(d: LogData, scenario: str, terrain: str, state_source: str, wall_time_s: float,
                   lcm_log: str, plots: list[str]) -> dict:  # fmt: skip
    r: dict = dict.fromkeys(REPORT_KEYS)
    r.update(scenario=scenario, terrain=terrain, state_source=state_source, wall_time_s=wall_time_s)
    r["lcm_log"] = lcm_log
    r["plots"] = plots
    if not d.gt_t:
        r["fell"] = None
        r["error"] = "no ground truth in the log: the simulator did not run"
        return r
    r["sim_time_s"] = d.gt_t[-1]
    h = np.asarray(d.pelvis_height)
    r["fell"] = bool(any(d.non_foot_contact) or (h < FALL_PELVIS_HEIGHT_M).any())
    pel = np.asarray(d.pelvis)
    r["distance_m"] = float(np.linalg.norm(pel[-1, :2] - pel[0, :2]))
    r["pelvis_max_deviation_m"] = float(np.max(np.linalg.norm(pel - pel[0], axis=1)))

    steps = walked_footsteps(d)
    r["steps_planned"] = len(steps)
    downs, ups = _touchdowns(d)
    completed = 0
    moved = planned_footholds(d)
    for key, st in steps:
        target = moved.get(key, np.asarray(st.p_world_sole[:2]))
        if any(f == st.foot and np.linalg.norm(p[:2] - target) <= FOOTHOLD_TOLERANCE_M
               for _, f, p, _ in downs):
            completed += 1
    r["steps_completed"] = completed
    if steps and downs and ups and not r["fell"]:
        # the pelvis's displacement over the walk (first lift-off to last touchdown) over its time
        t_first_up, t_last_down = ups[0][0], downs[-1][0]
        if t_last_down > t_first_up:
            ka, kb = np.searchsorted(d.gt_t, [t_first_up, t_last_down])
            kb = min(int(kb), len(pel) - 1)
            walked = float(np.linalg.norm(pel[kb, :2] - pel[int(ka), :2]))
            r["avg_speed_mps"] = walked / (t_last_down - t_first_up)
    if steps and len(downs) >= 1:
        # step length: advance between consecutive footholds of the two feet, along the feet's mean
        # heading (the yaws of the two soles then; the pelvis swings about it in a fast walk)
        quat = d.feet_quat

        def foot_yaw(k, f):
            R = quat_to_matrix(quat[k][f])
            return math.atan2(R[1, 0], R[0, 0])

        holds = [(0.0, f, np.asarray(d.feet[0][f]), 0) for f in (0, 1)] + downs
        best = 0.0
        for i in range(2, len(holds)):
            _, f, p, k = holds[i]
            prev = next((h for h in reversed(holds[:i]) if h[1] != f), None)
            if prev is None:
                continue
            if quat:
                ya, yb = foot_yaw(k, f), foot_yaw(prev[3], prev[1])
                yaw = math.atan2(math.sin(ya) + math.sin(yb), math.cos(ya) + math.cos(yb))
            else:  # a log without foot orientations: the pelvis heading
                yaw = d.yaw[min(k, len(d.yaw) - 1)]
            heading = np.array([math.cos(yaw), math.sin(yaw)])
            best = max(best, float((p[:2] - prev[2][:2]) @ heading))
        r["max_step_length_m"] = best

    if d.ctrl:
        ticks = np.asarray(d.gt_tick)
        idx = {t: i for i, t in enumerate(ticks)}
        com_err, swing_err, tick_ms = [], [], []
        com = np.asarray(d.com)
        feet = np.asarray(d.feet)
        for tk, m in d.ctrl.items():
            tick_ms.append(m.tick_us * 1e-3)
            i = idx.get(tk)
            if i is None or m.mode == MODE_HOLD:
                continue
            com_err.append(np.sum((np.asarray(m.p_world_com_desired) - com[i]) ** 2))
            sw_d = np.asarray(m.p_world_swing_desired)
            # a swing reference exists (the controller sends zeros when the plan has no swing foot,
            # e.g. a late touchdown reaching down in double support)
            if m.support in (SUPPORT_LEFT, SUPPORT_RIGHT) and m.mode == MODE_WALK and sw_d.any():
                swing = 1 if m.support == SUPPORT_LEFT else 0  # the foot that swings
                swing_err.append(np.sum((sw_d - feet[i, swing]) ** 2))
        r["com_rmse_m"] = float(math.sqrt(np.mean(com_err))) if com_err else None
        if com_err:  # mean COM error over the last 0.5 s (at rest after a balance task)
            tail = com_err[-500:]
            r["com_error_final_m"] = float(np.mean(np.sqrt(tail)))
        r["swing_foot_rmse_m"] = float(math.sqrt(np.mean(swing_err))) if swing_err else None
        r["qp_tick_ms"] = stats_ms(tick_ms)
        r["qp_deadline_misses"] = int(np.sum(np.asarray(tick_ms) > QP_BUDGET_MS))
    solves = [p.solve_ms for p in d.plans if p.status == PLAN_OK]
    if solves:
        r["ddp_solve_ms"] = stats_ms(solves)
        r["ddp_deadline_misses"] = int(np.sum(np.asarray(solves) > DDP_BUDGET_MS))
    if d.est:
        ticks = np.asarray(d.gt_tick)
        idx = {t: i for i, t in enumerate(ticks)}
        pel_v = np.asarray(d.pelvis_v)
        pe, pa, ve = [], [], []
        offset = None  # position error relative to the start (issue 6): the initial error removed
        for tk, (p, v) in sorted(d.est.items()):
            i = idx.get(tk)
            if i is None:
                continue
            err = p - pel[i]
            if offset is None:
                offset = err.copy()
            pe.append(np.sum((err - offset) ** 2))
            pa.append(np.sum(err**2))
            ve.append(np.sum((v - pel_v[i]) ** 2))
        if pe:
            r["estimator_pos_rmse_m"] = float(math.sqrt(np.mean(pe)))
            r["estimator_pos_rmse_abs_m"] = float(math.sqrt(np.mean(pa)))
            r["estimator_vel_rmse_mps"] = float(math.sqrt(np.mean(ve)))
    r["gait_quality"] = gait_quality(d)
    if d.sim_status:
        last = d.sim_status[-1]
        r["sim_counters"] = dict(zip(last.counter_name, last.counter_value, strict=False))
    if d.unknown_channels:
        r["unknown_channels"] = dict(d.unknown_channels)
    r["log_undecodable"] = dict(d.undecodable)
    # footstep plans the planner refused (WALKING_PLAN status 1): the run did not walk what was asked
    r["plans_refused"] = [{"utime": int(p.utime), "plan_id": int(p.plan_id), "reason": p.status_reason}
                          for p in d.plans if p.status == PLAN_INVALID_FOOTSTEPS]
    return r


def check_against_sim_summary(r: dict, path: Path, ground_truth_logged: int) -> None:
    """Cross-check the report (made from the LCM log) with the counters the simulator wrote at exit:
    a fall the sim saw counts even if the log missed it, and ground-truth ticks missing from the log
    are counted (`ground_truth_missing`), so a lossy log cannot make a run look better than it was."""
    try:
        s = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        r["sim_summary_error"] = f"{path}: {e}"
        return
    r["sim_summary"] = s
    r["model_error"] = s.get("model_error")  # what the sim's robot differs by from the services' model
    if s.get("fell"):
        r["fell"] = True
    if "ticks" in s:
        r["ground_truth_missing"] = max(0, int(s["ticks"]) + 1 - ground_truth_logged)
