"""`make push-sweep`: the largest pelvis push a flat walk survives, with and without footstep
adjustment in the DDP (issue 17 item 3; PlannerConfig.step_adjust, paper Section VI).

The walk: the `flat` scenario's footsteps (0.45 m steps, 0.22 m wide, 0.8 s period, 0.15 s double
support), in process and in lockstep (services/scenario/inproc.py: sim, estimator, planner session
and controller in one process, deterministic), on estimated state with the sim's sensor noise. A
0.1 s push on the pelvis is centred on the middle of the single support of footstep `--push-step`
(its time taken from the unpushed walk of the same configuration), in four directions in the
horizontal plane: forward (+x), backward (-x), toward the stance foot and away from it (+-y).

For each direction and each configuration (CONFIGS: fixed footsteps; step adjustment at the
touchdown replans; step adjustment with tube replans in single support) the largest survived impulse
is found by bisection on the impulse F x 0.1 s between 0 and `--max-impulse`: survived means no fall
and every footstep touched down by the end of the walk (2.8 s after its last footstep is due). A
walk that survives the largest impulse tried reports it as a lower bound. Survival need not be
monotonic in the impulse; the bisection reports the boundary it finds (every trial is in the JSON).

Writes runs/push_sweep.json, runs/push_sweep.md (the table, also printed) and runs/push_sweep.png.

    python -m services.scenario.push_sweep [--jobs 2] [--iterations 6] [--only forward,away]
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.scenario.runner import REPO

DIRECTIONS = ("forward", "backward", "toward_stance", "away_from_stance")
# fixed: the paper's planner (footsteps fixed, replans at touchdowns); adjust: the next footstep a DDP
# parameter at each touchdown replan; adjust_tube: also replanned (and the footstep in flight moved)
# in single support when the COM leaves its tube (the controller asks: ControllerConfig.tube_replan)
CONFIGS = {"fixed": {"planner": {"step_adjust": {"enabled": False}}},
           "adjust": {"planner": {"step_adjust": {"enabled": True}}},
           "adjust_tube": {"planner": {"step_adjust": {"enabled": True}},
                           "controller": {"tube_replan": {"enabled": True}}}}
LABELS = {"fixed": "fixed footsteps", "adjust": "adjust at touchdown", "adjust_tube": "adjust + tube replans"}
PUSH_DURATION_S = 0.1
STEPS = 10
STEP_LENGTH_M = 0.45
STEP_WIDTH_M = 0.22
PERIOD_S = 0.8
DOUBLE_SUPPORT_S = 0.15
GOAL_SIDEWAYS_NS = 40.0  # issue 17: at least 40 N s sideways
GOAL_RATIO = 2.0  # and at least twice the fixed-footstep impulse in every direction


@dataclass
class Trial:
    impulse_Ns: float
    survived: bool
    fell: bool
    touchdowns: int
    fell_t: float | None = None
    touchdown_xy: list = field(default_factory=list)


def _walk(config: str, push: str | None, seed: int, planner_extra: dict | None = None):
    from services.common.overrides import deep_update
    from services.common.pin_model import nominal_sole_xy
    from services.footsteps.core import straight
    from services.scenario.inproc import InprocWalk

    left, _ = nominal_sole_xy()
    steps = straight(STEPS, STEP_LENGTH_M, STEP_WIDTH_M, start_x=left[0])
    planner = deep_update(CONFIGS[config]["planner"], planner_extra or {})
    return steps, InprocWalk(steps, PERIOD_S, DOUBLE_SUPPORT_S, seed=seed, noise=True,
                             pushes=(push,) if push else (), state_source="estimated", planner=planner,
                             controller=CONFIGS[config].get("controller", {}))


def push_time(config: str, step: int, seed: int, planner_extra: dict | None = None) -> tuple[float, int]:
    """Start time [s] of a 0.1 s push centred on the middle of footstep `step`'s single support in
    the unpushed walk, and the stance foot then (0 left, 1 right)."""
    from services.scenario.inproc import run_walk

    steps, walk = _walk(config, None, seed, planner_extra)
    res = run_walk(walk)
    if res.fell or len(res.touchdowns) < len(steps):
        raise RuntimeError(f"the unpushed walk ({config}) does not complete:"
                           f" {len(res.touchdowns)} touchdowns")
    sup = np.asarray(res.support)
    t = np.asarray(res.t)
    single = sup != 0
    starts = np.flatnonzero(single & ~np.r_[False, single[:-1]])
    ends = np.flatnonzero(single & ~np.r_[single[1:], False])
    a, b = starts[step], ends[step]
    mid = 0.5 * (t[a] + t[b])
    return mid - 0.5 * PUSH_DURATION_S, int(sup[a]) - 1


def direction_vector(direction: str, stance_foot: int) -> np.ndarray:
    """Unit push direction in the world (the walk goes along +x; the left foot is at +y)."""
    to_stance = 1.0 if stance_foot == 0 else -1.0
    return {"forward": np.array([1.0, 0.0]), "backward": np.array([-1.0, 0.0]),
            "toward_stance": np.array([0.0, to_stance]),
            "away_from_stance": np.array([0.0, -to_stance])}[direction]


def trial(config: str, direction: str, impulse: float, t_push: float, stance: int, seed: int,
          planner_extra: dict | None = None) -> Trial:
    from services.scenario.inproc import run_walk

    f = direction_vector(direction, stance) * impulse / PUSH_DURATION_S
    push = f"{t_push:.4f}:{f[0]:.3f},{f[1]:.3f},0:{PUSH_DURATION_S}"
    steps, walk = _walk(config, push, seed, planner_extra)
    res = run_walk(walk)
    ok = not res.fell and len(res.touchdowns) >= len(steps)
    return Trial(impulse, ok, res.fell, len(res.touchdowns), res.fell_t,
                 [[round(float(p[0]), 4), round(float(p[1]), 4)] for _, _, p in res.touchdowns])


def bisect(config: str, direction: str, t_push: float, stance: int, seed: int, max_impulse: float,
           iterations: int, planner_extra: dict | None = None) -> dict:
    """Largest survived impulse [N s] in [0, max_impulse] by bisection (`iterations` halvings)."""
    trials = []
    top = trial(config, direction, max_impulse, t_push, stance, seed, planner_extra)
    trials.append(top)
    if top.survived:
        return {"survived_Ns": max_impulse, "failed_Ns": None, "lower_bound": True,
                "trials": [t.__dict__ for t in trials]}
    lo, hi = 0.0, max_impulse
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        tr = trial(config, direction, mid, t_push, stance, seed, planner_extra)
        trials.append(tr)
        if tr.survived:
            lo = mid
        else:
            hi = mid
    return {"survived_Ns": lo, "failed_Ns": hi, "lower_bound": False, "trials": [t.__dict__ for t in trials]}


def _job(args):
    config, direction, t_push, stance, seed, max_impulse, iterations, extra = args
    tic = time.monotonic()
    out = bisect(config, direction, t_push, stance, seed, max_impulse, iterations, extra)
    out["wall_s"] = round(time.monotonic() - tic, 1)
    return config, direction, out


def table(results: dict) -> str:
    """Markdown table: the largest survived impulse per direction and configuration; the goal
    (GOAL_RATIO x fixed, >= GOAL_SIDEWAYS_NS sideways) judged for each adjusting configuration."""
    configs = [c for c in CONFIGS if c in results]
    head = "| direction | " + " | ".join(f"{LABELS[c]} [N s]" for c in configs) + " | goal |"
    lines = [head, "|---" * (len(configs) + 2) + "|"]
    for d in DIRECTIONS:
        vals, cells = {}, []
        for c in configs:
            r = results[c].get(d)
            if r is None:
                cells.append("-")
                continue
            vals[c] = r["survived_Ns"]
            cells.append(f">= {r['survived_Ns']:.1f}" if r["lower_bound"]
                         else f"{r['survived_Ns']:.1f} (falls at {r['failed_Ns']:.1f})")
        if not vals:
            continue
        goal = GOAL_RATIO * vals.get("fixed", 0.0)
        if d in ("toward_stance", "away_from_stance"):
            goal = max(goal, GOAL_SIDEWAYS_NS)
        verdicts = [f"{LABELS[c]}: {'met' if vals[c] >= goal else 'not met'}" for c in configs
                    if c != "fixed" and c in vals]
        lines.append(f"| {d} | " + " | ".join(cells) + f" | >= {goal:.1f}: " + "; ".join(verdicts) + " |")
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(DIRECTIONS))
    configs = [c for c in CONFIGS if c in results]
    w = 0.8 / max(1, len(configs))
    colours = {"fixed": "tab:gray", "adjust": "tab:cyan", "adjust_tube": "tab:blue"}
    for j, c in enumerate(configs):
        v = [results[c].get(d, {}).get("survived_Ns", np.nan) for d in DIRECTIONS]
        ax.bar(x + (j - 0.5 * (len(configs) - 1)) * w, v, w, color=colours[c], label=LABELS[c])
    ax.axhline(GOAL_SIDEWAYS_NS, color="k", ls=":", lw=1, label=f"{GOAL_SIDEWAYS_NS:g} N s sideways goal")
    ax.set_xticks(x, [d.replace("_", " ") for d in DIRECTIONS])
    ax.set_ylabel("largest survived impulse [N s] (0.1 s push)")
    ax.set_title("push at mid single support, flat walk 0.45 m x 0.8 s, estimated state")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.scenario.push_sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=2, help="walks at a time (processes)")
    ap.add_argument("--iterations", type=int, default=6, help="bisection halvings per direction")
    ap.add_argument("--max-impulse", type=float, default=120.0, help="[N s] upper end of the bisection")
    ap.add_argument("--push-step", type=int, default=4, help="footstep whose single support is pushed")
    ap.add_argument("--seed", type=int, default=0, help="sim seed (sensor noise)")
    ap.add_argument("--only", default="", help="comma-separated directions (default: all four)")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated of {tuple(CONFIGS)}")
    ap.add_argument("--planner-set-json", default="{}",
                    help="extra PlannerConfig overrides as JSON, applied to both configurations")
    ap.add_argument("--out", default=str(REPO / "runs" / "push_sweep"), help="path stem of .json/.md/.png")
    args = ap.parse_args(argv)
    dirs = [d for d in args.only.split(",") if d] or list(DIRECTIONS)
    bad = [d for d in dirs if d not in DIRECTIONS]
    if bad:
        ap.error(f"unknown direction(s) {bad}: known {DIRECTIONS}")
    configs = [c for c in args.configs.split(",") if c]
    if any(c not in CONFIGS for c in configs):
        ap.error(f"--configs {args.configs}: known {tuple(CONFIGS)}")
    extra = json.loads(args.planner_set_json)
    tic = time.monotonic()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        timing = {c: pool.submit(push_time, c, args.push_step, args.seed, extra) for c in configs}
        timing = {c: f.result() for c, f in timing.items()}
        jobs = [(c, d, timing[c][0], timing[c][1], args.seed, args.max_impulse, args.iterations, extra)
                for d in dirs for c in configs]
        results: dict = {c: {} for c in configs}
        for c, d, out in pool.map(_job, jobs):
            results[c][d] = out
            print(f"{c:6s} {d:17s} survived {out['survived_Ns']:.2f} N s"
                  f" (fails {out['failed_Ns']}) in {out['wall_s']} s", flush=True)
    doc = {"walk": {"steps": STEPS, "step_length_m": STEP_LENGTH_M, "step_width_m": STEP_WIDTH_M,
                    "period_s": PERIOD_S, "double_support_s": DOUBLE_SUPPORT_S, "state": "estimated",
                    "noise": True, "seed": args.seed, "push_step": args.push_step,
                    "push_duration_s": PUSH_DURATION_S, "planner_extra": extra},
           "push_start_s": {c: timing[c][0] for c in configs},
           "stance_foot": {c: timing[c][1] for c in configs},
           "bisection": {"max_impulse_Ns": args.max_impulse, "iterations": args.iterations},
           "results": results, "wall_s": round(time.monotonic() - tic, 1)}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(doc, indent=1))
    md = table(results)
    out.with_suffix(".md").write_text(md + "\n")
    plot(results, out.with_suffix(".png"))
    print(md)
    print(f"wrote {out.with_suffix('.json')}, .md, .png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
