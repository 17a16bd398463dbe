"""The LCM shell in process on memq://: every state answered once with its tick, status published."""

from __future__ import annotations

import numpy as np

from services.common import lcm_util
from services.controller.node import ControllerNode, balance_target, build_parser

from .conftest import make_controller, nominal_state


def test_node_answers_each_state_once(robot):
    import lcm
    from atlas_lcm import controller_status_t, ground_truth_t, joint_command_t

    lc = lcm.LCM("memq://")
    args = build_parser().parse_args(["--mode", "balance"])
    node = ControllerNode(lc, make_controller(robot), "ground_truth", "balance", balance_target(args))
    cmds, stats = [], []
    lc.subscribe(lcm_util.COMMAND, lambda c, d: cmds.append(joint_command_t.decode(d)))
    lc.subscribe(lcm_util.CONTROLLER_STATUS, lambda c, d: stats.append(controller_status_t.decode(d)))
    for tick in range(3):
        gt = ground_truth_t()
        st = nominal_state(robot, tick=tick)
        if tick == 1:
            st.q[9] = np.nan  # a bad state is still answered (held command, error status)
        gt.utime, gt.tick = st.utime, st.tick
        gt.state = lcm_util.state_to_msg(st)
        lc.publish(lcm_util.GROUND_TRUTH, gt.encode())
        for _ in range(3):
            lc.handle_timeout(50)
    assert [c.sensor_tick for c in cmds] == [0, 1, 2]
    assert [s.sensor_tick for s in stats] == [0, 1, 2]
    assert [s.qp_status for s in stats] == [0, 1, 0]
    assert stats[2].rejected_state_count == 1 and stats[0].solver == "daqp"
    assert all(np.all(np.isfinite(c.tau_commanded)) for c in cmds)
    assert cmds[1].tau_commanded == cmds[0].tau_commanded  # held
    assert node.ticks == 3


def test_lockstep_plan_holds_the_next_state_until_the_plan_of_the_start_tick(robot):
    import lcm
    from atlas_lcm import ground_truth_t, joint_command_t

    from services.common.walking_plan import WalkingPhase, WalkingPlan
    from services.planner.core import Footstep, FootstepPlan

    lc = lcm.LCM("memq://")
    args = build_parser().parse_args(["--mode", "walk", "--lockstep-plan"])
    c = make_controller(robot)
    node = ControllerNode(lc, c, "ground_truth", "walk", balance_target(args), lockstep_plan=True,
                          plan_wait_s=30.0)
    cmds = []
    lc.subscribe(lcm_util.COMMAND, lambda ch, d: cmds.append(joint_command_t.decode(d).sensor_tick))
    fp = FootstepPlan((Footstep(1, (0.1, -0.11, 0.0), 0.0),), utime=1000, plan_id=1)
    lc.publish(lcm_util.FOOTSTEP_PLAN, fp.to_lcm().encode())
    lc.handle_timeout(50)

    def publish_state(tick):
        gt = ground_truth_t()
        st = nominal_state(robot, tick=tick)
        gt.utime, gt.tick, gt.state = st.utime, st.tick, lcm_util.state_to_msg(st)
        lc.publish(lcm_util.GROUND_TRUTH, gt.encode())
        for _ in range(2):
            lc.handle_timeout(20)

    for tick in range(3):
        publish_state(tick)
    assert cmds == [0, 1]  # tick 1 (utime 1000) is the start: tick 2 waits for its plan
    c.step(nominal_state(robot, tick=0))
    n = 50
    feet = c.kin.p_W_foot.copy()
    com = np.concatenate([c.kin.p_W_com, np.zeros(3)])
    phase = WalkingPhase(0.0, 1.0, 0, -1, 0, feet, p_world_foot_end=feet)
    plan = WalkingPlan(utime=1000, t0_utime=1000, dt=0.01, mass_kg=robot.mass, com_state=np.tile(com, (n, 1)),
                       com_control=np.tile([com[0], com[1], robot.mass * 9.81], (n, 1)),
                       com_gain=np.zeros((n, 3, 6)), phases=[phase])
    lc.publish(lcm_util.WALKING_PLAN, plan.to_lcm().encode())
    for _ in range(3):
        lc.handle_timeout(20)
    assert cmds == [0, 1, 2] and node.plan_waits == 1 and node.plan_wait_timeouts == 0
    # a new footstep plan while that plan is in force (an operator's): taken at the next touchdown by
    # the planner, so no wait for a start here
    fp2 = FootstepPlan((Footstep(1, (0.3, -0.11, 0.0), 0.0),), utime=2000, plan_id=2)
    lc.publish(lcm_util.FOOTSTEP_PLAN, fp2.to_lcm().encode())
    lc.handle_timeout(20)
    for tick in range(3, 6):
        publish_state(tick)
    assert cmds == [0, 1, 2, 3, 4, 5] and node.plan_waits == 1


def test_fast_codecs_match_the_generated_lcm_classes(robot):
    """decode_state / encode_command / encode_status: the very bytes and values of lcm-gen's code."""
    import struct

    import pytest
    from atlas_lcm import ground_truth_t

    from services.controller.node import (
        command_msg,
        decode_state,
        encode_command,
        encode_status,
        raw_state,
        status_msg,
    )

    c = make_controller(robot)
    rng = np.random.default_rng(3)
    st = nominal_state(robot, tick=7, dq=0.05 * rng.standard_normal(30), v=0.2 * rng.standard_normal(36))
    st.contact = np.array([True, False])
    st.force_z = np.array([812.5, 3.25])
    cmd, status = c.step(st)
    status.qp_status_text = "solved ünïcode"
    status.support = 3  # clamped to 2 in the message, as status_msg does
    rs = lcm_util.state_to_msg(st)
    rs.source = "estimated"
    gt = ground_truth_t()
    gt.utime, gt.tick, gt.state = st.utime + 1, st.tick + 1, rs
    for data, is_gt in ((gt.encode(), True), (rs.encode(), False)):
        fast = decode_state(data, is_gt)
        slow = raw_state(ground_truth_t.decode(data).state if is_gt else type(rs).decode(data))
        for f in ("utime", "tick", "source"):
            assert getattr(fast, f) == getattr(slow, f)
        for f in ("q", "v", "contact", "force_z"):
            a, b = getattr(fast, f), getattr(slow, f)
            assert a.dtype == b.dtype and np.array_equal(a, b)
        with pytest.raises((ValueError, struct.error)):
            decode_state(data, not is_gt)  # wrong type: fingerprint mismatch
        with pytest.raises((ValueError, struct.error)):
            decode_state(data[:60], is_gt)  # truncated
    assert encode_command(cmd) == command_msg(cmd).encode()
    assert encode_command(cmd, "bench") == command_msg(cmd, "bench").encode()
    assert encode_status(status) == status_msg(status).encode()
    status.disturbance_wrench = rng.standard_normal(6)
    assert encode_status(status) == status_msg(status).encode()


def test_newest_only_answers_the_newest_queued_state_and_counts_the_rest(robot):
    """Real time: three states queued before the node runs -> one answer (the newest), two skipped."""
    import lcm
    from atlas_lcm import controller_status_t, ground_truth_t, joint_command_t

    lc = lcm.LCM("memq://")
    args = build_parser().parse_args(["--mode", "balance", "--realtime"])
    node = ControllerNode(lc, make_controller(robot), "ground_truth", "balance", balance_target(args),
                          newest_only=args.realtime)
    cmds, stats = [], []
    lc.subscribe(lcm_util.COMMAND, lambda c, d: cmds.append(joint_command_t.decode(d)))
    lc.subscribe(lcm_util.CONTROLLER_STATUS, lambda c, d: stats.append(controller_status_t.decode(d)))
    for tick in range(3):
        gt = ground_truth_t()
        st = nominal_state(robot, tick=tick)
        gt.utime, gt.tick, gt.state = st.utime, st.tick, lcm_util.state_to_msg(st)
        lc.publish(lcm_util.GROUND_TRUTH, gt.encode())
    while lc.handle_timeout(0) > 0:  # drain the queue, as lcm_util.spin(drain=True) does
        pass
    assert cmds == [] and node.stale_skipped == 2
    node.flush()
    while lc.handle_timeout(0) > 0:
        pass
    assert [c.sensor_tick for c in cmds] == [2]
    assert [s.stale_state_count for s in stats] == [2]
    node.flush()  # nothing new: nothing answered again
    assert node.ticks == 1


def test_an_identical_state_is_answered_again_without_a_second_step(robot):
    """The sim republishes tick 0 while the stack starts: however many copies arrive, the controller
    steps once (its state, and so a lockstep run, does not depend on the count) and answers each."""
    import lcm
    from atlas_lcm import ground_truth_t, joint_command_t

    lc = lcm.LCM("memq://")
    args = build_parser().parse_args(["--mode", "balance"])
    node = ControllerNode(lc, make_controller(robot), "ground_truth", "balance", balance_target(args))
    cmds = []
    lc.subscribe(lcm_util.COMMAND, lambda c, d: cmds.append(d))
    gt = ground_truth_t()
    st = nominal_state(robot, tick=0)
    gt.utime, gt.tick, gt.state = st.utime, st.tick, lcm_util.state_to_msg(st)
    for _ in range(3):
        lc.publish(lcm_util.GROUND_TRUTH, gt.encode())
        while lc.handle_timeout(0) > 0:
            pass
    assert len(cmds) == 3 and cmds[0] == cmds[1] == cmds[2]
    assert node.ticks == 1 and node.repeated_states == 2
    st1 = nominal_state(robot, tick=1)
    gt.utime, gt.tick, gt.state = st1.utime, st1.tick, lcm_util.state_to_msg(st1)
    lc.publish(lcm_util.GROUND_TRUTH, gt.encode())
    while lc.handle_timeout(0) > 0:
        pass
    assert node.ticks == 2 and joint_command_t.decode(cmds[-1]).sensor_tick == 1


def test_node_reads_the_watchdog_sensors_per_state_and_sees_a_realtime_outage(robot):
    """The controller node's own sensors socket (udpm): each state reads the sensors up to its tick
    (one receive each), and once no state comes the idle check reads them all, so a real-time outage
    is seen after 5 ticks and answered by the watchdog."""
    import struct
    import time

    import lcm
    from atlas_lcm import joint_command_t

    from services.common import lcm_util
    from services.controller import watchdog as wd
    from services.controller.node import ControllerNode, balance_target, build_parser

    class FakeRx:  # BatchReceiver's drain(limit) over a list
        def __init__(self):
            self.queue, self.reads = [], 0

        def drain(self, limit=100_000):
            while self.queue and limit > 0:
                self.reads += 1
                limit -= 1
                yield self.queue.pop(0)

    from atlas_lcm import sensors_t

    fp = sensors_t._get_packed_fingerprint()
    sensors = lambda k: (time.time(), lcm_util.SENSORS, fp + struct.pack(">qq", k * 1000, k))  # noqa: E731
    lc = lcm.LCM("memq://")
    args = build_parser().parse_args(["--mode", "balance", "--realtime"])
    rx = FakeRx()
    node = ControllerNode(lc, make_controller(robot), "ground_truth", "balance", balance_target(args),
                          newest_only=True, watchdog=wd.LinkWatchdog(0.25, realtime=True), sensors_rx=rx)
    cmds = []
    lc.subscribe(lcm_util.COMMAND, lambda c, d: cmds.append(joint_command_t.decode(d)))
    from atlas_lcm import ground_truth_t

    for k in range(3):
        rx.queue.append(sensors(k))
        st = nominal_state(robot, tick=k)
        gt = ground_truth_t()
        gt.utime, gt.tick, gt.state = st.utime, st.tick, lcm_util.state_to_msg(st)
        node.on_state(lcm_util.GROUND_TRUTH, gt.encode())
        node.flush()
        node.idle_drain_sensors()  # a state just came: nothing more is read
        while lc.handle_timeout(0) > 0:  # memq delivers the command to the test's subscriber
            pass
    assert rx.reads == 3 and node.watchdog.state_tick == 2 and len(cmds) == 3
    for k in range(3, 9):  # the estimator is gone: sensors only
        rx.queue.append(sensors(k))
    time.sleep(0.002)
    node.idle_drain_sensors()
    while lc.handle_timeout(0) > 0:
        pass
    assert node.watchdog.lost and node.watchdog.counters["state_lost_events"] == 1
    answered = [c.sensor_tick for c in cmds[3:]]
    assert answered and answered[-1] == 8 and all(c.source.startswith("controller-") for c in cmds[3:])
    rx.queue.append((time.time(), lcm_util.SENSORS, b"X" * 24))  # not a sensors_t: rejected, no answer
    node.idle_drain_sensors()
    assert node.rejects.counts["bad_sensors"] == 1 and node.watchdog.sensor_tick == 8
