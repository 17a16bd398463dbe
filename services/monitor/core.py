"""Pure core of the timing monitor: turns a stream of (channel, encoded bytes, wall arrival time)
into the numbers of docs/CONTRACTS.md "Timing budgets" -- no LCM here, so the same code runs live
(node.py) and offline on a log (the logger's receive timestamps are the wall times).

Measured, per channel: message count, rate per second of sim time (from the message's utime) and
of wall time, jitter (std of the inter-arrival wall time), the longest gap. End to end: the wall
time from ATLAS_SENSORS tick k arriving to the first ATLAS_COMMAND with sensor_tick == k
arriving. Compute time against budget: controller tick (CONTROLLER_STATUS.tick_us, 0.5 ms),
replan (WALKING_PLAN.solve_ms, 50 ms), estimator (ESTIMATOR_STATUS.compute_us). Every sample over
budget is a deadline miss and is counted; nothing is dropped or clipped.

Cheap decoding: every type here starts with its 8-byte fingerprint and then `int64_t utime`, so
the utime is read with one struct call; the few other fields needed are read by FieldPeeker,
which walks only the primitive fields in front of the wanted one. Full decodes are done only for
the rare service_status_t messages (for their counters).
"""

from __future__ import annotations

import math
import struct
from array import array
from dataclasses import dataclass

import numpy as np

from services.common import lcm_util

_I64 = struct.Struct(">q")
_PRIM = {
    "int8_t": struct.Struct(">b"),
    "boolean": struct.Struct(">b"),
    "byte": struct.Struct(">B"),
    "int16_t": struct.Struct(">h"),
    "int32_t": struct.Struct(">i"),
    "int64_t": struct.Struct(">q"),
    "float": struct.Struct(">f"),
    "double": struct.Struct(">d"),
}


class PeekError(ValueError):
    """A message too short or of another type than the peeker expects."""


def peek_utime(data: bytes) -> int:
    """utime of any message of this project: the int64 right after the 8-byte fingerprint [us]."""
    if len(data) < 16:
        raise PeekError(f"message of {len(data)} bytes has no utime")
    return _I64.unpack_from(data, 8)[0]


class FieldPeeker:
    """Reads one scalar field of an lcm-gen Python type from encoded bytes without decoding the
    rest. Only primitive fields (fixed-size arrays and strings included) may precede it."""

    def __init__(self, lcm_type, field_name: str):
        self.type_name = lcm_type.__name__
        self.fingerprint = lcm_type._get_packed_fingerprint()
        names, types, dims = lcm_type.__slots__, lcm_type.__typenames__, lcm_type.__dimensions__
        if field_name not in names:
            raise ValueError(f"{self.type_name} has no field {field_name!r}")
        self.steps: list[tuple[str, int]] = []  # ("skip", nbytes) | ("string", count)
        fixed = 8
        for name, typ, dim in zip(names, types, dims, strict=True):
            if name == field_name:
                if typ not in _PRIM or dim is not None:
                    raise ValueError(f"{self.type_name}.{field_name}: only scalar primitives can be peeked")
                self.field = _PRIM[typ]
                break
            count = 1
            for d in dim or ():
                if not isinstance(d, int):
                    raise ValueError(f"{self.type_name}.{name}: variable-length field before {field_name}")
                count *= d
            if typ == "string":
                if fixed:
                    self.steps.append(("skip", fixed))
                    fixed = 0
                self.steps.append(("string", count))
            elif typ in _PRIM:
                fixed += _PRIM[typ].size * count
            else:
                raise ValueError(f"{self.type_name}.{name}: nested type before {field_name}")
        self.tail = fixed

    def __call__(self, data: bytes):
        if data[:8] != self.fingerprint:
            raise PeekError(f"fingerprint {data[:8].hex()} is not {self.type_name}'s")
        off = 0
        try:
            for kind, n in self.steps:
                if kind == "skip":
                    off += n
                else:
                    for _ in range(n):
                        off += 4 + _PRIM["int32_t"].unpack_from(data, off)[0]
            return self.field.unpack_from(data, off + self.tail)[0]
        except struct.error as e:
            raise PeekError(f"{self.type_name}: message of {len(data)} bytes too short: {e}") from e


def known_types() -> dict[bytes, type]:
    """Packed fingerprint -> lcm-gen class, for every type of the atlas_lcm package."""
    import atlas_lcm

    out = {}
    for name in dir(atlas_lcm):
        cls = getattr(atlas_lcm, name)
        if isinstance(cls, type) and hasattr(cls, "_get_packed_fingerprint"):
            out[cls._get_packed_fingerprint()] = cls
    return out


@dataclass(frozen=True)
class Budgets:
    """Compute budgets [ms]. Controller and replan: the paper (docs/CONTRACTS.md); estimator: a
    project choice (estimator + controller share the 1 ms tick); tick_period: the sim step, over
    which a sensor -> command latency means the command missed its tick in real-time mode."""

    controller_tick_ms: float = 0.5
    replan_ms: float = 50.0
    estimator_ms: float = 0.5
    tick_period_ms: float = 1.0


class Samples:
    """A growing series of compute or latency times [ms] with an optional budget."""

    def __init__(self, budget_ms: float | None = None):
        self.values = array("d")
        self.budget_ms = budget_ms
        self.misses = 0

    def add(self, ms: float) -> None:
        self.values.append(ms)
        if self.budget_ms is not None and not ms <= self.budget_ms:  # NaN counts as a miss
            self.misses += 1

    def stats(self, window: int | None = None) -> dict:
        """{count, p50, p99, max [ms], budget_ms, deadline_misses}; p50/p99/max None when empty.
        count and misses are always over everything; p50/p99/max over the last `window` samples
        when given (keeps a periodic report O(window) in a long run)."""
        a = np.array(self.values, dtype=float)
        d: dict = {"count": int(a.size)}
        if window is not None:
            a = a[-window:]
        if a.size:
            p50, p99 = np.percentile(a, (50.0, 99.0))
            d.update(p50=float(p50), p99=float(p99), max=float(a.max()))
        else:
            d.update(p50=None, p99=None, max=None)
        if self.budget_ms is not None:
            d.update(budget_ms=self.budget_ms, deadline_misses=int(self.misses))
        return d


@dataclass
class ChannelStats:
    type_name: str = "unknown"
    count: int = 0
    wall_first: float = math.nan
    wall_last: float = math.nan
    utime_first: int | None = None
    utime_last: int | None = None
    # wall arrival of the last message still at the first utime (a sender that repeats its first
    # message while the others start, as the sim does with tick 0) / of the last message [s]
    wall_at_utime_first: float = math.nan
    wall_at_utime_last: float = math.nan
    n_utime: int = 0
    utime_backwards: int = 0  # messages whose utime went back in time (a reset or a stale sender)
    decode_errors: int = 0
    # Welford running mean / sum of squares of the inter-arrival wall time [s]
    dt_n: int = 0
    dt_mean: float = 0.0
    dt_m2: float = 0.0
    dt_max: float = 0.0

    def arrive(self, wall_s: float) -> None:
        if self.count:
            dt = wall_s - self.wall_last
            self.dt_n += 1
            delta = dt - self.dt_mean
            self.dt_mean += delta / self.dt_n
            self.dt_m2 += delta * (dt - self.dt_mean)
            self.dt_max = max(self.dt_max, dt)
        else:
            self.wall_first = wall_s
        self.wall_last = wall_s
        self.count += 1

    def stamp(self, utime: int, wall_s: float) -> None:
        if self.utime_first is None or (utime == self.utime_first and self.utime_last == utime):
            self.utime_first = utime
            self.wall_at_utime_first = wall_s
        elif utime < self.utime_last:
            self.utime_backwards += 1
        self.utime_last = utime
        self.wall_at_utime_last = wall_s
        self.n_utime += 1

    @property
    def sim_span_s(self) -> float:
        if self.utime_first is None:
            return 0.0
        return (self.utime_last - self.utime_first) * 1e-6

    def summary(self) -> dict:
        span = self.sim_span_s
        wall = self.wall_last - self.wall_first if self.count > 1 else 0.0
        return {
            "type": self.type_name,
            "count": self.count,
            "rate_hz": (self.n_utime - 1) / span if span > 0 else None,  # per second of sim time
            "rate_wall_hz": (self.count - 1) / wall if wall > 0 else None,
            "jitter_ms": math.sqrt(self.dt_m2 / self.dt_n) * 1e3 if self.dt_n else None,
            "max_gap_ms": self.dt_max * 1e3 if self.dt_n else None,
            "utime_backwards": self.utime_backwards,
            "decode_errors": self.decode_errors,
        }


@dataclass
class _Peekers:
    sensors_tick: FieldPeeker
    command_tick: FieldPeeker
    controller_tick_us: FieldPeeker
    replan_solve_ms: FieldPeeker


# LCM's own udpm self-test and the runner's one record of its command lines: not project traffic
IGNORED_CHANNELS = frozenset({"LCM_SELF_TEST", lcm_util.RUN_CONFIG})


class Monitor:
    """Feed it every message with `handle(channel, data, wall_s)`; read `summary()` or `report_msg()`."""

    def __init__(self, budgets: Budgets = Budgets(), max_pending_ticks: int = 10_000,
                 status_budgets_ms: dict[str, float] | None = None):  # fmt: skip
        from atlas_lcm import (
            controller_status_t,
            joint_command_t,
            sensors_t,
            service_status_t,
            walking_plan_t,
        )

        self.budgets = budgets
        self.types = known_types()
        self._status_t = service_status_t
        self._status_fp = service_status_t._get_packed_fingerprint()
        self.peek = _Peekers(
            FieldPeeker(sensors_t, "tick"),
            FieldPeeker(joint_command_t, "sensor_tick"),
            FieldPeeker(controller_status_t, "tick_us"),
            FieldPeeker(walking_plan_t, "solve_ms"),
        )
        self.channels: dict[str, ChannelStats] = {}
        self.pending: dict[int, float] = {}  # sensor tick -> wall arrival [s], insertion-ordered
        self.max_pending = max_pending_ticks
        self.latency = Samples(budgets.tick_period_ms)  # "misses" = commands later than one sim tick
        self.controller = Samples(budgets.controller_tick_ms)
        self.replan = Samples(budgets.replan_ms)
        budgets_by_channel = {lcm_util.ESTIMATOR_STATUS: budgets.estimator_ms, **(status_budgets_ms or {})}
        self._status_budgets = budgets_by_channel
        self.status_compute: dict[str, Samples] = {}
        self.status_counters: dict[str, dict[str, int]] = {}
        self.status_last: dict[str, dict] = {}
        self.sensor_ticks_unanswered = 0
        self.sensor_ticks_republished = 0
        self.commands_unmatched = 0  # answer a tick never seen, or seen and already answered
        self.wall_first = math.nan
        self.wall_last = math.nan
        np.percentile(np.zeros(3), (50.0, 99.0))  # numpy's first call is ~10 ms: not mid-stream

    # -- ingestion ------------------------------------------------------------------------------
    def handle(self, channel: str, data: bytes, wall_s: float) -> None:
        if channel in IGNORED_CHANNELS:
            return
        if self.wall_first != self.wall_first:  # NaN: first message
            self.wall_first = wall_s
        self.wall_last = wall_s
        st = self.channels.get(channel)
        if st is None:
            cls = self.types.get(bytes(data[:8]))
            st = self.channels[channel] = ChannelStats(type_name=cls.__name__ if cls else "unknown")
        st.arrive(wall_s)
        if st.type_name == "unknown":
            return  # listed with its count and jitter; its bytes mean nothing to us
        try:
            if data[:8] not in self.types:
                raise PeekError(f"fingerprint {bytes(data[:8]).hex()} changed on {channel}")
            st.stamp(peek_utime(data), wall_s)
            if channel == lcm_util.SENSORS:
                self._on_sensors(self.peek.sensors_tick(data), wall_s)
            elif channel == lcm_util.COMMAND:
                self._on_command(self.peek.command_tick(data), wall_s)
            elif channel == lcm_util.CONTROLLER_STATUS:
                self.controller.add(self.peek.controller_tick_us(data) * 1e-3)
            elif channel == lcm_util.WALKING_PLAN:
                self.replan.add(self.peek.replan_solve_ms(data))
            elif data[:8] == self._status_fp and channel != lcm_util.SIM_TERRAIN:  # a description, no status
                self._on_status(channel, data)
        except (PeekError, ValueError, struct.error):
            st.decode_errors += 1

    def _on_sensors(self, tick: int, wall_s: float) -> None:
        # a republished tick (the sim repeats tick 0 until its first answer) restarts the clock:
        # the latency is from the publication the command answered, not from the startup wait
        if tick in self.pending:
            self.sensor_ticks_republished += 1
        self.pending[tick] = wall_s
        if len(self.pending) > self.max_pending:
            self.pending.pop(next(iter(self.pending)))
            self.sensor_ticks_unanswered += 1

    def _on_command(self, tick: int, wall_s: float) -> None:
        t_sensor = self.pending.pop(tick, None)
        if t_sensor is None:
            self.commands_unmatched += 1
            return
        self.latency.add((wall_s - t_sensor) * 1e3)
        # older ticks still pending will never be answered (the sim has moved on: real-time mode)
        stale = [k for k in self.pending if k < tick]
        for k in stale:
            del self.pending[k]
        self.sensor_ticks_unanswered += len(stale)

    def _on_status(self, channel: str, data: bytes) -> None:
        m = self._status_t.decode(data)
        s = self.status_compute.get(channel)
        if s is None:
            s = self.status_compute[channel] = Samples(self._status_budgets.get(channel))
        s.add(m.compute_us * 1e-3)
        counters = zip(m.counter_name, (int(v) for v in m.counter_value), strict=False)
        self.status_counters[channel] = dict(counters)
        self.status_last[channel] = {"service": m.service, "status": m.status, "message": m.message}

    # -- results --------------------------------------------------------------------------------
    def clock_channel(self) -> ChannelStats | None:
        """ATLAS_SENSORS if present, else the utime-bearing channel with the most messages."""
        if lcm_util.SENSORS in self.channels and self.channels[lcm_util.SENSORS].n_utime:
            return self.channels[lcm_util.SENSORS]
        timed = [c for c in self.channels.values() if c.n_utime > 1]
        return max(timed, key=lambda c: c.n_utime) if timed else None

    def sim_time_s(self) -> float | None:
        c = self.clock_channel()
        return c.utime_last * 1e-6 if c is not None else None

    def real_time_factor(self) -> float | None:
        """Sim seconds advanced per wall second on the clock channel (1.0 = real time), from the last
        message at its first utime (the clock starts running there) to its last message."""
        c = self.clock_channel()
        if c is None or c.n_utime < 2 or not c.wall_at_utime_last > c.wall_at_utime_first:
            return None
        return c.sim_span_s / (c.wall_at_utime_last - c.wall_at_utime_first)

    def summary(self, window: int | None = None) -> dict:
        """Everything measured so far (JSON-able). With `window`, percentiles and max are over
        the last `window` samples of each series (counts and misses still over everything)."""
        est = self.status_compute.get(lcm_util.ESTIMATOR_STATUS, Samples(self.budgets.estimator_ms))
        lat = self.latency.stats(window)
        lat["over_tick_period"] = lat.pop("deadline_misses")
        lat["tick_period_ms"] = lat.pop("budget_ms")
        wall = self.wall_last - self.wall_first if self.wall_first == self.wall_first else 0.0
        return {
            "wall_time_s": wall,
            "sim_time_s": self.sim_time_s(),
            "real_time_factor": self.real_time_factor(),
            "channels": {ch: s.summary() for ch, s in sorted(self.channels.items())},
            "unknown_channels": sorted(ch for ch, s in self.channels.items() if s.type_name == "unknown"),
            "latency_ms": lat,
            "sensor_ticks_unanswered": self.sensor_ticks_unanswered,
            "sensor_ticks_republished": self.sensor_ticks_republished,
            "commands_unmatched": self.commands_unmatched,
            "controller_tick_ms": self.controller.stats(window),
            "replan_ms": self.replan.stats(window),
            "estimator_ms": est.stats(window),
            "service_compute_ms": {ch: s.stats(window) for ch, s in sorted(self.status_compute.items())},
            "percentile_window": window,
            "service_counters": dict(sorted(self.status_counters.items())),
            "service_status": dict(sorted(self.status_last.items())),
            "deadline_misses": {
                "controller": self.controller.misses,
                "replan": self.replan.misses,
                "estimator": est.misses,
            },
        }

    def report_msg(self, wall_time_s: float | None = None, summary: dict | None = None):
        """timing_report_t of `summary` (default: all numbers so far); NaN where there is no sample."""
        from atlas_lcm import timing_report_t

        nan = math.nan

        def num(x):
            return nan if x is None else float(x)

        s = self.summary() if summary is None else summary
        m = timing_report_t()
        c = self.clock_channel()
        m.utime = int(c.utime_last) if c is not None else 0
        m.wall_time_s = float(s["wall_time_s"] if wall_time_s is None else wall_time_s)
        chans = s["channels"]
        m.num_channels = len(chans)
        m.channel = list(chans)
        m.rate_hz = [num(v["rate_hz"]) for v in chans.values()]  # per sim second: NaN without utime
        m.jitter_ms = [num(v["jitter_ms"]) for v in chans.values()]
        m.count = [int(v["count"]) for v in chans.values()]
        lat, ctl, rep = s["latency_ms"], s["controller_tick_ms"], s["replan_ms"]
        m.latency_ms_p50, m.latency_ms_p99 = num(lat["p50"]), num(lat["p99"])
        m.latency_ms_max = num(lat["max"])
        m.controller_tick_ms_p50, m.controller_tick_ms_p99 = num(ctl["p50"]), num(ctl["p99"])
        m.controller_tick_ms_max = num(ctl["max"])
        m.controller_deadline_misses = int(ctl["deadline_misses"])
        m.replan_ms_p50, m.replan_ms_p99, m.replan_ms_max = num(rep["p50"]), num(rep["p99"]), num(rep["max"])
        m.replan_deadline_misses = int(rep["deadline_misses"])
        return m


def realtime_lines(summary: dict) -> list[str]:
    """Human-readable lines for `make run-sim REALTIME=1` (and any run): RTF and deadline misses."""

    def f(x, fmt="{:.3f}"):
        return "n/a" if x is None else fmt.format(x)

    s = summary
    lat, ctl, rep, est = s["latency_ms"], s["controller_tick_ms"], s["replan_ms"], s["estimator_ms"]
    lines = [
        f"real-time factor {f(s['real_time_factor'], '{:.2f}')} (sim {f(s['sim_time_s'], '{:.2f}')} s "
        f"in wall {s['wall_time_s']:.2f} s)",
        f"sensor->command latency ms p50 {f(lat['p50'])} p99 {f(lat['p99'])} max {f(lat['max'])}; "
        f"{lat['over_tick_period']} of {lat['count']} later than one tick ({lat['tick_period_ms']} ms); "
        f"{s['sensor_ticks_unanswered']} sensor ticks never answered",
    ]
    for name, d in (("controller tick", ctl), ("replan", rep), ("estimator", est)):
        if d["count"]:
            lines.append(
                f"{name} ms p50 {f(d['p50'])} p99 {f(d['p99'])} max {f(d['max'])}: "
                f"{d['deadline_misses']} of {d['count']} over the {d['budget_ms']} ms budget"
            )
        else:
            lines.append(f"{name}: no samples")
    sim_counters = s["service_counters"].get(lcm_util.SIM_STATUS)
    if sim_counters:
        lines.append("sim counters: " + ", ".join(f"{k}={v}" for k, v in sim_counters.items()))
    if s["unknown_channels"]:
        lines.append("unknown channels (listed, not decoded): " + ", ".join(s["unknown_channels"]))
    return lines

