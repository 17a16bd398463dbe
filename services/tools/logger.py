"""An LCM logger that drains its socket in batches: the stack's recorder.

    python -m services.tools.logger --lcm-url URL [--batch-ms 5] [--flush-interval-ms 200] OUT.log

It writes the format lcm-logger writes (lcm-logplayer, lcm.EventLog and services.tools.lcmlog read
it), every event stamped with the kernel's time of its datagram, each batch in stamp order.
lcm-logger wakes once per datagram (about 5000 a second in a walk, 20-40 us of CPU each on this
machine); this one wakes every --batch-ms and reads what is queued (services.common.lcm_rx), so it
costs the 1 kHz services a fraction of the CPU. Needs a udpm URL. SIGINT or SIGTERM: drain what
has arrived, flush, close, and print the counts on stderr (the log is never lost on a stop).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from services.common import lcm_util
from services.common.lcm_rx import BatchReceiver
from services.tools.lcmlog import LogWriter


def _stamp(event) -> float:
    return event[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.tools.logger", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="the LCM log to write (overwritten)")
    ap.add_argument("--lcm-url", default=None)
    ap.add_argument("--batch-ms", type=float, default=5.0, help="drain the socket every this many ms")
    ap.add_argument("--flush-interval-ms", type=float, default=200.0, help="flush the file this often")
    ap.add_argument("--ready-file", default=None, help="created once the logger receives")
    args = ap.parse_args(argv)
    url = lcm_util.resolve_url(args.lcm_url)
    try:
        rx = BatchReceiver(url)
    except (ValueError, OSError) as e:
        print(f"logger: cannot receive on {url}: {e}", file=sys.stderr)
        return 2
    out = LogWriter(args.out)
    if args.ready_file:
        Path(args.ready_file).touch()
    running = [True]
    stop = lambda *_: running.__setitem__(0, False)  # noqa: E731
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    batch_s, flush_s = args.batch_ms * 1e-3, args.flush_interval_ms * 1e-3
    next_flush = time.monotonic() + flush_s
    try:
        while running[0]:
            time.sleep(batch_s)
            # in send order: the kernel stamps a datagram when it is sent, but a sender's delivery to
            # the sockets can be interleaved with another's (a state read before its sensors)
            for t, channel, data in sorted(rx.drain(), key=_stamp):
                out.write(round(t * 1e6), channel, data)
            now = time.monotonic()
            if now >= next_flush:
                out.flush()
                next_flush = now + flush_s
        for t, channel, data in sorted(rx.drain(), key=_stamp):  # what arrived before the signal
            out.write(round(t * 1e6), channel, data)
    finally:
        out.close()
        rx.close()
    c = rx.counters
    print(f"logger: {out.n} events, {out.bytes} bytes to {args.out}; datagrams {c['datagrams']}, "
          f"malformed {c['malformed']}, fragments dropped {c['fragments_dropped']}, "
          f"lost to a full receive buffer {c['kernel_drops']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
