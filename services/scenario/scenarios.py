"""The scenario registry: which services run, with which options, for each named scenario."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from services.common import atlas_model, lcm_util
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
    if args.solver:
        config = deep_update(config, {"solver": {"name": args.solver}})
    return service("controller", {"state": source, "state_timeout_s": STATE_TIMEOUT_S, **options,
                                  "realtime": bool(args.realtime)}, config)


def _balance(description: str, default_duration: float, **options):
    """A QP balance scenario; `options`: the controller's balance-target options (sway_hz=0.5, ...)."""
    def build(args) -> Scenario:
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
    from services.planner.core import FootstepPlan, validate_footsteps

    feet = np.array([[left[0], left[1], 0.0], [right[0], right[1], 0.0]])
    try:
        validate_footsteps(FootstepPlan.from_lcm(msg), 0, feet, PlannerConfig(), feet_yaw=(0.0, 0.0))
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
    steps: int = 10
    step_length: float = 0.45
    step_width: float = 0.22
    period: float = 0.8
    double_support: float = 0.15
    heel_toe: bool = False
    torso_pitch: float = 0.0
    yaw_per_step: float = 0.0
    terrain: str = "flat"
    goal_x: float | None = None  # terrain walks: A* footsteps to this x [m]
    push_mid_stride: tuple | None = None  # (step index, lateral force [N], duration [s]) when no --push
    stair_count: int = 5
    square_up: bool = True  # terrain walks: end with the feet side by side
    final_advance: float = 0.0  # flat straight walks: the last footstep this far ahead of the other [m]
    first_step: float | None = None  # flat straight walks: the first footstep's advance (None: half a step)
    astar: dict = field(default_factory=dict)  # AStarConfig overrides
    planner: dict = field(default_factory=dict)  # PlannerConfig overrides
    controller: dict = field(default_factory=dict)  # ControllerConfig overrides
    estimator: dict = field(default_factory=dict)  # EstimatorConfig overrides (with --state estimated)


def _terrain_opts(args, name: str, d: WalkDefaults | None = None) -> dict:
    if name == "slope":
        return {"angle": args.slope if args.slope is not None else 0.4}
    if name == "stairs":
        return {"height": args.stair_height if args.stair_height is not None else 0.2,
                "run": args.stair_run if args.stair_run is not None else 0.4,
                "count": d.stair_count if d is not None else 5}  # fmt: skip
    if name == "rough":
        return {"seed": args.seed}
    return {}


def _terrain_sim_args(name: str, opts: dict) -> list[str]:
    keys = {"angle": "--slope", "height": "--stair-height", "run": "--stair-run", "count": "--stair-count"}
    out = []
    for k, v in opts.items():
        if k in keys:
            out += [keys[k], str(v)]
    return out


def _walk(description: str, d: WalkDefaults):
    def build(args) -> Scenario:
        source, est = _state_services(args, d.estimator)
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
                cfg = astar.AStarConfig(square_up=d.square_up, **d.astar)
                steps = astar.plan_footsteps(terrain, left, right, goal_x=goal, cfg=cfg)
            except FootstepError as e:
                raise ScenarioError(f"footstep planning failed: {e}") from e
            if args.steps:
                steps = steps[: args.steps]
        msg = to_lcm(steps, int(WALK_START_S * 1e6), 1, period, d.double_support, d.torso_pitch, d.heel_toe)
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
                          _checked_config(args, "planner", d.planner))
        return Scenario(
            description=f"{description}: {len(steps)} footsteps, period {period} s",
            duration_s=duration,
            terrain=terrain_name,
            state_source=source,
            sim_args=sim_args,
            services=est + [planner, _controller(args, source, {"mode": "walk", "lockstep_plan": lockstep},
                                                 d.controller)],
            on_started=footstep_publisher(msg),
        )

    return build


def _default_goal(name: str, opts: dict) -> float:
    if name == "stairs":
        # continuous climbing, one foot per tread, up to the top tread; the walk ends staggered (the
        # final square-up swing from one tread up beside the other foot still falls: README status)
        return 1.0 + (opts["count"] - 0.5) * opts["run"]
    if name == "slope":
        return 1.0 + 2 * 3.0 + 1.5 + 1.0  # up, across the landing, down, and off the ramp
    return 12.5  # rough: across the 12 m field


# Long, fast steps with heel-strike and toe push-off (paper II-E, V-A), measured in the in-process walk
# (0.8 m x 0.8 s from three start offsets: 10/10 footholds twice, a fall after 9 once; defaults: 1
# foothold, then a fall; the walk is sensitive: mm changes of the start change the outcome).
# Planner / controller overrides, not defaults: the flat and stair walks are tuned without them.
#   * COM height 0.74 m in the double supports (low hips: the swing leg reaches 0.8 m) rising to
#     0.86 m (now 0.82 m, below) at mid-stance (the stance ankle stays off its dorsiflexion limit);
#   * swing: up over the first half, held at a 0.15 m apex until 80 %, then down: the foot stays high
#     while the hips catch up, instead of a stretched leg bringing it down early and short;
#   * a 5-step DDP horizon: with 3 steps the window's end (coming to rest) slows the COM of the
#     third step, which then lands short;
#   * the DDP's CoP reference follows the heel -> middle -> toe cues the controller is given;
#   * toe push-off with the pitch row dropped (the paper's "more elegant approach") and the CoP held
#     within 3 cm of the toe edge, so the foot actually rotates about its toe;
#   * a 0.2 rad heel strike (0.25: the heel bounced off and the foot slapped flat ~6 cm forward of
#     its foothold; 0.15: the swing leg falls short again), and a 0.10 s double support;
#   * a 1.5 s final double support: stopping from ~1 m/s in 1.0 s ran the COM past the feet.
# Second round (2026-12-15), measured in process on estimated state with sensor noise, seeds 1-10
# (footsteps before a fall, mean of 10): 5.0 with the options above, 7.9 with these added:
#   * heel-strike support (heel point held, pitch free, CoP on a 4 cm heel strip while the foot rolls
#     flat; the foot was flung ~7 cm forward at each landing) with the estimator anchored at the CoP;
#   * the lift-off blend (0.35 s) and the swing orientation ramp (first half of the swing): the
#     trailing ankle on its plantar-flexion limit no longer drags the COM up;
#   * joint-limit push-back weight 0.1 (0.03-0.06 and 0.2-1.0 measured worse), stance-foot damping
#     30/s (10 and 60 worse), the COM arc's peak at 0.82 m (0.86, 0.79 worse);
#   * a last footstep 0.3 m ahead of the other (a capture step) instead of squaring up: the COM ran
#     past the toes during the square-up swing (no fall in 2/8 seeds -> 4/8).
# Measured and not kept: a pelvis tilt task, a knee-flexion target through the push-off, a quicker
# swing lift (apex at 35 %), a 0.10 m clearance, a lower friction coefficient, a longer Fz ramp.
# Third round (2026-12-15, same batch, `python -m services.scenario.sweep`): 8.1 mean / 4 of 10
# walks completed -> 9.8 / 9 of 10 (seeds 11-20: 9.7 / 9; the 0.7 s period of `fast`: 9.8 / 8):
#   * the knee push-back from 0.3 rad instead of the 0 rad stop (gains.knee_soft_limit_rad): the
#     stance knee snapped straight late in single support, the COM vaulted 5 cm over its plan and
#     the singular leg then lost the foot (0.4 rad: 9.1 / 9);
#   * centroidal angular momentum damping 0.5/s instead of 2/s: the QP may use the upper body to
#     decelerate the COM when the stance CoP is already at the toe (alone: 8.1 -> 8.7).
# Measured and not kept (worse or no better): a CoP support-region penalty in the DDP (1e5-1e6:
# 4.7-5.8), clipping the policy's CoP to the stance sole before the COM acceleration (2.8: the QP
# needs the upper body's authority), the heel-strike spline ending 2 cm below the ground (4.5:
# early, short landings), no heel strike on the short first / last steps (3.2 / 7.9), shorter tail
# steps to stop (0.6, 0.4: 8.2), a full-length last step (the staggered feet's diagonal support
# edge: falls sideways), a 1 s stop double support before a square-up (8.5), a 0.15 s double
# support (7.9), a 0.01 s Fz ramp (7.5), w_comTau 0.003 (7.0), w_utorso_wd 0.5 (8.4).
# Fourth round (2026-12-15, same batch on 16-footstep walks at 0.8 m x 0.7 s, `fast`): 0 of 10 walks
# completed -> 15 of 16 (seeds 1-16; 0.8 s period, 10 footsteps: 9 -> 10 of 10; 16 footsteps 6 of 6;
# ground truth 6 of 6):
#   * the heel-strike support for 0.05 s after the touchdown instead of 0.1 s (contact.heel_to_mid_s):
#     the foot rolled flat about 40 ms after the heel touched, and the heel strip's CoP with the
#     pitch free kept for the rest of the 0.1 s rocked it back onto its heel (sole centre up 3 cm)
#     and slapped it down again (35 kN in the sim); on that edge contact the stance foot spun about
#     its vertical axis (up to 0.7 rad) and slid 8 cm sideways, the walk fell a few steps later.
# Measured and not kept: ending the heel-strike support when the sole is measured within 0.05 rad of
# its planned flat orientation (13 of 16, and 14 of 16 with a 0.06 s cap: no better than the time).
# 20-footstep walks (6 of 10 complete; the falls: the swing foot hovers ~1 cm up at its planned
# touchdown, as the height estimate drifts down ~0.5 mm a footstep, lands late, and the trailing
# foot alone rolls onto its toe and spins): the estimator's kinematic position std at 1 mm (below,
# LONG_STEP_ESTIMATOR) -> 10 of 10. Measured and not kept: swing descent from 70 % or 85 % of the
# single support (2 / 0 of 10), late-reach velocity 0.3 m/s (6), no toe-off cue while the other
# foot is not in contact (6; 6 with both). New anchors taken from the other anchored foot through
# the legs' kinematics halved the offline drift (-6 -> -3 mm over 12 footsteps); its closed-loop
# batch (2 of 10) ran with the CoP anchor off by mistake (inproc's --estimator-set then replaced
# the long-step estimator options; it now adds to them), so it is not measured.
STAIRS_PLANNER = {"swing_clearance_m": 0.07, "swing_apex_fraction": 0.35, "swing_descent_fraction": 0.6}
LONG_STEP_PLANNER = {"com_height_m": 0.82, "com_height_double_support_m": 0.74, "horizon_steps": 5,
                     "swing_apex_fraction": 0.5, "swing_descent_fraction": 0.8, "swing_clearance_m": 0.15,
                     "heel_strike_pitch_rad": 0.2, "heel_toe_cop_reference": True,
                     "final_double_support_s": 1.5}  # fmt: skip
LONG_STEP_CONTROLLER = {"contact": {"toe_off_free_pitch": True, "toe_support_length_m": 0.03,
                                    "heel_support_length_m": 0.04, "heel_to_mid_s": 0.05},
                        "gains": {"liftoff_blend_s": 0.35, "swing_orientation_ramp": 0.5,
                                  "kd_stance_foot": 30.0, "knee_soft_limit_rad": 0.3,
                                  "kd_angular_momentum": 0.5},
                        "weights": {"w_joint_limit": 0.1}}
LONG_STEP_DOUBLE_SUPPORT_S = 0.10
# EstimatorConfig overrides
# The kinematic position measurement at 1 mm std, not 5 mm: the filter's position lagged the anchored
# kinematics through the stride's bounce and each new anchor inherited the lag, so the height estimate
# drifted down ~0.5 mm a footstep (offline replay of a 12-footstep fast walk: -6.1 -> -1.6 mm; in
# process, 20 footsteps at 0.8 m x 0.7 s on estimated state: 6 -> 10 of 10 seeds complete)
LONG_STEP_ESTIMATOR = {"anchor_at_cop": True, "base": {"sigma_p": 0.001}}
LONG_STEP_FINAL_ADVANCE_M = 0.3
# fast: the first footstep a full 0.8 m ahead too (every step of the walk is 0.8 m). The report's
# average speed is the pelvis's displacement over the time from the first lift-off to the last
# touchdown, so a half first step and the capture step cost 10 footsteps at 0.8 m / 0.7 s about
# 0.1 m/s of the 1.14 m/s (measured in the batch: 10 of 10 walks complete with it, as with the half step)
FAST_FIRST_STEP_M = 0.8
# fast: 16 footsteps, so that the start and the stop weigh less in the average (stack, 2026-12-15:
# 16/16 at 1.111 m/s estimated, 1.130 m/s ground truth; 10 footsteps: 1.07 / 1.10). The walk is not
# indefinitely robust: 20 footsteps on estimated state fell after 16 (README status)
FAST_STEPS = 16


SCENARIOS: dict[str, Callable] = {
    "run-sim": None,  # set below: the default walk of `make run-sim`
    "stand_pd": _stand_pd,
    "stand": _balance("QP balance standing still (add --push T:FX,FY,FZ:DUR to disturb it)", 10.0),
    "sway": _balance("QP balance: COM follows a 5 cm lateral and a 3 cm vertical sine at 0.5 Hz", 8.0,
                     sway_lateral_m=0.05, sway_vertical_m=0.03, sway_hz=0.5),
    "flat": _walk("flat ground, 0.45 m steps", WalkDefaults()),
    "long_steps": _walk(
        "flat ground, 0.8 m steps with heel-strike and toe push-off",
        WalkDefaults(step_length=0.8, heel_toe=True, double_support=LONG_STEP_DOUBLE_SUPPORT_S,
                     planner=LONG_STEP_PLANNER, controller=LONG_STEP_CONTROLLER,
                     estimator=LONG_STEP_ESTIMATOR, final_advance=LONG_STEP_FINAL_ADVANCE_M),
    ),
    "fast": _walk(
        "flat ground, 0.8 m steps at 0.7 s (1.14 m/s)",
        WalkDefaults(steps=FAST_STEPS, step_length=0.8, period=0.7, heel_toe=True,
                     double_support=LONG_STEP_DOUBLE_SUPPORT_S, planner=LONG_STEP_PLANNER,
                     controller=LONG_STEP_CONTROLLER, estimator=LONG_STEP_ESTIMATOR,
                     final_advance=LONG_STEP_FINAL_ADVANCE_M,
                     first_step=FAST_FIRST_STEP_M),
    ),
    "turn": _walk(
        "curved path, 0.3 rad yaw per step", WalkDefaults(steps=10, step_length=0.35, yaw_per_step=0.3)
    ),
    # slope (up a 0.4 rad ramp, across the landing, down): measured in the in-process walk, 35/35
    # touchdowns, and in this stack, 35/35 (ground truth and estimated state); without any one of the
    # three settings the in-process walk falls. The swing foot moves along the chord between the
    # footholds (the "apex" profile lifts it a stride's rise, 0.38 m, in half a swing, then comes down
    # steeper than the ramp and into it); 0.30 m steps (0.45 m ones stall the COM behind the stance
    # heel going up); a lower COM (0.72 m) so that the swing leg reaches the lower foothold going down
    # (at 0.78 m the swing knee is straight and the ankle on its 0.7 rad plantar-flexion limit at
    # touchdown, which lands the foot short)
    "slope": _walk(
        "up and down a 0.4 rad slope (A* footsteps)",
        WalkDefaults(
            terrain="slope",
            astar={"reach": 0.30},
            planner={"swing_height_profile": "chord", "com_height_m": 0.72},
        ),
    ),
    # stairs: one foot per tread, so each swing rises 0.4 m; with the default 0.10 m apex above the
    # higher tread the swing knee folded to 2.28 rad (limit 2.36): the joint-limit push-back (IV-F)
    # then jolted the stance leg, the COM sagged 5 cm and the walk fell on estimated state (seed 1).
    # 0.07 m (max knee 2.16 rad) still clears the nosing. The swing reaches its apex by 35 % of the
    # swing and holds it to 60 %: with the default half-and-half rise the trailing foot, lifting off
    # a lower tread with the body far ahead, dragged its toe and spun (0.1-0.18 rad of yaw) once the
    # controller modelled the joint damping; measured in-process, seeds 1-3, both state sources, 7/7.
    "stairs": _walk(
        "climbing 0.2 m risers 0.4 m apart (A* footsteps)",
        WalkDefaults(terrain="stairs", square_up=False, planner=STAIRS_PLANNER),
    ),
    # rough: footholds clear of block edges (a long, flat patch: sole + 10 cm, 6 mm residual) and a
    # higher swing (0.15 m) so the heel clears higher blocks behind a lower target; measured in the
    # in-process walk on seed 1 (45/45 steps); not defaults: the long patch finds no path on 0.4 m
    # stair treads and the higher swing makes the flat walk fall
    "rough": _walk(
        "seeded rough terrain, A* footsteps over 12 m",
        WalkDefaults(
            terrain="rough",
            astar={"max_residual": 0.006, "sole_length": atlas_model.FOOT_SOLE.length + 0.10},
            planner={"swing_clearance_m": 0.15},
        ),
    ),
    "ci_walk": _walk(
        "CI-sized walk: flat steps, then up two 0.2 m risers one foot per tread (A* footsteps)",
        WalkDefaults(terrain="stairs", stair_count=2, goal_x=1.6, square_up=False,
                     planner=STAIRS_PLANNER),
    ),
    "push": _walk("flat walk pushed sideways mid-stride", WalkDefaults(push_mid_stride=(4, 120.0, 0.1))),
    "one_foot": _balance(
        "QP balance: shift the weight onto the left foot, lift the right 5 cm, hold 3 s, put it down", 9.0,
        one_foot="left", lift_height_m=0.05),
}

SCENARIOS["run-sim"] = SCENARIOS["flat"]
