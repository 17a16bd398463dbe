"""Estimator parts on synthetic data: attitude filter, base Kalman filter, contacts, bad input."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from services.common import atlas_model as am
from services.common.status import SERVICE_DEGRADED, SERVICE_OK
from services.estimator.attitude import AttitudeConfig, AttitudeFilter, matrix_to_quat, quat_to_matrix
from services.estimator.base_kf import GRAVITY_W, BaseKF
from services.estimator.contact import ContactConfig, FootContact
from services.estimator.core import Estimator, EstimatorConfig, SensorSample

DT = 0.001


def test_quaternion_round_trip_xyzw():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[3] >= 0 else -q
        R = quat_to_matrix(q)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.allclose(matrix_to_quat(R), q, atol=1e-12)
    # x y z w order: 90 deg about z
    s = math.sqrt(0.5)
    assert np.allclose(quat_to_matrix(np.array([0, 0, s, s])) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_attitude_estimates_gyro_bias_and_tracks_rotation():
    """Rotating body, biased noisy gyro, noisy orientation: bias and attitude converge."""
    rng = np.random.default_rng(1)
    bias = np.array([0.004, -0.003, 0.002])  # [rad/s]
    f = AttitudeFilter(AttitudeConfig())
    R_true = np.eye(3)
    f.reset(R_true)
    errs, rate_errs = [], []
    for k in range(20000):
        t = k * DT
        omega = np.array([0.2 * math.sin(t), 0.1 * math.cos(0.5 * t), 0.05])
        R_true = R_true @ pin.exp3(omega * DT)
        R_meas = R_true @ pin.exp3(rng.normal(0, 1e-3, 3))
        f.step(DT, omega + bias + rng.normal(0, 2e-3, 3), R_meas)
        errs.append(np.linalg.norm(pin.log3(f.R_world_pelvis.T @ R_true)))
        rate_errs.append(f.omega - omega)
    assert np.allclose(f.b_gyro, bias, atol=5e-4)
    assert np.mean(errs[-5000:]) < 5e-4  # the filter averages the 1 mrad measurement noise
    assert np.allclose(np.mean(rate_errs[-5000:], axis=0), 0.0, atol=5e-4)  # bias-free rate


def test_attitude_still_aid_converges_fast():
    bias = np.array([0.01, -0.02, 0.005])
    f = AttitudeFilter(AttitudeConfig(k_i=0.0))  # the standing-still aid alone
    f.reset(np.eye(3))
    for _ in range(3000):
        f.step(DT, bias, np.eye(3), still=True)
    assert np.allclose(f.b_gyro, bias, atol=1e-4)
    assert np.linalg.norm(f.omega) < 1e-4


def test_attitude_without_samples_dead_reckons():
    f = AttitudeFilter()
    f.reset(np.eye(3))
    w = np.array([0.0, 0.0, 0.5])
    f.step(DT, w, None)
    for _ in range(999):
        f.step(DT, None, None)  # gyro lost: hold the last rate
    assert np.allclose(pin.log3(f.R_world_pelvis), [0, 0, 0.5], atol=1e-6)


def test_base_kf_point_with_known_acceleration():
    """No measurements: the prediction integrates a = R f + g exactly (p = a t^2 / 2)."""
    kf = BaseKF()
    kf.reset(np.zeros(3))
    a_W = np.array([0.3, -0.2, 0.1])
    R = pin.exp3(np.array([0.1, -0.2, 0.7]))
    f = R.T @ (a_W - GRAVITY_W)  # specific force in the body frame
    T = 2.0
    for _ in range(int(T / DT)):
        kf.predict(DT, R, f)
    assert np.allclose(kf.p_W, 0.5 * a_W * T**2, atol=1e-9)
    assert np.allclose(kf.v_W, a_W * T, atol=1e-9)


def test_base_kf_fixed_point_estimates_accelerometer_bias():
    """A point at rest measured by position/velocity: the accelerometer bias is identified."""
    rng = np.random.default_rng(2)
    kf = BaseKF()
    p0 = np.array([1.0, 2.0, 0.8])
    kf.reset(p0)
    b_a = np.array([0.05, -0.04, 0.03])  # [m/s^2], body frame
    R = pin.exp3(np.array([0.0, 0.0, 0.4]))
    f = R.T @ (-GRAVITY_W) + b_a
    for _ in range(20000):
        kf.predict(DT, R, f + rng.normal(0, 0.03, 3))
        kf.update(p0 + rng.normal(0, 1e-3, 3), rng.normal(0, 0.01, 3))
    assert np.allclose(kf.b_a, b_a, atol=0.01)
    assert np.allclose(kf.p_W, p0, atol=1e-3)
    assert np.all(np.isfinite(kf.kf.P)) and np.all(np.linalg.eigvalsh(kf.kf.P) > 0)


def test_contact_hysteresis():
    c = FootContact(ContactConfig(fz_on_n=150, fz_off_n=60))
    seq = [0, 100, 149, 151, 100, 61, 59, 100, 160]
    out = []
    for fz in seq:
        c.update(fz)
        out.append(c.contact)
    assert out == [False, False, False, True, True, True, False, False, True]
    with pytest.raises(ValueError, match="fz_off_n"):
        FootContact(ContactConfig(fz_on_n=50, fz_off_n=60))


def test_contact_stuck_and_nan_detection():
    c = FootContact(ContactConfig(stuck_ticks=5))
    w = np.array([1.0, 2.0, 800.0, 0.1, 0.2, 0.3])
    assert all(c.check(w) for _ in range(5))
    assert not c.check(w) and c.stuck
    assert c.check(w + 1e-3) and not c.stuck  # a live reading again
    assert not c.check(np.array([0, 0, np.nan, 0, 0, 0.0])) and not c.stuck
    z = np.zeros(6)
    assert all(c.check(z) for _ in range(50))  # exact zeros: a foot in the air without noise


# ---------------------------------------------------------------------- whole estimator, synthetic
def _standing_sample(k: int, rng, gyro_bias=np.zeros(3), fz=(850.0, 850.0)) -> SensorSample:
    q0 = am.nominal_configuration()
    w = np.zeros((2, 6))
    w[:, 2] = np.asarray(fz) + rng.normal(0, 2.0, 2)
    w[:, [0, 1, 3, 4, 5]] = rng.normal(0, 0.2, (2, 5))
    quat = matrix_to_quat(pin.exp3(rng.normal(0, 1e-3, 3)))
    return SensorSample(
        utime=k * 1000, tick=k, num_joints=am.NUM_JOINTS,
        q_measured=q0[7:] + rng.normal(0, 2e-4, am.NUM_JOINTS), v_measured=rng.normal(0, 5e-3, am.NUM_JOINTS),
        tau_measured=np.zeros(am.NUM_JOINTS), quat_world_imu=quat,
        angular_velocity_imu=gyro_bias + rng.normal(0, 2e-3, 3),
        linear_acceleration_imu=np.array([0, 0, 9.81]) + rng.normal(0, 0.03, 3), wrench_foot_ft=w)


def _run(est, n, rng, start=0, **kw):
    out = []
    for k in range(start, start + n):
        out.append(est.step(_standing_sample(k, rng, **kw)))
    return out


def test_initial_state_is_standing_on_the_ground():
    rng = np.random.default_rng(3)
    est = Estimator(EstimatorConfig(initial_x=1.5, initial_y=-0.5))
    st, status = est.step(_standing_sample(0, rng))
    q0 = am.nominal_configuration()
    assert st is not None and st.source == "estimated" and st.tick == 0 and st.utime == 0
    assert np.allclose(st.q[:3], [1.5, -0.5, q0[2]], atol=2e-3)
    assert np.allclose(st.q[7:], q0[7:], atol=1e-3)
    assert np.allclose(est.p_W_foot[:, 2], 0.0, atol=2e-3)  # soles on z = 0
    assert np.all(st.contact) and status.status == SERVICE_OK
    st.validate()


def test_synthetic_stand_stays_put_and_bias_is_learned():
    rng = np.random.default_rng(4)
    bias = np.array([0.003, -0.004, 0.002])
    est = Estimator()
    res = _run(est, 5000, rng, gyro_bias=bias)
    st, status = res[-1]
    q0 = am.nominal_configuration()
    assert np.linalg.norm(st.q[:3] - q0[:3]) < 3e-3
    assert np.linalg.norm(st.v[:3]) < 0.02
    assert np.allclose(est.attitude.b_gyro, bias, atol=1e-3)
    assert status.status == SERVICE_OK and status.counters["published"] == 5000


def test_wrong_joint_count_is_rejected_and_counted():
    rng = np.random.default_rng(5)
    est = Estimator()
    _run(est, 100, rng)
    bad = _standing_sample(100, rng)
    bad.num_joints = 29
    bad.q_measured = bad.q_measured[:29]
    st, status = est.step(bad)
    assert status.counters["rejected_joint_count"] == 1 and status.status == SERVICE_DEGRADED
    assert "num_joints=29" in status.message
    assert st is not None and st.tick == 100 and np.all(np.isfinite(st.q)) and np.all(np.isfinite(st.v))
    st2, _ = est.step(_standing_sample(101, rng))
    assert np.linalg.norm(st2.q[:3] - st.q[:3]) < 1e-3
    # wrong count before initialization: nothing to dead-reckon from
    est2 = Estimator()
    st, status = est2.step(bad)
    assert st is None and status.counters["rejected_joint_count"] == 1 and status.status == 2


def test_stale_and_malformed_samples_are_rejected():
    rng = np.random.default_rng(6)
    est = Estimator()
    _run(est, 10, rng)
    st, status = est.step(_standing_sample(5, rng))
    assert st is None and status.counters["rejected_stale"] == 1
    last, _ = est.step(_standing_sample(10, rng))
    again, status = est.step(_standing_sample(10, rng))  # the sim's startup republish of a tick
    assert again is last and status.counters["repeated"] == 1 and status.counters["rejected_stale"] == 1
    st, status = est.step(object())
    assert st is None and status.counters["rejected_malformed"] == 1


@pytest.mark.parametrize("field", ["q_measured", "v_measured", "quat_world_imu", "angular_velocity_imu",
                                   "linear_acceleration_imu", "wrench_foot_ft"])
def test_nan_inputs_never_produce_nan_output(field):
    rng = np.random.default_rng(7)
    est = Estimator()
    _run(est, 500, rng)
    for k in range(500, 700):
        s = _standing_sample(k, rng)
        a = getattr(s, field).copy()
        a.reshape(-1)[[0, -1]] = [np.nan, np.inf]
        setattr(s, field, a)
        st, status = est.step(s)
        assert st is not None and np.all(np.isfinite(st.q)) and np.all(np.isfinite(st.v))
        assert np.all(np.isfinite(st.force_z))
        assert status.status == SERVICE_DEGRADED
    assert np.linalg.norm(st.q[:3] - am.nominal_configuration()[:3]) < 0.01
    assert np.all(st.contact)  # the F/T fallback keeps both feet loaded
    _, status = _run(est, 200, rng, start=700)[-1]
    assert status.status == SERVICE_OK  # recovers after degraded_hold_s


def test_missing_messages_are_counted_and_bridged():
    rng = np.random.default_rng(8)
    est = Estimator()
    _run(est, 500, rng)
    st, status = est.step(_standing_sample(530, rng))  # ticks 500..529 missing
    assert status.counters["sensor_gaps"] == 1 and status.counters["missed_ticks"] == 30
    assert status.status == SERVICE_DEGRADED and "missing" in status.message
    assert st.tick == 530 and np.linalg.norm(st.q[:3] - am.nominal_configuration()[:3]) < 5e-3
    st, status = est.step(_standing_sample(2000, rng))  # 1.5 s: longer than max_gap_s
    assert status.counters["resets"] == 1 and np.all(np.isfinite(st.q))


def test_stuck_foot_sensor_is_flagged_and_replaced():
    rng = np.random.default_rng(9)
    est = Estimator()
    _run(est, 300, rng)
    stuck = _standing_sample(300, rng).wrench_foot_ft[1].copy()
    stuck[2] = 5.0  # stuck at an unloaded reading while the foot carries half the weight
    for k in range(300, 600):
        s = _standing_sample(k, rng)
        s.wrench_foot_ft[1] = stuck
        st, status = est.step(s)
    assert status.counters["ft_stuck_right"] > 0 and "stuck" in status.message
    assert status.status == SERVICE_DEGRADED
    assert st.contact[1] and 600 < st.force_z[1] < 1100  # weight minus the other foot
    assert np.linalg.norm(st.q[:3] - am.nominal_configuration()[:3]) < 5e-3
