"""In-process closed loop with the PyBullet simulator: the proof that the torques are right.

The controller never imports the simulator; only this test joins them (ground-truth state, the sim's
measured normal force per foot, no sensor noise).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.common.state import RobotState
from services.controller.references import BalanceTarget

from .conftest import make_controller

sim_core = pytest.importorskip("sim.core")


def run(robot, target, seconds, model_error=None, **sections):
    sim = sim_core.AtlasSim(sim_core.SimConfig(noise=sim_core.NoiseConfig.off(), model_error=model_error))
    sim.reset()
    ctrl = make_controller(robot, **sections)
    log = {"com_err": [], "fell": False, "foot_z": [], "status": [], "tau": [], "model_com_err": []}
    try:
        for _ in range(int(seconds * 1000)):
            gt = sim.ground_truth()
            st = RobotState(gt.utime, gt.tick, gt.q, gt.v, gt.foot_contact, gt.wrench_world_foot[:, 2],
                            "ground_truth")
            cmd, status = ctrl.step(st, target)
            assert np.all(np.isfinite(cmd.tau))
            sim.set_command(sim_core.JointCommand(cmd.tau, cmd.kp, cmd.kd, cmd.q_d, cmd.v_d, cmd.sensor_tick,
                                                  "controller"))
            sim.step()
            log["com_err"].append(np.linalg.norm(gt.p_world_com - status.p_world_com_desired))
            log["model_com_err"].append(status.p_world_com_measured - status.p_world_com_desired)
            log["foot_z"].append(gt.p_world_foot[:, 2].copy())
            log["status"].append(status.qp_status)
            log["tau"].append(cmd.tau.copy())
            if gt.fell:
                log["fell"] = True
                break
    finally:
        sim.close()
    return {k: np.array(v) if isinstance(v, list) else v for k, v in log.items()}


def test_stands_in_pybullet(robot):
    log = run(robot, BalanceTarget(), 2.5)
    assert not log["fell"]
    assert np.all(log["status"] == 0)
    assert np.max(log["com_err"][100:]) < 0.01  # COM within 1 cm of the target


def test_weight_shift_and_one_foot_lift(robot):
    """Shift onto the left foot (2 s), lift the right foot 5 cm (1 s), hold: contact change without spikes."""
    log = run(robot, BalanceTarget(one_foot=0, lift_height_m=0.05), 3.6)
    assert not log["fell"]
    assert np.all(log["status"] == 0)
    assert np.max(log["com_err"][100:]) < 0.01
    assert log["foot_z"][-1, 1] > 0.04  # right foot up
    assert abs(log["foot_z"][-1, 0]) < 0.005  # left foot still on the ground
    dtau = np.abs(np.diff(log["tau"], axis=0)).max(axis=1)
    assert np.max(dtau[1990:2100]) < 30.0  # lift-off: no torque spike [N m per tick]


def test_lift_and_put_the_foot_down_again(robot):
    """Lift-off and touchdown from the schedule confirmed by force: ramps, no torque spike, no fall."""
    target = BalanceTarget(one_foot=0, lift_height_m=0.04, shift_s=1.0, lift_s=0.5, hold_s=0.2)
    log = run(robot, target, 3.4)
    assert not log["fell"]
    assert np.all(log["status"] == 0)
    assert np.max(log["com_err"][100:]) < 0.015
    assert np.max(log["foot_z"][:, 1]) > 0.03  # it was up
    assert abs(log["foot_z"][-1, 1]) < 0.005  # and is down again
    dtau = np.abs(np.diff(log["tau"], axis=0)).max(axis=1)
    assert np.max(dtau[900:]) < 30.0  # [N m per tick] through lift-off and touchdown


def test_walks_four_steps_with_the_planner_in_process(robot):
    """The planner's WalkingPlan (DDP policy, swing splines, schedule) tracked in PyBullet: four 0.2 m
    steps, replanning at each touchdown the controller detects; footholds within 3 cm, no fall."""
    planner_core = pytest.importorskip("services.planner.core")
    import dataclasses

    from services.footsteps.core import straight
    from services.planner.config import PlannerConfig

    # COM height of this Atlas's nominal stance (the planner's default is 1.0 m).
    planner = planner_core.Planner(dataclasses.replace(PlannerConfig(), com_height_m=0.86))
    steps = [planner_core.Footstep(s.foot, (s.x, s.y, s.z), s.yaw, s.pitch, s.roll) for s in straight(4, 0.2)]
    fplan = planner_core.FootstepPlan(tuple(steps), plan_id=1)
    sim = sim_core.AtlasSim(sim_core.SimConfig(noise=sim_core.NoiseConfig.off()))
    sim.reset()
    ctrl = make_controller(robot)

    def cfs(gt):
        return planner_core.ComFeetState(gt.utime, np.concatenate([gt.p_world_com, gt.v_world_com]),
                                         gt.p_world_foot, gt.quat_world_foot)

    plan = planner.plan(fplan, 0, cfs(sim.ground_truth()), True, None, 1).plan
    assert plan.status == 0, plan.status_reason
    next_step, landed = 0, []
    try:
        for _ in range(int((plan.duration + 1.0) * 1000)):
            gt = sim.ground_truth()
            assert not gt.fell
            st = RobotState(gt.utime, gt.tick, gt.q, gt.v, gt.foot_contact, gt.wrench_world_foot[:, 2],
                            "ground_truth")
            cmd, status = ctrl.step(st, plan)
            assert status.qp_status == 0, status.qp_status_text
            sim.set_command(sim_core.JointCommand(cmd.tau, cmd.kp, cmd.kd, cmd.q_d, cmd.v_d, cmd.sensor_tick,
                                                  "controller"))
            sim.step()
            if status.touchdown_foot >= 0 and next_step < len(steps) and \
                    steps[next_step].foot == status.touchdown_foot:
                foot = status.touchdown_foot
                landed.append(np.linalg.norm(gt.p_world_foot[foot, :2] - steps[next_step].p[:2]))
                next_step += 1
                if next_step < len(steps):
                    new = planner.plan(fplan, next_step, cfs(gt), False, plan, next_step + 1).plan
                    assert new.status == 0, new.status_reason
                    plan = new
        gt = sim.ground_truth()
    finally:
        sim.close()
    assert next_step == 4
    assert max(landed) < 0.03
    assert gt.p_world_com[0] > 0.4  # walked forward ~0.5 m


def test_observer_holds_a_heavier_robot_at_its_height(robot):
    """The simulated robot 11 kg heavier than the model, its COMs moved (--model-error 1): standing,
    the plain controller's COM (the model's, from the measured joints) sags below its target (19 mm
    after 3 s, still sinking); with the unmodelled-wrench observer the feet carry the true weight and
    the sag is gone. The few mm forward error is the QP's compromise with the posture
    task, there with or without the observer."""
    from services.common.atlas_model import ModelError

    err = {}
    for on in (False, True):
        log = run(robot, BalanceTarget(), 3.0, model_error=ModelError(1), disturbance={"enabled": on})
        assert not log["fell"] and np.all(log["status"] == 0)
        err[on] = np.abs(log["model_com_err"][2500:]).max(axis=0)
    assert err[False][2] > 0.01
    assert err[True][2] < 0.2 * err[False][2]
    assert np.all(err[True][:2] < 0.005)
