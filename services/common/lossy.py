"""A lossy link for fault runs (docs/FAULTS.md): wraps a node's LCM object so that its *outgoing*
messages on named channels are dropped, delayed, corrupted, or (ATLAS_SENSORS) given NaN or a frozen
IMU, as $ATLAS_LINK_FAULTS (JSON, written by services.scenario.faults) says.

The fault window is in sim time, read from each message's own utime (every channel it applies to
starts with an int64 utime after the fingerprint), so a lockstep run faults the same ticks each
time; the random draws are seeded. The logger is a separate process on the wire: it records
the traffic after the fault (what the receivers got). Counts are written at exit to
$ATLAS_LINK_FAULTS_STATS/<service>-<pid>.json.
"""

from __future__ import annotations

import atexit
import heapq
import json
import logging
import os
import random
import struct
import sys
import threading
import time
from pathlib import Path

log = logging.getLogger("lossy")

ENV = "ATLAS_LINK_FAULTS"
ENV_STATS = "ATLAS_LINK_FAULTS_STATS"
NUM_JOINTS = 30  # sensors_t layout (lcmtypes/sensors_t.lcm): IMU block after 3 joint arrays
_SENSORS_DOUBLES_AT = 28  # fingerprint, utime, tick, num_joints
_IMU_AT = _SENSORS_DOUBLES_AT + 3 * NUM_JOINTS * 8
_IMU_LEN = 10 * 8  # quat 4, gyro 3, accelerometer 3
CORRUPT_RUN = 16  # bytes set to 0xFF per corrupted message: at least one whole double becomes NaN
_NAN8 = struct.pack(">d", float("nan"))


def _utime(data: bytes) -> int | None:
    return struct.unpack_from(">q", data, 8)[0] if len(data) >= 16 else None


class Rule:
    """One link fault: kind drop | delay | corrupt | nan | freeze_imu on `channel` for utimes in
    [start_us, end_us)."""

    def __init__(self, d: dict, index: int):
        self.kind, self.channel = d["kind"], d["channel"]
        self.start_us, self.end_us = int(d["start_us"]), int(d.get("end_us") or 2**62)
        self.percent = float(d.get("percent", 0.0))
        self.delay_s = float(d.get("delay_ms", 0.0)) * 1e-3
        self.count = int(d.get("count", 0))
        self.rng = random.Random(int(d.get("seed", 1)) * 1000 + index)
        self.spec = d.get("spec", "")
        self.seen = self.applied = 0
        self.frozen_imu: bytes | None = None

    def active(self, utime: int | None) -> bool:
        if utime is None or not self.start_us <= utime < self.end_us:
            return False
        return self.kind != "corrupt" or self.applied < self.count

    def stats(self) -> dict:
        return {"spec": self.spec, "kind": self.kind, "channel": self.channel, "seen": self.seen,
                "applied": self.applied}


class LossyLCM:
    """Forwards everything to the wrapped lcm.LCM; publish() applies the rules of its channel.
    A message may be dropped (None), rewritten, or handed to a delay line (its own LCM object and
    thread, so the node's LCM object stays on the node's thread)."""

    def __init__(self, lc, url: str, rules: list[Rule]):
        self._lc, self._url = lc, url
        self._rules: dict[str, list[Rule]] = {}
        for r in rules:
            self._rules.setdefault(r.channel, []).append(r)
        self._delay_q: list = []
        self._delay_cv = threading.Condition()
        self._delay_thread: threading.Thread | None = None
        self._seq = 0

    def __getattr__(self, name):
        return getattr(self._lc, name)

    def publish(self, channel: str, data: bytes) -> None:
        rules = self._rules.get(channel)
        if rules:
            utime = _utime(data)
            delay = 0.0
            for r in rules:
                if not r.active(utime):
                    continue
                r.seen += 1
                if r.kind == "drop":
                    if r.rng.random() * 100.0 < r.percent:
                        r.applied += 1
                        return
                elif r.kind == "delay":
                    r.applied += 1
                    delay = max(delay, r.delay_s)
                elif r.kind == "corrupt":
                    r.applied += 1
                    b = bytearray(data)
                    at = r.rng.randrange(0, max(1, len(b) - CORRUPT_RUN))
                    b[at : at + CORRUPT_RUN] = b"\xff" * min(CORRUPT_RUN, len(b) - at)
                    data = bytes(b)
                elif r.kind == "nan":
                    r.applied += 1
                    n = (len(data) - _SENSORS_DOUBLES_AT) // 8
                    data = data[:_SENSORS_DOUBLES_AT] + _NAN8 * n + data[_SENSORS_DOUBLES_AT + 8 * n:]
                elif r.kind == "freeze_imu":
                    r.applied += 1
                    if r.frozen_imu is None:
                        r.frozen_imu = data[_IMU_AT : _IMU_AT + _IMU_LEN]
                    data = data[:_IMU_AT] + r.frozen_imu + data[_IMU_AT + _IMU_LEN:]
            if delay > 0.0:
                self._delay(channel, data, delay)
                return
        self._lc.publish(channel, data)

    def _delay(self, channel: str, data: bytes, delay_s: float) -> None:
        with self._delay_cv:
            if self._delay_thread is None:
                self._delay_thread = threading.Thread(target=self._delay_line, name="lossy-delay",
                                                      daemon=True)
                self._delay_thread.start()
            self._seq += 1
            heapq.heappush(self._delay_q, (time.monotonic() + delay_s, self._seq, channel, data))
            self._delay_cv.notify()

    def _delay_line(self) -> None:
        import lcm

        out = lcm.LCM(self._url)  # publish only: no receive socket
        while True:
            with self._delay_cv:
                while not self._delay_q or self._delay_q[0][0] > time.monotonic():
                    timeout = None if not self._delay_q else self._delay_q[0][0] - time.monotonic()
                    self._delay_cv.wait(timeout)
                _, _, channel, data = heapq.heappop(self._delay_q)
            out.publish(channel, data)


def _service_name() -> str:
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    name = spec.name if spec is not None else Path(sys.argv[0]).stem
    return name.removesuffix(".__main__").rsplit(".", 1)[-1]


def wrap_from_env(lc, url: str):
    """`lc` wrapped with the rules of $ATLAS_LINK_FAULTS that name a channel this node publishes
    (all of them: a rule on a channel the node never publishes does nothing)."""
    raw = os.environ.get(ENV)
    if not raw:
        return lc
    rules = [Rule(d, i) for i, d in enumerate(json.loads(raw))]
    if not rules:
        return lc
    wrapped = LossyLCM(lc, url, rules)
    stats_dir = os.environ.get(ENV_STATS)
    name = _service_name()

    def write_stats():
        used = [r.stats() for r in rules if r.seen]
        if used:
            log.warning("link faults applied: %s", used)
        if stats_dir and used:
            Path(stats_dir, f"{name}-{os.getpid()}.json").write_text(json.dumps(used))

    atexit.register(write_stats)
    return wrapped
