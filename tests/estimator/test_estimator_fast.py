"""The compiled fast path (services/estimator/fast.py, EstimatorConfig.fast_path) against the plain
reference (filterpy, pinocchio): kernel by kernel, and whole estimator runs on synthetic and
recorded sensor sequences (good and corrupted), the same states to round-off (1e-12)."""

from __future__ import annotations

import estimator_logs as L
import numpy as np
import pinocchio as pin
import pytest
from filterpy.kalman import KalmanFilter

from services.estimator import fast
from services.estimator.attitude import AttitudeConfig, AttitudeFilter, matrix_to_quat, quat_to_matrix
from services.estimator.base_kf import BaseKF
from services.estimator.contact import ContactConfig
from services.estimator.core import Estimator, estimator_config

TOL = 1e-12


def _rotvecs(rng, n=200):
    for scale in (0.0, 1e-9, 1e-5, 1e-4, 1.2e-4, 1e-3, 0.1, 1.0, 3.0, np.pi - 1e-3, np.pi - 1e-7):
        for _ in range(n):
            w = rng.normal(size=3)
            yield w * (scale / np.linalg.norm(w))


def test_so3_kernels_match_pinocchio():
    rng = np.random.default_rng(0)
    R, e, q = np.empty((3, 3)), np.empty(3), np.empty(4)
    for w in _rotvecs(rng):
        fast.exp3(w, R)
        assert np.abs(R - pin.exp3(w)).max() <= 1e-14
        Rp = pin.exp3(w)
        fast.log3(Rp, e)
        # log3 near pi is ill-conditioned (d theta / d trace ~ 1 / sin theta)
        assert np.abs(e - pin.log3(Rp)).max() <= (1e-13 if np.linalg.norm(w) <= 3.0 else 1e-9)
        fast.matrix_to_quat(Rp, q)
        assert np.abs(q - matrix_to_quat(Rp)).max() <= 1e-14
        qq = rng.normal(size=4)
        fast.quat_to_matrix(qq, R)
        assert np.abs(R - quat_to_matrix(qq)).max() <= 1e-14


def test_leg_kinematics_match_pinocchio():
    from services.common.pin_model import load_model, sole_frame_ids

    model, ids = load_model(), sole_frame_ids()
    data = model.createData()
    legs = fast.LegKinematics(model, ids)
    rng = np.random.default_rng(1)
    p, R, v, w = np.empty((2, 3)), np.empty((2, 3, 3)), np.empty((2, 3)), np.empty((2, 3))
    for _ in range(100):
        qj, vj, om = rng.normal(0, 0.7, 30), rng.normal(0, 2, 30), rng.normal(0, 1, 3)
        qf = pin.neutral(model)
        qf[7:] = qj
        vf = np.concatenate([np.zeros(3), om, vj])
        pin.forwardKinematics(model, data, qf, vf)
        legs(qj, vj, om, p, R, v, w)
        for i, fid in enumerate(ids):
            pin.updateFramePlacement(model, data, fid)
            m = pin.getFrameVelocity(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            assert np.abs(p[i] - data.oMf[fid].translation).max() < 1e-14
            assert np.abs(R[i] - data.oMf[fid].rotation).max() < 1e-14
            assert np.abs(v[i] - m.linear).max() < 1e-13 and np.abs(w[i] - m.angular).max() < 1e-13


def test_kf_kernels_match_filterpy():
    rng = np.random.default_rng(2)
    for m in (6, 3):
        ref = KalmanFilter(dim_x=9, dim_z=m, dim_u=3)
        A = rng.normal(size=(9, 9))
        ref.P = A @ A.T * 1e-3 + np.eye(9) * 1e-6
        ref.x = rng.normal(size=(9, 1))
        x, P = ref.x.copy(), ref.P.copy()
        F, B = np.eye(9) + 0.01 * rng.normal(size=(9, 9)), rng.normal(size=(9, 3))
        Q = np.diag(rng.uniform(0, 1e-4, 9))
        H = np.zeros((m, 9))
        H[:, 6 - m:6] = np.eye(m)  # [p, v] or v alone, as BaseKF measures
        Rm = np.diag(rng.uniform(1e-5, 1e-3, m))
        for _ in range(50):
            u, z = rng.normal(size=(3, 1)), rng.normal(size=(m, 1))
            ref.predict(u=u, B=B, F=F, Q=Q)
            fast.kf_predict(x, P, F, B, u, Q, np.empty((9, 9)))
            ref.update(z, R=Rm, H=H)
            fast.kf_update(x, P, z, H, Rm)
            assert np.abs(x - ref.x).max() < TOL and np.abs(P - ref.P).max() < TOL


def test_base_kf_and_attitude_fast_match_reference():
    rng = np.random.default_rng(3)
    kfs = [BaseKF(fast=f) for f in (False, True)]
    atts = [AttitudeFilter(AttitudeConfig(), fast=f) for f in (False, True)]
    R0 = pin.exp3(rng.normal(0, 0.1, 3))
    for a in atts:
        a.reset(R0, np.array([0.01, -0.02, 0.005]))
    for k in range(600):
        gyro = None if k % 97 == 5 else rng.normal(0, 0.3, 3)
        R_meas = None if k % 89 == 7 else pin.exp3(rng.normal(0, 0.1, 3))
        rate_err = rng.normal(0, 1e-3, 3) if k % 2 else None
        for a in atts:
            a.step(0.001 * (1 + k % 3), gyro, R_meas, still=k % 5 < 2, rate_error=rate_err)
        assert np.abs(atts[0].R_world_pelvis - atts[1].R_world_pelvis).max() < TOL
        assert np.abs(atts[0].b_gyro - atts[1].b_gyro).max() < TOL
        assert np.abs(atts[0].omega - atts[1].omega).max() < TOL
        f = None if k % 53 == 3 else np.array([0, 0, 9.81]) + rng.normal(0, 1, 3)
        for b in kfs:
            b.predict(0.001, atts[0].R_world_pelvis, f, q_scale=1.0 if f is not None else 100.0)
            if k % 4 == 1:
                b.update_velocity(np.full(3, 0.01 * k))
            elif k % 4:
                b.update(np.array([0.1, 0.2, 0.8]), np.zeros(3))
        assert np.abs(kfs[0].kf.x - kfs[1].kf.x).max() < TOL
        assert np.abs(kfs[0].kf.P - kfs[1].kf.P).max() < TOL


def _compare_runs(samples, **cfg):
    """Both paths over the same samples; returns the largest |q|, |v|, |force_z| difference."""
    ref = Estimator(estimator_config(fast_path=False, **cfg))
    new = Estimator(estimator_config(fast_path=True, **cfg))
    worst, n = 0.0, 0
    for s in samples:
        a, sa = ref.step(s)
        b, sb = new.step(s)
        assert (a is None) == (b is None) and sa.status == sb.status and sa.counters == sb.counters
        if a is not None:
            n += 1
            assert np.array_equal(a.contact, b.contact) and (a.utime, a.tick) == (b.utime, b.tick)
            worst = max(worst, np.abs(a.q - b.q).max(), np.abs(a.v - b.v).max(),
                        np.abs(a.force_z - b.force_z).max() * 1e-3)  # force in kN
    assert np.abs(ref.base.kf.P - new.base.kf.P).max() < TOL
    assert n > 0
    return worst


def test_fast_path_matches_reference_on_synthetic_standing():
    from services.bench.estimator_bench import _samples

    assert _compare_runs(_samples(1500)) < TOL


def _corrupt(k, s):
    if k % 500 == 250:
        s.angular_velocity_imu = np.full(3, np.nan)
        s.linear_acceleration_imu = np.array([np.nan, 0.0, np.inf])
    if k % 700 == 350:
        s.q_measured = s.q_measured.copy()
        s.q_measured[5] = np.nan
    if k % 900 == 450:
        s.quat_world_imu = np.array([0.0, 0.0, 0.0, 2.0])
    if 3000 <= k < 3025 or 4000 <= k < 4200:
        return None  # missing messages: a short gap and one beyond max_gap_s
    if 5000 <= k < 6000:
        s.wrench_foot_ft = s.wrench_foot_ft.copy()
        s.wrench_foot_ft[1] = 400.0
    return s


def _sim_or_skip():
    try:
        import sim.core  # noqa: F401
    except Exception as e:
        pytest.skip(f"sim.core not importable: {e}")


@pytest.mark.parametrize("name,corrupted,cfg", [
    ("sway", True, {}),
    ("shift", False, {"contact": ContactConfig(fz_on_n=500.0, fz_off_n=300.0)}),
    ("shift", False, {"anchor_at_cop": True, "joint_velocity_cutoff_hz": 50.0,
                      "contact": ContactConfig(fz_on_n=500.0, fz_off_n=300.0)}),
])
def test_fast_path_matches_reference_on_sim_logs(name, corrupted, cfg):
    """Recorded simulator runs (noise on): a sway with NaN bursts, gaps, a stuck F/T sensor; a wide
    weight shift with lift-offs and touchdowns (sole-centre and CoP anchors)."""
    _sim_or_skip()
    log = L.load(name)
    samples = L.samples(log)
    if corrupted:
        samples = (c for c in (_corrupt(k, s) for k, s in enumerate(samples)) if c is not None)
    assert _compare_runs(samples, **cfg) < TOL
