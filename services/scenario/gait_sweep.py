"""`make gait-sweep`: the default walking configuration over a grid of gaits on flat ground (issue 16).

Every cell is one run of the `flat` scenario through the ordinary scenario runner (lockstep,
estimated state, the default planner / controller / estimator options: none of the per-scenario
tunings of `long_steps`, `fast`, ...), with its own footsteps:

* step length 0.2, 0.35, 0.5, 0.7, 0.8 m x step period 0.6, 0.7, 0.8, 1.0 s (the grid);
* step width 0.18 and 0.28 m at 0.5 m / 0.8 s;
* backward steps of 0.3 m, sideways steps of 0.2 m, turning in place at 0.4 rad a step (0.8 s).

A cell's result, from its report (docs/CONTRACTS.md):

* `completed`: no fall and every footstep completed (steps_completed == steps_planned: each
  touchdown within 5 cm of its planned foothold), no service ended early, the planner refused
  nothing;
* `fell`: the report's `fell`;
* `refused`: the planner refuses the footsteps, with its reason: up front, before any process
  starts (the scenario command checks the footsteps with the planner's own validation, and the
  sweep does the same without starting a stack), or in the run (`plans_refused`);
* `incomplete`: no fall, but not every footstep completed;
* `error`: the run gave no report, or a service ended early (the stack broke; walk the cell again).

The pass rate is completed / (cells - refused). Writes runs/gait_sweep.json, runs/gait_sweep.md
(the table, also printed) and runs/gait_sweep.png (the pass/fail map).

    python -m services.scenario.gait_sweep [--jobs 2] [--steps 12] [--only L0.50_T0.80,turn0.40]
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

from services.scenario.runner import REPO, run_scenario_command

LENGTHS_M = (0.2, 0.35, 0.5, 0.7, 0.8)
PERIODS_S = (0.6, 0.7, 0.8, 1.0)
DEFAULT_STEPS = 12
TARGET_PASS_RATE = 0.95
# the CI-sized slice (tests/scenario/test_gait_sweep.py, in `make test`): a few footsteps of a short,
# a long (the gait rules' long strides) and a sideways cell, and turning in place
CI_CELLS = ("L0.35_T0.80", "L0.70_T0.80", "side0.20", "turn0.40")
CI_STEPS = 4


@dataclass(frozen=True)
class Cell:
    name: str
    kind: str  # "grid" or "extra"
    args: tuple  # scenario options beyond --steps
    length_m: float | None = None
    period_s: float | None = None
    label: str = ""


def cells() -> list[Cell]:
    out = [Cell(f"L{L:.2f}_T{T:.2f}", "grid", ("--step-length", str(L), "--period", str(T)), L, T,
                f"{L} m x {T} s")
           for L in LENGTHS_M for T in PERIODS_S]  # fmt: skip
    for w in (0.18, 0.28):
        out.append(Cell(f"W{w:.2f}", "extra",
                        ("--step-length", "0.5", "--period", "0.8", "--step-width", str(w)),
                        0.5, 0.8, f"width {w} m (0.5 m x 0.8 s)"))
    out.append(Cell("back0.30", "extra", ("--walk", "backward", "--step-length", "0.3", "--period", "0.8"),
                    0.3, 0.8, "backward 0.3 m"))
    out.append(Cell("side0.20", "extra", ("--walk", "sideways", "--step-length", "0.2", "--period", "0.8"),
                    0.2, 0.8, "sideways 0.2 m"))
    out.append(Cell("turn0.40", "extra",
                    ("--walk", "turn-in-place", "--yaw-per-step", "0.4", "--period", "0.8"),
                    None, 0.8, "turn in place 0.4 rad"))
    return out


def scenario_argv(cell: Cell, steps: int, seed: int) -> list[str]:
    return ["flat", "--steps", str(steps), *cell.args, "--seed", str(seed), "--state", "estimated"]


def refusal(argv: list[str]) -> str | None:
    """The planner's reason for refusing the cell's footsteps up front (no stack started), or None."""
    from services.scenario.cli import common_parser
    from services.scenario.scenarios import SCENARIOS, ScenarioError

    args = common_parser("gait_sweep").parse_args(argv)
    try:
        SCENARIOS[args.name](args)
    except ScenarioError as e:
        return str(e)
    return None


def classify(r: dict) -> tuple[str, str | None]:
    """(result, reason) of one walked cell's report; see the module docstring. A refusal in the run
    (the planner replans from the measured feet, and a foot that landed off its foothold can leave
    the next one out of reach) is a walk that did not complete, not a cell refused up front."""
    refused = r.get("plans_refused") or []
    why = None
    if refused:
        p = refused[0]
        why = f"the planner refused footstep plan {p.get('plan_id')} mid-walk: {p.get('reason')}"
    if r.get("fell"):
        return "fell", why
    if r.get("fell") is None:
        return "error", r.get("error") or "no fall result in the report"
    if why:
        return "incomplete", why
    early = r.get("services_exited_early") or {}
    if early or r.get("stopped_by"):  # the stack broke: the run says nothing about the gait
        return "error", r.get("stopped_by") or ("services ended early: " + ", ".join(sorted(early)))
    planned, done = r.get("steps_planned"), r.get("steps_completed")
    if planned and done == planned:
        return "completed", None
    return "incomplete", f"{done}/{planned} footsteps within 5 cm of their footholds"


def run_cell(cell: Cell, steps: int, seed: int, timeout_s: float | None = None) -> dict:
    argv = scenario_argv(cell, steps, seed)
    base = {"cell": cell.name, "kind": cell.kind, "label": cell.label, "length_m": cell.length_m,
            "period_s": cell.period_s, "argv": argv}  # fmt: skip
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


def from_report(r: dict, rc: int | None = None, wall: float | None = None) -> dict:
    """The sweep's fields of one walked cell from its report."""
    result, why = classify(r)
    g = r.get("gait_quality") or {}
    return {
        "result": result, "reason": why, "refused_up_front": False, "exit_code": rc,
        "fell": r.get("fell"), "steps_completed": r.get("steps_completed"),
        "steps_planned": r.get("steps_planned"), "sim_time_s": r.get("sim_time_s"),
        "distance_m": r.get("distance_m"), "avg_speed_mps": r.get("avg_speed_mps"),
        "max_step_length_m": r.get("max_step_length_m"), "com_rmse_m": r.get("com_rmse_m"),
        "swing_foot_rmse_m": r.get("swing_foot_rmse_m"), "slip_max_m": g.get("slip_max_m"),
        "yaw_drift_max_deg": g.get("yaw_drift_max_deg"),
        "touchdown_peak_max_bw": g.get("touchdown_peak_max_bw"),
        "run_dir": str(Path(r["lcm_log"]).parent) if r.get("lcm_log") else None,
        "sweep_wall_s": None if wall is None else round(wall, 1),
    }  # fmt: skip


def summarize(results: list[dict], target: float = TARGET_PASS_RATE) -> dict:
    counts = {k: sum(r["result"] == k for r in results)
              for k in ("completed", "fell", "incomplete", "refused", "error")}  # fmt: skip
    walked = len(results) - counts["refused"]
    rate = counts["completed"] / walked if walked else None
    return {"cells": len(results), **counts, "walked": walked, "pass_rate": rate,
            "target_pass_rate": target, "target_met": rate is not None and rate >= target}


def _f(v, fmt, scale=1.0):
    return "n/a" if v is None else fmt.format(scale * v)


# the table's columns after cell, label, result and steps: (header, report field, format, scale)
GAIT_COLUMNS = (("avg speed m/s", "avg_speed_mps", "{:.2f}", 1.0),
                ("max step m", "max_step_length_m", "{:.2f}", 1.0))
QUALITY_COLUMNS = (("slip max mm", "slip_max_m", "{:.1f}", 1e3),
                   ("yaw drift max deg", "yaw_drift_max_deg", "{:.1f}", 1.0),
                   ("touchdown peak BW", "touchdown_peak_max_bw", "{:.2f}", 1.0))


def table(results: list[dict], label: str = "gait", columns=GAIT_COLUMNS, target: float = TARGET_PASS_RATE,
          walked_text: str = "cells walked", refused_text: str = "refused by the planner") -> str:
    """The sweep's markdown table (cell, label, result, footsteps, columns, gait quality, reason) and
    its summary line."""
    cols = (*columns, *QUALITY_COLUMNS)
    head = ["cell", label, "result", "steps", *(c[0] for c in cols), "reason"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        steps = ("n/a" if r.get("steps_planned") is None
                 else f"{r['steps_completed']}/{r['steps_planned']}")  # fmt: skip
        lines.append("| " + " | ".join([r["cell"], r["label"], r["result"], steps,
                                        *(_f(r.get(k), fmt, sc) for _, k, fmt, sc in cols),
                                        (r.get("reason") or "").replace("|", "/")]) + " |")  # fmt: skip
    s = summarize(results, target)
    rate = "n/a" if s["pass_rate"] is None else f"{100 * s['pass_rate']:.0f} %"
    lines.append("")
    lines.append(f"{s['completed']} of {s['walked']} {walked_text} completed ({rate}; target "
                 f"{100 * target:.0f} %: {'met' if s['target_met'] else 'not met'}); "
                 f"{s['fell']} fell, {s['incomplete']} incomplete, {s['error']} errors; "
                 f"{s['refused']} {refused_text} (counted apart)")
    return "\n".join(lines)


def draw_cell(ax, x: float, y: float, r: dict, fontsize: int = 8) -> None:
    """One cell of a pass/fail map: a square in its result's colour, the result and footsteps on it."""
    from matplotlib.patches import Rectangle

    colour = COLOURS.get(r["result"], "white")
    ax.add_patch(Rectangle((x, y), 1, 1, facecolor=colour, edgecolor="white", lw=2))
    steps = "" if r.get("steps_planned") is None else f"\n{r['steps_completed']}/{r['steps_planned']}"
    ax.text(x + 0.5, y + 0.5, r["result"] + steps, ha="center", va="center", fontsize=fontsize, color="white")


COLOURS = {"completed": "#3a9d4a", "fell": "#d23c32", "incomplete": "#f0a030", "refused": "#9a9a9a",
           "error": "#5a2a82"}  # fmt: skip


def write_png(results: list[dict], path: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    by = {r["cell"]: r for r in results}
    grid = [r for r in results if r["kind"] == "grid"]
    extra = [r for r in results if r["kind"] == "extra"]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [4, 2.2]})

    for i, L in enumerate(LENGTHS_M):
        for j, T in enumerate(PERIODS_S):
            r = by.get(f"L{L:.2f}_T{T:.2f}")
            if r is not None:
                draw_cell(ax, j, i, r)
    ax.set_xlim(0, len(PERIODS_S))
    ax.set_ylim(0, len(LENGTHS_M))
    ax.set_xticks([j + 0.5 for j in range(len(PERIODS_S))], [f"{T} s" for T in PERIODS_S])
    ax.set_yticks([i + 0.5 for i in range(len(LENGTHS_M))], [f"{L} m" for L in LENGTHS_M])
    ax.set_xlabel("step period")
    ax.set_ylabel("step length")
    ax.set_title(f"flat, default configuration ({len(grid)} cells)")
    for k, r in enumerate(extra):
        draw_cell(ax2, 0, len(extra) - 1 - k, r)
    ax2.set_xlim(0, 1)
    ax2.set_ylim(0, max(1, len(extra)))
    ax2.set_xticks([])
    ax2.set_yticks([len(extra) - 1 - k + 0.5 for k in range(len(extra))], [r["label"] for r in extra],
                   fontsize=8)  # fmt: skip
    ax2.yaxis.tick_right()
    ax2.set_title("other gaits")
    fig.legend(handles=[Patch(color=c, label=k) for k, c in COLOURS.items()], loc="lower center", ncol=5,
               frameon=False)  # fmt: skip
    s = summarize(results)
    rate = "n/a" if s["pass_rate"] is None else f"{100 * s['pass_rate']:.0f} %"
    fig.suptitle(title or f"gait sweep: {s['completed']}/{s['walked']} walked cells completed ({rate}), "
                          f"{s['refused']} refused")  # fmt: skip
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.scenario.gait_sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=2, help="cells run at once, each its own stack (default 2)")
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="footsteps per cell (default 12)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", default=None, help="comma-separated cell names (default: every cell)")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "gait_sweep.json",
                    help="JSON (beside it: .md table, .png map)")
    ap.add_argument("--timeout", type=float, default=None, help="wall-clock limit per cell [s]")
    ap.add_argument("--reuse", type=Path, default=None,
                    help="an earlier sweep's JSON: its cells (other than --only's) are taken from their run "
                         "folders' report.json again instead of walked again")
    args = ap.parse_args(argv)
    todo = cells()
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = sorted(set(names) - {c.name for c in todo})
        if unknown:
            ap.error(f"unknown cells {', '.join(unknown)}; known: {', '.join(c.name for c in todo)}")
        if args.reuse is None:
            todo = [c for c in todo if c.name in names]
    else:
        names = []
    earlier = {}
    if args.reuse is not None:
        old = json.loads(args.reuse.read_text())
        if old.get("steps") != args.steps or old.get("seed") != args.seed:
            ap.error(f"--reuse {args.reuse}: {old.get('steps')} footsteps, seed {old.get('seed')}; "
                     f"this sweep {args.steps}, seed {args.seed}")
        earlier = {c["cell"]: c for c in old["cells"] if c["cell"] not in names}
    t0 = time.monotonic()

    def one(cell):
        e = earlier.get(cell.name)
        if e is not None and e.get("run_dir") and (Path(e["run_dir"]) / "report.json").exists():
            keep = {k: e[k] for k in ("cell", "kind", "label", "length_m", "period_s", "argv")}
            r = keep | {"refused_up_front": False, "exit_code": e.get("exit_code")} | from_report(
                json.loads((Path(e["run_dir"]) / "report.json").read_text()), e.get("exit_code"),
                e.get("sweep_wall_s"))
        else:
            r = run_cell(cell, args.steps, args.seed, args.timeout)
        steps = "" if r.get("steps_planned") is None else f" {r['steps_completed']}/{r['steps_planned']}"
        why = f" ({r['reason']})" if r.get("reason") else ""
        print(f"gait sweep: {cell.name}: {r['result']}{steps}{why}", file=sys.stderr, flush=True)
        return r

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(one, todo))
    md = table(results)
    print(md)
    doc = {"date": time.strftime("%Y-%m-%d %H:%M"), "steps": args.steps, "seed": args.seed,
           "state_source": "estimated", "pacing": "lockstep", "wall_s": round(time.monotonic() - t0, 1),
           "summary": summarize(results), "cells": results}  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2))
    args.out.with_suffix(".md").write_text(md + "\n")
    png = write_png(results, args.out.with_suffix(".png"))
    print(f"gait sweep: {args.out}, {args.out.with_suffix('.md')}, {png}")
    # the gate: the pass rate over the cells walked, and every cell gave a result
    ok = doc["summary"]["target_met"] and not any(r["result"] == "error" for r in results)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
