"""LCM shell of the estimator: ATLAS_SENSORS in; ATLAS_STATE (robot_state_t, source "estimated")
and ESTIMATOR_STATUS (service_status_t) out: a state for every sensor sample (same tick and utime),
a status on the first sample, every --status-every samples (10 by default) and whenever the status
is not ok.

    python -m services.estimator --lcm-url URL [--initial-x M --initial-y M]

It never reads ATLAS_GROUND_TRUTH. compute_us in the status is the whole handler time of the
tick (decode, Estimator.step, encode) [us], wall clock; the message-free part alone is the
core's (see services/bench/estimator_bench.py for both).
"""

from __future__ import annotations

import argparse
import struct
import time
from dataclasses import replace

from services.common import lcm_util
from services.estimator.core import Estimator, EstimatorConfig


class EstimatorNode:
    """Decode -> Estimator.step -> encode; usable in-process with an lcm.LCM (e.g. memq://)."""

    def __init__(self, lc, config: EstimatorConfig = EstimatorConfig(),
                 sensors_channel: str = lcm_util.SENSORS, state_channel: str = lcm_util.STATE,
                 status_channel: str = lcm_util.ESTIMATOR_STATUS,
                 status_every: int = 1):
        self.lc = lc
        self.core = Estimator(config)
        self.state_channel = state_channel
        self.status_channel = status_channel
        self.status_every = max(1, int(status_every))
        self.rejects = lcm_util.RejectCounter("estimator")
        self.handled = 0
        self.subscription = lc.subscribe(sensors_channel, self.on_sensors)

    def on_sensors(self, channel: str, data: bytes) -> None:
        from atlas_lcm import sensors_t

        t0 = time.perf_counter()
        try:
            msg = sensors_t.decode(data)
        except (ValueError, struct.error) as e:
            self.rejects.reject("decode", f"{channel}: {e}")
            msg = None
        if msg is None:
            state, status = None, None
        else:
            state, status = self.core.step(msg)
        if state is not None:
            self.lc.publish(self.state_channel, lcm_util.state_to_msg(state).encode())
        self.handled += 1
        if status is None or (self.handled - 1) % self.status_every == 0 or status.status != 0:
            counters = dict(status.counters) if status is not None else dict(self.core.counters)
            counters["rejected_decode"] = self.rejects.counts["decode"]
            level = status.status if status is not None else 1
            text = status.message if status is not None else self.rejects.last_message
            utime = status.utime if status is not None else (self.core.last_utime or 0)
            compute_us = (time.perf_counter() - t0) * 1e6
            msg = lcm_util.status_msg("estimator", utime, level, text, compute_us, counters)
            self.lc.publish(self.status_channel, msg.encode())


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
    ap.add_argument("--status-every", type=int, default=10,
                    help="publish ESTIMATOR_STATUS on the first and then every N-th tick, and on every tick "
                    "that is not ok (default 10: encoding the status costs ~60 us, a third of a tick's "
                    "estimator time; its compute_us is then a 1-in-N sample)")
    return ap


def config_from_args(ap: argparse.ArgumentParser, args: argparse.Namespace) -> EstimatorConfig:
    """The EstimatorConfig the command-line options ask for (bad values: ap.error)."""
    config = EstimatorConfig(initial_x=args.initial_x, initial_y=args.initial_y)
    if args.anchor_at_cop:
        config = replace(config, anchor_at_cop=True)
    if args.kin_position_std is not None:
        if not args.kin_position_std > 0:
            ap.error(f"--kin-position-std {args.kin_position_std}: must be > 0")
        config = replace(config, base=replace(config.base, sigma_p=args.kin_position_std))
    if args.joint_velocity_cutoff_hz is not None:
        config = replace(config, joint_velocity_cutoff_hz=args.joint_velocity_cutoff_hz)
    return config


def main(argv=None) -> int:
    ap = make_parser()
    args = ap.parse_args(argv)
    log = lcm_util.setup_logging("estimator")
    config = config_from_args(ap, args)
    lc = lcm_util.make_lcm(args.lcm_url)
    node = EstimatorNode(lc, config, args.sensors_channel, args.state_channel, args.status_channel,
                         args.status_every)
    log.info("estimating from %s on %s -> %s", args.sensors_channel, lcm_util.resolve_url(args.lcm_url),
             args.state_channel)
    lcm_util.spin(lc, 100)
    c = node.core.counters
    log.info("handled %d sensor messages, published %d states; counters %s", node.handled, c["published"],
             {k: v for k, v in c.items() if v})
    return 0
