"""LCM shell of the timing monitor: every channel in, TIMING_REPORT out (periodically and once
more on SIGTERM/SIGINT), final numbers as JSON with --out. On udpm it drains its own socket every
--batch-ms (services.common.lcm_rx) instead of waking for each of the ~5000 datagrams a second;
the arrival times are the kernel's receive stamps.

Offline: `--from-log LOG` feeds a recorded log through the same core, with the logger's receive
timestamps as wall times (no LCM needed), and writes/prints the same JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from services.common import lcm_util
from services.monitor.core import Budgets, Monitor, realtime_lines

PERIODIC_WINDOW = 10_000  # samples behind the percentiles of a periodic report (10 s at 1 kHz)


def _clean(x):
    """JSON without NaN/inf (they become null)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def write_json(summary: dict, path: str | Path) -> None:
    """Atomic write (a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_clean(summary), indent=2) + "\n")
    os.replace(tmp, path)


def summarize_log(log_path: str | Path, budgets: Budgets = Budgets()) -> dict:
    """The monitor's numbers for a recorded log (wall times = the logger's receive times)."""
    from services.tools.lcmlog import read_events

    mon = Monitor(budgets)
    for ev in read_events(log_path):
        mon.handle(ev.channel, ev.data, ev.timestamp_us * 1e-6)
    s = mon.summary()
    s["source"] = {"log": str(log_path), "wall_clock": "the logger's receive timestamps"}
    return s


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m services.monitor", description=__doc__)
    ap.add_argument("--lcm-url", default=None)
    ap.add_argument("--period-s", type=float, default=1.0, help="TIMING_REPORT period, wall time [s]")
    ap.add_argument("--out", default=None, help="write the final numbers as JSON here")
    ap.add_argument("--from-log", default=None, help="summarize a recorded LCM log instead of listening")
    ap.add_argument("--channel", default=lcm_util.TIMING_REPORT, help="channel of the reports")
    ap.add_argument("--controller-budget-ms", type=float, default=Budgets.controller_tick_ms)
    ap.add_argument("--replan-budget-ms", type=float, default=Budgets.replan_ms)
    ap.add_argument("--estimator-budget-ms", type=float, default=Budgets.estimator_ms)
    ap.add_argument("--batch-ms", type=float, default=5.0,
                    help="udpm: drain the socket every this many ms (arrival times are the kernel's)")
    ap.add_argument("--quiet", action="store_true", help="no summary lines on stderr at the end")
    return ap


def main(argv=None) -> None:
    args = _parser().parse_args(argv)
    budgets = Budgets(args.controller_budget_ms, args.replan_budget_ms, args.estimator_budget_ms)
    if args.from_log:
        from services.scenario.report import LogError

        try:
            s = summarize_log(args.from_log, budgets)
        except LogError as e:
            print(f"monitor: {e}", file=sys.stderr)
            raise SystemExit(2) from e
        if args.out:
            write_json(s, args.out)
        else:
            print(json.dumps(_clean(s), indent=2))
        if not args.quiet:
            for line in realtime_lines(s):
                print(f"[monitor] {line}", file=sys.stderr)
        return

    log = lcm_util.setup_logging("monitor")
    lc = lcm_util.make_lcm(args.lcm_url)  # publishes the reports; receives nothing
    mon = Monitor(budgets)
    clock = time.time  # the clock of the kernel's arrival stamps
    t0 = clock()
    batch = None
    if lcm_util.resolve_url(args.lcm_url).startswith("udpm://"):
        from services.common.lcm_rx import BatchReceiver

        batch = BatchReceiver(args.lcm_url)  # one wake-up per --batch-ms, kernel arrival times
    else:  # memq:// and other providers: an ordinary subscription, stamped on delivery
        lc.subscribe(".*", lambda channel, data: mon.handle(channel, data, clock() - t0))
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    log.info("monitoring every channel on %s (%s), report every %.1f s on %s",
             lcm_util.resolve_url(args.lcm_url),
             f"drained every {args.batch_ms:g} ms, kernel arrival times" if batch else "per message",
             args.period_s, args.channel)  # fmt: skip
    next_report = t0 + args.period_s

    def drain() -> None:
        for t, channel, data in batch.drain():
            mon.handle(channel, data, t - t0)

    def report(final: bool = False) -> dict:
        # periodic: percentiles over the last PERIODIC_WINDOW samples (O(1) per report); final: all
        s = mon.summary(None if final else PERIODIC_WINDOW)
        lc.publish(args.channel, mon.report_msg(clock() - t0, s).encode())
        if args.out and final:
            write_json(s, args.out)
        return s

    errors = 0
    try:
        while running[0]:
            try:
                if batch is not None:
                    time.sleep(args.batch_ms * 1e-3)
                    drain()
                else:
                    lc.handle_timeout(50)
                errors = 0
            except OSError:  # a signal interrupted the wait (SIGTERM): the loop condition decides
                errors += 1
                if errors > 10:
                    raise
                continue
            now = clock()
            if now >= next_report:
                report()
                next_report = now + args.period_s
    except KeyboardInterrupt:
        pass
    if batch is not None:
        drain()  # what arrived before the signal
        if batch.counters["malformed"] or batch.counters["fragments_dropped"]:
            log.warning("receiver: %s", batch.counters)
    s = report(final=True)  # SIGTERM / SIGINT
    if not args.quiet:
        for line in realtime_lines(s):
            log.info("%s", line)
