"""The pinocchio model of Atlas used by the controller, planner and estimator.

`load_model()` builds it from the generated URDF (`atlas_model.urdf_path()`) with a free-flyer
root joint at the pelvis, and adds operational frames that are not in the URDF:
  * `l_sole`, `r_sole`: the sole centre on the bottom of each foot, axes parallel to the foot
    link frame (from `atlas_model.FOOT_SOLE`); contact wrenches and the centre-of-pressure
    constraints of the QP (paper Section III) are expressed there.
The link frames `pelvis`, `utorso`, `l_foot`, `r_foot`, ... are the URDF's body frames.

Coordinates (docs/CONTRACTS.md): q = [p_world_pelvis (3) m, quat x y z w (4), joints (30) rad],
v = [pelvis linear velocity in the pelvis frame (3) m/s, angular velocity in the pelvis frame
(3) rad/s, joint rates (30) rad/s]; joint k of atlas_model.JOINT_NAMES is q[7 + k], v[6 + k].
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

from services.common import atlas_model as am

SOLE_FRAMES = ("l_sole", "r_sole")  # index 0 = left, 1 = right, same as atlas_model.FOOT_LINKS
Q_JOINTS = slice(7, 7 + am.NUM_JOINTS)  # joint block of q
V_JOINTS = slice(6, 6 + am.NUM_JOINTS)  # joint block of v


class ModelError(RuntimeError):
    """The pinocchio model does not match the project's model definition."""


@functools.cache
def load_model() -> pin.Model:
    """The Atlas pinocchio model with a JointModelFreeFlyer root, cached per process.

    Treat it as read-only (it is shared); make a `model.createData()` per user/thread.
    """
    model = pin.buildModelFromUrdf(str(am.urdf_path()), pin.JointModelFreeFlyer())
    for foot, sole in zip(am.FOOT_LINKS, SOLE_FRAMES, strict=True):
        foot_id = model.getFrameId(foot, pin.FrameType.BODY)
        if foot_id >= model.nframes:
            raise ModelError(f"foot body frame {foot!r} missing from the URDF model")
        foot_frame = model.frames[foot_id]
        placement = foot_frame.placement * pin.SE3(np.eye(3), am.FOOT_SOLE.offset)
        model.addFrame(pin.Frame(sole, foot_frame.parentJoint, foot_id, placement, pin.FrameType.OP_FRAME))
    _check(model)
    return model


def _check(model: pin.Model) -> None:
    """Raise ModelError unless the joints are JOINT_NAMES at q index 7+i and v index 6+i."""
    names = tuple(model.names[2:])
    if names != am.JOINT_NAMES:
        raise ModelError(f"pinocchio joint order {names} differs from atlas_model.JOINT_NAMES")
    if model.nq != 7 + am.NUM_JOINTS or model.nv != 6 + am.NUM_JOINTS:
        raise ModelError(f"model nq={model.nq} nv={model.nv}, expected 37 and 36")
    for i, name in enumerate(am.JOINT_NAMES):
        jid = model.getJointId(name)
        if model.joints[jid].idx_q != 7 + i or model.joints[jid].idx_v != 6 + i:
            raise ModelError(f"joint {name}: idx_q={model.joints[jid].idx_q} idx_v={model.joints[jid].idx_v},"
                             f" expected {7 + i} and {6 + i}")
    for frame in SOLE_FRAMES + (am.PELVIS_LINK, am.TORSO_LINK) + am.FOOT_LINKS:
        if not model.existFrame(frame):
            raise ModelError(f"frame {frame!r} missing")


def joint_index_slices() -> tuple[slice, slice]:
    """(slice of the joints in q, slice of the joints in v): q[7:37], v[6:36], JOINT_NAMES order."""
    return Q_JOINTS, V_JOINTS


def q_index(joint: str) -> int:
    """Index of a joint's angle in q (7 + its position in JOINT_NAMES)."""
    return 7 + am.JOINT_INDEX[joint]


def v_index(joint: str) -> int:
    """Index of a joint's rate in v (6 + its position in JOINT_NAMES)."""
    return 6 + am.JOINT_INDEX[joint]


def frame_id(name: str) -> int:
    """Frame index by name in load_model() (e.g. 'l_sole', 'utorso'); ModelError if missing."""
    model = load_model()
    if not model.existFrame(name):
        raise ModelError(f"no frame {name!r} in the Atlas model")
    return model.getFrameId(name)


def sole_frame_ids() -> tuple[int, int]:
    """(left, right) frame indices of l_sole, r_sole."""
    return frame_id(SOLE_FRAMES[0]), frame_id(SOLE_FRAMES[1])


def nominal_sole_xy() -> tuple[tuple[float, float], tuple[float, float]]:
    """(x, y) of the left and right sole centres in the nominal stance (nominal_configuration()):
    where every walk's footsteps start."""
    model = load_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, am.nominal_configuration())
    left, right = (tuple(data.oMf[f].translation[:2]) for f in sole_frame_ids())
    return left, right
