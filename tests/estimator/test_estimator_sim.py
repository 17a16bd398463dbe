"""The estimator on recorded simulator runs (sensor noise ON) against the simulator's ground truth.

Logs are recorded in process with sim.core.AtlasSim on first use and cached under
build/estimator_logs/ (estimator_logs.py). The walking check runs on the walking log given by
$ESTIMATOR_WALK_LOG (an .npz in the estimator_logs format, or an LCM log with ATLAS_SENSORS and
ATLAS_GROUND_TRUTH, e.g. a scenario run's lcm.log), else build/estimator_logs/walk.{npz,lcmlog} if
present, else a walk recorded in process (services.scenario.inproc.run_walk: the flat scenario's
$ESTIMATOR_WALK_STEPS footsteps, 24 by default (10.8 m, issue 6's 10 m walk), ~60 s to record, then
cached).
"""

from __future__ import annotations

import os
from pathlib import Path

import estimator_logs as L
import numpy as np
import pytest

from services.common.status import SERVICE_DEGRADED, SERVICE_OK
from services.estimator.contact import ContactConfig
from services.estimator.core import Estimator, EstimatorConfig, SensorSample

SETTLE = 20  # ticks: the first samples, before the feet have loaded, are not scored


def _sim_available() -> str | None:
    try:
        import sim.core  # noqa: F401
    except Exception as e:  # the simulator is another engineer's part; say why we skip
        return f"sim.core not importable: {e}"
    return None


needs_sim = pytest.mark.skipif(_sim_available() is not None, reason=str(_sim_available()))


@pytest.fixture(scope="module")
def logs():
    cache: dict[str, dict] = {}

    def get(name):
        if name not in cache:
            cache[name] = L.load(name)
            assert not cache[name]["gt_fell"].any(), f"scenario {name}: the robot fell while recording"
        return cache[name]

    return get


@pytest.fixture(scope="module")
def runs(logs):
    cache: dict[str, tuple] = {}

    def get(name):
        if name not in cache:
            res = L.run_estimator(logs(name))
            cache[name] = (res, L.errors(logs(name), res, skip=SETTLE))
        return cache[name]

    return get


@needs_sim
def test_standing_drift_below_1cm_over_10s(logs, runs):
    log = logs("stand")
    assert log["utime"][-1] >= 10_000_000
    res, err = runs("stand")
    assert err["drift_max_m"] < 0.01, err
    assert err["height_abs_max_m"] < 0.01, err  # absolute: the soles started on z = 0
    assert err["velocity_rmse_mps"] < 0.01, err
    assert err["attitude_max_rad"] < 5e-3, err
    assert err["omega_rmse_radps"] < 5e-3, err  # gyro noise is 2e-3 per axis; the bias is removed
    assert np.all(res["status"][SETTLE:] == SERVICE_OK)
    assert np.array_equal(res["contact"][SETTLE:], log["gt_contact"][SETTLE:])
    assert np.all(np.abs(res["force_z"][SETTLE:] - log["gt_wrench"][SETTLE:, :, 2]) < 30.0)


@needs_sim
@pytest.mark.parametrize("name", ["sway", "push"])
def test_scripted_motion_tracked(logs, runs, name):
    """Swaying by PD setpoints (5 cm sideways, 3 cm down) and a pushed stand."""
    log = logs(name)
    res, err = runs(name)
    moved = np.ptp(log["gt_q"][:, :3], axis=0).max()
    assert moved > 0.015, f"{name}: the pelvis moved only {moved:.3f} m: not a motion test"
    assert err["drift_max_m"] < 0.01, err
    assert err["velocity_rmse_mps"] < 0.02, err
    assert err["attitude_max_rad"] < 5e-3, err
    assert np.all(np.isfinite(res["q"])) and np.all(np.isfinite(res["v"]))


@needs_sim
def test_contact_switching_reanchors_the_feet(logs):
    """Wide weight shift with contact thresholds that make each foot lift off and touch down
    again (it stays on the ground): the re-anchored footholds must not make the estimate drift."""
    log = logs("shift")
    cfg = EstimatorConfig(contact=ContactConfig(fz_on_n=500.0, fz_off_n=300.0))
    res = L.run_estimator(log, Estimator(cfg))
    err = L.errors(log, res, skip=SETTLE)
    counters = res["statuses"][-1].counters
    assert counters["touchdowns_left"] >= 3 and counters["touchdowns_right"] >= 3, counters
    assert not res["contact"][SETTLE:].all(axis=1).all()  # there were single-support phases
    assert err["drift_max_m"] < 0.01, err
    assert err["velocity_rmse_mps"] < 0.02, err


@needs_sim
def test_bad_input_on_a_sim_log_degrades_gracefully(logs):
    """NaN IMU and encoder samples, 25 missing sensor messages, a right F/T sensor stuck for 2 s."""
    log = logs("sway")
    stuck = {}

    def corrupt(k, s: SensorSample):
        if k % 500 == 250:  # a burst of NaN every 0.5 s
            s.angular_velocity_imu = np.full(3, np.nan)
            s.linear_acceleration_imu = np.array([np.nan, 0.0, np.inf])
        if k % 700 == 350:
            s.q_measured = s.q_measured.copy()
            s.q_measured[am_index("l_leg_kny")] = np.nan
        if 3000 <= k < 3025:
            return None  # no sensor message for 25 ticks
        if 5000 <= k < 7000:
            stuck.setdefault("w", s.wrench_foot_ft[1].copy())
            s.wrench_foot_ft = s.wrench_foot_ft.copy()
            s.wrench_foot_ft[1] = stuck["w"]
        return s

    res = L.run_estimator(log, corrupt=corrupt)
    err = L.errors(log, _fill_missing(res), skip=SETTLE)
    st = res["statuses"]
    c = st[-1].counters
    assert c["imu_invalid"] >= 19 and c["joint_invalid"] >= 13, c
    assert c["sensor_gaps"] == 1 and c["missed_ticks"] == 25, c
    assert c["ft_stuck_right"] > 1900, c
    published = ~np.isnan(res["q"][:, 0])
    assert published.sum() == len(log["utime"]) - 25
    assert np.all(np.isfinite(res["q"][published])) and np.all(np.isfinite(res["v"][published]))
    assert np.all(np.isfinite(res["force_z"][published]))
    assert res["status"][3025] == SERVICE_DEGRADED and res["status"][6000] == SERVICE_DEGRADED
    assert "stuck" in st[6000 - 25].message
    assert res["contact"][5100:7000, 1].all()  # the fallback force keeps the right foot in stance
    assert err["drift_max_m"] < 0.015, err
    assert err["velocity_rmse_mps"] < 0.05, err


def am_index(name: str) -> int:
    from services.common import atlas_model as am

    return am.JOINT_INDEX[name]


def _fill_missing(res):
    """Hold the last state over ticks without one (for scoring only)."""
    out = dict(res)
    for key in ("q", "v"):
        a = res[key].copy()
        for k in range(1, len(a)):
            if np.isnan(a[k, 0]):
                a[k] = a[k - 1]
        out[key] = a
    return out


def _walk_log_path() -> Path | None:
    env = os.environ.get("ESTIMATOR_WALK_LOG")
    if env:
        return Path(env)
    for name in ("walk.npz", "walk.lcmlog"):
        p = L.CACHE / name
        if p.exists():
            return p
    return None


@pytest.fixture(scope="module")
def walk_log():
    path = _walk_log_path()
    if path is None:
        steps = int(os.environ.get("ESTIMATOR_WALK_STEPS", "24"))
        return f"in-process walk, {steps} steps", L.load_walk(steps)
    if path.suffix == ".npz":
        with np.load(path) as f:
            return str(path), dict(f)
    return str(path), L.load_lcm_log(path)


@needs_sim
def test_walking_accuracy(walk_log):
    """Issue 6 walking check: horizontal RMSE (relative to the start) < 5 cm, height < 2 cm,
    velocity RMSE < 0.1 m/s, on a walking run over 10 m (24 x 0.45 m steps by default) with sensor
    noise on."""
    name, log = walk_log
    assert len(log["utime"]) > 1000, f"{name}: only {len(log['utime'])} paired ticks"
    assert not log["gt_fell"].any(), f"{name}: the robot fell"
    res = L.run_estimator(log)
    err = L.errors(log, res, skip=SETTLE)
    assert err["distance_m"] > 10.0, f"{name}: the robot walked {err['distance_m']:.2f} m only"
    assert err["horizontal_rmse_m"] < 0.05, err
    assert err["height_rmse_m"] < 0.02, err
    assert err["velocity_rmse_mps"] < 0.1, err
    assert np.all(np.isfinite(res["q"])) and np.all(np.isfinite(res["v"]))
    counters = res["statuses"][-1].counters
    assert counters["touchdowns_left"] + counters["touchdowns_right"] >= 10, counters
    # the published contact flags follow the true foot contacts (hysteresis lag and light
    # scuffs aside) and the published normal forces the true ones
    assert (res["contact"][SETTLE:] == log["gt_contact"][SETTLE:]).mean() > 0.95
    fz_err = np.abs(res["force_z"][SETTLE:] - log["gt_wrench"][SETTLE:, :, 2])
    assert np.median(fz_err) < 10.0, np.median(fz_err)


@needs_sim
@pytest.mark.parametrize("cop", [False, True])
def test_fast_path_matches_reference_on_the_walk(walk_log, cop):
    """The compiled fast path (EstimatorConfig.fast_path, the default) gives the reference's
    (filterpy + pinocchio) states to round-off over the whole walking log (touchdowns, lift-offs,
    anchors at the sole centre or at the CoP)."""
    _, log = walk_log
    ref, new = (L.run_estimator(log, Estimator(EstimatorConfig(fast_path=f, anchor_at_cop=cop)))
                for f in (False, True))
    for key in ("q", "v"):
        assert np.abs(ref[key] - new[key]).max() < 1e-12, key
    assert np.abs(ref["force_z"] - new["force_z"]).max() < 1e-9  # [N]
    assert np.array_equal(ref["contact"], new["contact"]) and np.array_equal(ref["status"], new["status"])
    assert ref["statuses"][-1].counters == new["statuses"][-1].counters


@needs_sim
def test_rolling_feet_are_anchored_at_their_centre_of_pressure():
    """Heel strike and toe push-off (II-E; the long_steps options, 0.8 m steps): a rolling stance foot
    keeps its CoP still, not its sole centre. Anchored at the F/T CoP the estimate stays within
    1.5 cm RMSE; anchored at the sole centre it is several times worse (2 cm when measured).
    The walk's double supports last 0.25 s (the long steps use 0.1 s): the trailing foot then rolls
    onto its toe slowly while it still carries weight, a stance foot that rolls while loaded (with
    0.1 s it rolls little while loaded and both anchors give ~2 mm); the last step brings the feet
    together (it lands flat)."""
    from services.common.pin_model import nominal_sole_xy
    from services.footsteps.core import straight
    from services.scenario.inproc import InprocWalk, run_walk

    rec = []
    start_x = float(nominal_sole_xy()[0][0])
    # the stance foot's whole velocity damped (gains.stance_foot_damping "all"): with the default
    # slip-only damping this walk of long double supports falls after 3-4 footsteps
    walk = InprocWalk(straight(6, 0.8, 0.22, start_x=start_x), 0.8, 0.25, True, noise=True, seed=1,
                      controller={"gains": {"stance_foot_damping": "all"}})
    res = run_walk(walk, record=lambda s, g: rec.append((s, g.q.copy())))
    assert not res.fell and len(res.touchdowns) >= 6
    rmse = {}
    for cop in (False, True):
        est = Estimator(EstimatorConfig(anchor_at_cop=cop))
        err = []
        for s, q in rec:
            st, _ = est.step(s)
            assert st is not None and np.all(np.isfinite(st.q))
            err.append(np.asarray(st.q[:2]) - q[:2])
        e = np.asarray(err)[SETTLE:]
        rmse[cop] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    assert rmse[True] < 0.015, rmse
    assert rmse[True] < 0.5 * rmse[False], rmse


@needs_sim
def test_frozen_imu_is_detected_and_not_integrated(walk_log):
    """The IMU's readings frozen for 0.2 s, at five moments of the walk: each freeze is flagged
    after imu_frozen_ticks and its rate and specific force are not used, and the worst drift and
    height error over the five are smaller than when the frozen values are integrated. The frozen
    orientation stays a measurement either way; with the check the pelvis rate comes from the
    stance leg's kinematics instead of the frozen gyro (a held rate made the planted foot look as
    if it slid, released its anchor and let the height drift)."""
    name, log = walk_log
    ticks = 200
    worst = {True: {}, False: {}}
    for start in (2000, 3000, 4000, 5000, 6000):
        frozen = {}

        def freeze(k, s: SensorSample, start=start, frozen=frozen):
            if start <= k < start + ticks:
                f = frozen.setdefault("imu", (s.quat_world_imu.copy(), s.angular_velocity_imu.copy(),
                                              s.linear_acceleration_imu.copy()))
                s.quat_world_imu, s.angular_velocity_imu, s.linear_acceleration_imu = (a.copy() for a in f)
            return s

        for check in (True, False):
            frozen.clear()
            est = Estimator() if check else Estimator(EstimatorConfig(imu_frozen_ticks=10**9))
            res = L.run_estimator(log, est, corrupt=freeze)
            sl = slice(start, start + ticks + 100)
            part = {k: (v[sl] if isinstance(v, np.ndarray) and len(v) == len(log["utime"]) else v)
                    for k, v in log.items()}
            sub = {k: (v[sl] if isinstance(v, np.ndarray) and len(v) == len(log["utime"]) else v)
                   for k, v in res.items()}
            err = L.errors(part, sub, skip=0)
            for key in ("drift_max_m", "height_abs_max_m", "attitude_max_rad"):
                worst[check][key] = max(worst[check].get(key, 0.0), err[key])
            if check:
                c = res["statuses"][-1].counters
                assert c["imu_frozen"] == ticks - EstimatorConfig().imu_frozen_ticks, (start, c)
    ok, integrated = worst[True], worst[False]
    assert ok["drift_max_m"] < integrated["drift_max_m"], worst
    assert ok["height_abs_max_m"] < 0.6 * integrated["height_abs_max_m"], worst
    assert ok["attitude_max_rad"] < integrated["attitude_max_rad"] + 1e-3, worst
