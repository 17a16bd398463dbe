"""The simulator's LCM shell: publishes ATLAS_SENSORS + ATLAS_GROUND_TRUTH every tick, applies
ATLAS_COMMAND, publishes SIM_STATUS at 10 Hz of sim time and once more at exit.

Pacing (one interface, `Pacer.command_for(tick)`):
  * LockstepPacer (default, deterministic): after publishing tick k, wait for a command with
    sensor_tick == k for at most --lockstep-timeout s of wall time (counted in lockstep_timeouts;
    the tick then runs without a fresh command, i.e. the safety fallback).
  * RealtimePacer (--realtime): the step of tick k starts at wall time t0 + (k + 1) dt and applies
    the command answering tick k - d (d = --realtime-delay-ticks, default 1): the sensors of tick k
    go out when the step of k - 1 ends, and the command answering them is applied one tick later,
    as on a robot whose controller answers within its 1 ms cycle. The sim's own step and the
    estimator + controller chain then run in parallel on two cores instead of one after the other
    (d = 0 leaves the chain what is left of the tick after the step). A step whose command of tick
    k - d has not arrived holds the newest older one and is a realtime_deadline_miss. Commands
    older than the hold window are stale. The state-to-command latency (sensors of tick k
    published -> the sim holds the command for tick k) is measured on the sim's clock and reported
    as cmd_latency_{p50,p99,max}_us in SIM_STATUS.

Startup (both modes): the other processes start slower than the sim, so before tick 0 is stepped
the sim republishes tick 0 every 0.1 s until the first valid command for tick 0 arrives, for at
most --startup-timeout s (default 60 s); then it starts regardless (logged, counted in
startup_timeouts). Extra answers to the republished tick 0 are dropped as "duplicate".

Rejected commands (never applied, logged with context, counted as rejected_<reason>):
  malformed (does not decode), wrong_size (num_joints != 30), nonfinite (NaN/inf in any array),
  stale (sensor_tick older than the current tick; in realtime: older than the hold window or than
  the newest accepted command), future (sensor_tick > current tick), duplicate (a second answer to
  a tick already answered).
"""

from __future__ import annotations

import json
import logging
import select
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.common import lcm_util
from services.common.lcm_util import RejectCounter
from services.common.status import SERVICE_DEGRADED, SERVICE_OK
from sim.core import AtlasSim, GroundTruth, JointCommand
from sim.messages import CommandRejected, decode_command, encode_ground_truth, encode_sensors

log = logging.getLogger("sim")

REJECT_REASONS = ("malformed", "wrong_size", "nonfinite", "stale", "future", "duplicate")


@dataclass(frozen=True)
class NodeOptions:
    duration_s: float | None = None  # sim seconds to run (None: until SIGINT/SIGTERM)
    realtime: bool = False
    realtime_delay_ticks: int = 1  # real time: the step of tick k applies the command answering k - this
    lockstep_timeout_s: float = 2.0  # wall-clock wait for the command of each tick [s]
    startup_timeout_s: float = 60.0  # wall-clock wait for the first command [s]
    startup_republish_s: float = 0.1  # tick-0 republish period while waiting [s]
    status_period_ticks: int = 100  # SIM_STATUS every 100 ticks = 10 Hz of sim time
    stop_on_fall: bool = False
    stop_after_fall_s: float = 0.5
    progress: bool = False
    render_every: int = 0  # ticks between PNG frames (0: off)
    render_dir: str = "runs/frames"
    summary_out: str | None = None  # write the final SIM_STATUS counters here as JSON (and sim time)
    sensors_channel: str = lcm_util.SENSORS
    ground_truth_channel: str = lcm_util.GROUND_TRUTH
    command_channel: str = lcm_util.COMMAND
    status_channel: str = lcm_util.SIM_STATUS
    terrain_channel: str = lcm_util.SIM_TERRAIN
    terrain_spec: dict | None = None  # {"name": ..., "opts": {...}}: make_terrain's arguments
    terrain_period_ticks: int = 1000  # SIM_TERRAIN every second of sim time (and at the start)


class CommandInbox:
    """Decodes and screens incoming commands against the tick the sim is waiting on.

    Lockstep keeps the newest accepted command in `pending`. Real time keeps every accepted command
    of the hold window in arrival order (`queue`), so that the step of tick k can take the one
    answering k - d even when the answer to k arrived already."""

    def __init__(self, realtime: bool, hold_ticks: int):
        self.realtime = realtime
        self.hold_ticks = hold_ticks
        self.rejects = RejectCounter("sim")
        self.tick = 0  # the tick whose sensors were published last
        self.answered_tick = -1  # newest sensor_tick accepted so far
        self.pending: JointCommand | None = None  # newest accepted, not yet applied (lockstep)
        self.queue: list[JointCommand] = []  # accepted, not yet applied, ascending sensor_tick (real time)
        self.latency = LatencyHistogram()
        self._published = [0.0] * _PUBLISH_RING  # wall time [s] the sensors of tick k went out, at k % ring

    def published(self, tick: int, wall_s: float) -> None:
        self._published[tick % _PUBLISH_RING] = wall_s

    def on_message(self, channel: str, data: bytes) -> None:
        try:
            cmd = decode_command(data)
        except CommandRejected as e:
            self.rejects.reject(e.reason, str(e))
            return
        st, k = cmd.sensor_tick, self.tick
        if st > k:
            self.rejects.reject(
                "future", f"command from {cmd.source!r} answers tick {st}, sim is at tick {k}"
            )
        elif st == self.answered_tick:
            self.rejects.reject("duplicate", f"second command from {cmd.source!r} for tick {st} (sim at {k})")
        elif st < self.answered_tick or (st < k and not self.realtime) or (st < k - self.hold_ticks):
            self.rejects.reject("stale", f"command from {cmd.source!r} answers tick {st}, sim is at tick {k}")
        else:
            self.answered_tick = st
            if k - st < _PUBLISH_RING:
                self.latency.add(time.monotonic() - self._published[st % _PUBLISH_RING])
            if self.realtime:
                self.queue.append(cmd)
            else:
                self.pending = cmd

    def take(self) -> JointCommand | None:
        cmd, self.pending = self.pending, None
        return cmd

    def take_for(self, tick: int) -> JointCommand | None:
        """Real time: the newest queued command answering a tick <= `tick` (removed with the older
        ones); answers to later ticks stay queued."""
        q, n = self.queue, 0
        while n < len(q) and q[n].sensor_tick <= tick:
            n += 1
        if n == 0:
            return None
        cmd = q[n - 1]
        del q[:n]
        return cmd


_PUBLISH_RING = 256  # ticks of sensor publish times kept for the latency measurement


class LatencyHistogram:
    """Counts of state-to-command latencies in 10 us bins up to 50 ms (the last bin: beyond), so
    percentiles over a whole run cost no allocation per command."""

    BIN_S = 1e-5

    def __init__(self, n_bins: int = 5000):
        self.counts = np.zeros(n_bins + 1, dtype=np.int64)
        self.n = 0
        self.max_s = 0.0

    def add(self, dt_s: float) -> None:
        i = int(dt_s / self.BIN_S)
        self.counts[min(max(i, 0), len(self.counts) - 1)] += 1
        self.n += 1
        if dt_s > self.max_s:
            self.max_s = dt_s

    def percentile_us(self, p: float) -> int:
        """Upper edge of the bin holding the p-th percentile [us] (0 without samples)."""
        if self.n == 0:
            return 0
        i = int(np.searchsorted(np.cumsum(self.counts), p / 100.0 * self.n))
        return int(round((i + 1) * self.BIN_S * 1e6))


class _Pacer:
    """Decides, after tick k's sensors went out, which command (or None) the step of tick k uses."""

    def __init__(self, node: SimNode):
        self.node = node

    def command_for(self, tick: int) -> JointCommand | None:
        raise NotImplementedError


class LockstepPacer(_Pacer):
    def command_for(self, tick: int) -> JointCommand | None:
        node, inbox = self.node, self.node.inbox
        deadline = time.monotonic() + node.options.lockstep_timeout_s
        while not (inbox.pending is not None and inbox.pending.sensor_tick == tick):
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or node.stopping:
                if node.drain() and inbox.pending is not None and inbox.pending.sensor_tick == tick:
                    break  # it had already arrived: not late
                node.counters["lockstep_timeouts"] += 1
                node.note(f"no command for tick {tick} within {node.options.lockstep_timeout_s} s")
                return inbox.take()  # None: nothing accepted for this tick
            node.pump(remaining)
        return inbox.take()


class RealtimePacer(_Pacer):
    def __init__(self, node: SimNode, delay_ticks: int = 1):
        super().__init__(node)
        self.t0 = None
        self.delay_ticks = delay_ticks

    def command_for(self, tick: int) -> JointCommand | None:
        node, inbox = self.node, self.node.inbox
        if self.t0 is None:
            self.t0 = time.monotonic() - tick * node.sim.config.dt_s
        deadline = self.t0 + (tick + 1) * node.sim.config.dt_s
        want = tick - self.delay_ticks
        while not node.stopping:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                break
            node.pump(remaining)
        node.drain()
        cmd = inbox.take_for(want)
        if tick >= self.delay_ticks and (cmd is None or cmd.sensor_tick != want):
            node.counters["realtime_deadline_misses"] += 1
        return cmd

    @property
    def realtime_factor(self) -> float:
        if self.t0 is None:
            return 0.0
        return self.node.sim.t / max(1e-9, time.monotonic() - self.t0)


class SimNode:
    """Runs an AtlasSim over LCM. `lc` may be injected (tests use memq:// with the commander as a
    subscriber on the same object)."""

    def __init__(self, sim: AtlasSim, lc, options: NodeOptions | None = None):
        self.sim, self.lc = sim, lc
        self.options = options or NodeOptions()
        hold_ticks = int(round(sim.config.hold_s / sim.config.dt_s))
        self.inbox = CommandInbox(self.options.realtime, hold_ticks)
        self.pacer = (RealtimePacer(self, self.options.realtime_delay_ticks) if self.options.realtime
                      else LockstepPacer(self))
        self.counters = {
            "ticks": 0,
            "lockstep_timeouts": 0,
            "realtime_deadline_misses": 0,
            "startup_timeouts": 0,
        }
        self.stopping = False
        self.fell_tick: int | None = None
        self.message = ""
        self._last_status_rejects = 0
        self._compute_us = 0.0
        self.compute = LatencyHistogram()  # the sim's own work per tick: step, ground truth, publish
        self._fd = lc.fileno()
        self._sub = lc.subscribe(self.options.command_channel, self.inbox.on_message)

    # ------------------------------------------------------------------ plumbing
    def pump(self, timeout_s: float) -> None:
        """Handle LCM messages for up to timeout_s [s] of wall time (returns after one)."""
        ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout_s))
        if ready:
            self.lc.handle()

    def drain(self, max_messages: int = 1000) -> int:
        """Handle every message already waiting, without blocking; how many were handled."""
        n = 0
        while n < max_messages and select.select([self._fd], [], [], 0.0)[0]:
            self.lc.handle()
            n += 1
        return n

    def note(self, message: str) -> None:
        self.message = message
        log.debug(message)

    def all_counters(self) -> dict[str, int]:
        c = {"ticks": self.counters["ticks"], "commands_applied": self.sim.counters["commands_applied"]}
        for reason in REJECT_REASONS:
            c[f"rejected_{reason}"] = self.inbox.rejects.counts[reason]
        c.update(
            lockstep_timeouts=self.counters["lockstep_timeouts"],
            hold_ticks=self.sim.counters["hold_ticks"],
            damping_ticks=self.sim.counters["damping_ticks"],
            realtime_deadline_misses=self.counters["realtime_deadline_misses"],
            startup_timeouts=self.counters["startup_timeouts"],
            fell=int(self.fell_tick is not None),
        )
        if isinstance(self.pacer, RealtimePacer):
            c["realtime_factor_permille"] = int(round(1000 * self.pacer.realtime_factor))
        lat = self.inbox.latency
        c.update(cmd_latency_p50_us=lat.percentile_us(50), cmd_latency_p99_us=lat.percentile_us(99),
                 cmd_latency_max_us=int(round(lat.max_s * 1e6)), commands_timed=lat.n)
        cp = self.compute
        c.update(tick_compute_p50_us=cp.percentile_us(50), tick_compute_p99_us=cp.percentile_us(99),
                 tick_compute_max_us=int(round(cp.max_s * 1e6)))
        return c

    def publish_tick(self, gt: GroundTruth | None = None) -> None:
        """ATLAS_SENSORS then ATLAS_GROUND_TRUTH of the current tick."""
        gt = gt or self.sim.ground_truth()
        self.lc.publish(self.options.sensors_channel, encode_sensors(self.sim.sensors()))
        self.inbox.published(self.sim.tick, time.monotonic())
        self.lc.publish(self.options.ground_truth_channel, encode_ground_truth(gt))

    def publish_status(self) -> None:
        rejects = self.inbox.rejects.total
        fallback = self.sim.counters["hold_ticks"] + self.sim.counters["damping_ticks"]
        degraded = rejects > self._last_status_rejects or getattr(self, "_last_fallback", 0) != fallback
        self._last_status_rejects, self._last_fallback = rejects, fallback
        message = self.inbox.rejects.last_message if rejects and not self.message else self.message
        if isinstance(self.pacer, RealtimePacer):
            message = f"rtf {self.pacer.realtime_factor:.2f}; {message}"
        msg = lcm_util.status_msg(
            "sim", self.sim.utime, SERVICE_DEGRADED if degraded else SERVICE_OK, message, self._compute_us,
            self.all_counters(),
        )
        self.lc.publish(self.options.status_channel, msg.encode())

    def publish_terrain(self) -> None:
        """SIM_TERRAIN: the terrain this sim stands on, as make_terrain's arguments in JSON, for tools
        that plan on it while it runs (`make walk-to`); the message of a service_status_t."""
        spec = self.options.terrain_spec
        if spec is None:
            return
        text = json.dumps(spec, sort_keys=True)
        msg = lcm_util.status_msg("sim", self.sim.utime, SERVICE_OK, text, 0.0, {})
        self.lc.publish(self.options.terrain_channel, msg.encode())

    # ------------------------------------------------------------------ startup
    def wait_for_first_command(self) -> JointCommand | None:
        """Republish tick 0 until its first command arrives (at most --startup-timeout s)."""
        opts, inbox = self.options, self.inbox
        t_end = time.monotonic() + opts.startup_timeout_s
        next_publish = time.monotonic() + opts.startup_republish_s
        while inbox.pending is None and not inbox.queue and not self.stopping:
            now = time.monotonic()
            if now >= t_end:
                self.counters["startup_timeouts"] += 1
                log.warning(
                    "no command within --startup-timeout %.1f s; starting without one", opts.startup_timeout_s
                )
                return None
            if now >= next_publish:
                self.publish_tick()
                next_publish = now + opts.startup_republish_s
            self.pump(min(next_publish, t_end) - now)
        return inbox.take_for(0) if self.options.realtime else inbox.take()

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        opts, sim = self.options, self.sim
        n_ticks = None if opts.duration_s is None else int(round(opts.duration_s / sim.config.dt_s))
        render_dir = Path(opts.render_dir)
        if opts.render_every > 0:
            render_dir.mkdir(parents=True, exist_ok=True)
        self.inbox.tick = sim.tick
        self.publish_tick()
        self.publish_status()
        self.publish_terrain()
        first = True
        wall0 = time.monotonic()
        while not self.stopping and (n_ticks is None or sim.tick < n_ticks):
            cmd = self.wait_for_first_command() if first else self.pacer.command_for(sim.tick)
            first = False
            t_start = time.perf_counter()
            sim.set_command(cmd, validated=True)  # by decode_command
            sim.step()
            self.counters["ticks"] += 1
            self.inbox.tick = sim.tick
            gt = sim.ground_truth()
            if self.fell_tick is None and gt.fell:
                self.fell_tick = sim.tick
                self.note(f"fall detected at t = {sim.t:.3f} s")
                log.warning("fall detected at t = %.3f s", sim.t)
            self.publish_tick(gt)
            dt = time.perf_counter() - t_start
            self._compute_us = dt * 1e6
            self.compute.add(dt)
            if sim.tick % opts.status_period_ticks == 0:
                self.publish_status()
            if sim.tick % opts.terrain_period_ticks == 0:
                self.publish_terrain()
            if opts.render_every > 0 and sim.tick % opts.render_every == 0:
                self.save_frame(render_dir / f"frame_{sim.tick:07d}.png")
            if opts.progress and sim.tick % 1000 == 0:
                self.print_progress(time.monotonic() - wall0)
            if (
                opts.stop_on_fall
                and self.fell_tick is not None
                and sim.tick - self.fell_tick >= int(round(opts.stop_after_fall_s / sim.config.dt_s))
            ):
                log.warning("stopping %.1f s after the fall (--stop-on-fall)", opts.stop_after_fall_s)
                break
        self.publish_status()
        if opts.summary_out:
            # The final counters on disk too: the run's report must not depend on the LCM log alone.
            summary = dict(self.all_counters(), sim_time_s=sim.t, wall_time_s=time.monotonic() - wall0)
            if sim.model_error is not None:
                summary["model_error"] = sim.model_error
            Path(opts.summary_out).write_text(json.dumps(summary, indent=1) + "\n")
        if opts.progress:
            self.print_progress(time.monotonic() - wall0)
        return 0

    def save_frame(self, path: Path) -> None:
        import matplotlib.image

        matplotlib.image.imsave(str(path), self.sim.render())

    def print_progress(self, wall_s: float) -> None:
        gt = self.sim.ground_truth()
        c = self.all_counters()
        rejected = sum(v for k, v in c.items() if k.startswith("rejected_"))
        print(
            f"[sim] t={self.sim.t:7.3f} s wall={wall_s:7.1f} s pelvis=({gt.q[0]:+.2f},{gt.q[1]:+.2f},"
            f"{gt.q[2]:.3f}) m cmds={c['commands_applied']} rejected={rejected} "
            f"timeouts={c['lockstep_timeouts']} hold={c['hold_ticks']} damping={c['damping_ticks']}"
            f"{' FELL' if self.fell_tick is not None else ''}",
            file=sys.stderr,
            flush=True,
        )

    def install_signal_handlers(self) -> None:
        def stop(signum, frame):
            self.stopping = True

        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)

    def close(self) -> None:
        self.lc.unsubscribe(self._sub)
