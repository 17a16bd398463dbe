"""Controller.step: determinism, bad input, infeasible QP, joint-limit push-back, config loading."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.common.state import RobotState
from services.common.status import MODE_FALLBACK, MODE_HOLD, QP_BAD_STATE, QP_OK
from services.controller.config import ConfigError, ControllerConfig, load_config

from .conftest import make_controller, nominal_state


def test_same_state_gives_same_torques_twice(robot):
    st = nominal_state(robot)
    a, b = make_controller(robot), make_controller(robot)
    cmd_a, st_a = a.step(st)
    cmd_b, st_b = b.step(st)
    assert st_a.qp_status == QP_OK and st_b.qp_status == QP_OK
    assert np.array_equal(cmd_a.tau, cmd_b.tau)
    a.reset()
    cmd_c, _ = a.step(st)
    assert np.array_equal(cmd_a.tau, cmd_c.tau)
    assert np.all(np.isfinite(cmd_a.tau)) and np.any(np.abs(cmd_a.tau) > 10.0)


def test_command_answers_the_state_tick(robot):
    c = make_controller(robot)
    cmd, st = c.step(nominal_state(robot, tick=42))
    assert cmd.sensor_tick == 42 and cmd.utime == 42000 and st.sensor_tick == 42


@pytest.mark.parametrize("bad", ["nan_q", "nan_v", "short_q", "quat", "nan_force"])
def test_bad_state_holds_last_command_and_reports(robot, bad):
    c = make_controller(robot)
    good, _ = c.step(nominal_state(robot, tick=0))
    st = nominal_state(robot, tick=1)
    if bad == "nan_q":
        st.q[10] = np.nan
    elif bad == "nan_v":
        st.v[3] = np.inf
    elif bad == "short_q":
        st.q = st.q[:30]
    elif bad == "quat":
        st.q[3:7] = [0.0, 0.0, 0.0, 2.0]
    else:
        st.force_z = np.array([np.nan, 0.0])
    cmd, status = c.step(st)
    assert status.qp_status == QP_BAD_STATE and status.mode == MODE_HOLD
    assert status.qp_status_text and status.rejected_state_count == 1
    assert np.array_equal(cmd.tau, good.tau) and cmd.sensor_tick == 1
    # The next good state is served normally again.
    cmd, status = c.step(nominal_state(robot, tick=2))
    assert status.qp_status == QP_OK


def test_bad_first_state_gives_finite_damping_command(robot):
    c = make_controller(robot)
    st = nominal_state(robot)
    st.q[:] = np.nan
    cmd, status = c.step(st)
    assert status.qp_status == QP_BAD_STATE
    assert np.all(np.isfinite(cmd.tau)) and np.all(cmd.kd > 0)


def test_infeasible_qp_gives_fallback_without_nan(robot):
    # Minimum normal force above the maximum: no wrench satisfies III-C.
    c = make_controller(robot, contact={"fz_min": 1e5})
    cmd, status = c.step(nominal_state(robot))
    assert status.mode == MODE_FALLBACK and status.qp_status != QP_OK and status.fallback_count == 1
    assert np.all(np.isfinite(cmd.tau)) and np.all(np.abs(cmd.tau) <= c.tau_max + 1e-9)
    assert np.all(cmd.kd > 0)
    # The fallback is gravity compensation: the knees carry a load.
    from services.controller.robot import atlas_robot_model  # noqa: F401

    knee = list(robot.joint_names).index("l_leg_kny")
    assert abs(cmd.tau[knee]) > 5.0


@pytest.mark.parametrize("solver", ["daqp", "quadprog", "osqp"])
def test_every_solver_runs_a_tick(robot, solver):
    c = make_controller(robot, solver={"name": solver})
    cmd, st = c.step(nominal_state(robot))
    assert st.qp_status == QP_OK and st.solver == solver
    ref = make_controller(robot)
    cmd_ref, _ = ref.step(nominal_state(robot))
    assert np.max(np.abs(cmd.tau - cmd_ref.tau)) < 1e-2


@pytest.mark.parametrize("side", ["upper", "lower"])
def test_joint_limit_term_pushes_the_right_way(robot, side):
    j = list(robot.joint_names).index("l_arm_elx")  # an arm joint: not needed by any Cartesian task
    lo, hi = robot.q_lower[j], robot.q_upper[j]
    dq = np.zeros(30)
    target = hi - 0.01 * (hi - lo) if side == "upper" else lo + 0.01 * (hi - lo)
    dq[j] = target - robot.q_nominal[7 + j]
    c = make_controller(robot, gains={"kp_posture": 0.0})
    c.step(nominal_state(robot, dq=dq))
    qdd = c.last_solution[0][6 + j]
    assert (qdd < -1.0) if side == "upper" else (qdd > 1.0)


def test_config_file_overrides_and_validation(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"weights": {"w_comdd": 2.0}, "solver": {"name": "quadprog"}}))
    cfg = load_config(p)
    assert cfg.weights.w_comdd == 2.0 and cfg.solver.name == "quadprog"
    assert cfg.weights.w_Taud == ControllerConfig().weights.w_Taud  # Table I default kept
    p.write_text(json.dumps({"weights": {"w_nope": 1.0}}))
    with pytest.raises(ConfigError, match="w_nope"):
        load_config(p)
    p.write_text(json.dumps({"weights": {"w_comdd": -1.0}}))
    with pytest.raises(ConfigError, match="w_comdd"):
        load_config(p)
    with pytest.raises(ConfigError, match="solver.name"):
        load_config(solver={"name": "cplex"})


def test_table_one_defaults():
    w = ControllerConfig().weights
    assert (w.w_qdd, w.w_comdd, w.w_utorso_wd, w.w_footdd) == (1e-1, 6e-1, 1.0, 1.0)
    assert (w.w_comF, w.w_comTau, w.w_regF, w.w_regTau) == (1e-2, 1e-2, 1e-6, 1e-6)
    assert (w.w_w, w.w_cop, w.w_Fd, w.w_Taud) == (1e-3, 8e-3, 1e-3, 1e-1)


def test_late_foot_keeps_reaching_for_its_planned_foothold(robot):
    """Once the schedule has left a swing whose touchdown is late, the reference has no swing sample
    for that foot: the controller keeps the swing's last sample (foothold, at rest) as its target."""
    from services.controller.contact import FootDecision
    from services.controller.references import SwingSample, TickReference

    ctrl = make_controller(robot)

    def tick_ref(swing):
        return TickReference(mode=2, support=(True, True), comdd=np.zeros(3), p_com=np.zeros(3),
                             R_torso=np.eye(3), swing=swing, swing_progress=np.zeros(2), cop=np.zeros((2, 2)),
                             weight_left=None)  # fmt: skip

    foothold = np.array([0.5, 0.1, 0.2])
    last = SwingSample(foothold, np.array([0.0, 0.0, -0.01]), np.zeros(3), np.eye(3))
    swinging = [FootDecision(), FootDecision(in_contact=True)]
    ctrl._late_landing_targets(tick_ref([last, None]), swinging)
    r = tick_ref([None, None])
    ctrl._late_landing_targets(r, [FootDecision(late=True), FootDecision(in_contact=True)])
    assert r.swing[0] is not None and np.array_equal(r.swing[0].p, foothold)
    assert not r.swing[0].v.any() and not r.swing[0].a.any()
    assert r.swing[1] is None  # the stance foot gets no swing target
    r = tick_ref([None, None])
    ctrl._late_landing_targets(r, [FootDecision(in_contact=True), FootDecision(in_contact=True)])
    r = tick_ref([None, None])
    ctrl._late_landing_targets(r, [FootDecision(late=True), FootDecision(in_contact=True)])
    assert r.swing[0] is None  # landed since: the old target is forgotten


def test_joint_damping_comp_adds_the_model_damping_to_h(robot):
    """gains.joint_damping_comp = s: the QP's bias forces h gain s D v (D: the model's joint damping)."""
    from services.controller.robot import Kinematics

    q = robot.q_nominal.copy()
    v = np.linspace(-1.0, 1.0, robot.nv)
    k0, k1 = Kinematics(robot), Kinematics(robot, 0.5)
    k0.update(q, v)
    k1.update(q, v)
    D = np.asarray(robot.model.damping)
    assert D[6:].min() > 0.0 and not D[:6].any()
    np.testing.assert_allclose(k1.h - k0.h, 0.5 * D * v, atol=1e-12)


def _swing_ref(p, R, v=None, a=None, w=None, wd=None, progress=0.0):
    from services.controller.references import SwingSample, TickReference

    z = np.zeros(3)
    s = SwingSample(np.asarray(p, float), z if v is None else v, z if a is None else a, R,
                    z if w is None else w, z if wd is None else wd)
    return TickReference(mode=2, support=(True, False), comdd=np.zeros(3), p_com=np.zeros(3),
                         R_torso=np.eye(3), swing=[None, s], swing_progress=np.array([0.0, progress]),
                         cop=np.zeros((2, 2)), weight_left=None)


def test_liftoff_blend_starts_at_the_measured_pose_and_fades_out(robot):
    """gains.liftoff_blend_s = T: at lift-off the swing sample is moved onto the measured sole pose;
    the offset fades with a rest-to-rest quintic (its velocity and acceleration consistent with the
    position, checked by finite differences) and is gone after T."""
    import pinocchio as pin

    from services.controller.contact import FootDecision

    T = 0.2
    ctrl = make_controller(robot, gains={"liftoff_blend_s": T})
    ctrl.kin.update(robot.q_nominal, np.zeros(robot.nv))
    p_meas, R_meas = ctrl.kin.p_W_foot[1].copy(), ctrl.kin.R_W_foot[1].copy()
    p0 = p_meas + np.array([-0.02, 0.0, -0.03])  # the spline's start: lower and behind (toe-off)
    R0 = pin.exp3(np.array([0.0, -0.15, 0.0])) @ R_meas
    v0 = np.array([0.5, 0.0, 0.2])  # the spline moves on at constant velocity
    stance = FootDecision(in_contact=True)
    ctrl._liftoff_blend(1.0, _swing_ref(p0, R0), [stance, FootDecision(in_contact=True)])
    samples = {}
    for t in (1.0, 1.05, 1.05 + 1e-4, 1.05 - 1e-4, 1.0 + T + 0.01):
        pt = p0 + v0 * (t - 1.0)
        r = _swing_ref(pt, R0, v=v0)
        ctrl._liftoff_blend(t, r, [stance, FootDecision()])
        samples[t] = r.swing[1]
    s = samples[1.0]  # lift-off tick: exactly the measured pose, at the spline's velocity
    np.testing.assert_allclose(s.p, p_meas, atol=1e-12)
    np.testing.assert_allclose(s.R, R_meas, atol=1e-12)
    np.testing.assert_allclose(s.v, v0, atol=1e-12)
    h = 1e-4
    sp, sm, sc = samples[1.05 + h], samples[1.05 - h], samples[1.05]
    np.testing.assert_allclose((sp.p - sm.p) / (2 * h), sc.v, atol=1e-6)
    np.testing.assert_allclose((sp.v - sm.v) / (2 * h), sc.a, atol=1e-5)
    w_fd = pin.log3(sp.R @ sm.R.T) / (2 * h)
    np.testing.assert_allclose(w_fd, sc.w, atol=1e-6)
    np.testing.assert_allclose((sp.w - sm.w) / (2 * h), sc.wd, atol=1e-4)
    end = samples[1.0 + T + 0.01]  # after T: the spline itself
    np.testing.assert_allclose(end.p, p0 + v0 * (T + 0.01), atol=1e-12)
    np.testing.assert_allclose(end.R, R0, atol=1e-12)


def test_swing_ankle_hold_targets_the_measured_orientation_near_the_dorsiflexion_limit(robot):
    """gains.swing_ankle_hold_rad = h: a swing foot whose ankle pitch is within h of its lower limit
    gets its measured orientation as target (position, rates kept); farther from the limit, off, or
    in contact the sample is untouched."""
    import pinocchio as pin

    from services.controller.contact import FootDecision

    aky = 7 + robot.joint_names.index("r_leg_aky")
    lo = robot.q_lower[aky - 7]
    stance, swing = FootDecision(in_contact=True), FootDecision()
    for hold, q_aky, contact, held in ((0.1, lo + 0.05, False, True), (0.1, lo + 0.15, False, False),
                                       (0.0, lo + 0.05, False, False), (0.1, lo + 0.05, True, False)):
        ctrl = make_controller(robot, gains={"swing_ankle_hold_rad": hold})
        q = robot.q_nominal.copy()
        q[aky] = q_aky
        ctrl.kin.update(q, np.zeros(robot.nv))
        R_meas = ctrl.kin.R_W_foot[1].copy()
        R0 = pin.exp3(np.array([0.0, 0.3, 0.0])) @ R_meas  # the spline's flat target, away from it
        w0 = np.array([0.0, 0.5, 0.0])
        r = _swing_ref([0.3, -0.1, 0.1], R0, w=w0)
        ctrl._swing_ankle_hold(q, r, [stance, stance if contact else swing])
        np.testing.assert_allclose(r.swing[1].R, R_meas if held else R0, atol=1e-12)
        np.testing.assert_allclose(r.swing[1].p, [0.3, -0.1, 0.1])
        np.testing.assert_allclose(r.swing[1].w, w0)


def test_swing_orientation_ramp_scales_the_swing_foot_angular_weights(robot):
    """gains.swing_orientation_ramp = r: the swing foot's angular rows carry progress / r of
    w_footdd (squared) early in the swing, the whole weight from progress r on; position rows whole."""
    from services.controller.contact import FootDecision

    ctrl = make_controller(robot, gains={"swing_orientation_ramp": 0.5})
    w2 = ctrl.w2
    dec = [FootDecision(in_contact=True, fz_max=1000.0, cop=np.zeros(2)), FootDecision()]
    feet = ctrl.assembly.feet

    def factor(progress, foot):
        ref = _swing_ref(np.zeros(3), np.eye(3), progress=progress)
        return feet[foot].swing_angular_factor(ref, dec[foot])

    assert factor(0.1, 1) == pytest.approx(0.2)
    assert factor(0.7, 1) == 1.0
    assert factor(0.1, 0) == 1.0  # the stance foot
    ctrl.kin.update(robot.q_nominal, np.zeros(robot.nv))
    r = _swing_ref(ctrl.kin.p_W_foot[1], ctrl.kin.R_W_foot[1], progress=0.1)
    q, v = robot.q_nominal, np.zeros(robot.nv)
    wq = ctrl.assembly.build(q, v, r, dec, ctrl.F_prev, np.zeros(ctrl.na)).w_q
    np.testing.assert_allclose(wq[12:15], w2.w_footdd)
    np.testing.assert_allclose(wq[15:18], 0.2 * w2.w_footdd)
    off = make_controller(robot, gains={"swing_orientation_ramp": 0.0})
    off.kin.update(q, v)
    wq0 = off.assembly.build(q, v, r, dec, off.F_prev, np.zeros(off.na)).w_q
    np.testing.assert_allclose(wq0[15:18], w2.w_footdd)


def test_knee_soft_limit_starts_the_push_back_before_the_stop(robot):
    """A knee at 0.2 rad is outside the plain push-back zone of its 0 rad stop (IV-F), but inside a
    0.3 rad soft limit: only then is the knee's joint-space target a flexing acceleration."""
    j = list(robot.joint_names).index("l_leg_kny")
    dq = np.zeros(30)
    dq[j] = 0.2 - robot.q_nominal[7 + j]
    plain = make_controller(robot, gains={"knee_soft_limit_rad": 0.0})  # the push-back from the stop
    plain.step(nominal_state(robot, dq=dq))
    soft = make_controller(robot, gains={"knee_soft_limit_rad": 0.3})
    soft.step(nominal_state(robot, dq=dq))
    w0 = plain.last_problem.wq_diag[6 + j]
    assert soft.last_problem.wq_diag[6 + j] > w0  # the push-back row is on
    assert soft.last_problem.qdd_star[6 + j] > plain.last_problem.qdd_star[6 + j] + 1.0


def test_predicted_state_is_the_last_solution_integrated_ahead(robot):
    """Delay compensation: with predict_ticks = n the QP is solved for (q, v) n ticks ahead of the
    sample, v + h qdd* and q integrated with v + h qdd* / 2 (h = n dt, qdd* the last solution's); the
    command's q_d / v_d are that state's."""
    import pinocchio as pin

    n, dt = 2.0, 1e-3
    rng = np.random.default_rng(3)
    v0 = np.zeros(36)
    v0[6:] = 0.05 * rng.standard_normal(30)
    ctrl = make_controller(robot, predict_ticks=n)
    ref = make_controller(robot, predict_ticks=0.0)
    s0, s1 = nominal_state(robot, 0, v=v0), nominal_state(robot, 1, v=v0)
    ctrl.step(s0)
    ref.step(s0)
    qdd = ctrl.last_solution[0].copy()
    h = n * dt
    q_p = pin.integrate(robot.model, s1.q, h * (s1.v + 0.5 * h * qdd))
    v_p = s1.v + h * qdd
    cmd, st = ctrl.step(s1)
    assert st.qp_status == QP_OK
    np.testing.assert_allclose(cmd.q_d, q_p[7:], atol=1e-15)
    np.testing.assert_allclose(cmd.v_d, v_p[6:] + ctrl.last_solution[0][6:] * dt, atol=1e-15)
    # the same state handed over already predicted gives the same torques (no prediction in ref)
    ahead = RobotState(s1.utime + int(round(h * 1e6)), s1.tick, q_p, v_p, s1.contact, s1.force_z)
    cmd_ref, _ = ref.step(ahead)
    np.testing.assert_allclose(cmd.tau, cmd_ref.tau, atol=1e-9)
    # and the prediction moved it: the command differs from the unpredicted one
    plain = make_controller(robot)
    plain.step(s0)
    assert np.abs(plain.step(s1)[0].tau - cmd.tau).max() > 1e-3


def test_predict_ticks_resolves_by_mode():
    from services.controller.config import REALTIME_PREDICT_TICKS, resolve_predict_ticks

    cfg = load_config()
    assert cfg.predict_ticks is None
    assert resolve_predict_ticks(cfg, realtime=False).predict_ticks == 0.0
    assert resolve_predict_ticks(cfg, realtime=True).predict_ticks == REALTIME_PREDICT_TICKS
    assert resolve_predict_ticks(load_config(predict_ticks=3), realtime=True).predict_ticks == 3.0
    with pytest.raises(ConfigError, match="predict_ticks"):
        load_config(predict_ticks=-1)
