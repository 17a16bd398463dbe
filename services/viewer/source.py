"""Where frames come from: a running stack's LCM channels (LiveSource) or a log (LogSource).

Both keep messages encoded and decode only what a frame needs, so the 1 kHz channels cost the
viewer a callback each, not a decode.
"""

from __future__ import annotations

import bisect
import logging
import threading
from pathlib import Path

from services.common import lcm_util
from services.tools.lcmlog import LogError, read_events
from services.viewer.scene import FrameBuilder, SceneError, msg_utime

log = logging.getLogger("viewer")

CHANNELS = (lcm_util.GROUND_TRUTH, lcm_util.STATE, lcm_util.CONTROLLER_STATUS, lcm_util.FOOTSTEP_PLAN,
            lcm_util.WALKING_PLAN)  # fmt: skip


def _types():
    from atlas_lcm import controller_status_t, footstep_plan_t, ground_truth_t, robot_state_t, walking_plan_t

    return {
        lcm_util.GROUND_TRUTH: ground_truth_t,
        lcm_util.STATE: robot_state_t,
        lcm_util.CONTROLLER_STATUS: controller_status_t,
        lcm_util.FOOTSTEP_PLAN: footstep_plan_t,
        lcm_util.WALKING_PLAN: walking_plan_t,
    }


def _fingerprints() -> dict[str, bytes]:
    return {ch: t._get_packed_fingerprint() for ch, t in _types().items()}


class _Decoder:
    """Decodes the messages a frame uses; None for a message that does not decode."""

    def __init__(self):
        self.types = _types()
        self.fingerprints = _fingerprints()
        self.bad = 0
        self._last: dict[str, tuple] = {}

    def decode(self, channel: str, data: bytes | None):
        if data is None:
            return None
        try:
            return self.types[channel].decode(data)
        except (ValueError, KeyError, IndexError, UnicodeDecodeError):
            self.bad += 1
            return None

    def decode_same(self, channel: str, data: bytes | None):
        """decode(), reusing the last result while the same message object is passed again."""
        last = self._last.get(channel)
        if last is not None and last[0] is data:
            return last[1]
        msg = self.decode(channel, data)
        self._last[channel] = (data, msg)
        return msg


class LogSource:
    """A recorded run, indexed once: frame_at(t) for any sim time t in [t0, t1]."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.builder = FrameBuilder()
        self.dec = _Decoder()
        fps = self.dec.fingerprints
        self.gt: list[tuple[int, bytes]] = []  # (utime, data), utime increasing
        self.by_utime: dict[str, tuple[list[int], list[bytes]]] = {
            lcm_util.STATE: ([], []), lcm_util.CONTROLLER_STATUS: ([], [])}  # fmt: skip
        # plans: (index of the latest ground truth before them in the file, data)
        self.by_order: dict[str, tuple[list[int], list[bytes]]] = {
            lcm_util.FOOTSTEP_PLAN: ([], []), lcm_util.WALKING_PLAN: ([], [])}  # fmt: skip
        n_events, wrong_type = 0, 0
        try:
            for ev in read_events(self.path, strict=False):
                n_events += 1
                ch, data = ev.channel, ev.data
                if ch not in fps:
                    continue
                if len(data) < 16 or data[:8] != fps[ch]:
                    wrong_type += 1
                    continue
                if ch == lcm_util.GROUND_TRUTH:
                    u = msg_utime(data)
                    if self.gt and u <= self.gt[-1][0]:
                        continue  # tick 0 is republished while the sim waits for its first command
                    self.gt.append((u, data))
                elif ch in self.by_utime:
                    ts, ds = self.by_utime[ch]
                    u = msg_utime(data)
                    if ts and u < ts[-1]:
                        continue
                    ts.append(u)
                    ds.append(data)
                else:
                    gi, ds = self.by_order[ch]
                    gi.append(len(self.gt) - 1)
                    ds.append(data)
        except LogError as e:
            if n_events == 0:
                raise SceneError(f"{self.path}: not an LCM log ({e})") from None
            raise SceneError(str(e)) from None
        if not self.gt:
            raise SceneError(f"{self.path}: no {lcm_util.GROUND_TRUTH} messages in {n_events} events "
                             f"({wrong_type} of another type on the viewer's channels): nothing to draw")
        self.gt_t = [u for u, _ in self.gt]
        self.t0, self.t1 = self.gt_t[0] * 1e-6, self.gt_t[-1] * 1e-6
        self.wrong_type = wrong_type
        self._cache: dict[tuple[str, int], object] = {}

    def _cached(self, channel: str, i: int, data: bytes):
        key = (channel, i)
        if key not in self._cache:
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = self.dec.decode(channel, data)
        return self._cache[key]

    def _at_utime(self, channel: str, u: int):
        ts, ds = self.by_utime[channel]
        i = bisect.bisect_right(ts, u) - 1
        return None if i < 0 else self.dec.decode(channel, ds[i])

    def _at_order(self, channel: str, gi: int):
        idx, ds = self.by_order[channel]
        i = bisect.bisect_right(idx, gi) - 1
        return None if i < 0 else self._cached(channel, i, ds[i])

    def frame_at(self, t: float) -> dict:
        """The frame of the last ground truth at or before sim time t (clamped to the log)."""
        i = max(0, bisect.bisect_right(self.gt_t, int(round(t * 1e6))) - 1)
        u, data = self.gt[i]
        gt = self.dec.decode(lcm_util.GROUND_TRUTH, data)
        if gt is None:
            raise SceneError(f"{self.path}: ground truth at t={u * 1e-6:.3f} s does not decode")
        return self.builder.build(
            gt,
            est=self._at_utime(lcm_util.STATE, u),
            status=self._at_utime(lcm_util.CONTROLLER_STATUS, u),
            fp=self._at_order(lcm_util.FOOTSTEP_PLAN, i),
            plan=self._at_order(lcm_util.WALKING_PLAN, i),
        )


class LiveSource:
    """Subscribes to the stack's channels; every `period_s` of sim time (ground-truth clock) builds a
    frame from the newest messages and hands it to on_frame (from the LCM thread)."""

    def __init__(self, url: str | None, period_s: float, on_frame):
        import lcm

        self.url = lcm_util.resolve_url(url)
        self.lc = lcm.LCM(self.url)
        self.period_us = int(period_s * 1e6)
        self.on_frame = on_frame
        self.builder = FrameBuilder()
        self.dec = _Decoder()
        self.latest: dict[str, bytes] = {}
        self.last_frame_us: int | None = None
        self.last_tick: int | None = None
        self.frames = 0
        self.missed_ticks = 0  # ground-truth ticks that never reached the viewer (its socket overflowed)
        self.frame_errors = 0
        for ch in CHANNELS:
            self.lc.subscribe(ch, self._on_message)
        lcm_util.receive_only(self.lc, self.url, CHANNELS, log)
        self.stop = threading.Event()

    def _on_message(self, channel: str, data: bytes) -> None:
        self.latest[channel] = data
        if channel != lcm_util.GROUND_TRUTH or len(data) < 24:
            return
        u = msg_utime(data)
        tick = int.from_bytes(data[16:24], "big", signed=True)
        if self.last_tick is not None:
            if tick < self.last_tick:  # a new run started on the same URL
                self.last_frame_us = None
            elif tick > self.last_tick + 1:
                self.missed_ticks += tick - self.last_tick - 1
        self.last_tick = tick
        if self.last_frame_us is not None and u - self.last_frame_us < self.period_us:
            return
        self.last_frame_us = u
        gt = self.dec.decode(channel, data)
        if gt is None:
            self.frame_errors += 1
            return
        try:
            latest = self.latest.get
            frame = self.builder.build(
                gt,
                est=self.dec.decode(lcm_util.STATE, latest(lcm_util.STATE)),
                status=self.dec.decode(lcm_util.CONTROLLER_STATUS, latest(lcm_util.CONTROLLER_STATUS)),
                fp=self.dec.decode_same(lcm_util.FOOTSTEP_PLAN, self.latest.get(lcm_util.FOOTSTEP_PLAN)),
                plan=self.dec.decode_same(lcm_util.WALKING_PLAN, self.latest.get(lcm_util.WALKING_PLAN)),
            )
        except ValueError as e:
            self.frame_errors += 1
            if self.frame_errors <= 5:
                log.warning("frame at tick %d not drawn: %s", tick, e)
            return
        self.frames += 1
        self.on_frame(frame)

    def run(self) -> None:
        """The LCM thread's loop (until stop is set)."""
        while not self.stop.is_set():
            try:
                self.lc.handle_timeout(100)
            except OSError:
                continue

    def counters(self) -> dict:
        return {"frames_built": self.frames, "lcm_missed_ticks": self.missed_ticks,
                "frame_errors": self.frame_errors, "undecodable": self.dec.bad}  # fmt: skip
