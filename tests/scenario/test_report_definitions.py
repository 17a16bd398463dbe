"""The report's walking fields (report.compute_report) on a synthetic ground-truth record with known
answers: the speed over the walking window, none for a fall, footholds that must settle, and the
step length along the feet while the pelvis yaws."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from services.scenario.report import LogData, compute_report


def _quat_yaw(yaw: float) -> tuple:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _walk(last_touch_ticks: int = 0) -> LogData:
    """4 s at 1 kHz. The pelvis stands still for 1 s, walks 1.5 m in x at 0.75 m/s from 1 s to 3 s
    (yawing +-0.2 rad as it goes), then stands still. Right foot steps 0.8 m (air 1.0-1.5 s), left
    foot 1.5 m (air 2.0-2.5 s) and, with `last_touch_ticks`, the right foot lifts again at 3.5 s and
    touches for that many ticks at the log's end."""
    d = LogData()
    n = 4000
    for k in range(n):
        t = 0.001 * k
        d.gt_t.append(t)
        d.gt_tick.append(k)
        x = 0.75 * min(max(t - 1.0, 0.0), 2.0)
        d.pelvis.append((x, 0.0, 0.9))
        d.yaw.append(0.2 * math.cos(2 * math.pi * t))  # -0.2 rad at both touchdowns
        d.pelvis_height.append(0.9)
        d.non_foot_contact.append(False)
        right_air = 1.0 <= t < 1.5 or (last_touch_ticks and 3.5 <= t < 4.0 - 0.001 * last_touch_ticks)
        left_air = 2.0 <= t < 2.5
        xr = 0.0 if t < 1.25 else 0.8
        xl = 0.0 if t < 2.25 else 1.5
        d.contact.append((not left_air, not right_air))
        d.feet.append(((xl, 0.11, 0.0), (xr, -0.11, 0.0)))
        d.feet_quat.append((_quat_yaw(0.0), _quat_yaw(0.0)))
        d.feet_fz.append((800.0, 800.0))
    steps = [SimpleNamespace(foot=1, p_world_sole=(0.8, -0.11, 0.0)),
             SimpleNamespace(foot=0, p_world_sole=(1.5, 0.11, 0.0))]
    d.footstep_plans.append(SimpleNamespace(steps=steps))
    return d


def _report(d: LogData) -> dict:
    return compute_report(d, "synthetic", "flat", "ground_truth", 1.0, "x.log", [])


def test_walking_fields_have_their_known_values():
    r = _report(_walk())
    assert r["fell"] is False
    assert r["steps_planned"] == 2 and r["steps_completed"] == 2
    assert r["distance_m"] == pytest.approx(1.5)
    # walked from the first lift-off (1.0 s) to the last touchdown (2.5 s): 0.75 m/s, not 1.5 m / 1.5 s
    assert r["avg_speed_mps"] == pytest.approx(0.75, rel=2e-3)
    # along the feet (both soles at yaw 0): the right foot's 0.8 m (the left's 0.7 m); along the
    # pelvis's heading, yawed 0.2 rad then, it would read 0.8 cos 0.2 = 0.784 m
    assert r["max_step_length_m"] == pytest.approx(0.8)


def test_a_touch_in_the_logs_last_ticks_is_not_a_step():
    r = _report(_walk(last_touch_ticks=11))
    assert r["steps_completed"] == 2  # the 11 ms touch at the end counts for nothing
    assert r["avg_speed_mps"] == pytest.approx(0.75, rel=2e-3)  # the walk still ends at 2.5 s


def test_a_run_that_fell_has_no_speed():
    d = _walk()
    d.pelvis_height[-1] = 0.3
    r = _report(d)
    assert r["fell"] is True and r["avg_speed_mps"] is None
    assert r["distance_m"] == pytest.approx(1.5)
