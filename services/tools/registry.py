"""Which channels each service reads and writes, and how to start it -- for replay_check.

A service is (input channels, output channels, command to start it). Outputs are matched to the
logged ones by (channel, utime): every output of this project carries the utime of the input it
answers. Fields that are wall-clock measurements (compute times) differ from run to run: they
are listed in `masked` and zeroed in both messages before the bytes are compared.

`from_command(name, argv)` is the spec of a service as a run started it (the command line the
scenario runner recorded, services/scenario/run_config.py): its input channels follow from its
options, parsed with the service's own argument parser. REGISTRY holds default commands, for logs
that carry no record of theirs.

To add a service: one ServiceSpec below and its case in `_channels`. `ready_pattern` is a regex on
the service's own log output that it prints once it has subscribed; without one, replay_check waits
`startup_s`. `answered_inputs`: channels on which the service answers every message (a state, a
sensor sample); an unanswered one there, repeated identically before the service's next output,
was published before the service was up (the sim's tick 0 while it waits for the first command).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from services.common import lcm_util as ch


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    argv: tuple[str, ...]  # after `python -m`; `--lcm-url URL` is appended
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    masked: dict[str, tuple[str, ...]] = field(default_factory=dict)  # channel -> fields zeroed
    ready_pattern: str | None = None
    startup_s: float = 5.0  # wait before the first input when there is no ready_pattern [s]
    note: str = ""
    answered_inputs: tuple[str, ...] = ()
    # the service acts by itself after this long without input (wall clock; the controller's link
    # watchdog resends its command): the replay's last wait for extra outputs stays below it [s]
    idle_timer_s: float | None = None


REGISTRY: dict[str, ServiceSpec] = {
    s.name: s
    for s in (
        ServiceSpec(
            "stand_pd",
            ("services.stand_pd", "--state", "ground_truth"),
            inputs=(ch.GROUND_TRUTH,),
            outputs=(ch.COMMAND,),
            ready_pattern=r"holding the nominal posture",
            answered_inputs=(ch.GROUND_TRUTH,),
            note="deterministic: compared bit for bit",
        ),
        ServiceSpec(
            "controller",
            ("services.controller", "--state", "ground_truth"),
            inputs=(ch.GROUND_TRUTH, ch.WALKING_PLAN),
            outputs=(ch.COMMAND, ch.CONTROLLER_STATUS),
            ready_pattern=r"QP controller",
            answered_inputs=(ch.GROUND_TRUTH,),
            masked={ch.CONTROLLER_STATUS: ("tick_us", "model_us", "assembly_us", "solve_us")},
            note="QP controller on ground truth; compute times masked (unverified until the controller"
            " lands)",
        ),
        ServiceSpec(
            "controller_est",
            ("services.controller", "--state", "estimated"),
            inputs=(ch.STATE, ch.WALKING_PLAN),
            outputs=(ch.COMMAND, ch.CONTROLLER_STATUS),
            ready_pattern=r"QP controller",
            answered_inputs=(ch.STATE,),
            masked={ch.CONTROLLER_STATUS: ("tick_us", "model_us", "assembly_us", "solve_us")},
            note="QP controller on the estimator's state; compute times masked (unverified)",
        ),
        ServiceSpec(
            "estimator",
            ("services.estimator",),
            inputs=(ch.SENSORS,),
            outputs=(ch.STATE, ch.ESTIMATOR_STATUS),
            ready_pattern=r"estimating from",
            answered_inputs=(ch.SENSORS,),
            masked={ch.ESTIMATOR_STATUS: ("compute_us",)},
            note="compute time masked (unverified until the estimator lands)",
        ),
        ServiceSpec(
            "planner",
            ("services.planner", "--state", "ground_truth"),
            inputs=(ch.FOOTSTEP_PLAN, ch.GROUND_TRUTH, ch.CONTROLLER_STATUS),
            outputs=(ch.WALKING_PLAN, ch.PLANNER_STATUS),
            ready_pattern=r"planner up",
            masked={ch.WALKING_PLAN: ("solve_ms",), ch.PLANNER_STATUS: ("compute_us",)},
            note="replans are asynchronous: identical only if the planner answers from the state of the tick"
            " named in its utime; solve_ms masked (unverified until the planner lands)",
        ),
    )
}


# the service names a run's record uses -> the REGISTRY entry giving masks and the ready line
_BASE = {"controller": "controller", "estimator": "estimator", "planner": "planner", "stand_pd": "stand_pd"}


def _channels(name: str, args) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(inputs, answered inputs) of service `name` started with the parsed options `args`."""
    if name == "controller":
        state = ch.GROUND_TRUTH if args.state == "ground_truth" else ch.STATE
        ins = [state]
        if args.mode == "walk":
            ins.append(ch.WALKING_PLAN)
            if args.lockstep_plan:
                ins.append(ch.FOOTSTEP_PLAN)
        if args.state_timeout_s > 0:  # the link watchdog's clock (docs/FAULTS.md)
            ins.append(ch.SENSORS)
        return tuple(ins), (state,)
    if name == "estimator":
        return (args.sensors_channel,), (args.sensors_channel,)
    if name == "planner":
        state = ch.GROUND_TRUTH if args.state == "ground_truth" else ch.STATE
        return (ch.FOOTSTEP_PLAN, state, ch.CONTROLLER_STATUS), ()
    state = ch.GROUND_TRUTH if args.state == "ground_truth" else ch.STATE  # stand_pd
    return (state,), (state,)


def _parser(name: str):
    if name == "controller":
        from services.controller.node import build_parser
    elif name == "estimator":
        from services.estimator.node import make_parser as build_parser
    elif name == "planner":
        from services.planner.node import build_parser
    else:
        from services.stand_pd.node import build_parser
    return build_parser()


def from_command(name: str, argv: list[str]) -> ServiceSpec:
    """The spec of service `name` as started with `argv` ([module, options...], no --lcm-url): its
    input channels from its options (the service's own parser), masks and ready line from REGISTRY."""
    if name not in _BASE:
        raise KeyError(f"replay-check does not know service {name!r}; known: {', '.join(_BASE)}")
    base = REGISTRY[_BASE[name]]
    args = _parser(name).parse_args(argv[1:])
    ins, answered = _channels(name, args)
    outs = base.outputs
    if name == "estimator":
        outs = (args.state_channel, args.status_channel)
    masked = {c: f for c, f in base.masked.items() if c in outs}
    if name == "estimator" and args.status_channel != ch.ESTIMATOR_STATUS:
        masked[args.status_channel] = base.masked[ch.ESTIMATOR_STATUS]
    return ServiceSpec(name, tuple(argv), inputs=ins, outputs=outs, masked=masked,
                       ready_pattern=base.ready_pattern, startup_s=base.startup_s,
                       note="the command line the run recorded", answered_inputs=answered,
                       idle_timer_s=getattr(args, "state_timeout_s", 0.0) or None)


def get(name: str) -> ServiceSpec:
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown service {name!r}; known: {', '.join(REGISTRY)}") from None
