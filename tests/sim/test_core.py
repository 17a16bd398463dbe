"""AtlasSim in process (no LCM): the plant stands under a joint PD, the ground truth agrees with
pinocchio's model, sensors are ground truth plus seeded noise, pushes, clipping, the fallback."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from sim_helpers import KD, KP, Q_NOMINAL

from services.common import atlas_model as am
from services.common import pin_model
from services.common.constants import GRAVITY_MPS2
from sim.core import AtlasSim, CommandError, JointCommand, NoiseConfig, Push, SimConfig


def stand(sim: AtlasSim) -> JointCommand:
    """PD on the nominal posture, evaluated by the sim with its true joint state."""
    z = np.zeros(am.NUM_JOINTS)
    return JointCommand(z.copy(), KP.copy(), KD.copy(), Q_NOMINAL.copy(), z.copy())


def run(sim: AtlasSim, ticks: int, command=stand) -> list:
    out = []
    for _ in range(ticks):
        sim.set_command(command(sim))
        sim.step()
        out.append(sim.ground_truth())
    return out


@pytest.fixture(scope="module")
def quiet_sim():
    sim = AtlasSim(SimConfig(noise=NoiseConfig.off()))
    yield sim
    sim.close()


def test_initial_state_is_nominal_with_soles_on_the_ground(quiet_sim):
    sim = quiet_sim
    sim.reset()
    gt = sim.ground_truth()
    assert gt.tick == 0 and gt.utime == 0
    np.testing.assert_allclose(gt.q, am.nominal_configuration(), atol=1e-9)
    np.testing.assert_allclose(gt.v, 0.0, atol=1e-12)
    np.testing.assert_allclose(gt.p_world_foot[:, 2], 0.0, atol=1e-6)
    assert gt.p_world_foot[0, 1] > 0.05 > -0.05 > gt.p_world_foot[1, 1]  # left is +y


def test_stands_under_joint_pd_for_one_second(quiet_sim):
    sim = quiet_sim
    sim.reset()
    gts = run(sim, 1000)
    gt = gts[-1]
    assert not any(g.fell for g in gts)
    assert gt.foot_contact.all() and not gt.non_foot_contact
    assert abs(gt.q[2] - am.nominal_configuration()[2]) < 0.02
    assert 0.8 < gt.pelvis_height_m < 0.9
    # Static: the contact forces carry the weight, split between the feet.
    total = gt.wrench_world_foot[:, :3].sum(axis=0)
    weight = sim.mass * GRAVITY_MPS2
    np.testing.assert_allclose(total, [0.0, 0.0, weight], atol=0.05 * weight)
    assert np.all(gt.wrench_world_foot[:, 2] > 0.3 * sim.mass * GRAVITY_MPS2)
    assert sim.counters["commands_applied"] == 1000


def test_ground_truth_matches_pinocchio_model(quiet_sim):
    """Pelvis frame (inertial offset composed), joint mapping by name, base twist in the pelvis
    frame, COM and sole poses: PyBullet's state must mean the same as in pinocchio."""
    sim = quiet_sim
    sim.reset()
    model = pin_model.load_model()
    data = model.createData()
    gts = run(
        sim,
        60,
        command=lambda s: JointCommand(  # a wobbling command so that v != 0
            np.sin(0.05 * s.tick + np.arange(am.NUM_JOINTS)) * 20.0,
            KP,
            KD,
            Q_NOMINAL,
            np.zeros(am.NUM_JOINTS),
        ),
    )
    for a, b in zip(gts[-10:-1], gts[-9:], strict=True):
        pin.forwardKinematics(model, data, a.q, a.v)
        pin.updateFramePlacements(model, data)
        com = pin.centerOfMass(model, data, a.q, a.v)
        np.testing.assert_allclose(com, a.p_world_com, atol=1e-6)
        np.testing.assert_allclose(data.vcom[0], a.v_world_com, atol=1e-5)
        for k, frame in enumerate(pin_model.SOLE_FRAMES):
            oMf = data.oMf[model.getFrameId(frame)]
            np.testing.assert_allclose(oMf.translation, a.p_world_foot[k], atol=1e-6)
            R = pin.Quaternion(*a.quat_world_foot[k][[3, 0, 1, 2]]).toRotationMatrix()
            np.testing.assert_allclose(oMf.rotation, R, atol=1e-6)
        # v is pinocchio's free-flyer velocity: Bullet integrates semi-implicitly
        # (q_{k+1} = q_k + dt v_{k+1}), so integrating the next tick's v reproduces the next q.
        q_next = pin.integrate(model, a.q, b.v * 1e-3)
        np.testing.assert_allclose(q_next, b.q, atol=1e-6)
    assert np.abs(gts[-1].v).max() > 0.05


def test_sensors_equal_ground_truth_without_noise(quiet_sim):
    sim = quiet_sim
    sim.reset()
    run(sim, 300)
    s, gt = sim.sensors(), sim.ground_truth()
    assert s.tick == gt.tick == 300
    np.testing.assert_array_equal(s.q, gt.q[7:])
    np.testing.assert_array_equal(s.v, gt.v[6:])
    np.testing.assert_array_equal(s.tau, sim.applied_torque)
    np.testing.assert_allclose(s.quat_world_imu, gt.q[3:7], atol=1e-12)
    np.testing.assert_allclose(s.angular_velocity_imu, gt.v[3:6], atol=1e-12)
    # Nearly static: the accelerometer measures R^T (0, 0, g).
    R = pin.Quaternion(*gt.q[[6, 3, 4, 5]]).toRotationMatrix()
    np.testing.assert_allclose(s.linear_acceleration_imu, R.T @ [0, 0, GRAVITY_MPS2], atol=0.3)
    # F/T: the world contact wrench rotated into the foot frame.
    for k in range(2):
        Rf = pin.Quaternion(*gt.quat_world_foot[k][[3, 0, 1, 2]]).toRotationMatrix()
        np.testing.assert_allclose(Rf @ s.wrench_foot_ft[k, :3], gt.wrench_world_foot[k, :3], atol=1e-9)
        np.testing.assert_allclose(Rf @ s.wrench_foot_ft[k, 3:], gt.wrench_world_foot[k, 3:], atol=1e-9)


def test_accelerometer_is_finite_difference_specific_force(quiet_sim):
    sim = quiet_sim
    sim.reset()
    gts = run(
        sim,
        40,
        command=lambda s: JointCommand(
            np.full(am.NUM_JOINTS, 30.0), KP, KD, Q_NOMINAL, np.zeros(am.NUM_JOINTS)
        ),
    )
    a, b = gts[-2], gts[-1]
    Ra = pin.Quaternion(*a.q[[6, 3, 4, 5]]).toRotationMatrix()
    Rb = pin.Quaternion(*b.q[[6, 3, 4, 5]]).toRotationMatrix()
    acc_world = (Rb @ b.v[:3] - Ra @ a.v[:3]) / 1e-3
    np.testing.assert_allclose(
        sim.sensors().linear_acceleration_imu, Rb.T @ (acc_world + [0, 0, GRAVITY_MPS2]), atol=1e-6
    )


def test_noise_is_seeded_small_and_switchable():
    sims = [AtlasSim(SimConfig(seed=s)) for s in (5, 5, 6)]
    try:
        for sim in sims:
            run(sim, 20)
        s = [sim.sensors() for sim in sims]
        gt = sims[0].ground_truth()
        np.testing.assert_array_equal(s[0].q, s[1].q)
        np.testing.assert_array_equal(s[0].wrench_foot_ft, s[1].wrench_foot_ft)
        assert not np.array_equal(s[0].q, s[2].q)
        err = s[0].q - gt.q[7:]
        assert 0 < np.abs(err).max() < 2e-3
        assert 0 < np.abs(s[0].angular_velocity_imu - gt.v[3:6]).max() < 0.02
        # Ground truth itself is noise-free and identical across seeds (the noise is not in the plant).
        np.testing.assert_array_equal(sims[0].ground_truth().q, sims[2].ground_truth().q)
    finally:
        for sim in sims:
            sim.close()


def test_push_is_reported_and_moves_the_robot():
    push = Push(0.1, (250.0, 0.0, 0.0), 0.2)
    a = AtlasSim(SimConfig(noise=NoiseConfig.off(), pushes=(push,)))
    b = AtlasSim(SimConfig(noise=NoiseConfig.off()))
    try:
        ga, gb = run(a, 400), run(b, 400)
        np.testing.assert_array_equal(ga[150].external_force_world, [250.0, 0.0, 0.0])
        np.testing.assert_array_equal(ga[50].external_force_world, 0.0)
        np.testing.assert_array_equal(ga[350].external_force_world, 0.0)
        assert ga[-1].p_world_com[0] - gb[-1].p_world_com[0] > 0.01
    finally:
        a.close()
        b.close()
    assert Push.parse("1.5:10,-20,0:0.1") == Push(1.5, (10.0, -20.0, 0.0), 0.1)
    with pytest.raises(ValueError):
        Push.parse("1.5:10,20:0.1")


def test_torques_are_clipped_to_effort_limits(quiet_sim):
    sim = quiet_sim
    sim.reset()
    big = JointCommand(np.full(am.NUM_JOINTS, 1e5), np.zeros(30), np.zeros(30), Q_NOMINAL, np.zeros(30))
    sim.set_command(big)
    sim.step()
    np.testing.assert_array_equal(sim.applied_torque, am.effort_limits())
    np.testing.assert_array_equal(sim.sensors().tau, am.effort_limits())


def test_invalid_command_raises_and_is_not_applied(quiet_sim):
    sim = quiet_sim
    sim.reset()
    bad = stand(sim)
    bad.kd[4] = np.nan
    with pytest.raises(CommandError, match="kd\\[4\\]"):
        sim.set_command(bad)
    short = JointCommand(np.zeros(29), KP[:29], KD[:29], Q_NOMINAL[:29], np.zeros(29))
    with pytest.raises(CommandError, match="shape"):
        sim.set_command(short)
    sim.step()
    assert sim.counters["commands_applied"] == 0 and sim.counters["damping_ticks"] == 1
    # validated=True (the node, after decode_command) trusts the caller's check: no second one.
    sim.set_command(bad, validated=True)
    sim.set_command(stand(sim), validated=True)
    sim.step()
    assert sim.counters["commands_applied"] == 1


def test_fallback_holds_then_damps(quiet_sim):
    sim = quiet_sim
    sim.reset()
    run(sim, 100)
    held = []
    for _ in range(80):
        sim.set_command(None)
        expected_hold = KP * (Q_NOMINAL - sim.ground_truth().q[7:]) - KD * sim.ground_truth().v[6:]
        v = sim.ground_truth().v[6:]
        sim.step()
        held.append((expected_hold, v, sim.applied_torque))
    assert sim.counters["hold_ticks"] == 50 and sim.counters["damping_ticks"] == 30
    limits = am.effort_limits()
    for i, (hold_tau, v, tau) in enumerate(held):
        if i < 50:
            np.testing.assert_allclose(tau, np.clip(hold_tau, -limits, limits), atol=1e-9)
        else:
            np.testing.assert_allclose(tau, np.clip(-sim.damping_gains * v, -limits, limits), atol=1e-9)
    # A fresh command ends the fallback.
    sim.set_command(stand(sim))
    sim.step()
    assert sim.counters["commands_applied"] == 101


def test_render_shows_something(quiet_sim):
    sim = quiet_sim
    sim.reset()
    img = sim.render(160, 120)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert img.std() > 10.0  # not a blank frame


def test_model_error_changes_the_simulated_robot_only():
    """--model-error: the sim's robot has the perturbed masses (total = nominal links scaled + the
    10 kg payload, as described), the nominal URDF that the other services load is untouched, the
    same seed gives the same robot, and the perturbed robot still stands under a joint PD."""
    err = am.ModelError(3)
    links, desc = am.perturbed_links(err)
    assert links == am.perturbed_links(am.ModelError(3))[0]  # seeded
    assert links != am.perturbed_links(am.ModelError(4))[0]
    nominal = {lk.name: lk for lk in am.LINKS}
    for lk in links:
        base = nominal[lk.name]
        extra = err.payload_kg if lk.name == am.TORSO_LINK else 0.0
        assert abs(lk.mass - extra - base.mass) <= err.mass_frac * base.mass + 1e-12
        if lk.name != am.TORSO_LINK:
            assert np.linalg.norm(np.subtract(lk.com, base.com)) <= err.com_m + 1e-12
    assert desc["total_mass_kg"] == pytest.approx(sum(lk.mass for lk in links))
    assert abs(desc["total_mass_kg"] - desc["nominal_mass_kg"] - err.payload_kg) <= (
        err.mass_frac * desc["nominal_mass_kg"])
    assert am.urdf_path(model_error=err) != am.urdf_path()
    assert pin_model.load_model().inertias[1].mass == pytest.approx(nominal[am.PELVIS_LINK].mass)
    sim = AtlasSim(SimConfig(noise=NoiseConfig.off(), model_error=err))
    try:
        assert sim.mass == pytest.approx(desc["total_mass_kg"], rel=1e-9)
        assert sim.model_error == desc
        gts = run(sim, 500)
        assert not any(g.fell for g in gts)
    finally:
        sim.close()


def test_regularized_joint_friction_is_coulomb_outside_its_band_and_stable(quiet_sim):
    """tau_f = -Fc clip(k v / Fc): +-Fc beyond the band, linear inside it; the slopes keep one
    explicit step of every coupled mode monotone (eigenvalue <= 0.5); the hands keep motors."""
    sim = quiet_sim
    fc, k = sim._friction_Nm, sim._friction_slope
    assert sim.friction_motor_joints == ["l_arm_wry2", "r_arm_wry2"]
    assert np.all(k[[am.JOINT_NAMES.index(n) for n in sim.friction_motor_joints]] == 0.0)
    regular = k > 0
    band = fc[regular] / k[regular]
    assert np.all(band >= sim.config.friction_band_radps - 1e-12) and np.all(band <= 1.0)
    v = np.where(regular, 2.0 * fc / np.where(regular, k, 1.0), 0.0)  # twice the band
    np.testing.assert_allclose(sim.friction_torque(v)[regular], -fc[regular])
    np.testing.assert_allclose(sim.friction_torque(-0.5 * v)[regular], fc[regular])  # on the band's edge
    np.testing.assert_allclose(sim.friction_torque(0.25 * v)[regular], -0.5 * fc[regular])
    assert np.all(sim.friction_torque(np.zeros(am.NUM_JOINTS)) == 0.0)
    motor = AtlasSim(SimConfig(noise=NoiseConfig.off(), joint_friction_model="motor"))
    try:
        assert motor._friction_slope is None and len(motor.friction_motor_joints) == am.NUM_JOINTS
    finally:
        motor.close()
    with pytest.raises(Exception, match="joint_friction_model"):
        AtlasSim(SimConfig(joint_friction_model="viscous"))
