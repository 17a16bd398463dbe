"""`python -m sim [options]`: the PyBullet Atlas simulator service (see sim/node.py, sim/core.py)."""

from __future__ import annotations

import argparse
import logging
import sys

from services.common import atlas_model as am
from services.common import lcm_util
from services.common.terrain import TERRAINS
from sim.core import AtlasSim, NoiseConfig, Push, SimConfig
from sim.node import NodeOptions, SimNode


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sim", description=__doc__)
    ap.add_argument(
        "--lcm-url", default=None, help="LCM URL (else $LCM_DEFAULT_URL, else the project default)"
    )
    ap.add_argument("--gui", action="store_true", help="PyBullet window instead of DIRECT")
    ap.add_argument("--realtime", action="store_true", help="step at wall-clock rate instead of lockstep")
    ap.add_argument("--realtime-delay-ticks", type=int, default=1,
                    help="real time: the step of tick k applies the command answering tick k - this (>= 0)")
    ap.add_argument("--duration", type=float, default=None, help="sim seconds to run, then exit 0 [s]")
    ap.add_argument(
        "--lockstep-timeout", type=float, default=2.0, help="wall wait per tick for its command [s]"
    )
    ap.add_argument(
        "--startup-timeout",
        type=float,
        default=60.0,
        help="wall wait for the first command, republishing tick 0 every 0.1 s [s]",
    )
    ap.add_argument("--hold", type=float, default=0.05, help="hold the last command this long, then damp [s]")
    ap.add_argument("--terrain", default="flat", choices=sorted(TERRAINS))
    ap.add_argument("--slope", type=float, default=None, help="slope angle [rad]")
    ap.add_argument("--stair-height", type=float, default=None, help="[m]")
    ap.add_argument("--stair-run", type=float, default=None, help="[m]")
    ap.add_argument("--stair-count", type=int, default=None)
    ap.add_argument("--stair-landing", type=float, default=None, help="top landing length [m] (0: none)")
    ap.add_argument("--stair-descend", action="store_true",
                    help="stairs: the same risers down after the landing")
    ap.add_argument(
        "--terrain-start", type=float, default=None, help="x where the terrain feature starts [m]"
    )
    ap.add_argument("--seed", type=int, default=0, help="sensor noise and rough-terrain seed")
    ap.add_argument("--terrain-seed", type=int, default=None, help="rough-terrain seed (default: --seed)")
    ap.add_argument("--noise", choices=("on", "off"), default="on")
    ap.add_argument("--initial-x", type=float, default=0.0, help="[m]")
    ap.add_argument("--initial-yaw", type=float, default=0.0, help="[rad]")
    ap.add_argument(
        "--push",
        action="append",
        default=[],
        metavar="T:FX,FY,FZ:DURATION",
        help="pelvis push at sim time T [s], world force [N], for DURATION [s] (repeatable)",
    )
    ap.add_argument("--stop-on-fall", action="store_true", help="stop 0.5 s after a fall")
    ap.add_argument("--progress", action="store_true", help="one status line per sim second on stderr")
    ap.add_argument("--render-every", type=int, default=0, help="save a PNG every N ticks (0: off)")
    ap.add_argument("--render-dir", default="runs/frames")
    ap.add_argument("--summary-out", default=None, help="write the final counters here as JSON")
    ap.add_argument("--solver-iterations", type=int, default=50, help="PyBullet LCP iterations per step")
    ap.add_argument("--joint-friction-model", choices=("regularized", "motor"),
                    default=SimConfig.joint_friction_model,
                    help="dry joint friction: an explicit regularized Coulomb torque (default) or "
                         "PyBullet's velocity motors (implicit, ~2.4x the step's cost)")
    ap.add_argument("--solver-residual", type=float, default=SimConfig.solver_residual,
                    help="the LCP stops before its iterations once every constraint's velocity error "
                         "is below this [m/s]")
    ap.add_argument("--model-error", type=int, default=None, metavar="SEED",
                    help="simulate a robot that differs from the others' model: link masses +-10 %%, "
                         "COMs up to 1 cm off, a 10 kg payload on the torso 5 cm off-centre (seeded)")
    ap.add_argument("--log-level", default="INFO")
    for name, default in (
        ("sensors", lcm_util.SENSORS),
        ("ground-truth", lcm_util.GROUND_TRUTH),
        ("command", lcm_util.COMMAND),
        ("status", lcm_util.SIM_STATUS),
    ):
        ap.add_argument(f"--{name}-channel", default=default)
    return ap


def terrain_opts(args) -> dict:
    """Terrain builder options given on the command line (unset ones take the builder's defaults)."""
    return {k: v for k, v in _terrain_opts(args).items() if v is not None}


def _terrain_opts(args) -> dict:
    if args.terrain == "slope":
        return dict(angle=args.slope, start_x=args.terrain_start)
    if args.terrain == "stairs":
        return dict(
            height=args.stair_height,
            run=args.stair_run,
            count=args.stair_count,
            landing_length=args.stair_landing,
            start_x=args.terrain_start,
            descend=args.stair_descend or None,
        )
    if args.terrain == "rough":
        return dict(
            seed=args.seed if args.terrain_seed is None else args.terrain_seed, start_x=args.terrain_start
        )
    return {}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    lcm_util.setup_logging("sim", args.log_level)
    try:
        pushes = tuple(Push.parse(p) for p in args.push)
    except ValueError as e:
        print(f"python -m sim: {e}", file=sys.stderr)
        return 2
    if args.realtime_delay_ticks < 0:
        print(f"sim: --realtime-delay-ticks {args.realtime_delay_ticks} must be >= 0", file=sys.stderr)
        return 2
    config = SimConfig(
        terrain=args.terrain,
        terrain_opts=terrain_opts(args),
        gui=args.gui,
        seed=args.seed,
        noise=NoiseConfig() if args.noise == "on" else NoiseConfig.off(),
        initial_x_m=args.initial_x,
        initial_yaw_rad=args.initial_yaw,
        hold_s=args.hold,
        pushes=pushes,
        solver_iterations=args.solver_iterations,
        solver_residual=args.solver_residual,
        joint_friction_model=args.joint_friction_model,
        model_error=None if args.model_error is None else am.ModelError(args.model_error),
    )
    options = NodeOptions(
        duration_s=args.duration,
        realtime=args.realtime,
        realtime_delay_ticks=args.realtime_delay_ticks,
        lockstep_timeout_s=args.lockstep_timeout,
        startup_timeout_s=args.startup_timeout,
        stop_on_fall=args.stop_on_fall,
        progress=args.progress,
        render_every=args.render_every,
        render_dir=args.render_dir,
        summary_out=args.summary_out,
        sensors_channel=args.sensors_channel,
        ground_truth_channel=args.ground_truth_channel,
        command_channel=args.command_channel,
        status_channel=args.status_channel,
        terrain_spec={"name": args.terrain, "opts": config.terrain_opts},
    )
    sim = AtlasSim(config)
    node = SimNode(sim, lcm_util.make_lcm(args.lcm_url), options)
    lcm_util.receive_only(node.lc, args.lcm_url, [options.command_channel], logging.getLogger("sim"))
    node.install_signal_handlers()
    logging.getLogger("sim").info(
        "terrain %s %s, %s, noise %s, seed %d",
        args.terrain,
        config.terrain_opts,
        "realtime" if args.realtime else "lockstep",
        args.noise,
        args.seed,
    )
    if sim.model_error is not None:
        e = sim.model_error
        logging.getLogger("sim").info(
            "model error seed %d: total mass %.1f kg (nominal %.1f), link masses up to %.1f %% off, "
            "COMs up to %.1f mm off, payload %s", e["seed"], e["total_mass_kg"], e["nominal_mass_kg"],
            100 * e["max_mass_change"], 1e3 * e["max_com_shift_m"], e["payload"])
    try:
        return node.run()
    finally:
        node.close()
        sim.close()


if __name__ == "__main__":
    sys.exit(main())
