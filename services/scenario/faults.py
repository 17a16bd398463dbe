"""`--fault "T:KIND[:ARGS]"` of the scenario command (docs/FAULTS.md): parsing, the link rules handed
to the services (services.common.lossy) and the process faults the runner applies (kill, restart).

    T:kill:SERVICE                 SIGKILL the service at sim time T [s]
    T:restart:SERVICE[:DOWN]       SIGKILL it at T, start it again with the same command line DOWN s
                                   of sim time later (default 0: at once)
    T:drop:CHANNEL:P[:D]           drop P % of CHANNEL's messages from T for D s (default: to the end)
    T:delay:CHANNEL:MS[:D]         deliver CHANNEL's messages MS ms (wall clock) late from T for D s
    T:corrupt:CHANNEL:N            overwrite 16 bytes (0xFF) of the first N messages from T
    T:nan_sensors:D                every double of ATLAS_SENSORS NaN from T for D s
    T:freeze_imu:D                 the IMU fields of ATLAS_SENSORS frozen at their value at T for D s
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

from services.common import lcm_util

SERVICES = ("planner", "estimator", "controller", "monitor")
# channels a link fault may touch: each has one publisher in the stack (the sim's ground truth and
# status are the evaluation's, FOOTSTEP_PLAN the runner's own)
LINK_CHANNELS = (lcm_util.SENSORS, lcm_util.STATE, lcm_util.COMMAND, lcm_util.WALKING_PLAN,
                 lcm_util.CONTROLLER_STATUS)  # fmt: skip
KINDS = ("kill", "restart", "drop", "delay", "corrupt", "nan_sensors", "freeze_imu")
USAGE = ("expected T:kill:SERVICE, T:restart:SERVICE[:DOWN_S], T:drop:CHANNEL:PERCENT[:DURATION_S], "
         "T:delay:CHANNEL:MS[:DURATION_S], T:corrupt:CHANNEL:N, T:nan_sensors:DURATION_S or "
         "T:freeze_imu:DURATION_S")


class FaultError(ValueError):
    pass


@dataclass(frozen=True)
class Fault:
    spec: str
    t_s: float
    kind: str
    service: str | None = None
    channel: str | None = None
    percent: float = 0.0
    delay_ms: float = 0.0
    count: int = 0
    duration_s: float | None = None  # link faults: None = to the end of the run
    down_s: float = 0.0  # restart: sim time between the kill and the new start

    @property
    def is_process(self) -> bool:
        return self.kind in ("kill", "restart")

    def link_rule(self, seed: int) -> dict:
        kind = {"nan_sensors": "nan"}.get(self.kind, self.kind)
        end = None if self.duration_s is None else int(round((self.t_s + self.duration_s) * 1e6))
        start = int(round(self.t_s * 1e6))
        return {"spec": self.spec, "kind": kind, "channel": self.channel, "start_us": start, "end_us": end,
                "percent": self.percent, "delay_ms": self.delay_ms, "count": self.count,
                "seed": seed}


def _num(spec: str, what: str, text: str, lo: float = 0.0, hi: float = math.inf, strict_lo=False) -> float:
    try:
        x = float(text)
    except ValueError:
        raise FaultError(f"fault {spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(x) or x < lo or x > hi or (strict_lo and x == lo):
        rng = f"{'>' if strict_lo else '>='} {lo:g}" + ("" if hi == math.inf else f" and <= {hi:g}")
        raise FaultError(f"fault {spec!r}: {what} {text!r} must be {rng}")
    return x


def parse(spec: str) -> Fault:
    """One --fault value -> Fault (FaultError with the reason if malformed)."""
    parts = spec.split(":")
    if len(parts) < 2:
        raise FaultError(f"fault {spec!r}: {USAGE}")
    t = _num(spec, "time", parts[0])
    kind, args = parts[1], parts[2:]
    if kind not in KINDS:
        raise FaultError(f"fault {spec!r}: unknown kind {kind!r}; one of {', '.join(KINDS)}")

    def nargs(lo: int, hi: int):
        if not lo <= len(args) <= hi:
            raise FaultError(f"fault {spec!r}: {kind} takes {lo}" + (f"-{hi}" if hi > lo else "")
                             + f" argument(s); {USAGE}")

    if kind in ("kill", "restart"):
        nargs(1, 1 if kind == "kill" else 2)
        if args[0] not in SERVICES:
            raise FaultError(f"fault {spec!r}: service {args[0]!r}; one of {', '.join(SERVICES)}")
        down = _num(spec, "down time", args[1]) if len(args) > 1 else 0.0
        return Fault(spec, t, kind, service=args[0], down_s=down)
    if kind in ("nan_sensors", "freeze_imu"):
        nargs(1, 1)
        return Fault(spec, t, kind, channel=lcm_util.SENSORS,
                     duration_s=_num(spec, "duration", args[0], strict_lo=True))
    nargs(2, 3 if kind in ("drop", "delay") else 2)
    if args[0] not in LINK_CHANNELS:
        raise FaultError(f"fault {spec!r}: channel {args[0]!r}; one of {', '.join(LINK_CHANNELS)}")
    dur = _num(spec, "duration", args[2], strict_lo=True) if len(args) > 2 else None
    if kind == "drop":
        return Fault(spec, t, kind, channel=args[0], percent=_num(spec, "percent", args[1], 0, 100, True),
                     duration_s=dur)
    if kind == "delay":
        return Fault(spec, t, kind, channel=args[0], delay_ms=_num(spec, "delay", args[1], 0, 10_000, True),
                     duration_s=dur)
    n = _num(spec, "count", args[1], 1)
    if n != int(n):
        raise FaultError(f"fault {spec!r}: count {args[1]!r} must be a whole number")
    return Fault(spec, t, kind, channel=args[0], count=int(n))


def parse_all(specs, services: list[str]) -> list[Fault]:
    """Every --fault; a process fault on a service the scenario does not run is refused too."""
    faults = [parse(s) for s in specs]
    for f in faults:
        if f.is_process and f.service not in services:
            raise FaultError(f"fault {f.spec!r}: this scenario runs no {f.service} "
                             f"(its services: {', '.join(services)})")
    return faults


def link_env(faults: list[Fault], seed: int) -> dict[str, str]:
    """The environment that makes the services' LCM objects lossy (empty without link faults)."""
    rules = [f.link_rule(seed) for f in faults if not f.is_process]
    return {"ATLAS_LINK_FAULTS": json.dumps(rules)} if rules else {}


def describe(f: Fault) -> dict:
    return {k: v for k, v in asdict(f).items() if v not in (None, 0, 0.0) or k in ("t_s", "kind")}


def read_link_stats(folder) -> list[dict]:
    """What the services' lossy links did (services.common.lossy writes one file per process at exit;
    a process killed with SIGKILL writes none)."""
    from pathlib import Path

    out = []
    for p in sorted(Path(folder).glob("*.json")) if Path(folder).is_dir() else ():
        for item in json.loads(p.read_text()):
            out.append(dict(item, process=p.stem))
    return out


# the estimator's counters of inputs it refused or worked around (services/estimator/core.py)
ESTIMATOR_REJECTIONS = ("rejected_joint_count", "rejected_malformed", "rejected_stale", "sensor_gaps",
                        "missed_ticks", "resets", "imu_invalid", "imu_frozen", "joint_invalid",
                        "ft_invalid_left", "ft_invalid_right", "ft_stuck_left", "ft_stuck_right",
                        "output_nonfinite")


def receiver_counters(data, report: dict, counters_dir=None) -> dict:
    """Messages the receivers refused or worked around, by receiver: the sim's rejected commands (its
    summary), the controller's and the estimator's counters at exit ($ATLAS_COUNTERS_DIR/controller.json,
    estimator.json), the newest planner status counters in the log; zero counts left out."""
    from pathlib import Path

    out: dict = {}
    sim = report.get("sim_summary") or {}
    for k, v in sim.items():
        if (k.startswith("rejected_") or k in ("lockstep_timeouts", "hold_ticks", "damping_ticks")) and v:
            out[f"sim.{k}"] = v
    if counters_dir is not None and Path(counters_dir, "controller.json").exists():
        for k, v in json.loads(Path(counters_dir, "controller.json").read_text()).items():
            if v and k != "states_answered":
                out[f"controller.{k}"] = v
    est = Path(counters_dir, "estimator.json") if counters_dir is not None else None
    if est is not None and est.exists():
        for k, v in json.loads(est.read_text()).items():
            if v and k in ESTIMATOR_REJECTIONS:
                out[f"estimator.{k}"] = v
    if data.planner_status:
        st = data.planner_status[-1]
        for k, v in zip(st.counter_name, st.counter_value, strict=False):
            if v and k in ("states_rejected", "statuses_rejected", "plans_refused", "touchdowns_recovered",
                           "resumed_from_checkpoint"):
                out[f"planner.{k}"] = v
    if report.get("log_undecodable"):
        for k, v in report["log_undecodable"].items():
            out[f"log.undecodable.{k}"] = v
    return out
