"""Damaged logs give a clear error with the byte offset; unknown channels are listed, not fatal;
our reader and writer agree with lcm's own EventLog."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import lcm
import pytest

from services.monitor.node import summarize_log
from services.tools import lcmlog, synthlog
from services.tools.lcmlog import HEADER_SIZE, LogError, read_events

REPO = Path(__file__).resolve().parents[2]


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=60)


def test_reader_agrees_with_lcm_eventlog(tmp_path, synth_log):
    ours = list(read_events(synth_log))
    log = lcm.EventLog(str(synth_log), "r")
    theirs = list(log)
    log.close()
    assert len(ours) == len(theirs) > 1000
    for a, b in zip(ours, theirs, strict=True):
        assert (a.channel, a.data, a.timestamp_us, a.eventnum) == (b.channel, b.data, b.timestamp, b.eventnum)
    # and a log written by lcm.EventLog reads back
    p = tmp_path / "theirs.log"
    w = lcm.EventLog(str(p), "w", overwrite=True)
    w.write_event(5, "A", b"xyz")
    w.write_event(9, "BB", b"")
    w.close()
    assert [(e.timestamp_us, e.channel, e.data) for e in read_events(p)] == [(5, "A", b"xyz"), (9, "BB", b"")]


def _offsets(path):
    return [e.offset for e in read_events(path)]


def test_truncated_mid_event_names_the_offset(tmp_path, synth_log):
    data = synth_log.read_bytes()
    offs = _offsets(synth_log)
    last = offs[-1]
    for cut in (last + HEADER_SIZE + 3, last + 5):  # inside the payload; inside the header
        p = tmp_path / f"cut{cut}.log"
        p.write_bytes(data[:cut])
        with pytest.raises(LogError, match=rf"truncated .*byte offset {last}\b"):
            list(read_events(p))
        assert len(list(read_events(p, strict=False))) == len(offs) - 1  # a log still being written
    p = tmp_path / f"cut{last + 5}.log"
    tools = (("services.tools.replay", str(p), "--lcm-url", "memq://"), ("services.tools.analyze", str(p)),
             ("services.monitor", "--from-log", str(p)))  # fmt: skip
    for tool in tools:
        r = _cli(*tool)
        assert r.returncode == 2, (tool, r.stdout, r.stderr)
        assert f"byte offset {last}" in r.stderr, r.stderr


def test_flipped_bytes(tmp_path, synth_log):
    data = bytearray(synth_log.read_bytes())
    offs = _offsets(synth_log)
    k = offs[100]
    bad = bytearray(data)
    bad[k + 1] ^= 0xFF  # sync word of event 100
    p = tmp_path / "badsync.log"
    p.write_bytes(bad)
    with pytest.raises(LogError, match=rf"bad sync word .* byte offset {k} \(event #100"):
        list(read_events(p))

    bad = bytearray(data)
    bad[k + 24] = 0x7F  # data length of event 100: points far past the end
    p = tmp_path / "badlen.log"
    p.write_bytes(bad)
    with pytest.raises(LogError, match=rf"byte offset {k}\b"):
        list(read_events(p))

    r = _cli("services.tools.replay_check", str(p), "--service", "stand_pd")
    assert r.returncode == 2 and f"byte offset {k}" in r.stderr, r.stderr


def test_corrupt_payload_is_counted_and_unknown_channels_listed(tmp_path, synth_log):
    data = bytearray(synth_log.read_bytes())
    events = list(read_events(synth_log))
    sensors = [e for e in events if e.channel == "ATLAS_SENSORS"]
    e = sensors[10]
    data[e.offset + HEADER_SIZE + len(e.channel) + 2] ^= 0xFF  # inside the type fingerprint
    p = tmp_path / "payload.log"
    p.write_bytes(data)
    s = summarize_log(p)
    assert s["channels"]["ATLAS_SENSORS"]["decode_errors"] == 1
    assert s["channels"]["ATLAS_SENSORS"]["count"] == len(sensors)
    assert s["unknown_channels"] == ["SOMEONE_ELSES"]


def test_empty_and_missing_logs(tmp_path):
    p = tmp_path / "empty.log"
    p.write_bytes(b"")
    assert list(read_events(p)) == []
    with pytest.raises(LogError, match="no such log"):
        list(read_events(tmp_path / "nope.log"))


def test_writer_round_trip(tmp_path):
    ev = list(synthlog.lockstep_events(5))
    p = tmp_path / "x.log"
    lcmlog.write_events(p, ev)
    assert [(e.timestamp_us, e.channel, e.data) for e in read_events(p)] == ev
