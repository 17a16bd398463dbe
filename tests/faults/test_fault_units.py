"""The fault machinery without a stack: --fault parsing, the lossy link, the controller's watchdog."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from services.scenario import faults


@pytest.mark.parametrize("spec,reason", [
    ("garbage", "expected T:kill:SERVICE"),
    ("x:kill:planner", "time 'x' is not a number"),
    ("-1:kill:planner", "must be >= 0"),
    ("1:explode:planner", "unknown kind 'explode'"),
    ("1:kill:sim", "service 'sim'"),
    ("1:kill", "kill takes 1 argument"),
    ("1:drop:ATLAS_GROUND_TRUTH:5", "channel 'ATLAS_GROUND_TRUTH'"),
    ("1:drop:ATLAS_STATE:150", "must be > 0 and <= 100"),
    ("1:drop:ATLAS_STATE:0", "must be > 0"),
    ("1:delay:WALKING_PLAN:nan", "must be > 0"),
    ("1:corrupt:ATLAS_STATE:2.5", "whole number"),
    ("1:nan_sensors:0", "duration '0' must be > 0"),
])
def test_malformed_faults_are_refused_with_the_reason(spec, reason):
    with pytest.raises(faults.FaultError, match=None) as e:
        faults.parse(spec)
    assert reason in str(e.value)


def test_a_fault_on_a_service_the_scenario_lacks_is_refused():
    with pytest.raises(faults.FaultError, match="runs no estimator"):
        faults.parse_all(["1:kill:estimator"], ["planner", "controller"])


def test_parsed_faults_and_their_link_rules():
    f = faults.parse("0.5:drop:ATLAS_STATE:2:3")
    assert (f.kind, f.channel, f.percent, f.duration_s) == ("drop", "ATLAS_STATE", 2.0, 3.0)
    assert f.link_rule(7)["start_us"] == 500_000 and f.link_rule(7)["end_us"] == 3_500_000
    r = faults.parse("2:restart:planner:1.5")
    assert r.is_process and r.service == "planner" and r.down_s == 1.5
    env = faults.link_env([f, r], seed=1)
    rules = json.loads(env["ATLAS_LINK_FAULTS"])
    assert [x["kind"] for x in rules] == ["drop"]  # the process fault is the runner's, not a link rule
    assert faults.link_env([r], 1) == {}


def test_cli_refuses_a_malformed_fault_before_any_process_starts(capsys, monkeypatch):
    from services.scenario import cli

    started = []
    monkeypatch.setattr(cli, "run_stack", lambda *a, **k: started.append(a))
    assert cli.main(["ci_walk", "--fault", "1:drop:ATLAS_STATE:200"]) == 2
    assert "percent '200' must be > 0 and <= 100" in capsys.readouterr().err
    assert cli.main(["stand_pd", "--fault", "1:kill:planner"]) == 2
    assert "this scenario runs no planner" in capsys.readouterr().err
    assert not started


class _Sink:
    def __init__(self):
        self.out = []

    def publish(self, channel, data):
        self.out.append((channel, data))


def _msg(utime: int, n_doubles: int = 100) -> bytes:
    head = b"F" * 8 + struct.pack(">qq", utime, utime // 1000) + b"\0" * 4
    return head + np.arange(n_doubles, dtype=">f8").tobytes()


def _lossy(*rules):
    from services.common import lossy

    return lossy.LossyLCM(_Sink(), "memq://", [lossy.Rule(d, i) for i, d in enumerate(rules)])


def test_drop_takes_its_share_inside_its_window_only():
    lc = _lossy({"kind": "drop", "channel": "A", "start_us": 1_000_000, "end_us": 2_000_000, "percent": 20})
    for k in range(3000):
        lc.publish("A", _msg(k * 1000))
        lc.publish("B", _msg(k * 1000))
    got = [struct.unpack_from(">q", d, 8)[0] for c, d in lc._lc.out if c == "A"]
    dropped = 3000 - len(got)
    assert 150 < dropped < 250  # 20 % of the 1000 messages in the window
    assert all(k * 1000 in got for k in range(1000)) and all(k * 1000 in got for k in range(2000, 3000))
    assert sum(c == "B" for c, _ in lc._lc.out) == 3000


def test_corrupt_hits_exactly_n_messages_and_leaves_a_nan():
    lc = _lossy({"kind": "corrupt", "channel": "A", "start_us": 0, "count": 3})
    for k in range(10):
        lc.publish("A", _msg(k * 1000))
    changed = [d for c, d in lc._lc.out if d != _msg(struct.unpack_from(">q", d, 8)[0])]
    assert len(lc._lc.out) == 10 and len(lc._lc.out[3:]) == 7
    assert sum(lc._lc.out[i][1] != _msg(i * 1000) for i in range(10)) == 3
    assert all(b"\xff" * 16 in d for d in changed[:3])


def test_nan_and_frozen_imu_rewrite_the_sensor_doubles():
    from services.common import lossy

    lc = _lossy({"kind": "nan", "channel": "S", "start_us": 1000, "end_us": 2000},
                {"kind": "freeze_imu", "channel": "T", "start_us": 0})
    lc.publish("S", _msg(0))
    lc.publish("S", _msg(1000))
    a, b = lc._lc.out[0][1], lc._lc.out[1][1]
    assert a == _msg(0)
    assert np.isnan(np.frombuffer(b[28:], ">f8")).all() and b[:28] == _msg(1000)[:28]
    m0, m1 = bytearray(_msg(0)), bytearray(_msg(1000))
    m1[lossy._IMU_AT : lossy._IMU_AT + 8] = b"\x01" * 8  # the IMU moved
    lc.publish("T", bytes(m0))
    lc.publish("T", bytes(m1))
    imu = slice(lossy._IMU_AT, lossy._IMU_AT + lossy._IMU_LEN)
    assert lc._lc.out[3][1][imu] == bytes(m0[imu])


def test_watchdog_holds_then_damps_a_lost_state_in_lockstep():
    from services.controller import watchdog as wd
    from services.controller.core import Command

    w = wd.LinkWatchdog(0.1, realtime=False)
    sensors = lambda k: b"F" * 8 + struct.pack(">qq", k * 1000, k)  # noqa: E731
    assert w.on_sensors(sensors(0), 0.0) is None
    assert w.poll(10.0) is None  # not armed before the first state: the stack may still be starting
    w.on_state(0)
    w.on_command(0, b"cmd0", 0.0)
    w.on_sensors(sensors(1), 1.0)
    assert w.poll(1.05) is None  # the state may still come
    assert w.poll(1.2) == ("lost", 1)
    n = 30
    held = Command(utime=0, sensor_tick=0, tau=np.ones(n), kp=np.ones(n), kd=np.ones(n), q_d=np.ones(n),
                   v_d=np.zeros(n))
    assert w.fallback(1, held)[-1] == "controller-hold"
    w.on_command(1, b"h1", 1.2)
    w.on_sensors(sensors(51), 1.3)
    assert w.poll(1.3005) is None and w.poll(1.31) == ("answer", 51)  # lost: after the grace only
    tau, kp, kd, q_d, v_d, src = w.fallback(51, held)
    assert src == "controller-damp" and not tau.any() and not kp.any()
    assert np.allclose(kd, wd.damping_gains())
    w.on_state(51)
    assert not w.lost


def test_watchdog_resends_a_command_the_sim_did_not_answer():
    from services.controller import watchdog as wd

    w = wd.LinkWatchdog(0.1, realtime=False)
    w.on_state(5)
    w.on_sensors(b"F" * 8 + struct.pack(">qq", 5000, 5), 0.0)
    w.on_command(5, b"cmd5", 0.0)
    assert w.poll(0.05) is None
    assert w.poll(0.2) == ("resend", 5) and w.counters["commands_resent"] == 1
    w.on_sensors(b"F" * 8 + struct.pack(">qq", 6000, 6), 0.25)  # the sim went on
    assert w.poll(0.3) is None


def test_runner_kills_and_restarts_at_sim_time_and_it_is_not_an_early_exit(tmp_path):
    from services.common import lcm_util
    from services.scenario.runner import ProcSpec, run_stack

    procs = [ProcSpec("planner", ["tests.scenario.fake_proc", "60"]),
             ProcSpec("sim", ["tests.faults.fake_services", "sim", "3.0"], is_sim=True)]
    fl = [faults.parse("5.0:restart:planner:5.0"), faults.parse("20.0:kill:planner")]
    res = run_stack(procs, tmp_path, lcm_util.unique_test_url(), 30.0, 30.0, progress=False, sched=False,
                    faults=fl)
    assert [(e["action"], e["service"]) for e in res.fault_events] == [
        ("kill", "planner"), ("restart", "planner"), ("kill", "planner")]
    kill, restart, kill2 = (e["sim_s"] for e in res.fault_events)
    assert 5.0 <= kill < 10.0 and 10.0 <= restart < 15.0 and kill2 >= 20.0  # on the sim's clock
    assert res.fault_events[0]["exit_code"] == -9
    assert res.exited_early == {} and res.error is None


def test_a_service_refusing_its_input_stops_the_run_with_its_reason(tmp_path):
    from services.common import lcm_util
    from services.scenario.runner import ProcSpec, run_stack

    procs = [ProcSpec("planner", ["tests.faults.fake_services", "refuse"]),
             ProcSpec("sim", ["tests.scenario.fake_proc", "20"], is_sim=True)]
    res = run_stack(procs, tmp_path, lcm_util.unique_test_url(), 20.0, 30.0, progress=False, sched=False)
    assert res.exited_early["planner"][0] == 2
    assert res.error.startswith("service planner exited with code 2: [planner] ERROR footsteps refused")
    assert res.wall_time_s < 10  # stopped, not waited out


def test_receiver_counters_take_the_services_exit_counters(tmp_path):
    """The report's `rejected`: the sim's refusals, the controller's and the estimator's counters at
    exit (only what they refused or worked around, zero counts left out)."""
    from types import SimpleNamespace

    (tmp_path / "controller.json").write_text(json.dumps({"states_answered": 900, "hold_ticks": 4,
                                                          "fallbacks": 0}))
    (tmp_path / "estimator.json").write_text(json.dumps({"ticks": 1000, "published": 1000,
                                                         "imu_frozen": 195, "imu_invalid": 0}))
    report = {"sim_summary": {"rejected_nonfinite": 2, "ticks": 1000}}
    out = faults.receiver_counters(SimpleNamespace(planner_status=[]), report, tmp_path)
    assert out == {"sim.rejected_nonfinite": 2, "controller.hold_ticks": 4, "estimator.imu_frozen": 195}


def test_watchdog_ignores_a_corrupt_sensors_tick():
    """A tick far past the newest one is corruption: it must neither be answered nor stop the clock."""
    from services.controller import watchdog as wd

    w = wd.LinkWatchdog(0.1, realtime=True)
    sensors = lambda k: b"F" * 8 + struct.pack(">qq", k * 1000, k)  # noqa: E731
    w.on_sensors(sensors(10), 0.0)
    w.on_state(10)
    assert w.on_sensors(struct.pack(">q", 0) + struct.pack(">qq", 0, 4617332780240470016), 0.1) is None
    assert w.counters["sensors_rejected"] == 1 and w.sensor_tick == 10
    w.on_sensors(sensors(11), 0.2)
    assert w.sensor_tick == 11


# ---- the controller's stop when the planner is dead (services/controller/references.py standing_target,
# plan_reference.StandFallback; docs/FAULTS.md)
_SOLE = (0.327, 0.234)  # a sole length, width [m] (the public URDF's foot box; the answers below are for it)
_FEET = np.array([[0.0, 0.12, 0.0], [0.0, -0.12, 0.0]])
_R = np.array([np.eye(3), np.eye(3)])


def test_standing_target_from_rest_at_the_feet_midpoint_stays_put():
    from services.controller.references import BalanceReference, standing_target

    p0 = np.array([0.0, 0.0, 0.85])
    target, why = standing_target(2.0, p0, np.zeros(3), _FEET, _R, *_SOLE)
    assert target is not None, why
    assert target.rest.p1 == pytest.approx(tuple(p0))
    ref = BalanceReference(target, 2.001, p0, _FEET, _R)
    for t in (2.0, 2.3, 2.9, 10.0):
        p, v, a = ref.com_reference(t)
        assert np.allclose(p, p0, atol=1e-12) and not v.any() and not a.any()


def _check_stop(rest, p0, v0, poly):
    """The stop starts from the measured state with the CoP at the capture point, ends at rest, and its
    point-mass CoP (Section II) stays inside the support polygon; v and a are p's derivatives."""
    from services.common.constants import GRAVITY_MPS2
    from services.controller.references import polygon_margin

    omega = np.sqrt(GRAVITY_MPS2 / p0[2])
    p, v, a = rest.at(rest.t0_s)
    assert np.allclose(p, p0) and np.allclose(v, v0) and np.allclose(a, [*(-omega * v0[:2]), 0.0])
    p, v, a = rest.at(rest.t0_s + rest.duration_s)
    assert np.allclose(p, rest.p1) and np.allclose(v, 0.0) and np.allclose(a, 0.0) and p[2] == p0[2]
    for k in range(1, int(rest.duration_s / 1e-3)):
        t = rest.t0_s + k * 1e-3
        p, v, a = rest.at(t)
        pp, vp, _ = rest.at(t + 1e-6)
        assert np.allclose((pp - p) / 1e-6, v, atol=1e-4) and np.allclose((vp - v) / 1e-6, a, atol=1e-3)
        assert polygon_margin(poly, p[:2] - p[2] * a[:2] / (a[2] + GRAVITY_MPS2)) > 0.0


def test_standing_target_brings_a_moving_com_to_rest_over_the_support_polygon():
    from services.controller.references import polygon_margin, standing_target, support_polygon

    poly = support_polygon(_FEET, _R, *_SOLE)
    assert polygon_margin(poly, (0.0, 0.0)) == pytest.approx(0.5 * _SOLE[0])  # the toe edge is nearest
    # behind the feet, moving forward (a touchdown): to rest over the feet's midpoint
    p0, v0 = np.array([-0.1, 0.0, 0.86]), np.array([0.5, 0.0, 0.0])
    target, why = standing_target(1.0, p0, v0, _FEET, _R, *_SOLE)
    assert target is not None and "100% of the way" in why, why
    assert target.rest.p1 == pytest.approx((0.0, 0.0, 0.86)) and 1.0 <= target.rest.duration_s <= 1.5
    _check_stop(target.rest, p0, v0, poly)
    # the capture point (0.149, -0.006) m, 1.5 cm inside the toe edge: going back to the midpoint would
    # need a CoP beyond the toes; it rests over the capture point instead
    p0, v0 = np.array([0.06, -0.03, 0.86]), np.array([0.3, 0.08, 0.0])
    target, why = standing_target(1.0, p0, v0, _FEET, _R, *_SOLE)
    assert target is not None and "0% of the way" in why, why
    assert target.rest.p1 == pytest.approx((0.149, -0.006, 0.86), abs=1e-3)
    _check_stop(target.rest, p0, v0, poly)


def test_standing_target_is_refused_when_the_capture_point_is_outside_the_support_polygon():
    from services.controller.references import standing_target

    # omega = sqrt(9.81 / 0.85) = 3.40 1/s: 1.5 m/s puts the capture point 0.44 m ahead, the toes at 0.16 m
    target, why = standing_target(0.0, np.array([0.0, 0.0, 0.85]), np.array([1.5, 0.0, 0.0]), _FEET, _R,
                                  *_SOLE)
    assert target is None
    assert "capture point (0.442, 0.000) m is 0.278 m outside the support polygon" in why


class _Kin:
    def __init__(self, p_com, v_com):
        self.p_W_com, self.v_W_com, self.p_W_foot, self.R_W_foot = p_com, v_com, _FEET, _R


def test_stand_fallback_stands_then_only_a_plan_from_after_the_stop_resumes_the_walk():
    from types import SimpleNamespace

    from services.controller.plan_reference import StandFallback

    sf = StandFallback(*_SOLE)
    assert not sf.stop(5_000_000, _Kin(np.array([0.0, 0.0, 0.85]), np.array([1.5, 0, 0])), None, "test")
    assert sf.target is None and sf.counters["stand_refused"] == 1 and "capture point" in sf.last_reason
    assert sf.stop(5_000_000, _Kin(np.array([0.0, 0.0, 0.85]), np.array([0.1, 0, 0])), None, "test")
    assert sf.target is not None and sf.counters["planner_dead"] == 2
    assert not sf.accepts(SimpleNamespace(utime=4_999_000))  # answers a touchdown before the stop
    assert sf.target is not None and sf.counters["stale_plans_ignored"] == 1
    assert sf.accepts(SimpleNamespace(utime=7_000_000))  # a restarted planner, from standing
    assert sf.target is None


def test_stand_fallback_in_real_time_is_due_at_the_next_liftoff_without_a_plan():
    from types import SimpleNamespace

    from services.controller.plan_reference import StandFallback

    sf = StandFallback(*_SOLE)
    ref = lambda s: SimpleNamespace(liftoff_in_s=np.array([s, np.inf]))  # noqa: E731
    assert sf.realtime_check(1_000_000, True, True, ref(0.15)) == ""  # touchdown: the plan may come
    assert sf.realtime_check(1_050_000, False, True, ref(0.10)) == ""
    sf.heard()  # a plan came (an answer, or a corrupt one: the planner lives)
    assert sf.realtime_check(1_148_000, False, True, ref(0.002)) == ""
    sf.realtime_check(2_000_000, True, True, ref(0.15))  # the next touchdown gets no answer
    assert "by the next lift-off" in sf.realtime_check(2_148_000, False, True, ref(0.002))


def test_controller_node_stands_when_no_plan_at_all_answers_a_touchdown(monkeypatch):
    """Lockstep: a touchdown's wait that runs out with no WALKING_PLAN at all stands the robot (the next
    state is answered in balance mode); one that saw a corrupt plan goes on with the plan in force; while
    standing a plan from before the stop is ignored and one from after it resumes the walk."""
    import time

    import lcm
    from atlas_lcm import controller_status_t, ground_truth_t

    from services.common import atlas_model as am
    from services.common import lcm_util
    from services.common.constants import GRAVITY_MPS2
    from services.common.state import RobotState
    from services.common.status import MODE_BALANCE, MODE_WALK
    from services.common.walking_plan import WalkingPhase, WalkingPlan
    from services.controller.config import load_config
    from services.controller.core import Controller
    from services.controller.node import ControllerNode
    from services.controller.references import BalanceTarget

    c = Controller(load_config())
    lc = lcm.LCM("memq://")
    node = ControllerNode(lc, c, "ground_truth", "walk", BalanceTarget(), lockstep_plan=True,
                          plan_wait_s=0.02)
    modes = []
    lc.subscribe(lcm_util.CONTROLLER_STATUS, lambda ch, d: modes.append(controller_status_t.decode(d).mode))
    w = c.robot.mass * GRAVITY_MPS2

    def answer(tick):
        st = RobotState(utime=tick * 1000, tick=tick, q=am.nominal_configuration().copy(), v=np.zeros(36),
                        contact=np.array([True, True]), force_z=np.array([0.5 * w, 0.5 * w]))
        gt = ground_truth_t()
        gt.utime, gt.tick, gt.state = st.utime, st.tick, lcm_util.state_to_msg(st)
        lc.publish(lcm_util.GROUND_TRUTH, gt.encode())
        drain()

    def drain():  # memq: the handlers' own messages are queued too
        while lc.handle_timeout(5) > 0:
            pass

    def plan(utime):
        n, feet = 50, c.kin.p_W_foot.copy()
        com = np.concatenate([c.kin.p_W_com, np.zeros(3)])
        return WalkingPlan(utime=utime, t0_utime=utime, dt=0.01, mass_kg=c.robot.mass,
                           com_state=np.tile(com, (n, 1)), com_gain=np.zeros((n, 3, 6)),
                           com_control=np.tile([com[0], com[1], c.robot.mass * GRAVITY_MPS2], (n, 1)),
                           phases=[WalkingPhase(0.0, 1.0, 0, -1, 0, feet, p_world_foot_end=feet)])

    answer(0)
    lc.publish(lcm_util.WALKING_PLAN, plan(0).encode())
    drain()
    answer(1)
    assert node.plan is not None and modes[-1] == MODE_WALK
    node._await_plan(1000, touchdown=True)  # as at a touchdown tick
    lc.publish(lcm_util.WALKING_PLAN, b"\xff" * 64)  # corrupt: the planner lives
    drain()
    time.sleep(0.03)
    node.poll()
    assert node.plan_wait_timeouts == 1 and node.stand.target is None
    node._await_plan(1000, touchdown=True)
    time.sleep(0.03)
    node.poll()  # nothing at all: dead
    assert node.plan_wait_timeouts == 2 and node.stand.target is not None
    assert node.stand.counters["planner_dead"] == 1 and node.stand.stop_utime == 1000
    answer(2)
    assert modes[-1] == MODE_BALANCE
    lc.publish(lcm_util.WALKING_PLAN, plan(900).encode())  # a late answer from before the stop
    drain()
    answer(3)
    assert modes[-1] == MODE_BALANCE and node.stand.counters["stale_plans_ignored"] == 1
    lc.publish(lcm_util.WALKING_PLAN, plan(3000).encode())  # a restarted planner's, from standing
    drain()
    answer(4)
    assert modes[-1] == MODE_WALK and node.stand.target is None
