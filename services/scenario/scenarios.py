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


SCENARIOS: dict[str, Callable] = {
    "stand_pd": _stand_pd,
    "run-sim": _stand_pd,  # until walking lands: the default job of `make run-sim`
}
