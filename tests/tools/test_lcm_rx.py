"""The batch receiver (services.common.lcm_rx) and the batching logger (services.tools.logger):
what LCM publishes arrives whole, in order, with kernel arrival stamps; a log they write reads back
the same through LCM's own reader."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import lcm
import pytest

from services.common import lcm_util
from services.common.lcm_rx import BatchReceiver, parse_url

REPO = Path(__file__).resolve().parents[2]


def _messages():
    rnd = os.urandom
    # empty, tiny, just under and over LCM's one-datagram limit, several fragments
    return [("EMPTY", b""), ("A", b"x" * 10), ("NEAR_LIMIT", rnd(60_000)), ("FRAGMENTED", rnd(70_000)),
            ("BIG", rnd(300_000)), ("AFTER", b"tail")]


def _drain_until(rx, n, timeout_s=5.0):
    got, t_end = [], time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < t_end:
        rx.wait(0.05)
        got += list(rx.drain())
    return got


def test_every_message_arrives_whole_in_order_with_arrival_stamps():
    url = lcm_util.unique_test_url()
    rx = BatchReceiver(url)
    lc = lcm.LCM(url)
    msgs = _messages()
    t0 = time.time()
    for ch, data in msgs:
        lc.publish(ch, data)
    got = _drain_until(rx, len(msgs))
    t1 = time.time()
    assert [(c, d) for _, c, d in got] == msgs
    stamps = [t for t, _, _ in got]
    assert stamps == sorted(stamps) and t0 <= stamps[0] and stamps[-1] <= t1
    assert rx.counters["messages"] == len(msgs) and rx.counters["malformed"] == 0
    assert rx.counters["datagrams"] > len(msgs)  # the big ones came in fragments
    rx.close()


def test_malformed_datagrams_are_counted_not_raised():
    url = lcm_util.unique_test_url()
    group, port, _ = parse_url(url)
    rx = BatchReceiver(url)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    bad = [b"", b"LC0", b"XXXXXXXXXXXX", b"LC02\0\0\0\1no-terminator", b"LC03\0\0\0\1short",
           # fragment 1 of a message whose fragment 0 never came
           b"LC03" + (7).to_bytes(4, "big") + (10).to_bytes(4, "big") + (5).to_bytes(4, "big")
           + (1).to_bytes(2, "big") + (2).to_bytes(2, "big") + b"abcde"]
    for d in bad:
        tx.sendto(d, (group, port))
    lcm.LCM(url).publish("OK", b"fine")
    got = _drain_until(rx, 1)
    assert [(c, d) for _, c, d in got] == [("OK", b"fine")]
    assert rx.counters["malformed"] == 5 and rx.counters["fragments_dropped"] == 1
    rx.close()


def test_not_a_udpm_url_is_refused():
    with pytest.raises(ValueError, match="not a udpm URL"):
        parse_url("memq://")


def test_logger_writes_a_log_lcm_reads_back(tmp_path):
    url = lcm_util.unique_test_url()
    out, ready = tmp_path / "t.log", tmp_path / "ready"
    proc = subprocess.Popen([sys.executable, "-m", "services.tools.logger", "--lcm-url", url,
                             "--ready-file", str(ready), str(out)],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 20
    while not ready.exists() and time.monotonic() < t_end and proc.poll() is None:
        time.sleep(0.02)
    assert ready.exists(), proc.stderr.read() if proc.poll() is not None else "logger not ready in 20 s"
    lc = lcm.LCM(url)
    msgs = _messages()
    t0 = time.time()
    for ch, data in msgs:
        lc.publish(ch, data)
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)  # the stop the scenario runner sends
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert f"{len(msgs)} events" in err
    events = list(lcm.EventLog(str(out), "r"))
    assert [(e.channel, e.data) for e in events] == msgs
    assert [e.eventnum for e in events] == list(range(len(msgs)))
    assert all(t0 * 1e6 - 1 <= e.timestamp <= time.time() * 1e6 for e in events)


def test_batched_lcm_hands_the_subscribed_channels_to_their_handlers():
    from services.common.lcm_rx import BatchedLcm

    url = lcm_util.unique_test_url()
    lc = lcm.LCM(url)
    b = BatchedLcm(lc, url, batch_ms=1.0)
    got = []
    b.subscribe("A", lambda c, d: got.append((c, d)))
    b.subscribe("BIG", lambda c, d: got.append((c, len(d))))
    b.handle_timeout(0)  # the socket exists from the first call
    for ch, d in [("A", b"1"), ("OTHER", b"x"), ("BIG", os.urandom(100_000)), ("A", b"2")]:
        lc.publish(ch, d)
    t_end = time.monotonic() + 5
    while len(got) < 3 and time.monotonic() < t_end:
        b.handle_timeout(5)
    assert got == [("A", b"1"), ("BIG", 100_000), ("A", b"2")]
    with pytest.raises(RuntimeError):
        b.subscribe("LATE", lambda c, d: None)
    with pytest.raises(ValueError):
        BatchedLcm(lc, url).subscribe("A.*", lambda c, d: None)
    b.close()


def test_a_channel_set_keeps_fragments_of_other_channels_out():
    """The kernel filter passes every fragment (only fragment 0 names its channel): a big message
    on another channel is reassembled and then dropped, and drain(limit) counts wanted messages."""
    url = lcm_util.unique_test_url()
    rx = BatchReceiver(url, channels=["WANTED"])
    lc = lcm.LCM(url)
    lc.publish("OTHER_BIG", os.urandom(150_000))
    lc.publish("WANTED", b"w1")
    lc.publish("WANTED", b"w2")
    time.sleep(0.05)
    first = list(rx.drain(1))
    assert [(c, d) for _, c, d in first] == [("WANTED", b"w1")]
    assert [(c, d) for _, c, d in rx.drain()] == [("WANTED", b"w2")]
    assert rx.counters["other_channels"] == 1
    rx.close()
