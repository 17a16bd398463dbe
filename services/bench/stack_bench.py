"""In-stack timing of a real-time flat walk (make bench, --only stack): the numbers that count.

Runs `make run-sim REALTIME=1` shortened to STACK_SECONDS of sim time (every service its own
process, real-time pacing, the runner's CPU placement) and reports what the monitor and the sim
measured inside it: QP tick, estimator tick and DDP replan p50/p99/max [ms], the state-to-command
latency on the sim's clock [us], the real-time factor, the sim's deadline misses and whether the
robot fell. The isolated benchmarks (controller, estimator, planner, sim) time the same code on
recorded inputs; the gap between them and these rows is what running together on two cores costs.
"""

from __future__ import annotations

STACK_SECONDS = 6.0


def run() -> dict:
    from services.scenario.cli import common_parser, run_one

    args = common_parser("stack_bench").parse_args(
        ["run-sim", "--realtime", "--duration", str(STACK_SECONDS), "--quiet"])
    r = run_one("run-sim", args)
    t = r.get("timing") or {}
    sim = r.get("sim_summary") or {}

    def ms(d):
        d = d or {}
        return {k: d.get(k) for k in ("p50", "p99", "max")} if d.get("count") else None

    out = {
        "sim_seconds": STACK_SECONDS,
        "fell": r.get("fell"),
        "steps_completed": r.get("steps_completed"),
        "real_time_factor": t.get("real_time_factor"),
        "sim_deadline_misses": sim.get("realtime_deadline_misses"),
        "sim_ticks": sim.get("ticks"),
        "qp_tick_ms": ms(t.get("controller_tick_ms")),
        "estimator_ms": ms(t.get("estimator_ms")),
        "replan_ms": ms(t.get("replan_ms")),
        "cmd_latency_us": {"p50": sim.get("cmd_latency_p50_us"), "p99": sim.get("cmd_latency_p99_us"),
                           "max": sim.get("cmd_latency_max_us")} if sim.get("commands_timed") else None,
        "sim_tick_compute_us": {k: sim.get(f"tick_compute_{k}_us") for k in ("p50", "p99", "max")}
        if sim.get("tick_compute_p50_us") else None,
        "cpu_s_per_wall_s": r.get("cpu_share_late"),
        "run_folder": str(r.get("lcm_log", "")).rsplit("/", 1)[0],
    }
    return {k: v for k, v in out.items() if v is not None or k in ("fell",)}
