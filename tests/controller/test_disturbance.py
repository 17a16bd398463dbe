"""The unmodelled-wrench observer (disturbance.py) and the external wrench it adds to the QP."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from services.common import atlas_model as am
from services.common.constants import GRAVITY_MPS2
from services.controller.assembly import Assembly
from services.controller.disturbance import MomentumObserver
from services.controller.robot import Kinematics
from tests.controller.conftest import make_controller, nominal_state

DT = 1e-3


def _point_mass_run(obs, w_true, mass=100.0, seconds=2.0, W_contact=None):
    """A body whose momentum obeys h' = W_contact + m g + w_true; returns the estimates per tick."""
    W = np.zeros(6) if W_contact is None else W_contact
    g = np.array([0.0, 0.0, -mass * GRAVITY_MPS2, 0.0, 0.0, 0.0])
    h = np.zeros(6)
    out = []
    for _ in range(int(round(seconds / DT))):
        out.append(obs.update_reference(mass, h[:3] / mass, h[3:], W, DT).copy())
        h = h + (W + g + w_true) * DT
    return np.array(out)


def test_observer_converges_to_a_constant_wrench_at_its_bandwidth():
    w_true = np.array([30.0, -20.0, -98.0, 4.0, -6.0, 1.5])
    obs = MomentumObserver(bandwidth=5.0, max_force=1e4, max_moment=1e4)
    est = _point_mass_run(obs, w_true, W_contact=np.array([0, 0, 981.0, 0, 0, 0]))
    assert np.allclose(est[-1], w_true, rtol=1e-3)  # 2 s = 10 time constants
    # first order: 1 - e^-1 of the step after one time constant (1/K = 0.2 s), within the Euler steps
    assert est[200] / w_true == pytest.approx(np.full(6, 1.0 - np.exp(-1.0)), abs=0.01)


def test_observer_sees_nothing_when_the_model_is_right_and_clips_its_estimate():
    obs = MomentumObserver(bandwidth=5.0, max_force=50.0, max_moment=2.0)
    est = _point_mass_run(obs, np.zeros(6), W_contact=np.array([10.0, 0, 981.0, 0, 1.0, 0]))
    assert np.abs(est).max() < 1e-9
    obs.reset()
    est = _point_mass_run(obs, np.array([0.0, 0.0, -300.0, 0.0, 10.0, 0.0]))
    assert np.linalg.norm(est[-1, :3]) == pytest.approx(50.0)
    assert np.linalg.norm(est[-1, 3:]) == pytest.approx(2.0)


def test_observer_holds_its_estimate_through_an_unknown_tick():
    obs = MomentumObserver(bandwidth=5.0, max_force=1e4, max_moment=1e4)
    w_true = np.array([0.0, 0.0, -50.0, 0.0, 0.0, 0.0])
    est = _point_mass_run(obs, w_true)
    held = est[-1].copy()
    # a tick whose applied wrench is unknown (a fallback command): the estimate stays where it was
    # even though the momentum jumped meanwhile
    assert np.allclose(obs.update_reference(100.0, np.array([0.0, 0.0, 3.0]), np.zeros(3), None, DT), held)
    g = np.array([0.0, 0.0, -100.0 * GRAVITY_MPS2])
    nxt = obs.update_reference(100.0, np.array([0.0, 0.0, 3.0]) + (g + w_true[:3]) * DT / 100.0, np.zeros(3),
                     np.zeros(6), DT)
    assert np.allclose(nxt, held, atol=0.5)


def test_contact_wrench_sums_the_soles_about_the_com():
    obs = MomentumObserver(5.0, 1e4, 1e4)
    R = np.array([np.eye(3), pin.utils.rpyToMatrix(0.0, 0.0, np.pi / 2)])
    p = np.array([[0.1, 0.1, 0.0], [0.1, -0.1, 0.0]])
    F = np.array([[0.0, 0.0, 100.0, 0.0, 0.0, 1.0], [10.0, 0.0, 200.0, 2.0, 0.0, 0.0]])
    W = obs.contact_wrench(F, R, p, np.array([0.0, 0.0, 1.0]))
    # forces: the right sole is yawed 90 deg, so its x force points along world y
    assert np.allclose(W[:3], [0.0, 10.0, 300.0])
    # moments about the COM: r x f of each sole plus its own moment rotated into the world
    m_left = np.cross([0.1, 0.1, -1.0], [0.0, 0.0, 100.0]) + [0.0, 0.0, 1.0]
    m_right = np.cross([0.1, -0.1, -1.0], [0.0, 10.0, 200.0]) + [0.0, 2.0, 0.0]
    assert np.allclose(W[3:], m_left + m_right)


def test_external_wrench_bias_equals_rnea_with_the_wrench_on_the_links(robot):
    """h - J_com' f - J_torso' n against pinocchio's RNEA with f spread over the links at their COMs
    (m_i / m each) and n a pure moment on the upper torso."""
    from services.controller.config import load_config

    cfg = load_config()
    kin = Kinematics(robot)
    asm = Assembly(robot, kin, cfg, cfg.weights.squared(), np.zeros(2), np.zeros(2), robot.effort_limit)
    rng = np.random.default_rng(3)
    q = am.nominal_configuration().copy()
    q[7:] += rng.uniform(-0.2, 0.2, robot.na)
    v = rng.uniform(-0.5, 0.5, robot.nv)
    kin.update(q, v)
    w = np.array([20.0, -35.0, -98.0, 3.0, -7.0, 2.0])
    h_eff = asm.external_wrench_h(w)

    m, d = robot.model, robot.model.createData()
    pin.forwardKinematics(m, d, q, v)
    pin.updateFramePlacements(m, d)
    total = sum(m.inertias[j].mass for j in range(m.njoints))
    torso_joint = m.frames[kin.torso_id].parentJoint
    fext = []
    for j in range(m.njoints):
        R, lever = d.oMi[j].rotation, m.inertias[j].lever
        f_loc = R.T @ (w[:3] * m.inertias[j].mass / total)
        n_loc = np.cross(lever, f_loc) + (R.T @ w[3:] if j == torso_joint else 0.0)
        fext.append(pin.Force(f_loc, n_loc))
    expect = pin.rnea(m, d, q, v, np.zeros(robot.nv), pin.StdVec_Force(fext))
    assert np.allclose(h_eff, expect, atol=1e-8)


def test_controller_without_the_observer_is_unchanged_and_with_it_answers_a_heavier_robot(robot):
    """Standing on the nominal model, a state whose momentum does not follow the QP's wrench (as a
    robot heavier than its model sinks): the observer's estimate grows against it, and the QP's
    contact forces rise by that much over those of the controller without it."""
    base = make_controller(robot)
    off = make_controller(robot, disturbance={"enabled": False})
    s = nominal_state(robot)
    assert np.array_equal(base.step(s)[0].tau, off.step(s)[0].tau)
    off = make_controller(robot)
    on = make_controller(robot, disturbance={"enabled": True, "bandwidth": 5.0})
    for k in range(400):
        v = np.zeros(robot.nv)
        v[2] = -0.5 * k * DT  # the pelvis sinking ever faster (local frame = world at this pose)
        for c in (on, off):
            c.step(nominal_state(robot, tick=k, v=v))
    w_z = on.observer.w_hat[2]
    # an unmodelled downward force of at least m x 0.5 m/s^2 (more: these states ignore the push)
    assert w_z < -0.5 * robot.mass
    extra = on.F_prev[:, 2].sum() - off.F_prev[:, 2].sum()
    assert extra == pytest.approx(-w_z, rel=0.1)  # the feet push harder by that much


def test_landings_hold_the_estimate(robot):
    """From 90 % of a swing until 50 ms after its touchdown the observer does not integrate: a
    landing's impact is not a lasting force."""
    from types import SimpleNamespace

    c = make_controller(robot, disturbance={"enabled": True})
    ref = SimpleNamespace(swing_progress=np.array([0.95, 0.0]))
    dec = [SimpleNamespace(in_contact=False), SimpleNamespace(in_contact=True)]
    assert c._landing(1.0, ref, dec)
    ref.swing_progress[0] = 0.5
    assert not c._landing(1.0, ref, dec)
    c.contacts.t_touchdown[0] = 0.97
    assert c._landing(1.0, ref, dec) and not c._landing(1.03, ref, dec)


def test_compiled_observer_step_equals_the_numpy_reference():
    """kernels.observer_step against contact_wrench + update_reference, over random ticks with
    unknown ones (None) and clipping in between."""
    rng = np.random.default_rng(5)
    fast = MomentumObserver(3.0, 150.0, 20.0, compiled=True)
    ref = MomentumObserver(3.0, 150.0, 20.0, compiled=False)
    v = np.zeros(3)
    for k in range(600):
        v = v + 0.02 * rng.standard_normal(3)
        kc = rng.standard_normal(3)
        F = None if k % 97 == 5 else rng.standard_normal((2, 6)) * [50, 50, 800, 20, 20, 5]
        R = np.array([pin.utils.rpyToMatrix(*rng.uniform(-0.3, 0.3, 3)) for _ in range(2)])
        p, c = rng.standard_normal((2, 3)), rng.standard_normal(3)
        a = fast.step(100.0, v, kc, F, R, p, c, DT).copy()
        b = ref.step(100.0, v, kc, F, R, p, c, DT).copy()
        assert np.allclose(a, b, rtol=1e-12, atol=1e-9), k
    assert np.abs(a).max() > 1.0  # the estimate moved: a real comparison
