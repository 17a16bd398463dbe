"""`make scenarios`: a markdown table of all scenario reports."""

from __future__ import annotations

import json
from pathlib import Path

from services.scenario.runner import REPO

COLUMNS = [
    ("scenario", "{}"), ("terrain", "{}"), ("state_source", "{}"), ("fell", "{}"),
    ("steps_completed", "{}"), ("steps_planned", "{}"), ("distance_m", "{:.2f}"),
    ("avg_speed_mps", "{:.2f}"), ("max_step_length_m", "{:.2f}"), ("com_rmse_m", "{:.3f}"),
    ("swing_foot_rmse_m", "{:.3f}"),
]  # fmt: skip


def write_table(results: list[dict], path: Path | None = None) -> Path:
    path = path or REPO / "runs" / "scenarios.md"
    head = [c for c, _ in COLUMNS] + ["slip max mm", "yaw drift max deg", "touchdown peak BW",
                                      "qp p50/p99 ms", "ddp p50/p99 ms"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cells = []
        for c, fmt in COLUMNS:
            v = r.get(c)
            cells.append("n/a" if v is None else fmt.format(v))
        g = r.get("gait_quality") or {}
        for key, scale, fmt in (("slip_max_m", 1e3, "{:.1f}"), ("yaw_drift_max_deg", 1.0, "{:.1f}"),
                                ("touchdown_peak_max_bw", 1.0, "{:.2f}")):
            v = g.get(key)
            cells.append("n/a" if v is None else fmt.format(scale * v))
        for key in ("qp_tick_ms", "ddp_solve_ms"):
            s = r.get(key)
            cells.append("n/a" if not s else f"{s['p50']:.2f}/{s['p99']:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    (path.with_suffix(".json")).write_text(json.dumps(results, indent=2))
    return path
