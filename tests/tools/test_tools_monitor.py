"""Monitor core on synthetic message streams with known rates, jitter, latencies and misses;
the node as a process (TIMING_REPORT on SIGTERM, JSON out); the offline --from-log mode."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from atlas_lcm import controller_status_t, joint_command_t, sensors_t, timing_report_t, walking_plan_t

from services.common import lcm_util
from services.monitor.core import Budgets, FieldPeeker, Monitor, PeekError, peek_utime, realtime_lines
from services.tools import lcmlog, synthlog

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_peekers_read_the_same_as_a_full_decode():
    rng = random.Random(3)
    peek_tick = FieldPeeker(controller_status_t, "tick_us")
    peek_solve = FieldPeeker(walking_plan_t, "solve_ms")
    for _ in range(50):
        m = controller_status_t()
        m.utime = rng.randrange(1 << 40)
        m.sensor_tick = rng.randrange(1 << 30)
        m.qp_status_text = "x" * rng.randrange(40)
        m.solver = "daqp" * rng.randrange(3)
        m.tick_us = rng.uniform(0, 2000)
        data = m.encode()
        assert peek_tick(data) == controller_status_t.decode(data).tick_us
        assert peek_utime(data) == m.utime
        w = walking_plan_t()
        w.status_reason = "r" * rng.randrange(30)
        w.solve_ms = rng.uniform(0, 100)
        w.num_knots = 2
        w.com_state = [[rng.random()] * 6] * 2
        w.com_control = [[0.0] * 3] * 2
        w.com_gain = [[0.0] * 18] * 2
        assert peek_solve(w.encode()) == w.solve_ms
    c = joint_command_t()
    c.utime, c.sensor_tick = 7000, 7
    assert FieldPeeker(joint_command_t, "sensor_tick")(c.encode()) == 7
    s = sensors_t()
    s.utime, s.tick = 9000, 9
    assert FieldPeeker(sensors_t, "tick")(s.encode()) == 9
    with pytest.raises(PeekError):
        peek_tick(s.encode())  # another type's fingerprint
    with pytest.raises(PeekError):
        peek_tick(m.encode()[:30])  # cut short


def test_peeker_refuses_fields_behind_variable_arrays():
    with pytest.raises(ValueError, match="variable-length"):
        FieldPeeker(walking_plan_t, "num_phases")


def _stream(mon: Monitor, n: int = 1000):
    """Sensor tick k at sim k ms, wall 0.4 / 0.6 ms alternately (mean 0.5 ms: RTF 2, jitter 0.1 ms).
    Latency 0.3 ms, but 1.5 ms every 50th tick. Controller tick 200 us, 600 us every 100th (at 7).
    Every 5th tick a status and plan; tick 500 never answered; a corrupt and an unknown message."""
    wall = 0.0
    for k in range(n):
        wall += 0.0004 if k % 2 else 0.0006
        mon.handle(lcm_util.SENSORS, synthlog.sensors_msg(k).encode(), wall)
        lat = 0.0015 if k % 50 == 0 else 0.0003
        c = joint_command_t()
        c.utime, c.sensor_tick = k * 1000, k
        if k != 500:
            mon.handle(lcm_util.COMMAND, c.encode(), wall + lat)
        tick_us = 600.0 if k % 100 == 7 else 200.0
        status = synthlog.controller_status_msg(k, tick_us).encode()
        mon.handle(lcm_util.CONTROLLER_STATUS, status, wall + lat)
        if k % 100 == 0:
            ms = 60.0 if k == 300 else 20.0
            mon.handle(lcm_util.WALKING_PLAN, synthlog.walking_plan_msg(k, ms, k // 100).encode(), wall + lat)
            us = 700.0 if k == 200 else 100.0
            est = synthlog.status_msg("estimator", k, us).encode()
            mon.handle(lcm_util.ESTIMATOR_STATUS, est, wall + lat)
        if k % 10 == 0:
            mon.handle("SOMEONE_ELSES", b"\x00\x01not ours", wall)
    mon.handle(lcm_util.SENSORS, synthlog.sensors_msg(n).encode()[:12], wall + 0.001)  # corrupt: cut
    c = joint_command_t()
    c.utime, c.sensor_tick = 10**9, 10**6  # answers a tick never seen
    mon.handle(lcm_util.COMMAND, c.encode(), wall + 0.002)


def test_real_time_factor_starts_when_the_sim_clock_runs():
    """The sim repeats tick 0 every 0.1 s while the stack starts: that wait is not sim time running
    slowly, so the factor is measured from the last tick-0 message on (sim 0.5 s in 0.5 s of wall
    after 2 s of start-up: 1.0, not 0.2)."""
    mon = Monitor()
    for k in range(20):
        mon.handle(lcm_util.SENSORS, synthlog.sensors_msg(0).encode(), 0.1 * k)
    for k in range(1, 501):
        mon.handle(lcm_util.SENSORS, synthlog.sensors_msg(k).encode(), 1.9 + 0.001 * k)
    assert mon.summary()["real_time_factor"] == pytest.approx(1.0)


def test_monitor_counts_rates_jitter_latency_and_misses_exactly():
    mon = Monitor()
    _stream(mon)
    s = mon.summary()
    sen = s["channels"][lcm_util.SENSORS]
    assert sen["count"] == 1001 and sen["decode_errors"] == 1
    assert sen["rate_hz"] == pytest.approx(1000.0)  # per second of sim time
    assert sen["rate_wall_hz"] == pytest.approx(2000.0, rel=2e-3)
    assert sen["jitter_ms"] == pytest.approx(0.1, rel=0.02)  # dt 0.4/0.6 ms (+ the cut message)
    assert s["real_time_factor"] == pytest.approx(2.0, rel=2e-3)
    assert s["sim_time_s"] == pytest.approx(0.999)

    lat = s["latency_ms"]
    assert lat["count"] == 999  # tick 500 unanswered
    assert lat["p50"] == pytest.approx(0.3)
    assert lat["max"] == pytest.approx(1.5)
    assert lat["over_tick_period"] == 19  # k % 50 == 0 among 0..999, but 500 was never answered
    assert s["sensor_ticks_unanswered"] == 1
    assert s["commands_unmatched"] == 1
    assert s["sensor_ticks_republished"] == 0

    ctl = s["controller_tick_ms"]
    assert ctl["count"] == 1000 and ctl["deadline_misses"] == 10 and ctl["max"] == pytest.approx(0.6)
    assert s["replan_ms"]["count"] == 10 and s["replan_ms"]["deadline_misses"] == 1
    assert s["replan_ms"]["max"] == pytest.approx(60.0)
    assert s["estimator_ms"]["deadline_misses"] == 1
    assert s["deadline_misses"] == {"controller": 10, "replan": 1, "estimator": 1}

    assert s["unknown_channels"] == ["SOMEONE_ELSES"]
    assert s["channels"]["SOMEONE_ELSES"]["count"] == 100
    assert s["channels"]["SOMEONE_ELSES"]["rate_hz"] is None  # no utime to trust
    json.dumps(s)  # JSON-able as is


def test_a_republished_sensor_tick_restarts_its_latency_clock():
    mon = Monitor()
    for wall in (0.0, 0.1, 0.2):  # the sim repeats tick 0 every 0.1 s until answered
        mon.handle(lcm_util.SENSORS, synthlog.sensors_msg(0).encode(), wall)
    c = joint_command_t()
    mon.handle(lcm_util.COMMAND, c.encode(), 0.2005)
    s = mon.summary()
    assert s["latency_ms"]["max"] == pytest.approx(0.5)
    assert s["sensor_ticks_republished"] == 2 and s["sensor_ticks_unanswered"] == 0


def test_budgets_are_options_and_misses_follow_them():
    mon = Monitor(Budgets(controller_tick_ms=0.1))
    _stream(mon)
    assert mon.summary()["controller_tick_ms"]["deadline_misses"] == 1000  # every 0.2 ms tick now misses


def test_timing_report_message_mirrors_the_summary_and_is_nan_when_empty():
    empty = Monitor().report_msg(0.0)
    assert math.isnan(empty.latency_ms_p50) and empty.num_channels == 0
    timing_report_t.decode(empty.encode())
    mon = Monitor()
    _stream(mon, 200)
    m = timing_report_t.decode(mon.report_msg().encode())
    s = mon.summary()
    assert m.utime == 200 * 1000 - 1000
    assert list(m.channel) == list(s["channels"])
    i = m.channel.index(lcm_util.SENSORS)
    assert m.count[i] == 201 and m.rate_hz[i] == pytest.approx(1000.0)
    assert math.isnan(m.rate_hz[m.channel.index("SOMEONE_ELSES")])
    assert m.latency_ms_max == pytest.approx(1.5)
    assert m.controller_deadline_misses == 2 and m.replan_deadline_misses == 0
    lines = realtime_lines(s)
    assert any("real-time factor 2.00" in x for x in lines)
    assert any("2 of 200 over the 0.5 ms budget" in x for x in lines)


def test_offline_summary_of_a_log_uses_the_logger_timestamps(tmp_path):
    from services.monitor.node import summarize_log

    path = tmp_path / "lcm.log"
    events = synthlog.lockstep_events(400, rtf=4.0, latency_us=lambda k: 2000 if k == 9 else 100)
    lcmlog.write_events(path, events)
    s = summarize_log(path)
    assert s["real_time_factor"] == pytest.approx(4.0, rel=1e-2)
    assert s["latency_ms"]["count"] == 400 and s["latency_ms"]["over_tick_period"] == 1
    assert s["latency_ms"]["max"] == pytest.approx(2.0, abs=1e-3)
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "services.monitor", "--from-log", str(path), "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(out.read_text())["latency_ms"]["count"] == 400
    assert "real-time factor 4.0" in r.stderr


def test_monitor_node_publishes_reports_and_a_final_one_on_sigterm(tmp_path):
    url = lcm_util.unique_test_url()
    out = tmp_path / "timing.json"
    proc = subprocess.Popen([sys.executable, "-m", "services.monitor", "--lcm-url", url, "--period-s", "0.2",
                             "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip
    import lcm

    lc = lcm.LCM(url)
    reports: list = []
    lc.subscribe(lcm_util.TIMING_REPORT, lambda c, d: reports.append(timing_report_t.decode(d)))
    stop = threading.Event()

    def pump():
        while not stop.is_set():
            lc.handle_timeout(20)

    t = threading.Thread(target=pump, daemon=True)
    t.start()
    try:
        t_end = time.monotonic() + 30
        while not reports:  # the monitor is up once it reports
            assert proc.poll() is None and time.monotonic() < t_end, proc.stdout.read() if proc.poll() else ""
            time.sleep(0.05)
        n = 200
        for k in range(n):
            lc.publish(lcm_util.SENSORS, synthlog.sensors_msg(k).encode())
            c = joint_command_t()
            c.utime, c.sensor_tick = k * 1000, k
            lc.publish(lcm_util.COMMAND, c.encode())
            lc.publish(lcm_util.CONTROLLER_STATUS,
                       synthlog.controller_status_msg(k, 900.0 if k < 3 else 100.0).encode())  # fmt: skip
            time.sleep(0.0005)
        time.sleep(0.3)
        before = len(reports)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        time.sleep(0.3)
    finally:
        stop.set()
        t.join(timeout=2)
        if proc.poll() is None:
            proc.kill()
    log = proc.stdout.read()
    assert proc.returncode == 0, log
    assert len(reports) > before, "no final TIMING_REPORT after SIGTERM"
    final = reports[-1]
    i = final.channel.index(lcm_util.SENSORS)
    assert final.count[i] == n
    assert final.controller_deadline_misses == 3
    s = json.loads(out.read_text())
    assert s["latency_ms"]["count"] == n and s["controller_tick_ms"]["deadline_misses"] == 3
    assert np.isfinite(s["latency_ms"]["p99"])
    assert "real-time factor" in log
