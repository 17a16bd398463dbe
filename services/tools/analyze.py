"""Turn an LCM log into plots and a summary table: `python -m services.tools.analyze LOG`.

Writes, next to the log (or --out-dir): analysis_tracking.png (COM and feet, desired vs
actual), analysis_timing.png (histograms of the sensor -> command latency and of each service's
compute time against its budget), analysis_forces.png (normal contact force per foot),
analysis_cop.png (centre of pressure against the support polygon), analysis_summary.md and
analysis_summary.json. A plot whose data is not in the log is skipped and the summary says so.

Timing comes from the monitor core run over the log (the logger's receive timestamps are the
wall clock); the scenario keys (fell, RMSEs, steps) from services.scenario.report.
CoP of foot i from its world wrench (f, tau) about the sole centre c_i, on the horizontal plane
through c_i: x = c_x - tau_y / f_z, y = c_y + tau_x / f_z; the combined CoP is the f_z-weighted
mean over the feet carrying more than MIN_FZ_N. The support polygon is the convex hull of the
soles (FOOT_SOLE rectangles at the feet's poses) in contact -- the polygon of paper Sec. III.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from services.common import lcm_util
from services.common.atlas_model import FOOT_SOLE
from services.common.status import MODE_WALK
from services.common.support import convex_hull
from services.monitor.core import Monitor
from services.monitor.node import _clean
from services.scenario.report import LogError
from services.tools.lcmlog import read_events

MIN_FZ_N = 10.0  # a foot carrying less is not a support [N]
COP_TOLERANCE_M = 0.001  # CoP further outside the polygon than this counts as outside [m]


def _yaw(qx, qy, qz, qw) -> float:
    return math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


def sole_corners(center, yaw: float) -> np.ndarray:
    """(4, 2) corners of a FOOT_SOLE rectangle centred at `center` (x y [m]) with heading yaw [rad]."""
    hl, hw = 0.5 * FOOT_SOLE.length, 0.5 * FOOT_SOLE.width
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center[:2])


def polygon_margin(p, poly: np.ndarray) -> float:
    """Smallest signed distance from p to the edge lines of a CCW convex polygon [m]: > 0 inside."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    e = b - a
    d = (e[:, 0] * (p[1] - a[:, 1]) - e[:, 1] * (p[0] - a[:, 0])) / np.linalg.norm(e, axis=1)
    return float(d.min())


class _Series:
    def __init__(self):
        self.gt_t, self.com, self.feet, self.yaw_feet, self.wrench, self.contact = [], [], [], [], [], []
        self.ctrl_t, self.com_des, self.swing_des, self.ctrl_support, self.ctrl_mode = [], [], [], [], []
        self.sensor_wall = []


def collect(log_path) -> tuple[_Series, Monitor, int]:
    """One pass over the log: time series for the plots, and the monitor's timing numbers."""
    from atlas_lcm import controller_status_t, ground_truth_t

    s = _Series()
    mon = Monitor()
    n = 0
    for ev in read_events(log_path):
        n += 1
        mon.handle(ev.channel, ev.data, ev.timestamp_us * 1e-6)
        try:
            if ev.channel == lcm_util.GROUND_TRUTH:
                m = ground_truth_t.decode(ev.data)
                s.gt_t.append(m.utime * 1e-6)
                s.com.append(m.p_world_com)
                s.feet.append(m.p_world_foot)
                s.yaw_feet.append([_yaw(*q) for q in m.quat_world_foot])
                s.wrench.append(m.wrench_world_foot)
                s.contact.append(m.foot_contact)
            elif ev.channel == lcm_util.CONTROLLER_STATUS:
                m = controller_status_t.decode(ev.data)
                s.ctrl_t.append(m.utime * 1e-6)
                s.com_des.append(m.p_world_com_desired)
                s.swing_des.append(m.p_world_swing_desired)
                s.ctrl_support.append(m.support)
                s.ctrl_mode.append(m.mode)
            elif ev.channel == lcm_util.SENSORS:
                s.sensor_wall.append(ev.timestamp_us * 1e-6)
        except ValueError as e:  # wrong fingerprint / short message: the monitor counts it too
            print(f"analyze: event at byte offset {ev.offset} on {ev.channel} does not decode: {e}",
                  file=sys.stderr)  # fmt: skip
    return s, mon, n


def cop_series(s: _Series):
    """(t, cop (N,2), margin (N,), polygon per sample) for samples with a foot in support."""
    ts, cops, margins, polys = [], [], [], []
    for t, feet, yaws, w, c in zip(s.gt_t, s.feet, s.yaw_feet, s.wrench, s.contact, strict=True):
        w = np.asarray(w)
        fz = w[:, 2]
        support = [i for i in (0, 1) if c[i] and fz[i] > MIN_FZ_N]
        if not support:
            continue
        cop = np.zeros(2)
        for i in support:
            cop += fz[i] * np.array([feet[i][0] - w[i, 4] / fz[i], feet[i][1] + w[i, 3] / fz[i]])
        cop /= fz[support].sum()
        poly = convex_hull(np.vstack([sole_corners(feet[i], yaws[i]) for i in support]))
        ts.append(t)
        cops.append(cop)
        margins.append(polygon_margin(cop, poly))
        polys.append(poly)
    return np.asarray(ts), np.asarray(cops).reshape(-1, 2), np.asarray(margins), polys


def _plots(s: _Series, mon: Monitor, out: Path, notes: list[str]) -> tuple[list[str], dict]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files, extra = [], {}
    if s.gt_t:
        t = np.asarray(s.gt_t)
        com, feet = np.asarray(s.com), np.asarray(s.feet)
        fig, ax = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
        for j, axis in enumerate("xyz"):
            ax[j, 0].plot(t, com[:, j], label="COM actual (ground truth)")
            if s.ctrl_t:
                ax[j, 0].plot(s.ctrl_t, np.asarray(s.com_des)[:, j], "--", label="COM desired (controller)")
            ax[j, 0].set_ylabel(f"COM {axis} [m]")
            for f, name in ((0, "left"), (1, "right")):
                ax[j, 1].plot(t, feet[:, f, j], label=f"{name} foot actual")
            if s.ctrl_t:
                walking = np.asarray(s.ctrl_mode) == MODE_WALK
                if walking.any():
                    sw = np.asarray(s.swing_des)[walking]
                    ax[j, 1].plot(np.asarray(s.ctrl_t)[walking], sw[:, j], ".", ms=1, label="swing desired")
            ax[j, 1].set_ylabel(f"foot {axis} [m]")
        ax[0, 0].legend(fontsize=7)
        ax[0, 1].legend(fontsize=7)
        ax[2, 0].set_xlabel("sim time [s]")
        ax[2, 1].set_xlabel("sim time [s]")
        if not s.ctrl_t:
            notes.append("no CONTROLLER_STATUS: tracking shows actual only (no desired)")
        fig.suptitle("tracking: desired vs actual")
        fig.tight_layout()
        files.append(_save(fig, out / "analysis_tracking.png"))

        w = np.asarray(s.wrench)
        fig, ax = plt.subplots(figsize=(10, 4))
        for f, name in ((0, "left"), (1, "right")):
            ax.plot(t, w[:, f, 2], label=f"{name} foot f_z")
        ax.plot(t, w[:, :, 2].sum(axis=1), "k", lw=0.8, label="sum")
        ax.set_xlabel("sim time [s]")
        ax.set_ylabel("normal contact force [N]")
        ax.legend()
        ax.set_title("contact forces (ground truth, world frame)")
        fig.tight_layout()
        files.append(_save(fig, out / "analysis_forces.png"))

        tc, cop, margin, polys = cop_series(s)
        if len(tc):
            fig, ax = plt.subplots(1, 2, figsize=(12, 5))
            step = max(1, len(polys) // 8)
            last_key = None
            for k in range(len(polys)):
                key = polys[k].round(3).tobytes()
                if k % step == 0 and key != last_key:
                    p = np.vstack([polys[k], polys[k][:1]])
                    ax[0].plot(p[:, 0], p[:, 1], color="0.6", lw=0.8)
                    last_key = key
            sc = ax[0].scatter(cop[:, 0], cop[:, 1], c=tc, s=2, cmap="viridis")
            fig.colorbar(sc, ax=ax[0], label="sim time [s]")
            ax[0].set_aspect("equal")
            ax[0].set_xlabel("x [m]")
            ax[0].set_ylabel("y [m]")
            ax[0].set_title("CoP (dots) and support polygons (grey)")
            ax[1].plot(tc, margin * 1e3)
            ax[1].axhline(0.0, color="r", lw=0.8)
            ax[1].set_xlabel("sim time [s]")
            ax[1].set_ylabel("CoP margin to polygon edge [mm] (< 0: outside)")
            fig.tight_layout()
            files.append(_save(fig, out / "analysis_cop.png"))
            outside = margin < -COP_TOLERANCE_M
            extra["cop"] = {"samples": int(len(tc)), "outside": int(outside.sum()),
                            "outside_fraction": float(outside.mean()), "min_margin_m": float(margin.min()),
                            "median_margin_m": float(np.median(margin))}  # fmt: skip
        else:
            notes.append("no foot carried more than 10 N: no CoP plot")
    else:
        notes.append("no ATLAS_GROUND_TRUTH: no tracking, force or CoP plots")

    series = [
        ("sensor -> command latency", mon.latency, None),
        ("controller tick (CONTROLLER_STATUS.tick_us)", mon.controller, mon.budgets.controller_tick_ms),
        ("replan (WALKING_PLAN.solve_ms)", mon.replan, mon.budgets.replan_ms),
    ]
    est = mon.status_compute.get(lcm_util.ESTIMATOR_STATUS)
    if est is not None:
        series.append(("estimator (ESTIMATOR_STATUS.compute_us)", est, mon.budgets.estimator_ms))
    if len(s.sensor_wall) > 1:
        dt = np.diff(np.asarray(s.sensor_wall)) * 1e3
        series.append(("ATLAS_SENSORS inter-arrival (wall)", dt, None))
    have = [(name, np.asarray(v.values if hasattr(v, "values") else v), b) for name, v, b in series]
    have = [h for h in have if h[1].size]
    if have:
        fig, ax = plt.subplots(1, len(have), figsize=(4.2 * len(have), 3.8), squeeze=False)
        for a, (name, v, budget) in zip(ax[0], have, strict=True):
            a.hist(v, bins=60)
            if budget is not None:
                a.axvline(budget, color="r", label=f"budget {budget} ms ({int((v > budget).sum())} misses)")
                a.legend(fontsize=7)
            a.set_title(name, fontsize=8)
            a.set_xlabel("ms")
            a.set_yscale("log")
        fig.tight_layout()
        files.append(_save(fig, out / "analysis_timing.png"))
    else:
        notes.append("no timing samples (no commands, controller status or plans)")
    plt.close("all")
    return files, extra


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=90)
    return str(path)


def _scenario_keys(log_path) -> dict:
    from services.scenario.report import compute_report, read_log

    r = compute_report(read_log(log_path), scenario=Path(log_path).parent.name, terrain="unknown",
                       state_source="unknown", wall_time_s=0.0, lcm_log=str(log_path), plots=[])  # fmt: skip
    keep = ("fell", "sim_time_s", "distance_m", "steps_planned", "steps_completed", "avg_speed_mps",
            "max_step_length_m", "com_rmse_m", "swing_foot_rmse_m", "estimator_pos_rmse_m",
            "estimator_vel_rmse_mps", "error")  # fmt: skip
    return {k: r[k] for k in keep if k in r}


def analyze(log_path: str | Path, out_dir: str | Path | None = None) -> dict:
    """Plots + analysis_summary.{md,json}; returns the summary. Raises LogError on a bad log."""
    log_path = Path(log_path)
    out = Path(out_dir) if out_dir else log_path.parent
    out.mkdir(parents=True, exist_ok=True)
    s, mon, n_events = collect(log_path)
    notes: list[str] = []
    plots, extra = _plots(s, mon, out, notes)
    summary = {
        "log": str(log_path),
        "events": n_events,
        "timing": mon.summary(),
        "scenario": _scenario_keys(log_path),
        **extra,
        "plots": plots,
        "notes": notes,
    }
    (out / "analysis_summary.json").write_text(json.dumps(_clean(summary), indent=2) + "\n")
    md = out / "analysis_summary.md"
    md.write_text(markdown(summary))
    summary["files"] = plots + [str(out / "analysis_summary.json"), str(md)]
    return summary


def _f(x, fmt="{:.3f}") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def markdown(summary: dict) -> str:
    t = summary["timing"]
    lat = t["latency_ms"]
    head = (f"{summary['events']} events; sim time {_f(t['sim_time_s'])} s; wall time "
            f"{_f(t['wall_time_s'], '{:.2f}')} s; real-time factor {_f(t['real_time_factor'], '{:.2f}')}")
    lines = [f"# Analysis of {summary['log']}", "", head, "", "## Channels", "",
             "| channel | type | count | rate [Hz sim] | rate [Hz wall] | jitter [ms] | max gap [ms] |",
             "|---|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    for ch, c in t["channels"].items():
        rates = f"{_f(c['rate_hz'], '{:.1f}')} | {_f(c['rate_wall_hz'], '{:.1f}')}"
        lines.append(f"| {ch} | {c['type']} | {c['count']} | {rates} | {_f(c['jitter_ms'])} | "
                     f"{_f(c['max_gap_ms'])} |")  # fmt: skip
    lines += ["", "## Timing", "",
              "| quantity | count | p50 [ms] | p99 [ms] | max [ms] | budget [ms] | misses |",
              "|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip

    def row(name, d, budget, misses):
        return (f"| {name} | {d['count']} | {_f(d['p50'])} | {_f(d['p99'])} | {_f(d['max'])} | "
                f"{budget} | {misses} |")  # fmt: skip

    lines.append(row("sensor -> command latency", lat, f"{lat['tick_period_ms']} (one tick)",
                     lat["over_tick_period"]))  # fmt: skip
    for name, key in (("controller tick", "controller_tick_ms"), ("replan", "replan_ms"),
                      ("estimator", "estimator_ms")):  # fmt: skip
        d = t[key]
        lines.append(row(name, d, d["budget_ms"], d["deadline_misses"]))
    lines += ["", f"Sensor ticks never answered: {t['sensor_ticks_unanswered']}; commands matching no "
              f"pending sensor tick: {t['commands_unmatched']}."]  # fmt: skip
    sc = summary.get("scenario", {})
    if sc:
        lines += ["", "## Scenario", "", "| key | value |", "|---|---|"]
        lines += [f"| {k} | {_f(v) if isinstance(v, float) else v} |" for k, v in sc.items()]
    cop = summary.get("cop")
    if cop:
        pct = 100 * cop["outside_fraction"]
        lines += ["", "## Centre of pressure", "",
                  f"{cop['outside']} of {cop['samples']} samples outside the support polygon by more than "
                  f"{COP_TOLERANCE_M * 1e3:.0f} mm ({pct:.1f} %); smallest margin "
                  f"{cop['min_margin_m'] * 1e3:.1f} mm, median {cop['median_margin_m'] * 1e3:.1f} mm."]
    if t["unknown_channels"]:
        lines += ["", "Unknown channels (listed, not decoded): " + ", ".join(t["unknown_channels"])]
    if summary["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in summary["notes"]]
    lines += ["", "## Plots", ""] + [f"- ![{Path(p).stem}]({Path(p).name})" for p in summary["plots"]]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.tools.analyze", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("log")
    ap.add_argument("--out-dir", default=None, help="default: the log's folder")
    args = ap.parse_args(argv)
    try:
        summary = analyze(args.log, args.out_dir)
    except LogError as e:
        print(f"analyze: {e}", file=sys.stderr)
        return 2
    for f in summary["files"]:
        print(f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
