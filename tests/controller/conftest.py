"""Shared fixtures of the controller tests: the Atlas model, nominal states, one tick's problems."""

from __future__ import annotations

import numpy as np
import pytest

from services.common import atlas_model as am
from services.common.constants import GRAVITY_MPS2
from services.common.state import RobotState
from services.controller.config import load_config
from services.controller.core import Controller
from services.controller.robot import atlas_robot_model


@pytest.fixture(scope="session")
def robot():
    return atlas_robot_model()


def nominal_state(robot, tick: int = 0, dq: np.ndarray | None = None,
                  v: np.ndarray | None = None) -> RobotState:
    """Nominal stance, both feet loaded with half the weight each."""
    q = am.nominal_configuration().copy()
    if dq is not None:
        q[7:] += dq
    w = robot.mass * GRAVITY_MPS2
    return RobotState(utime=tick * 1000, tick=tick, q=q, v=np.zeros(36) if v is None else v,
                      contact=np.array([True, True]), force_z=np.array([0.5 * w, 0.5 * w]))


def make_controller(robot, **sections) -> Controller:
    return Controller(load_config(**sections), robot=robot)


@pytest.fixture
def state(robot):
    return nominal_state(robot)
