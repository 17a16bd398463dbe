"""The planner node in process over memq://: FOOTSTEP_PLAN in, WALKING_PLAN out."""

import time

import lcm
import numpy as np
import pytest
from atlas_lcm import controller_status_t, ground_truth_t, robot_state_t, service_status_t, walking_plan_t

from services.common.walking_plan import WalkingPlan
from services.planner.core import Footstep, FootstepPlan, Planner
from services.planner.demo import straight_walk
from services.planner.node import NodeOptions, PlannerNode

W = 0.125


def gt_msg(utime, com=(0.0, 0.0, 1.0), vcom=(0.0, 0.0, 0.0), feet=((0.0, W, 0.0), (0.0, -W, 0.0))):
    st = robot_state_t()
    st.utime = utime
    st.tick = utime // 1000
    st.nq, st.nv = 37, 36
    st.q = [0.0] * 37
    st.q[6] = 1.0
    st.q[2] = 0.85
    st.v = [0.0] * 36
    st.contact = [True, True]
    st.force_z_foot = [850.0, 850.0]
    st.source = "ground_truth"
    m = ground_truth_t()
    m.utime = utime
    m.tick = utime // 1000
    m.state = st
    m.p_world_com = list(com)
    m.v_world_com = list(vcom)
    m.p_world_foot = [list(f) for f in feet]
    m.quat_world_foot = [[0.0, 0.0, 0.0, 1.0]] * 2
    m.wrench_world_foot = [[0.0] * 6] * 2
    m.foot_contact = [True, True]
    m.non_foot_contact = False
    m.pelvis_height_above_ground_m = 0.85
    m.external_force_world = [0.0, 0.0, 0.0]
    return m


class Bus:
    def __init__(self, options):
        self.lc = lcm.LCM("memq://")
        self.plans = []
        self.status = []
        self.lc.subscribe("WALKING_PLAN", lambda c, d: self.plans.append(d))
        self.lc.subscribe("PLANNER_STATUS", lambda c, d: self.status.append(service_status_t.decode(d)))
        self.node = PlannerNode(self.lc, Planner(), options)

    def send(self, channel, msg):
        self.lc.publish(channel, msg.encode())
        self.drain()

    def drain(self, wait_for_plans=None, timeout_s=20.0):
        t_end = time.monotonic() + timeout_s
        while True:
            while self.lc.handle_timeout(0) > 0:
                pass
            self.node.poll()
            if self.lc.handle_timeout(1) > 0:
                continue
            if wait_for_plans is None or len(self.plans) >= wait_for_plans or time.monotonic() > t_end:
                return


@pytest.fixture
def bus():
    b = Bus(NodeOptions(lockstep=True, touchdown_source="schedule"))
    yield b
    b.node.close()


def test_footstep_plan_is_answered_with_a_walking_plan_that_round_trips(bus):
    fplan, _ = straight_walk(5, 0.3)
    bus.send("ATLAS_GROUND_TRUTH", gt_msg(2_000_000))
    bus.send("FOOTSTEP_PLAN", fplan.to_lcm())
    assert len(bus.plans) == 1
    msg = walking_plan_t.decode(bus.plans[0])
    plan = WalkingPlan.from_lcm(msg)
    assert plan.status == 0, plan.status_reason
    assert plan.plan_id == fplan.plan_id and plan.t0_utime == 2_000_000 and plan.utime == 2_000_000
    assert plan.iterations > 0 and plan.solve_ms > 0 and plan.num_knots > 100
    assert plan.num_steps_remaining == 4
    assert plan.to_lcm().encode() == bus.plans[0]  # exact round trip through LCM
    np.testing.assert_allclose(plan.com_state[0], [0, 0, 1.0, 0, 0, 0])
    assert bus.status and bus.status[-1].service == "planner" and bus.status[-1].status == 0

    # the schedule (no controller) marks the first touchdown: a replan over the next 3 steps
    t_td = max(p.t_end_s for p in plan.phases if p.swing_foot >= 0 and p.step_index == 0)
    td_utime = plan.t0_utime + int(round(t_td * 1e6))
    X = plan.com_reference(t_td)
    bus.send("ATLAS_GROUND_TRUTH", gt_msg(td_utime - 1000, X[:3], X[3:]))
    assert len(bus.plans) == 1
    bus.send("ATLAS_GROUND_TRUTH", gt_msg(td_utime, X[:3], X[3:], feet=((0.3, W, 0.0), (0.0, -W, 0.0))))
    assert len(bus.plans) == 2
    p2 = WalkingPlan.from_lcm(bus.plans[1])
    assert p2.status == 0 and p2.replan_index > plan.replan_index
    assert p2.num_steps_remaining == 3 and p2.t0_utime == td_utime
    assert p2.phases[1].step_index == 1 and p2.phases[1].swing_foot == fplan.steps[1].foot
    assert p2.iterations <= plan.iterations  # warm start


def test_bad_footsteps_are_refused_and_the_last_good_plan_stays():
    bus = Bus(NodeOptions(lockstep=True, touchdown_source="controller"))
    fplan, _ = straight_walk(4, 0.3)
    bus.send("ATLAS_GROUND_TRUTH", gt_msg(0))
    bus.send("FOOTSTEP_PLAN", fplan.to_lcm())
    good = bus.node.session.last_good
    assert good is not None and good.status == 0
    bad_steps = list(fplan.steps)
    bad_steps[1] = Footstep(1, (2.0, -W, 0.0), 0.0)
    bad = FootstepPlan(tuple(bad_steps), 0.8, 0.15, plan_id=fplan.plan_id + 1)
    n = len(bus.plans)
    bus.send("FOOTSTEP_PLAN", bad.to_lcm())
    assert len(bus.plans) == n + 1
    refused = WalkingPlan.from_lcm(bus.plans[-1])
    assert refused.status == 1 and "too long" in refused.status_reason and refused.plan_id == bad.plan_id
    assert bus.node.session.last_good is good and bus.node.session.fplan is not bad
    assert bus.status[-1].status != 0 and "too long" in bus.status[-1].message
    # NaN and out-of-order plan ids too; the node keeps running
    nan_steps = list(fplan.steps)
    nan_steps[0] = Footstep(0, (float("nan"), W, 0.0), 0.0)
    bus.send("FOOTSTEP_PLAN", FootstepPlan(tuple(nan_steps), 0.8, 0.15, plan_id=fplan.plan_id + 2).to_lcm())
    assert WalkingPlan.from_lcm(bus.plans[-1]).status == 1
    bus.send("FOOTSTEP_PLAN", FootstepPlan(fplan.steps, 0.8, 0.15, plan_id=0).to_lcm())
    last = WalkingPlan.from_lcm(bus.plans[-1])
    assert last.status == 1 and "out of order" in last.status_reason
    assert bus.node.session.last_good is good
    bus.node.close()


def test_controller_touchdown_triggers_a_replan():
    b = Bus(NodeOptions(lockstep=True, touchdown_source="controller"))
    try:
        fplan, _ = straight_walk(4, 0.3)
        b.send("ATLAS_GROUND_TRUTH", gt_msg(0))
        b.send("FOOTSTEP_PLAN", fplan.to_lcm())
        assert len(b.plans) == 1
        cs = controller_status_t()
        cs.utime = 1_000_000
        cs.touchdown_foot = -1
        cs.contact = [True, True]
        cs.p_world_com_desired = cs.p_world_com_measured = cs.a_world_com_desired = [0.0] * 3
        cs.p_world_swing_desired = [0.0] * 3
        b.send("CONTROLLER_STATUS", cs)
        assert len(b.plans) == 1
        cs.touchdown_foot = 1 - fplan.steps[0].foot  # the wrong foot: ignored
        b.send("CONTROLLER_STATUS", cs)
        assert len(b.plans) == 1 and b.node.counters["touchdowns_ignored"] == 1
        b.send("ATLAS_GROUND_TRUTH", gt_msg(1_500_000, (0.1, -0.08, 1.0), (0.3, 0.0, 0.0),
                                            feet=((0.3, W, 0.0), (0.0, -W, 0.0))))
        cs.touchdown_foot = fplan.steps[0].foot
        b.send("CONTROLLER_STATUS", cs)
        assert len(b.plans) == 2
        p2 = WalkingPlan.from_lcm(b.plans[1])
        assert p2.status == 0 and p2.t0_utime == 1_500_000 and p2.num_steps_remaining == 2
        np.testing.assert_allclose(p2.com_state[0], [0.1, -0.08, 1.0, 0.3, 0.0, 0.0])
    finally:
        b.node.close()


def test_worker_thread_mode_serves_the_plan():
    b = Bus(NodeOptions(lockstep=False, touchdown_source="schedule"))
    try:
        fplan, _ = straight_walk(3, 0.3)
        b.send("ATLAS_GROUND_TRUTH", gt_msg(0))
        b.lc.publish("FOOTSTEP_PLAN", fplan.to_lcm().encode())
        b.drain(wait_for_plans=1)
        assert len(b.plans) == 1
        assert WalkingPlan.from_lcm(b.plans[0]).status == 0
    finally:
        b.node.close()


def test_estimated_state_mode_uses_pinocchio_com_and_soles():
    from services.common import atlas_model as am
    from services.planner.node import PinocchioStateAdapter

    b = Bus(NodeOptions(state_source="estimated", lockstep=True, touchdown_source="controller"))
    try:
        st = robot_state_t()
        st.utime, st.tick, st.nq, st.nv = 10_000, 10, 37, 36
        st.q = am.nominal_configuration().tolist()
        st.v = [0.0] * 36
        st.contact = [True, True]
        st.force_z_foot = [850.0, 850.0]
        st.source = "estimated"
        b.send("ATLAS_STATE", st)
        cfs = PinocchioStateAdapter()(st)
        assert abs(cfs.p_world_foot[0, 2]) < 1e-6 and cfs.p_world_foot[0, 1] > 0 > cfs.p_world_foot[1, 1]
        y = cfs.p_world_foot[:, 1]
        x0 = cfs.p_world_foot[0, 0]
        steps = (Footstep(0, (x0 + 0.3, y[0], 0.0), 0.0), Footstep(1, (x0 + 0.3, y[1], 0.0), 0.0))
        b.send("FOOTSTEP_PLAN", FootstepPlan(steps, 0.8, 0.15, plan_id=7).to_lcm())
        assert len(b.plans) == 1
        plan = WalkingPlan.from_lcm(b.plans[0])
        assert plan.status == 0, plan.status_reason
        np.testing.assert_allclose(plan.com_state[0], cfs.X, atol=1e-12)
        np.testing.assert_allclose(plan.phases[0].p_world_foot, cfs.p_world_foot, atol=1e-12)
    finally:
        b.node.close()


def test_touchdown_seen_only_in_the_count_still_replans():
    """The status of the touchdown tick lost (UDP): the next status's touchdown_count says a foot
    landed, and the planner replans for the foot the footsteps expect."""
    b = Bus(NodeOptions(lockstep=True, touchdown_source="controller"))
    try:
        fplan, _ = straight_walk(4, 0.3)
        b.send("ATLAS_GROUND_TRUTH", gt_msg(0))
        b.send("FOOTSTEP_PLAN", fplan.to_lcm())
        cs = controller_status_t()
        cs.utime = 1_000_000
        cs.touchdown_foot = -1
        cs.touchdown_count = 0
        cs.contact = [True, True]
        cs.p_world_com_desired = cs.p_world_com_measured = cs.a_world_com_desired = [0.0] * 3
        cs.p_world_swing_desired = [0.0] * 3
        b.send("CONTROLLER_STATUS", cs)
        b.send("CONTROLLER_STATUS", cs)
        assert len(b.plans) == 1
        cs.utime, cs.touchdown_count = 1_002_000, 1  # the tick with touchdown_foot >= 0 never arrived
        b.send("CONTROLLER_STATUS", cs)
        assert len(b.plans) == 2 and b.node.counters["touchdowns_recovered"] == 1
        assert WalkingPlan.from_lcm(b.plans[1]).num_steps_remaining == 2  # as after a reported touchdown
        b.send("CONTROLLER_STATUS", cs)  # the same count again: nothing new
        assert len(b.plans) == 2
    finally:
        b.node.close()


def test_states_are_decoded_only_when_read_and_bad_ones_are_rejected_and_counted():
    """The 1 kHz state is kept as bytes; a wrong type is rejected on arrival, a non-finite state
    when it is read (the previous good one stays in use); reading decodes the newest once."""
    b = Bus(NodeOptions(lockstep=True))
    node = b.node
    b.send("ATLAS_GROUND_TRUTH", gt_msg(1000))
    b.send("ATLAS_GROUND_TRUTH", gt_msg(2000, com=(0.01, 0.0, 1.0)))
    assert node.counters["states"] == 2 and node.counters["states_decoded"] == 0
    assert node.state.utime == 2000 and node.counters["states_decoded"] == 1
    assert node.state.utime == 2000 and node.counters["states_decoded"] == 1  # decoded once
    b.lc.publish("ATLAS_GROUND_TRUTH", b"not a ground truth message")
    b.drain()
    assert node.counters["states_rejected"] == 1
    b.send("ATLAS_GROUND_TRUTH", gt_msg(3000, com=(float("nan"), 0.0, 1.0)))
    assert node.state.utime == 2000 and node.counters["states_rejected"] == 2


def _status():
    cs = controller_status_t()
    cs.touchdown_foot = -1
    cs.contact = [True, True]
    cs.p_world_com_desired = cs.p_world_com_measured = cs.a_world_com_desired = [0.0] * 3
    cs.p_world_swing_desired = [0.0] * 3
    return cs


def test_a_replan_request_in_single_support_is_answered_from_that_state():
    """CONTROLLER_STATUS.replan_request while walking (the COM left its plan's tube): the node plans
    in single support from the state of that tick (the phase in progress started in the past)."""
    b = Bus(NodeOptions(lockstep=True, touchdown_source="controller"))
    try:
        cs = _status()
        cs.replan_request = True
        b.send("ATLAS_GROUND_TRUTH", gt_msg(0))
        fplan, _ = straight_walk(4, 0.3)
        b.send("FOOTSTEP_PLAN", fplan.to_lcm())
        first = WalkingPlan.from_lcm(walking_plan_t.decode(b.plans[-1]))
        assert first.status == 0
        swing = [p for p in first.phases if p.swing_foot >= 0 and p.step_index == 0]
        t_mid = swing[0].t_start_s + 0.4 * (swing[-1].t_end_s - swing[0].t_start_s)
        utime = first.t0_utime + int(round(t_mid * 1e6))
        X = first.com_reference(t_mid)
        b.send("ATLAS_GROUND_TRUTH", gt_msg(utime, tuple(X[:3]), (X[3] + 0.3, X[4], X[5])))
        cs.utime = utime
        b.send("CONTROLLER_STATUS", cs)
        new = WalkingPlan.from_lcm(walking_plan_t.decode(b.plans[-1]))
        assert new.status == 0 and new.utime == utime and b.node.counters["swing_replans"] == 1
        assert new.phases[0].t_start_s < 0.0 <= new.phases[0].t_end_s
        np.testing.assert_allclose(new.com_state[0, 3], X[3] + 0.3)
    finally:
        b.node.close()


def test_a_replan_request_standing_is_a_recovery_step_published_with_its_footsteps():
    """Standing (no walk in progress), the request is the recovery step (issue 17 item 4): a plan of
    two footsteps from that tick's state, with the short double support, and the footsteps on
    FOOTSTEP_PLAN after it (for the log and the viewer); the node takes its own copy for a repeat."""
    from atlas_lcm import footstep_plan_t

    b = Bus(NodeOptions(lockstep=True, touchdown_source="controller"))
    fps = []
    b.lc.subscribe("FOOTSTEP_PLAN", lambda c, d: fps.append(footstep_plan_t.decode(d)))
    try:
        cs = _status()
        cs.utime, cs.replan_request = 2_000_000, True
        b.send("ATLAS_GROUND_TRUTH", gt_msg(2_000_000, (0.05, 0.0, 0.85), (0.6, 0.0, 0.0)))
        b.send("CONTROLLER_STATUS", cs)
        plan = WalkingPlan.from_lcm(walking_plan_t.decode(b.plans[-1]))
        assert plan.status == 0 and plan.utime == 2_000_000 and b.node.counters["recovery_steps"] == 1
        assert plan.phases[0].swing_foot < 0 and plan.phases[0].duration == pytest.approx(0.1)
        assert len(fps) == 1 and fps[0].num_steps == 2 and fps[0].steps[0].p_world_sole[0] > 0.2
        b.drain()
        assert b.node.session.fplan is not None and b.node.session.fplan.plan_id == fps[0].plan_id
    finally:
        b.node.close()
