"""Which channels each service reads and writes, and how to start it -- for replay_check.

A service is (input channels, output channels, command to start it). Outputs are matched to the
logged ones by (channel, utime): every output of this project carries the utime of the input it
answers. Fields that are wall-clock measurements (compute times) differ from run to run: they
are listed in `masked` and zeroed in both messages before the bytes are compared.

To add a service: one ServiceSpec below. `ready_pattern` is a regex on the service's own log
output that it prints once it has subscribed; without one, replay_check waits `startup_s`.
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


REGISTRY: dict[str, ServiceSpec] = {
    s.name: s
    for s in (
        ServiceSpec(
            "stand_pd",
            ("services.stand_pd", "--state", "ground_truth"),
            inputs=(ch.GROUND_TRUTH,),
            outputs=(ch.COMMAND,),
            ready_pattern=r"holding the nominal posture",
            note="deterministic: compared bit for bit",
        ),
        ServiceSpec(
            "controller",
            ("services.controller", "--state", "ground_truth"),
            inputs=(ch.GROUND_TRUTH, ch.WALKING_PLAN),
            outputs=(ch.COMMAND, ch.CONTROLLER_STATUS),
            masked={ch.CONTROLLER_STATUS: ("tick_us", "model_us", "assembly_us", "solve_us")},
            note="QP controller on ground truth; compute times masked (unverified until the controller"
            " lands)",
        ),
        ServiceSpec(
            "controller_est",
            ("services.controller", "--state", "estimated"),
            inputs=(ch.STATE, ch.WALKING_PLAN),
            outputs=(ch.COMMAND, ch.CONTROLLER_STATUS),
            masked={ch.CONTROLLER_STATUS: ("tick_us", "model_us", "assembly_us", "solve_us")},
            note="QP controller on the estimator's state; compute times masked (unverified)",
        ),
        ServiceSpec(
            "estimator",
            ("services.estimator",),
            inputs=(ch.SENSORS,),
            outputs=(ch.STATE, ch.ESTIMATOR_STATUS),
            masked={ch.ESTIMATOR_STATUS: ("compute_us",)},
            note="compute time masked (unverified until the estimator lands)",
        ),
        ServiceSpec(
            "planner",
            ("services.planner", "--state", "ground_truth"),
            inputs=(ch.FOOTSTEP_PLAN, ch.GROUND_TRUTH, ch.CONTROLLER_STATUS),
            outputs=(ch.WALKING_PLAN, ch.PLANNER_STATUS),
            masked={ch.WALKING_PLAN: ("solve_ms",), ch.PLANNER_STATUS: ("compute_us",)},
            note="replans are asynchronous: identical only if the planner answers from the state of the tick"
            " named in its utime; solve_ms masked (unverified until the planner lands)",
        ),
    )
}


def get(name: str) -> ServiceSpec:
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown service {name!r}; known: {', '.join(REGISTRY)}") from None
