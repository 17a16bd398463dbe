"""The report's gait-quality measures (report.gait_quality) on a synthetic ground-truth record with
known slips, yaw drift, toe roll and touchdown force."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.scenario.report import LogData, gait_quality

W = 1700.0  # body weight [N]


def _quat_yaw_pitch(yaw: float, pitch: float) -> tuple:
    """x y z w of Rz(yaw) Ry(pitch)."""
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    return (-sy * sp, cy * sp, sy * cp, cy * cp)


def _record() -> LogData:
    """2 s at 1 kHz. Left foot: standing the whole time, still. Right foot: in the air until 0.3 s,
    lands with one 10 BW tick among 0.5 BW ones, slides 15 mm and yaws 3 deg linearly from 0.4 s
    to 1.0 s, then (1.5 s to 1.8 s) rolls 0.2 rad onto its toe while its centre moves 40 mm, and
    lifts off at 1.8 s; a 20 ms gap at 1.0 s is a scuff inside the stance."""
    d = LogData()
    for k in range(2000):
        t = 0.001 * k
        d.gt_t.append(t)
        right_on = 0.3 <= t < 1.8 and not (1.0 <= t < 1.02)
        d.contact.append((True, right_on))
        s = min(max((t - 0.4) / 0.6, 0.0), 1.0)
        roll = min(max((t - 1.5) / 0.3, 0.0), 1.0)
        x = 0.5 + 0.015 * s + 0.04 * roll
        d.feet.append(((0.0, 0.1, 0.0), (x, -0.1, 0.0)))
        d.feet_quat.append((_quat_yaw_pitch(0.0, 0.0), _quat_yaw_pitch(math.radians(3.0) * s, 0.2 * roll)))
        fz_r = 0.0
        if right_on:
            fz_r = 10.0 * W if k == 310 else 0.5 * W
        d.feet_fz.append((W - fz_r if right_on else W, fz_r))
    return d


def test_slip_yaw_and_touchdown_peak_have_their_known_values():
    g = gait_quality(_record())
    assert g["body_weight_N"] == pytest.approx(W)
    assert g["stances"] == 2  # the 20 ms scuff does not split the right foot's stance
    left, right = sorted(g["per_stance"], key=lambda s: s["foot"])
    assert left["slip_m"] == 0.0 and left["yaw_drift_deg"] == 0.0
    assert "touchdown_peak_bw" not in left  # standing from the start: no touchdown
    # Settled at 0.4 s: the slide of 15 mm and 3 deg counts; the toe roll (tilt > 0.05 rad) does not,
    # except its first ~0.075 s (tilt below 0.05 rad: 10 mm more of centre motion).
    assert right["slip_m"] == pytest.approx(0.015 + 0.04 * 0.05 / 0.2, abs=2e-4)
    assert right["yaw_drift_deg"] == pytest.approx(3.0, abs=1e-6)
    # 5 ms mean around the 10 BW tick: (10 + 4 x 0.5) / 5 = 2.4 BW.
    assert right["touchdown_peak_bw"] == pytest.approx(2.4)
    assert g["slip_max_m"] == right["slip_m"]
    assert g["stances_over_slip_limit"] == 1 and g["stances_over_yaw_limit"] == 1
    assert g["touchdowns_over_peak_limit"] == 1


def test_no_ground_truth_gives_none():
    assert gait_quality(LogData()) is None
    assert np.isnan(gait_quality(_no_early_double_support())["body_weight_N"])


def _no_early_double_support() -> LogData:
    d = _record()
    d.contact = [(True, False)] * len(d.contact)
    return d
