"""`make scenario NAME=<name> [ARGS="--option value ..."] [OUT=path.json]` (docs/CONTRACTS.md).

Runs the whole multi-process stack headless in lockstep, shows progress, writes the JSON report,
the LCM log of every channel and the plots into a run folder (runs/<time>_<name>/).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from services.common import lcm_util
from services.common.overrides import add_service_set_arguments
from services.controller.qp import SOLVERS
from services.scenario import report as report_mod
from services.scenario.runner import ProcSpec, new_run_dir, run_stack
from services.scenario.scenarios import SCENARIOS, ScenarioError

# `make scenarios`: the walking set of issue 5, then the balance and plumbing checks
ALL_ORDER = ("flat", "long_steps", "fast", "turn", "slope", "stairs", "rough", "push",
             "stand", "sway", "one_foot", "stand_pd")  # fmt: skip


def common_parser(prog: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog, description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("name", help="scenario name, 'run-sim' (the default walk) or 'all'; one of: "
                    + ", ".join(sorted(SCENARIOS)))  # fmt: skip
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON report here")
    ap.add_argument("--steps", type=int, default=None, help="number of footsteps")
    ap.add_argument("--step-length", type=float, default=None, help="[m]")
    ap.add_argument("--step-width", type=float, default=None, help="lateral foot spacing [m]")
    ap.add_argument("--period", type=float, default=None, help="step period [s]")
    ap.add_argument("--walk", choices=["forward", "backward", "sideways", "turn-in-place"], default=None,
                    help="flat footstep pattern (default forward): backward (facing +x), sideways (to +y; "
                         "--step-length is the side step), turn-in-place (--yaw-per-step)")
    ap.add_argument("--yaw-per-step", type=float, default=None,
                    help="[rad] heading change per footstep: a curved walk, or with --walk turn-in-place")
    ap.add_argument("--terrain", default=None, help="flat | slope | stairs | rough")
    ap.add_argument("--slope", type=float, default=None, help="[rad]")
    ap.add_argument("--stair-height", type=float, default=None, help="[m]")
    ap.add_argument("--stair-run", type=float, default=None, help="[m]")
    ap.add_argument("--stair-count", type=int, default=None, help="risers (stairs; default 5)")
    ap.add_argument("--stair-descend", action="store_true",
                    help="stairs: up the risers, across a 1 m landing and down the same risers to the floor")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--push", action="append", default=[], help="T:FX,FY,FZ:DURATION (s, N, s); repeatable")
    ap.add_argument("--fault", action="append", default=[], metavar="T:KIND[:ARGS]",
                    help="inject a fault at sim time T (docs/FAULTS.md; repeatable): kill:SERVICE, "
                         "restart:SERVICE[:DOWN_S], drop:CHANNEL:PERCENT[:DURATION_S], "
                         "delay:CHANNEL:MS[:DURATION_S], corrupt:CHANNEL:N, nan_sensors:DURATION_S, "
                         "freeze_imu:DURATION_S")
    ap.add_argument("--state", choices=["estimated", "ground_truth"], default=None,
                    help="state the controller and planner use (default estimated: the estimator service)")
    ap.add_argument("--realtime", action="store_true")
    ap.add_argument("--busy-poll-us", type=float, default=None,
                    help="real time: the controller polls for its next state this long after each wake-up "
                         "before blocking (controller --busy-poll-us)")
    ap.add_argument("--realtime-delay-ticks", type=int, default=None, metavar="N",
                    help="real time: the sim applies the answer to tick k at step k + N (its default 1); the "
                         "controller then predicts N + 1 ticks ahead unless --controller-set predict_ticks=")
    ap.add_argument("--solver-iterations", type=int, default=None,
                    help="the simulator's PyBullet solver iterations (its default: 50)")
    ap.add_argument("--solver-residual", type=float, default=None,
                    help="the simulator's LCP early-exit velocity error [m/s] (its default: 1e-7)")
    ap.add_argument("--joint-friction-model", choices=("regularized", "motor"), default=None,
                    help="the simulator's dry joint friction (its default: regularized)")
    ap.add_argument("--model-error", type=int, default=None, metavar="SEED",
                    help="the simulated robot differs from the model the services use (seeded masses "
                         "+-10 %%, COMs up to 1 cm, a 10 kg torso payload 5 cm off-centre)")
    ap.add_argument("--sched", choices=["on", "off"], default="on",
                    help="real time: CPU affinity and priority per process (runner.SCHED_PLAN); lockstep "
                         "runs leave every process as started")
    ap.add_argument("--duration", type=float, default=None, help="sim time [s]")
    ap.add_argument("--gui", action="store_true")
    ap.add_argument("--view", action="store_true",
                    help="also start the browser viewer on the run's LCM channels (prints its URL)")
    ap.add_argument("--view-port", type=int, default=7000, help="the viewer's HTTP port")
    ap.add_argument("--lan", action="store_true",
                    help="multicast with ttl=1: services on another host take part (needs ATLAS_LCM_LAN=1)")
    ap.add_argument("--launch-prefix", action="append", default=[], metavar="SERVICE=COMMAND",
                    help="start SERVICE through COMMAND (e.g. controller='ip netns exec hostb'); repeatable")
    ap.add_argument("--noise", choices=["on", "off"], default="on")
    ap.add_argument("--recovery-step", action="store_true",
                    help="stand: the walking stack standing, which takes a recovery step when a push "
                         "carries its capture point beyond the feet (ControllerConfig.recovery)")
    ap.add_argument("--render-every", type=int, default=0, help="write a PNG every N ticks")
    ap.add_argument("--solver", default=None, choices=list(SOLVERS),
                    help="controller QP solver (the same as --controller-set solver.name=NAME)")
    add_service_set_arguments(ap)
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--timeout", type=float, default=None, help="wall-clock limit [s]")
    return ap


def parse_launch_prefixes(items: list[str], names: list[str]) -> dict[str, list[str]]:
    """--launch-prefix SERVICE=COMMAND items -> {service: argv prefix}; unknown services refused."""
    import shlex

    out: dict[str, list[str]] = {}
    for item in items:
        name, sep, cmd = item.partition("=")
        if not sep or not cmd.strip():
            raise ScenarioError(f"--launch-prefix {item!r}: expected SERVICE=COMMAND")
        if name not in names:
            raise ScenarioError(f"--launch-prefix {item!r}: this scenario runs no {name!r} "
                                f"(it runs {', '.join(sorted(names))})")
        out[name] = shlex.split(cmd)
    return out


def viewer_spec(sim_argv: list[str], port: int) -> ProcSpec:
    """The viewer as one more service of the run, told the sim's terrain (it cannot ask the sim).
    Refuses a port already in use before anything starts."""
    import socket

    from sim.__main__ import build_parser as sim_parser
    from sim.__main__ import terrain_opts

    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            raise ScenarioError(f"viewer port {port} is in use (another viewer?): choose another with "
                                "--view-port (make run-sim VIEW=1 VIEW_PORT=...)") from None
    sim_args = sim_parser().parse_args(sim_argv[1:])
    return ProcSpec("viewer", ["services.viewer", "--port", str(port), "--terrain", sim_args.terrain,
                               "--terrain-opts", json.dumps(terrain_opts(sim_args))])  # fmt: skip


def run_one(name: str, args) -> dict:
    spec_fn = SCENARIOS.get(name)
    if spec_fn is None:
        raise ScenarioError(f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}")
    from sim.core import Push

    for p in args.push:  # refuse a malformed push here, not in the sim's log after the stack started
        try:
            Push.parse(p)
        except ValueError as e:
            raise ScenarioError(str(e)) from None
    delay = getattr(args, "realtime_delay_ticks", None)
    if delay is not None and (delay < 0 or not args.realtime):
        raise ScenarioError(f"--realtime-delay-ticks {delay}: needs --realtime and N >= 0")
    from services.scenario import faults as faults_mod

    for f in args.fault:  # the syntax before the scenario is built (that can take a second)
        try:
            faults_mod.parse(f)
        except faults_mod.FaultError as e:
            raise ScenarioError(str(e)) from None
    sc = spec_fn(args)
    try:
        faults = faults_mod.parse_all(args.fault, [p.name for p in sc.services])
    except faults_mod.FaultError as e:
        raise ScenarioError(str(e)) from None
    run_dir = new_run_dir(name)
    if args.lan and not lcm_util.lan_allowed():
        raise ScenarioError(f"--lan: packets would leave this host; set {lcm_util.LAN_ENV}=1 to allow it")
    url = lcm_util.unique_test_url(ttl=1 if args.lan else 0)
    prefixes = parse_launch_prefixes(args.launch_prefix, [p.name for p in sc.services] + ["sim", "monitor"])
    if not args.quiet:
        print(f"scenario {name}: {sc.description}\n  run folder {run_dir}\n  lcm {url}", file=sys.stderr)
    if name == "operator":  # the URL is what the operator's commands need (printed even with --quiet)
        print(f"operator: make walk-to LCM_URL='{url}' X=<m> [Y=<m>] [YAW=<rad>]", file=sys.stderr,
              flush=True)
    sim_argv = ["sim", "--duration", str(sc.duration_s), "--terrain", sc.terrain, "--seed", str(args.seed),
                "--noise", args.noise, "--stop-on-fall"] + sc.sim_args  # fmt: skip
    for p in args.push:
        sim_argv += ["--push", p]
    sim_argv += ["--summary-out", str(run_dir / "sim_summary.json")]
    if args.solver_iterations is not None:
        sim_argv += ["--solver-iterations", str(args.solver_iterations)]
    if args.solver_residual is not None:
        sim_argv += ["--solver-residual", repr(args.solver_residual)]
    if args.joint_friction_model is not None:
        sim_argv += ["--joint-friction-model", args.joint_friction_model]
    if args.model_error is not None:
        sim_argv += ["--model-error", str(args.model_error)]
    if args.realtime:
        sim_argv.append("--realtime")
        if args.realtime_delay_ticks is not None:
            sim_argv += ["--realtime-delay-ticks", str(args.realtime_delay_ticks)]
    if args.gui:
        sim_argv.append("--gui")
    if args.render_every:
        sim_argv += ["--render-every", str(args.render_every), "--render-dir", str(run_dir / "frames")]
    monitor = ProcSpec("monitor", ["services.monitor", "--out", str(run_dir / "timing_live.json")])
    procs = [ProcSpec("sim", sim_argv, is_sim=True), monitor] + sc.services
    if args.view:
        procs.append(viewer_spec(sim_argv, args.view_port))
        print(f"  viewer http://127.0.0.1:{args.view_port}/ (live while the run goes on; afterwards "
              f"make view LOG={run_dir / 'lcm.log'})", file=sys.stderr)
    timeout = args.timeout or max(120.0, sc.duration_s * 60.0)
    extra_env = faults_mod.link_env(faults, args.seed)
    (run_dir / "counters").mkdir()
    extra_env["ATLAS_COUNTERS_DIR"] = str(run_dir / "counters")
    extra_env["ATLAS_PLANNER_CHECKPOINT"] = str(run_dir / "planner_checkpoint.json")
    if extra_env:
        (run_dir / "link_faults").mkdir()
        extra_env["ATLAS_LINK_FAULTS_STATS"] = str(run_dir / "link_faults")
    res = run_stack(
        procs, run_dir, url, sc.duration_s, timeout, on_started=sc.on_started, progress=not args.quiet,
        sched=args.sched == "on" and args.realtime, pin=args.realtime, faults=faults, extra_env=extra_env,
        pause_for_restart=not args.realtime, launch_prefix=prefixes, wait_ready=True,
    )
    data = report_mod.read_log(res.lcm_log)
    plots = []
    try:
        from services.scenario import plots as plots_mod

        plots = plots_mod.make_plots(data, run_dir)
    except Exception as e:  # plots are a convenience: say why they are missing, keep the report
        print(f"scenario: plots failed: {e}", file=sys.stderr)
    try:  # a short GIF of the walk beside the plots (services/viewer/animation.py)
        from services.viewer.animation import write_animation

        plots.append(write_animation(res.lcm_log, run_dir / "walk.gif"))
    except Exception as e:
        print(f"scenario: animation failed: {e}", file=sys.stderr)
    r = report_mod.compute_report(data, name, sc.terrain, sc.state_source, res.wall_time_s, str(res.lcm_log),
                                  [str(p) for p in plots])  # fmt: skip
    r["returncodes"] = res.returncodes
    r["services_exited_early"] = {k: {"exit_code": c, "wall_s": w, "sim_s": res.exited_early_sim_s.get(k),
                                      "reason": res.exited_early_reason.get(k)}
                                  for k, (c, w) in res.exited_early.items()}
    r["stopped_by"] = res.error
    r["cpu_s"] = {k: round(v, 2) for k, v in sorted(res.cpu_s.items())}  # per process, from /proc
    r["cpu_share_late"] = {k: round(v, 3) for k, v in sorted(res.cpu_share_late.items())}
    report_mod.check_against_sim_summary(r, run_dir / "sim_summary.json", len(data.gt_t))
    r["interrupted"] = res.interrupted
    r["faults"] = [faults_mod.describe(f) for f in faults]
    r["fault_events"] = res.fault_events
    r["link_faults_applied"] = faults_mod.read_link_stats(run_dir / "link_faults")
    r["rejected"] = faults_mod.receiver_counters(data, r, run_dir / "counters")
    from services.monitor.node import _clean, summarize_log

    r["timing"] = summarize_log(res.lcm_log)  # the monitor's numbers from the logger's timestamps
    r = _clean(r)  # NaN/inf -> null: the report is strict JSON
    (run_dir / "report.json").write_text(json.dumps(r, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(r, indent=2))
    return r


def summary(r: dict) -> str:
    def f(x, fmt="{:.3f}"):
        return "n/a" if x is None else fmt.format(x)

    qp = r.get("qp_tick_ms") or {}
    sim = r.get("sim_summary") or r.get("sim_counters") or {}
    lines = [
        f"scenario {r['scenario']} ({r['terrain']}, state {r['state_source']}): "
        f"{'FELL' if r['fell'] else ('REFUSED its footsteps' if r.get('plans_refused') else 'did not fall')}",
        f"  sim {f(r['sim_time_s'], '{:.2f}')} s in {f(r['wall_time_s'], '{:.1f}')} s wall; "
        f"steps {r['steps_completed']}/{r['steps_planned']}; distance {f(r['distance_m'])} m; "
        f"speed {f(r['avg_speed_mps'])} m/s",
        f"  COM RMSE {f(r['com_rmse_m'])} m; swing RMSE {f(r['swing_foot_rmse_m'])} m; "
        f"QP tick p50 {f(qp.get('p50'))} ms p99 {f(qp.get('p99'))} ms",
        f"  real-time factor {f((r.get('timing') or {}).get('real_time_factor'), '{:.2f}')}; "
        f"QP ticks over 0.5 ms {r.get('qp_deadline_misses')}; "
        f"replans over 50 ms {r.get('ddp_deadline_misses')}; "
        f"sim deadline misses {sim.get('realtime_deadline_misses')} of {sim.get('ticks')} ticks",
    ]
    e = r.get("model_error")
    if e:
        lines.append(f"  model error seed {e['seed']}: sim robot {e['total_mass_kg']:.1f} kg (model "
                     f"{e['nominal_mass_kg']:.1f} kg), link masses up to "
                     f"{100 * e['max_mass_change']:.1f} % off, "
                     f"COMs up to {1e3 * e['max_com_shift_m']:.1f} mm, payload {e['payload']}")
    g = r.get("gait_quality")
    if g and g.get("stances"):
        slip = g["slip_max_m"]
        lines.append(
            f"  gait (ground truth, {g['stances']} stances): "
            f"slip max {f(None if slip is None else 1e3 * slip, '{:.1f}')} mm "
            f"({g['stances_over_slip_limit']} over 10 mm), "
            f"yaw drift max {f(g['yaw_drift_max_deg'], '{:.1f}')} deg "
            f"({g['stances_over_yaw_limit']} over 2), "
            f"touchdown peak {f(g['touchdown_peak_max_bw'], '{:.2f}')} BW "
            f"({g['touchdowns_over_peak_limit']} over 2)")
    if sim.get("commands_timed"):
        lines.append(f"  state->command latency (sim clock) us p50 {sim.get('cmd_latency_p50_us')} "
                     f"p99 {sim.get('cmd_latency_p99_us')} max {sim.get('cmd_latency_max_us')}")
    if sim.get("tick_compute_p50_us"):
        lines.append(f"  sim's own work per tick (step, ground truth, publish) us p50 "
                     f"{sim['tick_compute_p50_us']} p99 {sim.get('tick_compute_p99_us')}")
    if r.get("cpu_share_late"):
        lines.append("  CPU s per wall s, second half of the run: " + ", ".join(
            f"{k} {v:.2f}" for k, v in r["cpu_share_late"].items()))
    for ev in r.get("fault_events") or ():
        what = "killed" if ev["action"] == "kill" else "started again"
        lines.append(f"  fault {ev['spec']}: {ev['service']} {what} at sim {ev['sim_s']:.2f} s")
    if r.get("rejected"):
        lines.append("  rejected / worked around: " + ", ".join(f"{k} {v}" for k, v in r["rejected"].items()))
    for p in r.get("plans_refused") or ():
        lines.append(f"  REFUSED: the planner refused footstep plan {p['plan_id']}: {p['reason']}")
    if r.get("interrupted"):
        lines.append("  INTERRUPTED (Ctrl-C): the numbers cover the run up to the interruption")
    for name, e in (r.get("services_exited_early") or {}).items():
        lines.append(f"  WARNING: service {name} ended {e['wall_s']:.1f} s into the run (exit code "
                     f"{e['exit_code']}), before the sim finished")
    if r.get("ground_truth_missing"):
        lines.append(f"  WARNING: {r['ground_truth_missing']} ground-truth ticks missing from the log "
                     "(numbers from the log are incomplete)")
    lines.append(f"  report {Path(r['lcm_log']).parent / 'report.json'}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = common_parser("python -m services.scenario")
    args = ap.parse_args(argv)
    names = [args.name]
    if args.name == "all":
        names = list(ALL_ORDER)
    results = []
    for n in names:
        try:
            r = run_one(n, args)
        except (ScenarioError, report_mod.LogError, RuntimeError) as e:
            print(f"scenario {n}: error: {e}", file=sys.stderr)
            if args.name != "all":
                return 2
            r = {"scenario": n, "fell": None, "error": str(e)}
        results.append(r)
        if "error" not in r or r.get("sim_time_s") is not None:
            print(summary(r))
        for p in r.get("plans_refused") or ():
            print(f"scenario {n}: error: planner refused footstep plan {p['plan_id']}: {p['reason']}",
                  file=sys.stderr)
        for s, e in (r.get("services_exited_early") or {}).items():
            print(f"scenario {n}: error: service {s} ended early (exit code {e['exit_code']}, sim "
                  f"{e['sim_s']} s): {e['reason']}", file=sys.stderr)
        if r.get("stopped_by") and args.name != "all":
            return 2
        if r.get("interrupted"):
            print(f"scenario {n}: interrupted; report {Path(r['lcm_log']).parent / 'report.json'}",
                  file=sys.stderr)
            return 130
    if args.name == "all":
        from services.scenario.table import write_table

        path = write_table(results)
        print(f"table: {path}")
    ok = (r.get("fell") is False and not r.get("plans_refused") and not r.get("services_exited_early")
          for r in results)
    return 0 if all(ok) else 1
