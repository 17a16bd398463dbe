"""The estimator's LCM shell in process (memq://): one ATLAS_STATE and ESTIMATOR_STATUS per sample;
its codecs against lcm-gen's; the newest-only mode."""

from __future__ import annotations

import struct
import subprocess
import sys
import time

import lcm
import numpy as np
import pytest
from atlas_lcm import robot_state_t, sensors_t, service_status_t

from services.common import atlas_model as am
from services.common import lcm_util
from services.estimator.node import EstimatorNode


def _sensors_msg(k: int, rng, num_joints: int = am.NUM_JOINTS) -> sensors_t:
    q0 = am.nominal_configuration()
    m = sensors_t()
    m.utime, m.tick, m.num_joints = k * 1000, k, num_joints
    m.q_measured = (q0[7:7 + num_joints] + rng.normal(0, 2e-4, num_joints)).tolist()
    m.v_measured = rng.normal(0, 5e-3, num_joints).tolist()
    m.tau_measured = [0.0] * num_joints
    m.quat_world_imu = [0.0, 0.0, 0.0, 1.0]
    m.angular_velocity_imu = rng.normal(0, 2e-3, 3).tolist()
    m.linear_acceleration_imu = [0.0, 0.0, 9.81]
    m.wrench_foot_ft = [[0.0, 0.0, 850.0 + rng.normal(0, 2), 0.0, 0.0, 0.0] for _ in range(2)]
    return m


class _Collector:
    def __init__(self, lc):
        self.states, self.statuses = [], []
        lc.subscribe(lcm_util.STATE, lambda c, d: self.states.append(robot_state_t.decode(d)))
        lc.subscribe(lcm_util.ESTIMATOR_STATUS, lambda c, d: self.statuses.append(service_status_t.decode(d)))


def _pump(lc, n=50):
    for _ in range(n):
        if lc.handle_timeout(0) <= 0:
            break


def test_node_publishes_state_and_status_for_every_tick():
    lc = lcm.LCM("memq://")
    node = EstimatorNode(lc)
    col = _Collector(lc)
    rng = np.random.default_rng(0)
    for k in range(20):
        lc.publish(lcm_util.SENSORS, _sensors_msg(k, rng).encode())
        _pump(lc)
    assert node.handled == 20
    assert [s.tick for s in col.states] == list(range(20))
    assert [s.utime for s in col.states] == [k * 1000 for k in range(20)]
    st = col.states[-1]
    assert st.source == "estimated" and st.nq == 37 and st.nv == 36 and all(st.contact)
    assert abs(st.q[2] - am.nominal_configuration()[2]) < 5e-3
    assert np.allclose(st.force_z_foot, 850.0, atol=20.0)
    assert len(col.statuses) == 20
    status = col.statuses[-1]
    assert status.service == "estimator" and status.status == 0 and status.compute_us > 0
    counters = dict(zip(status.counter_name, status.counter_value, strict=True))
    assert counters["published"] == 20 and counters["rejected_decode"] == 0


def test_node_counts_wrong_joint_count_and_garbage():
    lc = lcm.LCM("memq://")
    node = EstimatorNode(lc)
    col = _Collector(lc)
    rng = np.random.default_rng(1)
    for k in range(5):
        lc.publish(lcm_util.SENSORS, _sensors_msg(k, rng).encode())
        _pump(lc)
    lc.publish(lcm_util.SENSORS, _sensors_msg(5, rng, num_joints=28).encode())
    _pump(lc)
    lc.publish(lcm_util.SENSORS, b"not a sensors_t")
    _pump(lc)
    assert node.handled == 7
    counters = dict(zip(col.statuses[-1].counter_name, col.statuses[-1].counter_value, strict=True))
    assert counters["rejected_joint_count"] == 1 and counters["rejected_decode"] == 1
    assert col.statuses[-2].status == 1 and "num_joints=28" in col.statuses[-2].message
    assert all(np.all(np.isfinite(s.q)) for s in col.states)


def test_node_process_runs_over_udpm():
    """`python -m services.estimator --lcm-url URL` answers a sensor message with a state."""
    url = lcm_util.unique_test_url()
    proc = subprocess.Popen([sys.executable, "-m", "services.estimator", "--lcm-url", url],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        lc = lcm_util.make_lcm(url)
        col = _Collector(lc)
        rng = np.random.default_rng(2)
        deadline = time.monotonic() + 60.0  # startup imports pinocchio and builds the model
        k = 0
        while not col.states and time.monotonic() < deadline:
            lc.publish(lcm_util.SENSORS, _sensors_msg(k, rng).encode())
            k += 1
            lc.handle_timeout(100)
        assert col.states, "no ATLAS_STATE from the estimator process"
        assert col.states[0].source == "estimated"
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out.decode(errors="replace")


@pytest.mark.slow
def test_closed_loop_over_lcm_sim_estimator_stand_pd():
    """sim (lockstep, noise on) + estimator + stand_pd on ATLAS_STATE as three processes: every
    sensor tick gets an estimated state, and the estimate follows the ground truth."""
    from atlas_lcm import ground_truth_t

    url = lcm_util.unique_test_url()
    py = sys.executable
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT) for cmd in (
        [py, "-m", "services.estimator", "--lcm-url", url],
        [py, "-m", "services.stand_pd", "--lcm-url", url, "--state", "estimated"],
        [py, "-m", "sim", "--lcm-url", url, "--duration", "3", "--seed", "3"],
    )]
    lc = lcm_util.make_lcm(url)
    col = _Collector(lc)
    truth = {}
    raw_truth = []
    lc.subscribe(lcm_util.GROUND_TRUTH, lambda c, d: raw_truth.append(d))  # decoded after the run
    try:
        deadline = time.monotonic() + 240.0
        while procs[2].poll() is None and time.monotonic() < deadline:
            lc.handle_timeout(50)
        assert procs[2].poll() == 0, procs[2].communicate(timeout=5)[0].decode(errors="replace")[-3000:]
        for _ in range(50):
            lc.handle_timeout(20)
    finally:
        for p in procs[:2]:
            p.terminate()
        outs = [p.communicate(timeout=20)[0].decode(errors="replace") for p in procs]
    # estimator and sim must exit cleanly (stand_pd's own shutdown is not this test's business)
    assert procs[0].returncode == 0 and procs[2].returncode == 0, "\n".join(o[-2000:] for o in outs)
    for d in raw_truth:
        m = ground_truth_t.decode(d)
        truth[m.tick] = m
    est = {s.tick: s for s in col.states}
    # this test process may drop a few UDP packets under load; the estimator's own counters may not
    assert max(truth) >= 2990 and len(est) >= 0.95 * (max(truth) + 1)
    last = max(col.statuses, key=lambda m: m.utime)
    counters = dict(zip(last.counter_name, last.counter_value, strict=True))
    assert last.utime >= 2_900_000 and counters["published"] == last.utime // 1000 + 1, counters
    assert counters["rejected_stale"] == 0 and counters["rejected_joint_count"] == 0, counters
    ticks = sorted(set(est) & set(truth))
    gq = np.array([truth[k].state.q for k in ticks])
    eq = np.array([est[k].q for k in ticks])
    drift = (eq[:, :3] - eq[0, :3]) - (gq[:, :3] - gq[0, :3])
    assert np.abs(drift).max() < 0.01
    assert np.abs(eq[:, 2] - gq[:, 2]).max() < 0.01
    assert gq[-1, 2] > 0.8  # still standing on the estimated state


def test_estimator_set_items_give_the_in_process_config():
    """The estimator node's --set items (as a scenario or the command line's --estimator-set pass
    them) build the same EstimatorConfig as the in-process harness, so the stack and the in-process
    batch measure the same estimator; the flag aliases give it too; a bad --kin-position-std or an
    unknown field is refused."""
    from services.common.overrides import ConfigError, set_args
    from services.estimator.core import estimator_config
    from services.estimator.node import config_from_args, make_parser

    options = {"anchor_at_cop": True, "base": {"sigma_p": 0.001}}
    ap = make_parser()
    got = config_from_args(ap, ap.parse_args(set_args(options)))
    want = estimator_config(**options)
    assert got == want == estimator_config()  # these are the defaults
    assert got.anchor_at_cop and got.base.sigma_p == 0.001
    flags = ["--anchor-at-cop", "--kin-position-std", "0.001"]
    assert config_from_args(ap, ap.parse_args(flags)) == want
    with pytest.raises(SystemExit):
        config_from_args(ap, ap.parse_args(["--kin-position-std", "0"]))
    with pytest.raises(SystemExit):
        config_from_args(ap, ap.parse_args(["--set", "base.sigma_q=1"]))
    with pytest.raises(ConfigError, match="sigma_q"):
        estimator_config(base={"sigma_q": 1.0})


def test_codecs_give_the_bytes_and_values_of_lcm_gen():
    """decode_sensors / encode_state / encode_status: the very bytes and values of lcm-gen's code."""
    from services.common.state import RobotState
    from services.estimator.core import SensorSample
    from services.estimator.node import decode_sensors, encode_state, encode_status

    rng = np.random.default_rng(5)
    m = _sensors_msg(7, rng)
    m.tau_measured = rng.normal(0, 50, am.NUM_JOINTS).tolist()
    m.quat_world_imu = rng.normal(0, 1, 4).tolist()
    m.wrench_foot_ft = rng.normal(0, 100, (2, 6)).tolist()
    data = m.encode()
    fast, slow = decode_sensors(data), SensorSample.from_any(sensors_t.decode(data))
    for f in ("utime", "tick", "num_joints"):
        assert getattr(fast, f) == getattr(slow, f)
    for f in ("q_measured", "v_measured", "tau_measured", "quat_world_imu", "angular_velocity_imu",
              "linear_acceleration_imu", "wrench_foot_ft"):
        a, b = getattr(fast, f), getattr(slow, f)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), f
    assert decode_sensors(data + b"xx").tick == 7  # trailing bytes ignored, as lcm-gen does
    for bad in (data[:100], b"\0" * 8 + data[8:], data[:26]):  # truncated, wrong type, short header
        with pytest.raises((ValueError, struct.error)):
            decode_sensors(bad)
        with pytest.raises((ValueError, struct.error)):
            sensors_t.decode(bad)

    st = RobotState(utime=123456789, tick=-3, q=rng.normal(0, 1, 37), v=rng.normal(0, 1, 36),
                    contact=np.array([True, False]), force_z=np.array([851.25, -0.0]), source="estimated")
    assert encode_state(st) == lcm_util.state_to_msg(st).encode()
    st.contact, st.source = np.array([False, True]), "ground_truth"
    assert encode_state(st) == lcm_util.state_to_msg(st).encode()
    counters = {"ticks": 10, "published": 2**40, "skipped_states": 0, "resets": -1}
    for text in ("ok", "", "tick 5: IMU gyro invalid; ünïcode"):
        assert encode_status("estimator", 99, 1, text, 12.5, counters) == \
            lcm_util.status_msg("estimator", 99, 1, text, 12.5, counters).encode()
    assert encode_status("estimator", 0, 0, "ok", 0.0, {}) == \
        lcm_util.status_msg("estimator", 0, 0, "ok", 0.0, {}).encode()


def test_newest_only_integrates_every_queued_sample_and_publishes_the_newest():
    """Real-time mode: three samples queued at once -> all three integrated in order, one state (the
    newest) published, two counted as skipped_states; one sample at a time -> every state published.
    The published state equals that of a node fed one sample at a time (same filter history)."""
    rng = np.random.default_rng(3)
    msgs = [_sensors_msg(k, rng).encode() for k in range(12)]
    ref_lc = lcm.LCM("memq://")
    EstimatorNode(ref_lc)
    ref = _Collector(ref_lc)
    for d in msgs:
        ref_lc.publish(lcm_util.SENSORS, d)
        _pump(ref_lc)

    lc = lcm.LCM("memq://")
    node = EstimatorNode(lc, newest_only=True)
    col = _Collector(lc)
    for d in msgs[:4]:  # lockstep-like: one at a time
        lc.publish(lcm_util.SENSORS, d)
        lc.handle()
        node.flush()
    for d in msgs[4:7]:  # three queued: the first handled by the main loop's wait, the rest by flush()
        lc.publish(lcm_util.SENSORS, d)
    lc.handle()
    node.flush()
    for d in msgs[7:12]:  # five queued, all drained by flush()
        lc.publish(lcm_util.SENSORS, d)
    node.flush()
    _pump(lc)  # deliver our own publications to the collector
    assert node.handled == 12 and node.core.counters["ticks"] == 12
    assert [s.tick for s in col.states] == [0, 1, 2, 3, 6, 11]
    assert node.skipped == 2 + 4
    by_tick = {s.tick: s for s in ref.states}
    for s in col.states:
        assert s.encode() == by_tick[s.tick].encode()
    counters = dict(zip(col.statuses[-1].counter_name, col.statuses[-1].counter_value, strict=True))
    assert counters["skipped_states"] == node.skipped and counters["ticks"] == 12
