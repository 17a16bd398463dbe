"""Monitor cost per message and per periodic report, and the log reader's speed [us].

Budget to compare against: at 1 kHz with ~5 channels the live monitor gets ~5000 messages/s,
i.e. 200 us per message before it falls behind (and the kernel drops UDP packets).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def _stats_us(samples_s) -> dict:
    a = np.asarray(samples_s) * 1e6
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def run() -> dict:
    from services.monitor.core import Monitor
    from services.tools import lcmlog, synthlog

    events = list(synthlog.lockstep_events(3000))
    mon = Monitor()
    per_msg = []
    clock = time.perf_counter
    for ts, ch, data in events:
        t = clock()
        mon.handle(ch, data, ts * 1e-6)
        per_msg.append(clock() - t)
    per_report = []
    for _ in range(20):
        t = clock()
        mon.report_msg(summary=mon.summary(10_000)).encode()
        per_report.append(clock() - t)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "lcm.log"
        lcmlog.write_events(p, events)
        t = clock()
        n = sum(1 for _ in lcmlog.read_events(p))
        read_us_per_event = (clock() - t) / n * 1e6
    return {
        "monitor_handle_us": _stats_us(per_msg),
        "monitor_report_us": _stats_us(per_report),
        "log_read_us_per_event": read_us_per_event,
        "messages": len(events),
    }
