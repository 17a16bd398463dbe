"""Playback publishes a log as it was; replay-check re-runs stand_pd on a log's inputs and finds
its outputs bit-identical -- and finds a tampered or missing output."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.common import lcm_util
from services.monitor.core import peek_utime
from services.stand_pd.node import command_msg  # noqa: F401  (the service under test must import)
from services.tools import lcmlog, registry
from services.tools.lcmbin import lcm_program
from services.tools.lcmlog import read_events
from services.tools.replay_check import masked_bytes, run_check

REPO = Path(__file__).resolve().parents[2]


def test_replay_cli_publishes_every_event_in_order(tmp_path, synth_log):
    """lcm-logger records what `python -m services.tools.replay` plays: the same events, in order."""
    url = lcm_util.unique_test_url()
    out = tmp_path / "replayed.log"
    logger = subprocess.Popen([lcm_program("lcm-logger"), "-q", f"--lcm-url={url}",
                               str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    try:
        time.sleep(0.5)
        r = subprocess.run([sys.executable, "-m", "services.tools.replay", str(synth_log), "--speed", "0.5",
                            "--lcm-url", url, "--channels", "ATLAS_.*"], cwd=REPO, capture_output=True,
                           text=True, timeout=60)  # fmt: skip
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
    finally:
        logger.send_signal(signal.SIGINT)
        logger.wait(timeout=10)
    want = [(e.channel, e.data) for e in read_events(synth_log) if e.channel.startswith("ATLAS_")]
    got = [(e.channel, e.data) for e in read_events(out) if e.channel.startswith("ATLAS_")]
    assert len(want) == 900
    assert got == want
    assert "900 events" in r.stderr


def _tampered(src, dst, edit):
    """Copy a log, applying edit(event) -> bytes | None (None drops the event)."""
    out = []
    for e in read_events(src):
        data = edit(e)
        if data is not None:
            out.append((e.timestamp_us, e.channel, data))
    lcmlog.write_events(dst, out)


def test_replay_check_stand_pd_on_a_synthetic_log(tmp_path, synth_log):
    spec = registry.get("stand_pd")
    res = run_check(synth_log, spec, max_inputs=150)
    assert res.ok, res.to_dict()
    assert res.identical == res.expected == 150 and res.inputs_published == 150

    from atlas_lcm import joint_command_t

    def edit(e):
        if e.channel != lcm_util.COMMAND:
            return e.data
        u = peek_utime(e.data)
        if u == 40_000:
            m = joint_command_t.decode(e.data)
            m.kp = list(m.kp)
            m.kp[3] += 1e-9  # one ulp-ish change must be found
            return m.encode()
        return None if u == 60_000 else e.data

    bad = tmp_path / "tampered.log"
    _tampered(synth_log, bad, edit)
    res = run_check(bad, spec, max_inputs=100)
    assert not res.ok
    assert [m["utime"] for m in res.mismatched] == [40_000]
    assert res.mismatched[0]["fields"][0].startswith("kp[3]")
    # tick 60's command is not in the log: its replayed answer is extra
    assert res.extra == [{"channel": lcm_util.COMMAND, "utime": 60_000}]
    assert res.identical == 98


def test_replay_check_skips_an_unanswered_republished_input(tmp_path, synth_log):
    """The sim repeats tick 0 until answered; a service not yet up left the first copy unanswered."""
    events = [(e.timestamp_us, e.channel, e.data) for e in read_events(synth_log)]
    gt0 = next(e for e in events if e[1] == lcm_util.GROUND_TRUTH)
    log = tmp_path / "republished.log"
    lcmlog.write_events(log, [gt0, gt0] + events)  # two unanswered copies, then the answered one
    res = run_check(log, registry.get("stand_pd"), max_inputs=20)
    assert res.ok, res.to_dict()
    assert res.inputs_skipped_republished == 2 and res.identical == 20


def test_masking_zeroes_only_the_named_fields():
    from services.tools import synthlog

    a = synthlog.controller_status_msg(5, 123.0).encode()
    b = synthlog.controller_status_msg(5, 456.0).encode()
    types = __import__("services.monitor.core", fromlist=["known_types"]).known_types()
    assert a != b
    assert masked_bytes(a, ("tick_us",), types) == masked_bytes(b, ("tick_us",), types)
    c = synthlog.controller_status_msg(6, 123.0).encode()
    assert masked_bytes(a, ("tick_us",), types) != masked_bytes(c, ("tick_us",), types)


def test_registry_specs_are_consistent():
    from services.monitor.core import known_types

    names = {c.__name__: c for c in known_types().values()}
    for spec in registry.REGISTRY.values():
        assert spec.inputs and spec.outputs and not set(spec.inputs) & set(spec.outputs), spec.name
        for ch, fields in spec.masked.items():
            assert ch in spec.outputs, (spec.name, ch)
            typ = {"CONTROLLER_STATUS": "controller_status_t", "WALKING_PLAN": "walking_plan_t"}.get(
                ch, "service_status_t")
            for f in fields:
                assert f in names[typ].__slots__, (spec.name, ch, f)
    with pytest.raises(KeyError, match="known: stand_pd"):
        registry.get("nope")


@pytest.mark.slow
def test_replay_check_stand_pd_on_a_recorded_sim_log(sim_log):
    """The real thing: a log of python -m sim + stand_pd; every command reproduced bit for bit."""
    n_gt = sum(1 for e in read_events(sim_log) if e.channel == lcm_util.GROUND_TRUTH)
    assert n_gt >= 900  # ~1 s of sim time at 1 kHz
    res = run_check(sim_log, registry.get("stand_pd"))
    assert res.ok, res.to_dict()
    # every logged input is replayed, except a tick-0 republished while the sim waited for stand_pd
    assert res.inputs_published + res.inputs_skipped_republished == n_gt
    assert res.identical == res.expected >= n_gt - 1 - res.inputs_skipped_republished
    # and with the command line the run recorded (its RUN_CONFIG message)
    from services.tools.replay_check import check_recorded

    rec = check_recorded(sim_log, "stand_pd")
    assert rec.ok and rec.identical == res.identical, rec.to_dict()
    assert rec.notes[0] == "command line from RUN_CONFIG in the log"
