"""LCM shell of the estimator: ATLAS_SENSORS in; ATLAS_STATE (robot_state_t, source "estimated")
and ESTIMATOR_STATUS (service_status_t) out: a state for every sensor sample (same tick and utime;
with --newest-only, the default, for the newest of several queued samples, all of which are
integrated), a status on the first sample, every --status-every samples (10 by default) and
whenever the status is not ok.

    python -m services.estimator --lcm-url URL [--initial-x M --initial-y M]

It never reads ATLAS_GROUND_TRUTH. compute_us in the status is the whole handler time of the
tick (decode, Estimator.step, encode) [us], wall clock; the message-free part alone is the
core's (see services/bench/estimator_bench.py for both).
"""

from __future__ import annotations

import argparse
import json
import os
import select
import struct
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from services.common import lcm_util
from services.common.overrides import merge, parse_sets
from services.common.state import NQ, NV, RobotState
from services.common.status import SERVICE_DEGRADED, SERVICE_OK
from services.estimator.core import Estimator, EstimatorConfig, SensorSample

# ---- 1 kHz codecs: the same bytes / values as the lcm-gen classes, without their per-field Python work.
# They follow lcmtypes/sensors_t, robot_state_t and service_status_t field for field
# (tests/estimator/test_estimator_node.py compares them with the generated encode / decode).
_FP: dict = {}


def _fingerprint(name: str) -> bytes:
    if name not in _FP:
        import atlas_lcm

        _FP[name] = getattr(atlas_lcm, name)._get_packed_fingerprint()
    return _FP[name]


def decode_sensors(data: bytes) -> SensorSample:
    """sensors_t bytes -> SensorSample, like SensorSample.from_any(sensors_t.decode(data)): every double
    of the message (3 joint arrays, quat, gyro, accelerometer, 2x6 wrench) read in one np.frombuffer.
    Raises ValueError / struct.error on a malformed message."""
    if data[:8] != _fingerprint("sensors_t"):
        raise ValueError("Decode error: not a sensors_t")
    utime, tick, n = struct.unpack_from(">qqi", data, 8)
    if n < 0:
        raise ValueError(f"Decode error: num_joints {n}")
    d = np.frombuffer(data, ">f8", 3 * n + 22, 28).astype(np.float64)
    k = 3 * n
    return SensorSample(utime, tick, n, d[0:n], d[n:2 * n], d[2 * n:k], d[k:k + 4], d[k + 4:k + 7],
                        d[k + 7:k + 10], d[k + 10:k + 22].reshape(2, 6))


def _string(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack(">I", len(b) + 1) + b + b"\0"


_STATE_HEAD = struct.Struct(">8sqqii")
_STATE_TAIL = struct.Struct(">2b2d")


def encode_state(st: RobotState) -> bytes:
    """lcm_util.state_to_msg(st).encode(): q and v packed big-endian in one numpy call."""
    if st.q.shape != (NQ,) or st.v.shape != (NV,):
        raise ValueError(f"state q{st.q.shape} v{st.v.shape}, expected ({NQ},) ({NV},)")
    c, f = st.contact, st.force_z
    return b"".join((
        _STATE_HEAD.pack(_fingerprint("robot_state_t"), int(st.utime), int(st.tick), NQ, NV),
        np.concatenate((st.q, st.v)).astype(">f8").tobytes(),
        _STATE_TAIL.pack(bool(c[0]), bool(c[1]), float(f[0]), float(f[1])),
        _string(st.source),
    ))


_COUNTER_NAMES: dict[tuple, bytes] = {}


def encode_status(service: str, utime: int, status: int, message: str, compute_us: float,
                  counters: dict) -> bytes:
    """lcm_util.status_msg(...).encode() of the same arguments."""
    key = tuple(counters)
    names = _COUNTER_NAMES.get(key)
    if names is None:  # the names' bytes, built once per set of counters
        names = _COUNTER_NAMES[key] = b"".join(_string(k) for k in key)
    return b"".join((
        _fingerprint("service_status_t"), struct.pack(">q", int(utime)), _string(service),
        struct.pack(">i", int(status)), _string(message),
        struct.pack(">di", float(compute_us), len(counters)), names,
        struct.pack(f">{len(counters)}q", *(int(v) for v in counters.values())),
    ))


class EstimatorNode:
    """Decode -> Estimator.step -> encode; usable in-process with an lcm.LCM (e.g. memq://).

    newest_only (real-time mode): on_sensors integrates every sample, but publishes its state only
    if no newer sensor message is queued (zero-timeout select on LCM's descriptor), else keeps it;
    flush() (the main loop's on_idle) handles every message already queued, in order, and
    publishes the newest state. Each state replaced before it was published counts in the status
    counter "skipped_states". In lockstep at most one sample is ever queued, so every state is
    published, from on_sensors (its compute_us includes the encode and publish)."""

    def __init__(self, lc, config: EstimatorConfig = EstimatorConfig(),
                 sensors_channel: str = lcm_util.SENSORS, state_channel: str = lcm_util.STATE,
                 status_channel: str = lcm_util.ESTIMATOR_STATUS,
                 status_every: int = 1, newest_only: bool = False):
        self.lc = lc
        self.core = Estimator(config)
        self.state_channel = state_channel
        self.status_channel = status_channel
        self.status_every = max(1, int(status_every))
        self.newest_only = newest_only
        self.rejects = lcm_util.RejectCounter("estimator")
        self.handled = 0
        self.skipped = 0  # states not published: a newer sample was queued behind them
        self._pending: RobotState | None = None  # newest_only: the state not yet published
        self.subscription = lc.subscribe(sensors_channel, self.on_sensors)

    def on_sensors(self, channel: str, data: bytes) -> None:
        t0 = time.perf_counter()
        try:
            sample = decode_sensors(data)
        except (ValueError, struct.error) as e:
            self.rejects.reject("decode", f"{channel}: {e}")
            sample = None
        if sample is None:
            state, status = None, None
        else:
            state, status = self.core.step(sample)
        if state is not None:
            if self.newest_only and self._queued():  # a newer sample waits: publish that one's state
                if self._pending is not None:
                    self.skipped += 1
                self._pending = state
            else:
                if self._pending is not None:
                    self.skipped += 1
                    self._pending = None
                self.lc.publish(self.state_channel, encode_state(state))
        self.handled += 1
        if status is None or (self.handled - 1) % self.status_every == 0 or status.status != SERVICE_OK:
            counters = dict(status.counters) if status is not None else dict(self.core.counters)
            counters["rejected_decode"] = self.rejects.counts["decode"]
            counters["skipped_states"] = self.skipped
            level = status.status if status is not None else SERVICE_DEGRADED
            text = status.message if status is not None else self.rejects.last_message
            utime = status.utime if status is not None else (self.core.last_utime or 0)
            compute_us = (time.perf_counter() - t0) * 1e6
            self.lc.publish(self.status_channel, encode_status("estimator", utime, level, text, compute_us,
                                                               counters))

    def _queued(self) -> bool:
        """A subscribed message is waiting (LCM's notify descriptor is readable; zero-timeout select)."""
        return bool(select.select((self.lc.fileno(),), (), (), 0.0)[0])

    def flush(self) -> None:
        """newest_only: handle every message already queued, in order, then publish the newest state
        (class docstring); on_sensors publishes it itself when nothing newer is queued."""
        if not self.newest_only:
            return
        while self._queued():
            self.lc.handle()
        if self._pending is not None:
            state, self._pending = self._pending, None
            self.lc.publish(self.state_channel, encode_state(state))


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m services.estimator", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lcm-url", default=None)
    ap.add_argument("--sensors-channel", default=lcm_util.SENSORS)
    ap.add_argument("--state-channel", default=lcm_util.STATE)
    ap.add_argument("--status-channel", default=lcm_util.ESTIMATOR_STATUS)
    ap.add_argument("--initial-x", type=float, default=0.0, help="pelvis x at start [m]")
    ap.add_argument("--initial-y", type=float, default=0.0, help="pelvis y at start [m]")
    ap.add_argument("--joint-velocity-cutoff-hz", type=float, default=None,
                    help="joint-velocity low-pass cutoff [Hz], 0 = pass-through (default: EstimatorConfig)")
    ap.add_argument("--anchor-at-cop", action="store_true",
                    help="anchor a stance foot at its measured centre of pressure instead of its sole "
                         "centre (EstimatorConfig.anchor_at_cop: for rolling feet, heel strike and toe-off)")
    ap.add_argument("--kin-position-std", type=float, default=None, metavar="M",
                    help="std of the stance-foot kinematic position measurement [m] (BaseKFConfig.sigma_p; "
                         "default: the config's)")
    ap.add_argument("--newest-only", action=argparse.BooleanOptionalAction, default=True,
                    help="integrate every queued sensor sample but publish ATLAS_STATE for the newest only "
                    "(real time; a lockstep run never queues more than one, default on); counted as "
                    "skipped_states")
    ap.add_argument("--status-every", type=int, default=10,
                    help="publish ESTIMATOR_STATUS on the first and then every N-th tick, and on every tick "
                    "that is not ok (default 10: encoding the status costs ~60 us, a third of a tick's "
                    "estimator time; its compute_us is then a 1-in-N sample)")
    ap.add_argument("--set", action="append", default=[], metavar="[SECTION.]FIELD=VALUE",
                    help="override an EstimatorConfig field, VALUE as JSON, e.g. --set anchor_at_cop=true or "
                         "--set base.sigma_p=0.001 (repeatable, applied after the options above; "
                         "services/common/overrides.py)")
    return ap


def config_from_args(ap: argparse.ArgumentParser, args: argparse.Namespace) -> EstimatorConfig:
    """The EstimatorConfig the command-line options ask for: the flags above, then the --set
    items (bad names or values: ap.error)."""
    config = EstimatorConfig(initial_x=args.initial_x, initial_y=args.initial_y)
    if args.anchor_at_cop:
        config = replace(config, anchor_at_cop=True)
    if args.kin_position_std is not None:
        if not args.kin_position_std > 0:
            ap.error(f"--kin-position-std {args.kin_position_std}: must be > 0")
        config = replace(config, base=replace(config.base, sigma_p=args.kin_position_std))
    if args.joint_velocity_cutoff_hz is not None:
        config = replace(config, joint_velocity_cutoff_hz=args.joint_velocity_cutoff_hz)
    try:
        return merge(config, parse_sets(args.set))
    except ValueError as e:  # ConfigError, or EstimatorConfig's own checks
        ap.error(str(e))


def main(argv=None) -> int:
    ap = make_parser()
    args = ap.parse_args(argv)
    log = lcm_util.setup_logging("estimator")
    config = config_from_args(ap, args)
    lc = lcm_util.make_lcm(args.lcm_url)
    node = EstimatorNode(lc, config, args.sensors_channel, args.state_channel, args.status_channel,
                         args.status_every, args.newest_only)
    log.info("estimating from %s on %s -> %s", args.sensors_channel, lcm_util.resolve_url(args.lcm_url),
             args.state_channel)
    lcm_util.receive_only(lc, args.lcm_url, [args.sensors_channel], log)
    lcm_util.realtime_process_setup(log)
    lcm_util.spin(lc, 100, on_idle=node.flush)
    c = node.core.counters
    log.info("handled %d sensor messages, %d states, %d of them not published (newer queued); counters %s",
             node.handled, c["published"], node.skipped, {k: v for k, v in c.items() if v})
    out = os.environ.get("ATLAS_COUNTERS_DIR")
    if out:  # the scenario report's receiver counters
        Path(out, "estimator.json").write_text(json.dumps(dict(c)))
    return 0
