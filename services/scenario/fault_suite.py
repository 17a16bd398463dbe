"""`make faults`: the fault set of docs/FAULTS.md, one scenario run per fault, then a table (fault,
expected, observed, fell, counters) on stdout and as JSON (runs/faults.json) and Markdown
(runs/faults.md).

    python -m services.scenario.fault_suite [--only NAME ...] [--out runs/faults.json]

Observed outcomes come from each run's report (ground truth: fell, footholds reached) and the
counters of the receivers, never from what the fault was meant to do.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from services.scenario.runner import REPO, run_scenario_command


@dataclass(frozen=True)
class Case:
    name: str
    scenario: str
    faults: tuple[str, ...]
    expected: str
    args: tuple[str, ...] = ()


LINK_LOSS = ("0:drop:ATLAS_STATE:2", "0:drop:ATLAS_COMMAND:2", "0:delay:WALKING_PLAN:5")
CASES = (
    Case("planner_killed", "flat", ("3.0:kill:planner",),
         "no fall; the controller finishes the step it is in (one touchdown after the kill) and stands: "
         "the COM at rest over the feet"),
    Case("planner_restarted", "flat", ("3.0:restart:planner:0.5",),
         "no fall; the walk resumes from the footsteps not yet taken: every footstep reached"),
    Case("estimator_killed", "stand", ("3.0:kill:estimator",),
         "the controller notices within 1 tick, holds 50 ms, then damps (the robot sinks)"),
    Case("estimator_restarted", "stand", ("3.0:restart:estimator:0.0",),
         "hold, damp while it is down, then standing again on the new estimator's state"),
    Case("lossy_links", "flat", LINK_LOSS,
         "the walk completes: every footstep, no fall; drops counted and worked around"),
    Case("corrupt_messages", "flat", ("2.0:corrupt:ATLAS_STATE:5", "2.5:corrupt:WALKING_PLAN:1",
                                      "3.0:corrupt:ATLAS_COMMAND:5"),
         "rejected and counted by the receivers, nothing crashes, the walk completes"),
    Case("nan_sensors", "flat", ("3.0:nan_sensors:0.01",),
         "the estimator rejects the samples (counted), nothing crashes, the walk completes"),
    Case("frozen_imu", "flat", ("3.0:freeze_imu:0.2",),
         "the estimator flags the frozen IMU and stops integrating its rate and specific force; "
         "the walk completes"),
)
# `make test`'s share (tests/faults/test_fault_stack.py): the CI-sized walk, two runs
CI_CASES = (
    # 2 s of the loss (each drop costs the watchdog's 0.25 s of wall clock in lockstep)
    Case("ci_lossy_and_corrupt", "ci_walk", ("1.0:drop:ATLAS_STATE:2:2", "1.0:drop:ATLAS_COMMAND:2:2",
                                             "0:delay:WALKING_PLAN:5", "2.0:corrupt:ATLAS_STATE:5"),
         "the walk completes; drops and corrupt states counted"),
    # killed in the middle of footstep 1's swing (2.06-2.66 s): footsteps 0 and 1 of 4, then standing
    Case("ci_planner_killed", "ci_walk", ("2.3:kill:planner",),
         "the step in progress completes (one touchdown after the kill), then the COM comes to rest"),
    Case("ci_planner_restarted", "flat", ("1.5:restart:planner:0.5",),
         "the walk resumes from the footsteps not yet taken: every footstep reached",
         ("--steps", "5", "--duration", "9")),
)


def run_case(case: Case, out_dir: Path, timeout_s: float = 1800.0) -> dict:
    """Run one case as the scenario command does; its report (or the error it ended with)."""
    args = [case.scenario, *case.args]
    for f in case.faults:
        args += ["--fault", f]
    r, rc, tail = run_scenario_command(args, out_dir / f"{case.name}.json", timeout_s)
    if r is None:
        return {"error": (tail or ["no report"])[-1], "exit_code": rc}
    r["exit_code"] = rc
    if any(f.endswith(":kill:planner") for f in case.faults):
        r["stop_outcome"] = stop_outcome(r)
    return r


REST_SPEED_MPS = 0.02  # the COM counts as at rest below this horizontal speed [m/s]


def stop_outcome(r: dict) -> dict | None:
    """After a planner kill, from the ground truth in the run's log: touchdowns before / after the kill,
    when the COM came to rest after the last touchdown (horizontal speed below REST_SPEED_MPS from then
    to the end), its final speed, and the margins of the final COM and capture point inside the
    support polygon of both soles [m] (None without a kill or a log)."""
    import math

    import numpy as np

    from services.common.atlas_model import FOOT_SOLE
    from services.common.constants import GRAVITY_MPS2
    from services.common.walking_plan import quat_to_matrix
    from services.controller.references import polygon_margin, support_polygon
    from services.scenario.report import _touchdowns, read_log

    kill = next((e["sim_s"] for e in r.get("fault_events") or () if e["action"] == "kill"
                 and e["service"] == "planner"), None)
    if kill is None or not r.get("lcm_log") or not Path(r["lcm_log"]).exists():
        return None
    d = read_log(r["lcm_log"])
    downs, _ups = _touchdowns(d)
    t = np.asarray(d.gt_t)
    speed = np.linalg.norm(np.asarray(d.com_v)[:, :2], axis=1)
    out = {"kill_s": kill, "touchdowns_before_kill": sum(1 for e in downs if e[0] <= kill),
           "touchdowns_after_kill": sum(1 for e in downs if e[0] > kill),
           "last_touchdown_s": float(downs[-1][0]) if downs else None,
           "final_com_speed_mps": float(speed[-1]), "rest_after_last_touchdown_s": None}
    moving = np.nonzero(speed >= REST_SPEED_MPS)[0]
    if out["last_touchdown_s"] is not None and (not len(moving) or moving[-1] + 1 < len(t)):
        t_rest = float(t[moving[-1] + 1]) if len(moving) else float(t[0])
        out["rest_after_last_touchdown_s"] = t_rest - out["last_touchdown_s"]
    feet = np.asarray(d.feet[-1])
    R = [quat_to_matrix(q) for q in d.feet_quat[-1]]
    poly = support_polygon(feet, R, FOOT_SOLE.length, FOOT_SOLE.width)
    com, v = np.asarray(d.com[-1]), np.asarray(d.com_v[-1])
    omega = math.sqrt(GRAVITY_MPS2 / (com[2] - feet[:, 2].mean()))
    out["com_margin_m"] = polygon_margin(poly, com[:2])
    out["capture_point_margin_m"] = polygon_margin(poly, com[:2] + v[:2] / omega)
    out["com_to_feet_midpoint_m"] = float(np.linalg.norm(com[:2] - feet[:, :2].mean(axis=0)))
    return out


def observed(case: Case, r: dict) -> str:
    """What the run shows, in words, from the report."""
    if "error" in r and r.get("sim_time_s") is None:
        return f"error: {r['error']}"
    parts = [f"footsteps {r.get('steps_completed')}/{r.get('steps_planned')}" if r.get("steps_planned")
             else f"pelvis moved {r.get('pelvis_max_deviation_m', 0):.2f} m"]
    c = r.get("rejected") or {}
    if c.get("controller.state_lost_events"):
        parts.append(f"controller: state lost {c['controller.state_lost_events']}x, "
                     f"{c.get('controller.hold_ticks', 0)} hold + {c.get('controller.damping_ticks', 0)} "
                     "damping ticks")
    if c.get("controller.plan_wait_timeouts"):
        parts.append(f"{c['controller.plan_wait_timeouts']} plan waits timed out")
    if c.get("controller.planner_dead"):
        parts.append(f"controller: planner dead {c['controller.planner_dead']}x, standing refused "
                     f"{c.get('controller.stand_refused', 0)}x")
    so = r.get("stop_outcome")
    if so:
        rest = so["rest_after_last_touchdown_s"]
        parts.append(f"{so['touchdowns_after_kill']} touchdown(s) after the kill; COM at rest "
                     + (f"{rest:.2f} s after the last touchdown" if rest is not None else "never")
                     + f" (final {so['final_com_speed_mps'] * 1000:.0f} mm/s), "
                     f"{so['com_margin_m'] * 100:.0f} cm inside the support polygon")
    if c.get("planner.resumed_from_checkpoint"):
        parts.append("planner resumed from its checkpoint")
    for ev in r.get("fault_events") or ():
        parts.append(f"{ev['service']} {ev['action']} at {ev['sim_s']:.1f} s")
    if r.get("plans_refused"):
        parts.append(f"{len(r['plans_refused'])} plans refused")
    if r.get("ground_truth_missing"):
        parts.append(f"log: {r['ground_truth_missing']} ground-truth ticks missing")
    if r.get("services_exited_early"):
        parts.append("ended early: " + ", ".join(r["services_exited_early"]))
    return "; ".join(parts)


def table_rows(cases, reports) -> list[dict]:
    rows = []
    for case, r in zip(cases, reports, strict=True):
        rows.append({"case": case.name, "scenario": case.scenario, "fault": " ".join(case.faults),
                     "expected": case.expected, "observed": observed(case, r), "fell": r.get("fell"),
                     "counters": r.get("rejected") or {}, "link_faults_applied": r.get("link_faults_applied"),
                     "stop_outcome": r.get("stop_outcome"),
                     "wall_time_s": r.get("wall_time_s"), "report": r.get("lcm_log", "").replace("lcm.log",
                                                                                                 "report.json")})
    return rows


def markdown(rows) -> str:
    lines = ["| fault | expected | observed | fell | counters |", "|---|---|---|---|---|"]
    for row in rows:
        counters = ", ".join(f"{k} {v}" for k, v in row["counters"].items()) or "-"
        lines.append(f"| `{row['scenario']}` {row['fault']} | {row['expected']} | {row['observed']} | "
                     f"{row['fell']} | {counters} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.scenario.fault_suite", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", action="append", default=[], help="case name (repeatable)")
    ap.add_argument("--ci", action="store_true", help="the CI-sized cases instead of the full set")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "faults.json")
    args = ap.parse_args(argv)
    pool = CI_CASES if args.ci else CASES
    cases = [c for c in pool if not args.only or c.name in args.only]
    if not cases:
        ap.error(f"no case named {args.only}; known: {', '.join(c.name for c in pool)}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    reports = []
    for c in cases:
        print(f"fault case {c.name}: {c.scenario} {' '.join(c.faults)}", file=sys.stderr, flush=True)
        reports.append(run_case(c, args.out.parent))
    rows = table_rows(cases, reports)
    args.out.write_text(json.dumps(rows, indent=2))
    md = markdown(rows)
    args.out.with_suffix(".md").write_text(md)
    print(md)
    print(f"table: {args.out} and {args.out.with_suffix('.md')}")
    return 0 if all(row["fell"] is not None for row in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
