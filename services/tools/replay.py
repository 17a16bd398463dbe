"""Play an LCM log back on an LCM URL at its recorded pace (x speed), so services, the monitor and
lcm-spy see it live: `python -m services.tools.replay LOG [--speed 2] [--channels REGEX]`.

The whole log is checked first (services.tools.lcmlog), so a truncated or corrupt log is refused
with its byte offset before anything is published. Pacing follows the logger's receive
timestamps; --speed 0 plays as fast as possible.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from collections import Counter
from pathlib import Path

from services.common import lcm_util
from services.scenario.report import LogError
from services.tools.lcmlog import read_events


def scan(path: str | Path) -> Counter:
    """Events per channel; raises LogError on a damaged log."""
    return Counter(ev.channel for ev in read_events(path))


def play(path: str | Path, lc, speed: float = 1.0, channels: str | None = None, stop=None) -> Counter:
    """Publish the log's events on `lc` paced by their timestamps / speed. Returns events played
    per channel. `stop` (a threading.Event) ends the playback early."""
    pat = re.compile(channels) if channels else None
    played: Counter = Counter()
    t0_wall = time.monotonic()
    ts0 = None
    for ev in read_events(path):
        if pat is not None and not pat.fullmatch(ev.channel):
            continue
        if stop is not None and stop.is_set():
            break
        if ts0 is None:
            ts0 = ev.timestamp_us
        if speed > 0:
            due = t0_wall + (ev.timestamp_us - ts0) * 1e-6 / speed
            wait = due - time.monotonic()
            if wait > 0.0005:
                time.sleep(wait)
        lc.publish(ev.channel, ev.data)
        played[ev.channel] += 1
    return played


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.tools.replay", description=__doc__)
    ap.add_argument("log")
    ap.add_argument("--lcm-url", default=None)
    ap.add_argument("--speed", type=float, default=1.0, help="playback speed multiplier (0: no pacing)")
    ap.add_argument("--channels", default=None, help="regex of the channels to play (default: all)")
    args = ap.parse_args(argv)
    try:
        counts = scan(args.log)
    except LogError as e:
        print(f"replay: {e}", file=sys.stderr)
        return 2
    url = lcm_util.resolve_url(args.lcm_url)
    n = sum(counts.values())
    print(f"replay: {args.log}: {n} events on {len(counts)} channels -> {url} at x{args.speed:g}",
          file=sys.stderr)
    lc = lcm_util.make_lcm(url)
    t0 = time.monotonic()
    try:
        played = play(args.log, lc, args.speed, args.channels)
    except KeyboardInterrupt:
        print("replay: interrupted", file=sys.stderr)
        return 130
    dt = time.monotonic() - t0
    for ch, k in sorted(played.items()):
        print(f"  {ch:24s} {k:8d}", file=sys.stderr)
    print(f"replay: {sum(played.values())} events in {dt:.2f} s wall", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
