"""The scenario registry: which services run, with which options, for each named scenario."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from services.common import lcm_util
from services.common.overrides import deep_update, parse_sets, set_args
from services.common.pin_model import nominal_sole_xy
from services.common.terrain import make_terrain
from services.footsteps import astar
from services.footsteps.core import FootstepError, backward, curved, sideways, straight, to_lcm, turn_in_place
from services.scenario.runner import ProcSpec

WALK_START_S = 0.5  # sim time the footstep plan starts [s]: the controller settles first


class ScenarioError(ValueError):
    pass


@dataclass
class Scenario:
    description: str
    duration_s: float
    terrain: str = "flat"
    state_source: str = "ground_truth"
    sim_args: list[str] = field(default_factory=list)
    services: list[ProcSpec] = field(default_factory=list)
    on_started: Callable[[str], None] | None = None


def _stand_pd(args) -> Scenario:
    if args.state == "estimated":
        raise ScenarioError("stand_pd reads ground truth only (it is the plumbing check)")
    return Scenario(
        description="joint-PD stand on ground truth: the sim + stand_pd plumbing check",
        duration_s=args.duration or 5.0,
        terrain=args.terrain or "flat",
        services=[service("stand_pd", {"state": "ground_truth"})],
    )


def service(name: str, options: dict | None = None, config: dict | None = None) -> ProcSpec:
    """The one place a scenario's service options and config overrides become its command line:
    options {"state": "estimated", "lockstep": True} -> --state estimated --lockstep (True: the bare
    flag, False / None: left out); config {"contact": {"mu": 0.5}} -> --set contact.mu=0.5
    (services.common.overrides)."""
    argv = [f"services.{name}"]
    for key, value in (options or {}).items():
        flag = "--" + key.replace("_", "-")
        if value is True:
            argv.append(flag)
        elif value is not None and value is not False:
            argv += [flag, str(value)]
    return ProcSpec(name, argv + set_args(config or {}))


def _checked_config(args, name: str, base: dict) -> dict:
    """`base` (the scenario's overrides of service `name`'s config) with the command line's
    --NAME-set items on top, checked against the config class now: a bad field stops the command
    before any process starts."""
    option = f"--{name}-set"
    try:
        config = deep_update(base, parse_sets(getattr(args, f"{name}_set", None) or (), option))
        if config and name == "controller":
            from services.controller.config import load_config

            load_config(**config)
        elif config and name == "planner":
            from services.common.overrides import merge
            from services.planner.config import PlannerConfig

            merge(PlannerConfig(), config)
        elif config and name == "estimator":
            from services.estimator.core import estimator_config

            estimator_config(**config)
    except ValueError as e:
        raise ScenarioError(f"{name} config: {e}") from None
    return config


def _state_services(args, estimator: dict | None = None) -> tuple[str, list[ProcSpec]]:
    """The state source of the controller/planner and the estimator process it needs."""
    source = args.state or "estimated"
    if source != "estimated":
        return source, []
    return source, [service("estimator", config=_checked_config(args, "estimator", estimator or {}))]


STATE_TIMEOUT_S = 0.25  # the controller's link watchdog (docs/FAULTS.md) [s of wall clock, lockstep]


def _controller(args, source: str, options: dict, config: dict | None = None) -> ProcSpec:
    """The controller with the scenario's options and config; the command line's --controller-set
    and --solver on top (they win)."""
    config = _checked_config(args, "controller", config or {})
    delay = getattr(args, "realtime_delay_ticks", None)
    if args.realtime and delay is not None and "predict_ticks" not in config:
        config = deep_update(config, {"predict_ticks": float(delay + 1)})  # the pacer's delay + the chain's
    if args.solver:
        config = deep_update(config, {"solver": {"name": args.solver}})
    busy = getattr(args, "busy_poll_us", None) if args.realtime else None
    return service("controller", {"state": source, "state_timeout_s": STATE_TIMEOUT_S, **options,
                                  "realtime": bool(args.realtime), "busy_poll_us": busy}, config)


def _balance(description: str, default_duration: float, **options):
    """A QP balance scenario; `options`: the controller's balance-target options (sway_hz=0.5, ...)."""
    def build(args) -> Scenario:
        if getattr(args, "recovery_step", False):
            if options:
                raise ScenarioError("--recovery-step: only with stand (a balance task of its own has no "
                                    "planner)")
            # the step planned when the capture point leaves the feet is moved in flight as the push
            # goes on (tube replans with the footstep adjustment)
            return _standing_walker(args, description + "; a push it cannot absorb in place: a recovery step",
                                    args.duration or default_duration,
                                    {"recovery": {"enabled": True}, "tube_replan": {"enabled": True}},
                                    {"step_adjust": {"enabled": True}})
        source, est = _state_services(args)
        return Scenario(
            description=description,
            duration_s=args.duration or default_duration,
            terrain=args.terrain or "flat",
            state_source=source,
            services=est + [_controller(args, source, {"mode": "balance", **options})],
        )

    return build


def _check_with_planner(msg, left, right) -> None:
    """Refuse up front, with the planner's reason, a footstep plan the planner would refuse (its
    default limits: reach, height change, crossing, the hip yaw range, the walking speed limit, timing;
    the nominal stance's soles have yaw 0), instead of a run that stands still."""
    import numpy as np

    from services.planner.config import PlannerConfig
    from services.planner.core import FootstepError as PlannerRefusal
    from services.planner.core import FootstepPlan, prepared_for_validation, validate_footsteps

    feet = np.array([[left[0], left[1], 0.0], [right[0], right[1], 0.0]])
    try:
        fplan, cfg = prepared_for_validation(FootstepPlan.from_lcm(msg), PlannerConfig())
        validate_footsteps(fplan, 0, feet, cfg, feet_yaw=(0.0, 0.0))
    except PlannerRefusal as e:
        raise ScenarioError(f"the planner refuses this footstep plan: {e}") from e


def footstep_publisher(msg, repeat_s: float = 600.0):
    """on_started hook: publish the FOOTSTEP_PLAN every 0.2 s of wall time until the planner has
    acknowledged it (PLANNER_STATUS footstep_plans >= 1) or repeat_s passes. The planner ignores
    repeats of a plan_id; the controller (lockstep) answers no state before it has one.
    repeat_s is long: on a loaded machine (2026-12-17, load 8 on 2 cores) the planner took more than
    20 s of wall time to come up, and a 20 s window ended before it listened: the walk never started
    (0/12 footsteps, no fall)."""
    import threading
    import time

    from atlas_lcm import service_status_t

    data = msg.encode()

    def run(url):
        lc = lcm_util.make_lcm(url)
        acked = threading.Event()

        def on_status(_c, raw):
            st = service_status_t.decode(raw)
            counters = dict(zip(st.counter_name, st.counter_value, strict=False))
            if counters.get("footstep_plans", 0) >= 1:
                acked.set()

        lc.subscribe(lcm_util.PLANNER_STATUS, on_status)
        t_end = time.monotonic() + repeat_s
        while not acked.is_set() and time.monotonic() < t_end:
            lc.publish(lcm_util.FOOTSTEP_PLAN, data)
            lc.handle_timeout(200)
        # a few more, for the controller and the logger
        for _ in range(3):
            lc.publish(lcm_util.FOOTSTEP_PLAN, data)
            lc.handle_timeout(100)

    def start(url):
        threading.Thread(target=run, args=(url,), daemon=True).start()

    return start


@dataclass(frozen=True)
class WalkDefaults:
    """A walking scenario's task: its footsteps (a flat-ground pattern, or an A* goal on a terrain),
    their period, pushes and duration. The gait (heel strike, double support, COM height, swing) is
    the planner's to derive from the footsteps (services/planner/gait.py); the planner, controller
    and estimator run with their defaults (--planner-set etc. on the command line change them)."""

    steps: int = 10
    step_length: float = 0.45
    step_width: float = 0.22
    period: float = 0.8
    torso_pitch: float = 0.0
    yaw_per_step: float = 0.0
    terrain: str = "flat"
    goal_x: float | None = None  # terrain walks: A* footsteps to this x [m]
    push_mid_stride: tuple | None = None  # (step index, lateral force [N], duration [s]) when no --push
    stair_count: int = 5
    square_up: bool = True  # terrain walks: end with the feet side by side
    final_advance: float = 0.0  # flat straight walks: the last footstep this far ahead of the other [m]
    first_step: float | None = None  # flat straight walks: the first footstep's advance (None: half a step)


def _terrain_opts(args, name: str, d: WalkDefaults | None = None) -> dict:
    if name == "slope":
        return {"angle": args.slope if args.slope is not None else 0.4}
    if name == "stairs":
        return {"height": args.stair_height if args.stair_height is not None else 0.2,
                "run": args.stair_run if args.stair_run is not None else 0.4,
                "count": getattr(args, "stair_count", None) or (d.stair_count if d is not None else 5),
                "descend": bool(getattr(args, "stair_descend", False))}  # fmt: skip
    if name == "rough":
        return {"seed": args.seed}
    return {}


def _terrain_sim_args(name: str, opts: dict) -> list[str]:
    keys = {"angle": "--slope", "height": "--stair-height", "run": "--stair-run", "count": "--stair-count"}
    out = []
    for k, v in opts.items():
        if k in keys:
            out += [keys[k], str(v)]
    if opts.get("descend"):
        out.append("--stair-descend")
    return out


def _walk(description: str, d: WalkDefaults):
    def build(args) -> Scenario:
        source, est = _state_services(args)
        terrain_name = args.terrain or d.terrain
        opts = _terrain_opts(args, terrain_name, d)
        n = args.steps or d.steps
        L = args.step_length or d.step_length
        W = args.step_width or d.step_width
        period = args.period or d.period
        left, right = nominal_sole_xy()
        if terrain_name == "flat":
            pattern = getattr(args, "walk", None) or "forward"
            yaw = getattr(args, "yaw_per_step", None)
            yaw = d.yaw_per_step if yaw is None else yaw
            try:
                if pattern == "backward":
                    steps = backward(n, L, W, start_x=left[0])
                elif pattern == "sideways":  # --step-length is the side step
                    steps = sideways(n, L, W, start_x=left[0])
                elif pattern == "turn-in-place":
                    if not yaw:
                        raise FootstepError("--walk turn-in-place needs --yaw-per-step RAD")
                    steps = turn_in_place(n, yaw, W, start_x=left[0])
                elif yaw:
                    steps = curved(n, L, yaw, W, start_x=left[0])
                else:
                    first = None if d.first_step is None else min(d.first_step, L)
                    steps = straight(n, L, W, start_x=left[0], final_advance=min(d.final_advance, L),
                                     first_step=first)
            except FootstepError as e:
                raise ScenarioError(f"footsteps refused: {e}") from e
        else:
            terrain = make_terrain(terrain_name, **opts)
            goal = d.goal_x if d.goal_x is not None else _default_goal(terrain_name, opts)
            try:
                # a descent ends on the floor: the feet square up there
                cfg = astar.AStarConfig(square_up=d.square_up or bool(opts.get("descend")))
                steps = astar.plan_footsteps(terrain, left, right, goal_x=goal, cfg=cfg)
            except FootstepError as e:
                raise ScenarioError(f"footstep planning failed: {e}") from e
            if args.steps:
                steps = steps[: args.steps]
        # double support 0 and no heel_toe: both are the planner's gait rules' to choose
        msg = to_lcm(steps, int(WALK_START_S * 1e6), 1, period, 0.0, d.torso_pitch, False)
        _check_with_planner(msg, left, right)
        duration = args.duration or (WALK_START_S + 0.8 + len(steps) * period + 2.0)
        sim_args = _terrain_sim_args(terrain_name, opts)
        if d.push_mid_stride and not args.push:
            k, fy, dur = d.push_mid_stride
            t_push = WALK_START_S + 0.8 + (k + 0.5) * period  # middle of step k's single support
            sim_args += ["--push", f"{t_push:.3f}:0,{fy},0:{dur}"]
        # lockstep: the planner solves in its handler and the controller waits for each replan
        # (deterministic); realtime: the planner's worker thread, the controller uses the newest plan
        lockstep = not args.realtime
        planner = service("planner", {"state": source, "lockstep": lockstep,
                                      "touchdown_source": "controller"},
                          _checked_config(args, "planner", {}))
        return Scenario(
            description=f"{description}: {len(steps)} footsteps, period {period} s",
            duration_s=duration,
            terrain=terrain_name,
            state_source=source,
            sim_args=sim_args,
            services=est + [planner, _controller(args, source, {"mode": "walk", "lockstep_plan": lockstep})],
            on_started=footstep_publisher(msg),
        )

    return build


def _standing_walker(args, description: str, duration_s: float, controller: dict | None = None,
                     planner: dict | None = None) -> Scenario:
    """The walking stack (planner, walk-mode controller) with no footsteps of its own: it stands, and
    walks what it is sent or (with the controller's recovery on) the recovery steps it asks for."""
    source, est = _state_services(args)
    terrain_name = args.terrain or "flat"
    opts = _terrain_opts(args, terrain_name)
    lockstep = not args.realtime
    planner = service("planner", {"state": source, "lockstep": lockstep, "touchdown_source": "controller"},
                      _checked_config(args, "planner", planner or {}))
    return Scenario(
        description=description,
        duration_s=duration_s,
        terrain=terrain_name,
        state_source=source,
        sim_args=_terrain_sim_args(terrain_name, opts),
        services=est + [planner, _controller(args, source, {"mode": "walk", "lockstep_plan": lockstep},
                                             controller or {})],
    )


def _operator(args) -> Scenario:
    """The walking stack standing by for an operator: it walks every FOOTSTEP_PLAN sent to it
    (`make walk-to`, services.footsteps.teleop) with the default configuration, on the terrain of the
    command line."""
    return _standing_walker(args, "the walking stack standing by: walks the FOOTSTEP_PLANs an operator "
                                  "sends (make walk-to, make teleop)", args.duration or 120.0)


def _default_goal(name: str, opts: dict) -> float:
    if name == "stairs" and opts.get("descend"):
        # up, across the 1 m landing, down, and 0.5 m onto the floor
        return 1.0 + 2 * opts["count"] * opts["run"] + 1.0 + 0.5
    if name == "stairs":
        # continuous climbing, one foot per tread, up to the top tread; the walk ends staggered (the
        # final square-up swing from one tread up beside the other foot still falls: README status)
        return 1.0 + (opts["count"] - 0.5) * opts["run"]
    if name == "slope":
        return 1.0 + 2 * 3.0 + 1.5 + 1.0  # up, across the landing, down, and off the ramp
    return 12.5  # rough: across the 12 m field


# fast: the first footstep a full 0.8 m ahead too, and 16 footsteps, so that the start and the stop
# weigh less in the average speed; long_steps and fast end with a capture step 0.3 m ahead of the
# other foot instead of squaring up (the COM ran past the toes during a square-up swing)
FAST_FIRST_STEP_M = 0.8
FAST_STEPS = 16
CAPTURE_STEP_M = 0.3


SCENARIOS: dict[str, Callable] = {
    "run-sim": None,  # set below: the default walk of `make run-sim`
    "stand_pd": _stand_pd,
    "stand": _balance("QP balance standing still (add --push T:FX,FY,FZ:DUR to disturb it)", 10.0),
    "sway": _balance("QP balance: COM follows a 5 cm lateral and a 3 cm vertical sine at 0.5 Hz", 8.0,
                     sway_lateral_m=0.05, sway_vertical_m=0.03, sway_hz=0.5),
    "flat": _walk("flat ground, 0.45 m steps", WalkDefaults()),
    "long_steps": _walk("flat ground, 0.8 m steps with heel-strike and toe push-off",
                        WalkDefaults(step_length=0.8, final_advance=CAPTURE_STEP_M)),
    "fast": _walk(
        "flat ground, 0.8 m steps at 0.7 s (1.14 m/s)",
        WalkDefaults(steps=FAST_STEPS, step_length=0.8, period=0.7, final_advance=CAPTURE_STEP_M,
                     first_step=FAST_FIRST_STEP_M),
    ),
    "turn": _walk(
        "curved path, 0.3 rad yaw per step", WalkDefaults(steps=10, step_length=0.35, yaw_per_step=0.3)
    ),
    # slope (up a 0.4 rad ramp, across the landing, down); the A* shortens the footsteps on the ramp
    "slope": _walk("up and down a 0.4 rad slope (A* footsteps)", WalkDefaults(terrain="slope")),
    # stairs: one foot per tread (each swing rises 0.4 m), the last footstep on the top landing
    "stairs": _walk("climbing 0.2 m risers 0.4 m apart (A* footsteps)",
                    WalkDefaults(terrain="stairs", square_up=False)),
    "rough": _walk("seeded rough terrain, A* footsteps over 12 m", WalkDefaults(terrain="rough")),
    "ci_walk": _walk(
        "CI-sized walk: flat steps, then up two 0.2 m risers one foot per tread (A* footsteps)",
        WalkDefaults(terrain="stairs", stair_count=2, goal_x=1.6, square_up=False),
    ),
    "push": _walk("flat walk pushed sideways mid-stride", WalkDefaults(push_mid_stride=(4, 120.0, 0.1))),
    "one_foot": _balance(
        "QP balance: shift the weight onto the left foot, lift the right 5 cm, hold 3 s, put it down", 9.0,
        one_foot="left", lift_height_m=0.05),
}

SCENARIOS["operator"] = _operator
SCENARIOS["run-sim"] = SCENARIOS["flat"]
