"""The estimator's LCM shell in process (memq://): one ATLAS_STATE and ESTIMATOR_STATUS per sample."""

from __future__ import annotations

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


def test_long_step_estimator_flags_give_the_in_process_config():
    """The estimator node's flags for the long-step scenarios (scenarios.LONG_STEP_ESTIMATOR_ARGS)
    build the same EstimatorConfig as the in-process harness's dict (LONG_STEP_ESTIMATOR), so the
    stack and the in-process batch measure the same estimator; a bad --kin-position-std is refused."""
    from services.estimator.core import estimator_config
    from services.estimator.node import config_from_args, make_parser
    from services.scenario import scenarios as sc

    ap = make_parser()
    got = config_from_args(ap, ap.parse_args(list(sc.LONG_STEP_ESTIMATOR_ARGS)))
    want = estimator_config(**sc.LONG_STEP_ESTIMATOR)
    assert got == want
    assert got.anchor_at_cop and got.base.sigma_p == 0.001
    with pytest.raises(SystemExit):
        config_from_args(ap, ap.parse_args(["--kin-position-std", "0"]))
    with pytest.raises(TypeError, match="sigma_q"):
        estimator_config(base={"sigma_q": 1.0})
