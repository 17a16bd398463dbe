"""`make terrain-sweep`: the default walking configuration over stairs, slopes and rough ground (issue 16).

Every cell is one run of a terrain scenario through the ordinary scenario runner (lockstep,
estimated state, the default planner / controller / estimator options; the A* footstep planner
places the footsteps on the terrain, services/footsteps/astar.py):

* stairs of rise 0.1, 0.15, 0.2 m x tread 0.3, 0.35, 0.4 m: up 4 risers, across a 1 m landing
  and down 4 risers to the floor (`stairs --stair-descend --stair-count 4`);
* slopes of 0.1, 0.2, 0.3, 0.4 rad: up a 3 m ramp, across a 1.5 m landing, down (`slope`);
* rough ground, seeds 1 to 10 (terrain and sensor noise): 12 m of tilted blocks (`rough`).

A cell's result comes from its report as in the gait sweep (services/scenario/gait_sweep.py:
completed, fell, incomplete, error) or, when the A* finds no footsteps on the terrain or the
planner refuses them, `refused` with the reason, before any process starts, counted apart. The
pass rate is completed / (cells - refused); the issue asks 90 %. Writes runs/terrain_sweep.json,
.md (the table, also printed) and .png (the pass/fail map).

    python -m services.scenario.terrain_sweep [--jobs 2] [--only stairs0.20x0.40,rough3]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from services.scenario import gait_sweep
from services.scenario.gait_sweep import COLOURS, from_report, refusal
from services.scenario.runner import REPO, run_scenario_command

RISES_M = (0.1, 0.15, 0.2)
TREADS_M = (0.3, 0.35, 0.4)
STAIR_COUNT = 4
SLOPES_RAD = (0.1, 0.2, 0.3, 0.4)
ROUGH_SEEDS = tuple(range(1, 11))
TARGET_PASS_RATE = 0.90


@dataclass(frozen=True)
class Cell:
    name: str
    kind: str  # "stairs", "slope" or "rough"
    argv: tuple  # the scenario command line
    label: str
    value: tuple  # (rise, tread) | (angle,) | (seed,)


def cells() -> list[Cell]:
    out = [Cell(f"stairs{h:.2f}x{t:.2f}", "stairs",
                ("stairs", "--stair-height", str(h), "--stair-run", str(t), "--stair-count", str(STAIR_COUNT),
                 "--stair-descend"), f"stairs {h} m x {t} m, up and down", (h, t))
           for h in RISES_M for t in TREADS_M]  # fmt: skip
    out += [Cell(f"slope{a:.1f}", "slope", ("slope", "--slope", str(a)), f"slope {a} rad, up and down",
                 (a,)) for a in SLOPES_RAD]  # fmt: skip
    out += [Cell(f"rough{s}", "rough", ("rough", "--seed", str(s)), f"rough seed {s}", (s,))
            for s in ROUGH_SEEDS]
    return out


def run_cell(cell: Cell, timeout_s: float | None = None) -> dict:
    argv = [*cell.argv, "--state", "estimated"]
    base = {"cell": cell.name, "kind": cell.kind, "label": cell.label, "value": list(cell.value),
            "argv": argv}
    reason = refusal(argv)
    if reason is not None:
        return base | {"result": "refused", "reason": reason, "refused_up_front": True}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        r, rc, tail = run_scenario_command(argv, Path(tmp) / "report.json", timeout_s)
        wall = time.monotonic() - t0
        if r is None:
            return base | {"result": "error", "reason": " | ".join(tail) or f"exit {rc}", "exit_code": rc,
                           "sweep_wall_s": round(wall, 1)}  # fmt: skip
    return base | from_report(r, rc, wall)


COLUMNS = (("distance m", "distance_m", "{:.2f}", 1.0), ("avg speed m/s", "avg_speed_mps", "{:.2f}", 1.0))


def summarize(results: list[dict]) -> dict:
    return gait_sweep.summarize(results, TARGET_PASS_RATE)


def table(results: list[dict]) -> str:
    return gait_sweep.table(results, "terrain", COLUMNS, TARGET_PASS_RATE, "plannable cells",
                            "refused up front")


def write_png(results: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    by = {r["cell"]: r for r in results}
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), gridspec_kw={"width_ratios": [3, 1.3, 2.5]})

    def box(a, x, y, r):
        gait_sweep.draw_cell(a, x, y, r, fontsize=7)

    for ax, kind in zip(axes, ("stairs", "slope", "rough"), strict=True):
        if not any(r.get("kind") == kind for r in results):
            ax.text(0.5, 0.5, "not run in this sweep", ha="center", va="center", transform=ax.transAxes,
                    color="#777777")
    ax = axes[0]
    for i, h in enumerate(RISES_M):
        for j, t in enumerate(TREADS_M):
            r = by.get(f"stairs{h:.2f}x{t:.2f}")
            if r is not None:
                box(ax, j, i, r)
    ax.set_xlim(0, len(TREADS_M))
    ax.set_ylim(0, len(RISES_M))
    ax.set_xticks([j + 0.5 for j in range(len(TREADS_M))], [f"{t} m" for t in TREADS_M])
    ax.set_yticks([i + 0.5 for i in range(len(RISES_M))], [f"{h} m" for h in RISES_M])
    ax.set_xlabel("tread")
    ax.set_ylabel("rise")
    ax.set_title(f"stairs, {STAIR_COUNT} up and {STAIR_COUNT} down")
    ax = axes[1]
    for i, a in enumerate(SLOPES_RAD):
        r = by.get(f"slope{a:.1f}")
        if r is not None:
            box(ax, 0, i, r)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, len(SLOPES_RAD))
    ax.set_xticks([])
    ax.set_yticks([i + 0.5 for i in range(len(SLOPES_RAD))], [f"{a} rad" for a in SLOPES_RAD])
    ax.set_title("slopes, up and down")
    ax = axes[2]
    for k, s in enumerate(ROUGH_SEEDS):
        r = by.get(f"rough{s}")
        if r is not None:
            box(ax, k % 5, 1 - k // 5, r)
    ax.set_xlim(0, 5)
    ax.set_ylim(0, 2)
    ax.set_xticks([k + 0.5 for k in range(5)], [f"{ROUGH_SEEDS[k]} / {ROUGH_SEEDS[k + 5]}" for k in range(5)])
    ax.set_yticks([0.5, 1.5], ["6-10", "1-5"])
    ax.set_xlabel("seed (top row / bottom row)")
    ax.set_title("rough ground, 12 m")
    fig.legend(handles=[Patch(color=c, label=k) for k, c in COLOURS.items()], loc="lower center", ncol=5,
               frameon=False)  # fmt: skip
    s = summarize(results)
    rate = "n/a" if s["pass_rate"] is None else f"{100 * s['pass_rate']:.0f} %"
    fig.suptitle(f"terrain sweep, default configuration: {s['completed']}/{s['walked']} plannable cells "
                 f"completed ({rate}), {s['refused']} refused")  # fmt: skip
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.scenario.terrain_sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=2, help="cells run at once, each its own stack (default 2)")
    ap.add_argument("--only", default=None, help="comma-separated cell names (default: every cell)")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "terrain_sweep.json",
                    help="JSON (beside it: .md table, .png map)")
    ap.add_argument("--timeout", type=float, default=None, help="wall-clock limit per cell [s]")
    args = ap.parse_args(argv)
    todo = cells()
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = sorted(set(names) - {c.name for c in todo})
        if unknown:
            ap.error(f"unknown cells {', '.join(unknown)}; known: {', '.join(c.name for c in todo)}")
        todo = [c for c in todo if c.name in names]
    t0 = time.monotonic()

    def one(cell):
        r = run_cell(cell, args.timeout)
        steps = "" if r.get("steps_planned") is None else f" {r['steps_completed']}/{r['steps_planned']}"
        why = f" ({r['reason']})" if r.get("reason") else ""
        print(f"terrain sweep: {cell.name}: {r['result']}{steps}{why}", file=sys.stderr, flush=True)
        return r

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(one, todo))
    md = table(results)
    print(md)
    doc = {"date": time.strftime("%Y-%m-%d %H:%M"), "state_source": "estimated", "pacing": "lockstep",
           "wall_s": round(time.monotonic() - t0, 1), "summary": summarize(results), "cells": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2))
    args.out.with_suffix(".md").write_text(md + "\n")
    png = write_png(results, args.out.with_suffix(".png"))
    print(f"terrain sweep: {args.out}, {args.out.with_suffix('.md')}, {png}")
    ok = doc["summary"]["target_met"] and not any(r["result"] == "error" for r in results)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
