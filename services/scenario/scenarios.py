"""The scenario registry: which services run, with which options, for each named scenario."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from services.scenario.runner import ProcSpec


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
        services=[ProcSpec("stand_pd", ["services.stand_pd", "--state", "ground_truth"])],
    )


def _state_services(args) -> tuple[str, list[ProcSpec]]:
    """The state source of the controller/planner and the estimator process it needs."""
    source = args.state or "ground_truth"
    extra = [ProcSpec("estimator", ["services.estimator"])] if source == "estimated" else []
    return source, extra


def _controller(args, source: str, *extra: str) -> ProcSpec:
    argv = ["services.controller", "--state", source, *extra]
    if args.solver:
        argv += ["--solver", args.solver]
    return ProcSpec("controller", argv)


def _balance(description: str, default_duration: float, *controller_args: str):
    def build(args) -> Scenario:
        source, est = _state_services(args)
        return Scenario(
            description=description,
            duration_s=args.duration or default_duration,
            terrain=args.terrain or "flat",
            state_source=source,
            services=est + [_controller(args, source, "--mode", "balance", *controller_args)],
        )

    return build


SCENARIOS: dict[str, Callable] = {
    "stand_pd": _stand_pd,
    "run-sim": _stand_pd,  # until walking lands: the default job of `make run-sim`
    "stand": _balance("QP balance standing still (add --push T:FX,FY,FZ:DUR to disturb it)", 10.0),
    "sway": _balance(
        "QP balance: COM follows a 5 cm lateral and a 3 cm vertical sine at 0.5 Hz",
        8.0,
        "--sway-lateral-m", "0.05", "--sway-vertical-m", "0.03", "--sway-hz", "0.5",
    ),  # fmt: skip
    "one_foot": _balance(
        "QP balance: shift the weight onto the left foot, lift the right 5 cm, hold 3 s, put it down",
        9.0,
        "--one-foot", "left", "--lift-height-m", "0.05",
    ),  # fmt: skip
}
