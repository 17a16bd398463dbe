"""The project's own Atlas v4 model: links, joints, inertias, limits, and a URDF writer.

The numbers (masses, centre-of-mass offsets, inertia tensors, joint origins, axes and limits,
primitive collision shapes) are facts of Boston Dynamics' Atlas v4 with the MultiSense SL head,
as published in the public Atlas v4 URDF description. The
tables below are this project's own; the URDF that PyBullet and pinocchio load is generated from
them at run time by `urdf_path()` (build/model/atlas.urdf), never checked in.

Deliberate differences from the public description:
  * ankle effort limits are Atlas's real ones (akx 360 N m, aky 740 N m); the public file lowers
    them, and with the lowered limits the robot cannot stand (docs/experiments.md);
  * visuals are coloured primitives (the collision shapes), no meshes;
  * the foot collision box is built from `FOOT_SOLE`, the single source of truth for the sole
    (the simulator's contact box and the controller's support polygon, paper Section III).

Frames: every link frame is the joint frame of the joint that ends in it; the pelvis frame is the
floating base (pinocchio free-flyer). The IMU is modelled at the pelvis frame (`IMU_LINK`); the
real Atlas IMU sits in the pelvis, its small offset from the pelvis frame is not modelled.
Units: m, kg, kg m^2, rad, rad/s, N m. Quaternions x y z w.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PI = math.pi
HALF_PI = 0.5 * math.pi

# --------------------------------------------------------------------------------------------
# Data types
# --------------------------------------------------------------------------------------------

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Box:
    """A box primitive: full side lengths [m], pose in the link frame (xyz [m], rpy [rad])."""

    size: Vec3
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Cylinder:
    """A cylinder along its local z: radius, length [m]; pose in the link frame."""

    radius: float
    length: float
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Sphere:
    """A sphere: radius [m], centre in the link frame [m]."""

    radius: float
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


Shape = Box | Cylinder | Sphere


@dataclass(frozen=True)
class Link:
    """A rigid body.

    mass [kg]; com: centre of mass in the link frame [m]; inertia: (ixx, ixy, ixz, iyy, iyz, izz)
    about the COM in axes parallel to the link frame [kg m^2]; shapes: collision primitives (also
    drawn as visuals); colour: rgba of the visuals.
    """

    name: str
    mass: float
    com: Vec3
    inertia: tuple[float, float, float, float, float, float]
    shapes: tuple[Shape, ...]
    colour: tuple[float, float, float, float]

    def inertia_matrix(self) -> np.ndarray:
        """3x3 inertia tensor about the COM [kg m^2]."""
        return _inertia_matrix(self.inertia)


def _inertia_matrix(inertia) -> np.ndarray:
    """(ixx, ixy, ixz, iyy, iyz, izz) -> the symmetric 3x3 tensor."""
    ixx, ixy, ixz, iyy, iyz, izz = inertia
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


@dataclass(frozen=True)
class Joint:
    """A revolute joint.

    xyz [m], rpy [rad]: pose of the child (joint) frame in the parent link frame at q = 0;
    axis: unit rotation axis in the joint frame; lower, upper [rad]; velocity [rad/s];
    effort [N m]; damping [N m s/rad] (viscous, as in the public description).
    """

    name: str
    parent: str
    child: str
    xyz: Vec3
    rpy: Vec3
    axis: Vec3
    lower: float
    upper: float
    velocity: float
    effort: float
    damping: float


@dataclass(frozen=True)
class FootSole:
    """The sole of each foot: a rectangle under the foot link.

    length (x) and width (y) of the sole [m]; (x, y, z): sole centre (on the bottom surface) in
    the foot link frame [m]; thickness: height of the foot collision box above the sole [m].
    The foot collision box of the generated URDF is built from this, and so is the support
    polygon / centre-of-pressure constraint of the controller (paper Section III, CoP limits).
    """

    length: float
    width: float
    x: float
    y: float
    z: float
    thickness: float

    @property
    def offset(self) -> np.ndarray:
        """Sole centre in the foot link frame [m]."""
        return np.array([self.x, self.y, self.z])

    def corners(self) -> np.ndarray:
        """(4, 3) sole corners in the foot link frame [m]: toe-left, toe-right, heel-right, heel-left."""
        hl, hw = 0.5 * self.length, 0.5 * self.width
        return np.array([[self.x + sx * hl, self.y + sy * hw, self.z]
                         for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])


# Atlas's contact sole, ~0.26 x 0.13 m, as IHMC's and MIT's Atlas models use (heel and toe contact
# points 0.26 m apart, ~0.13 m across), not the public URDF's 0.327 x 0.234 m box around the foot
# mesh: heel at x = -0.082, toe at 0.178 in the foot frame; bottom face where the mesh box has it.
FOOT_SOLE = FootSole(length=0.26, width=0.13, x=0.048, y=0.0, z=-0.074119, thickness=0.05)

FOOT_LINKS = ("l_foot", "r_foot")  # index 0 = left, 1 = right (CONTRACTS.md)
PELVIS_LINK = "pelvis"  # floating base
TORSO_LINK = "utorso"
IMU_LINK = "pelvis"  # the IMU is modelled at the pelvis frame (no offset)

# Real Atlas ankle torque limits [N m] (the public description lowers them to 45 / 92).
ANKLE_AKX_EFFORT = 360.0
ANKLE_AKY_EFFORT = 740.0

# Visual colours (rgba).
_DARK = (0.20, 0.21, 0.24, 1.0)
_GREY = (0.62, 0.64, 0.68, 1.0)
_BLUE = (0.16, 0.33, 0.62, 1.0)
_BLACK = (0.08, 0.08, 0.09, 1.0)
_STEEL = (0.45, 0.47, 0.50, 1.0)

# --------------------------------------------------------------------------------------------
# Links: mass [kg], COM in the link frame [m], inertia (ixx, ixy, ixz, iyy, iyz, izz) [kg m^2],
# primitive shapes (collision = visual), colour. Head mass includes the MultiSense SL sensors.
# --------------------------------------------------------------------------------------------


def _foot_box() -> Box:
    """The foot collision box, built from FOOT_SOLE (its bottom face is the sole)."""
    s = FOOT_SOLE
    return Box((s.length, s.width, s.thickness), (s.x, s.y, s.z + 0.5 * s.thickness))


LINKS: tuple[Link, ...] = (
    Link("pelvis", 80.309, (0.0638, 0.0, 0.0071),
        (0.1244, 0.0008, -0.0007, 0.0958, -0.0005, 0.1167), (
        Sphere(0.011, (0.0, 0.0, 0.01)),
        Cylinder(0.11, 0.06, (-0.03, 0.0, 0.01), (HALF_PI, 0.0, 0.0)),
        Cylinder(0.16, 0.05, (0.01, 0.042, 0.09)),
        Cylinder(0.16, 0.05, (0.01, -0.042, 0.09)),
        Box((0.1, 0.15, 0.2), (-0.1, 0.0, -0.02)),
    ), _DARK),
    Link("ltorso", 2.27, (-0.0112984, -3.15366e-06, 0.0746835),
        (0.0039092, -5.04491e-08, -0.000342157, 0.00341694, 4.87119e-07, 0.00174492), (
    ), _STEEL),
    Link("mtorso", 0.799, (-0.00816266, -0.0131245, 0.0305974),
        (0.000454181, -6.10764e-05, 3.94009e-05, 0.000483282, 5.27463e-05, 0.000444215), (
        Cylinder(0.02, 0.15, (0.0, 0.0, 0.02)),
    ), _STEEL),
    Link("utorso", 4.409, (-0.0622, 0.0023, 0.3157),
        (1.577, -0.032, 0.102, 1.602, 0.047, 0.565), (
        Box((0.4, 0.35, 0.5), (-0.102, 0.0, 0.25)),
        Box((0.13, 0.5, 0.1), (0.2, 0.0, 0.46), (0.0, 1.5707, 0.0)),
        Box((0.2, 0.23, 0.1), (0.2, 0.0, 0.285), (0.0, 1.7, 0.0)),
        Box((0.2, 0.18, 0.1), (0.15, 0.0, 0.1), (0.0, 2.0, 0.0)),
        Box((0.506306, 0.341719, 0.12), (-0.035, 0.0, 0.6265)),
        Cylinder(0.008, 0.13, (0.208, 0.0, 0.8215), (1.5707, 0.0, 0.0)),
        Cylinder(0.008, 0.15, (0.208, -0.125, 0.745), (-0.38535, 0.0, 0.0)),
        Cylinder(0.008, 0.15, (0.208, 0.125, 0.745), (0.38535, 0.0, 0.0)),
        Cylinder(0.008, 0.15, (0.063, -0.125, 0.745), (-0.38535, 0.0, 0.0)),
        Cylinder(0.008, 0.15, (0.063, 0.125, 0.745), (0.38535, 0.0, 0.0)),
        Cylinder(0.008, 0.15, (0.14, 0.06, 0.8215), (1.5707, 0.0, 1.5707)),
        Cylinder(0.008, 0.15, (0.14, -0.06, 0.8215), (1.5707, 0.0, 1.5707)),
        Box((0.2, 0.25, 0.01), (-0.029, 0.0, 0.731), (0.0, -0.65, 0.0)),
        Cylinder(0.008, 0.13, (0.063, 0.0, 0.8215), (1.5707, 0.0, 0.0)),
        Cylinder(0.055, 0.016, (0.261, 0.156, 0.6215), (1.5707, 0.0, 0.0)),
        Cylinder(0.055, 0.016, (0.261, -0.156, 0.6215), (1.5707, 0.0, 0.0)),
    ), _BLUE),
    Link("head", 1.41984, (-0.075493, 3.3383e-05, 0.02774),
        (0.0039688, -1.5797e-06, -0.00089293, 0.0041178, -6.8415e-07, 0.0035243), (
        Box((0.1311, 0.12, 0.0591), (-0.0503, 0.0, -0.00195)),
        Box((0.0468, 0.12, 0.1184), (-0.093, 0.0, 0.0868)),
    ), _BLACK),
    Link("l_clav", 4.466, (0.0, -0.048, -0.084),
        (0.011, 0.0, 0.0, 0.009, 0.004, 0.004), (
        Cylinder(0.0555, 0.1525, (0.0, -0.11, -0.248), (0.0, HALF_PI, 0.0)),
        Cylinder(0.067, 0.26, (0.005, -0.015, -0.08)),
        Box((0.1, 0.07, 0.072), (0.004, -0.064, -0.247), (1.05, 0.0, 0.0)),
    ), _GREY),
    Link("l_scap", 3.899, (0.0, 0.0, 0.0),
        (0.00319, 0.0, 0.0, 0.00583, 0.0, 0.00583), (
        Cylinder(0.057, 0.105, (-0.005, -0.115, -0.014), (HALF_PI, 0.0, 0.0)),
        Box((0.16, 0.17, 0.08), (-0.005, -0.075, -0.015)),
        Box((0.02, 0.029, 0.018), (0.076, -0.0615, 0.0128), (2.25, 0.0, 0.0)),
        Box((0.028, 0.09, 0.05), (-0.075, 0.015, 0.019), (1.0, 0.0, 0.0)),
    ), _DARK),
    Link("l_uarm", 4.386, (0.0, 0.065, 0.0),
        (0.00656, 0.0, 0.0, 0.00358, 0.0, 0.00656), (
        Cylinder(0.065, 0.11, (0.0, -0.035, 0.0), (1.5708, 0.0, 0.0)),
        Cylinder(0.047, 0.142, (-0.005, -0.111, 0.017), (0.0, 1.5708, 0.0)),
        Box((0.05, 0.07, 0.15), (-0.001, -0.043, 0.01), (0.0, HALF_PI, 0.0)),
    ), _GREY),
    Link("l_larm", 3.248, (0.0, 0.0, 0.0),
        (0.00265, 0.0, 0.0, 0.00446, 0.0, 0.00446), (
        Cylinder(0.045, 0.125, (0.001, -0.127, 0.0), (HALF_PI, 0.0, 0.0)),
        Box((0.135, 0.15, 0.06), (0.001, -0.051, 0.0)),
    ), _DARK),
    Link("l_ufarm", 4.386, (0.0, 0.065, 0.0),
        (0.00656, 0.0, 0.0, 0.00358, 0.0, 0.00656), (
        Cylinder(0.045, 0.125, (0.0, -0.13, 0.004), (0.0, 1.5708, 0.0)),
        Box((0.135, 0.1, 0.045), (0.001, -0.053, -0.002)),
    ), _GREY),
    Link("l_lfarm", 2.509, (0.0, 0.0, 0.0),
        (0.00265, 0.0, 0.0, 0.00446, 0.0, 0.00446), (
        Cylinder(0.03, 0.05, (0.001, -0.1, -0.01), (HALF_PI, 0.0, 0.0)),
        Box((0.13, 0.09, 0.07), (0.001, -0.05, -0.01)),
    ), _DARK),
    Link("l_hand", 1.0, (0.0, 0.0, 0.0),
        (0.0001, 0.0, 0.0, 0.0001, 0.0, 0.0001), (
        Sphere(0.03, (0.0, -0.15, 0.01)),
    ), _BLACK),
    Link("r_clav", 4.466, (0.0, -0.048, -0.084),
        (0.011, 0.0, 0.0, 0.009, 0.004, 0.004), (
        Cylinder(0.0555, 0.1525, (0.0, -0.11, -0.248), (0.0, HALF_PI, 0.0)),
        Cylinder(0.067, 0.26, (0.005, -0.015, -0.08)),
        Box((0.1, 0.07, 0.072), (0.004, -0.064, -0.247), (1.05, 0.0, 0.0)),
    ), _GREY),
    Link("r_scap", 3.899, (0.0, 0.0, 0.0),
        (0.00319, 0.0, 0.0, 0.00583, 0.0, 0.00583), (
        Cylinder(0.057, 0.105, (-0.005, -0.115, -0.014), (HALF_PI, 0.0, 0.0)),
        Box((0.16, 0.17, 0.08), (-0.005, -0.075, -0.015)),
        Box((0.02, 0.029, 0.018), (0.076, -0.0615, 0.0128), (2.25, 0.0, 0.0)),
        Box((0.028, 0.09, 0.05), (-0.075, 0.015, 0.019), (1.0, 0.0, 0.0)),
    ), _DARK),
    Link("r_uarm", 4.386, (0.0, 0.065, 0.0),
        (0.00656, 0.0, 0.0, 0.00358, 0.0, 0.00656), (
        Cylinder(0.065, 0.11, (0.0, -0.035, 0.0), (1.5708, 0.0, 0.0)),
        Cylinder(0.047, 0.142, (-0.005, -0.111, 0.017), (0.0, 1.5708, 0.0)),
        Box((0.05, 0.07, 0.15), (-0.001, -0.043, 0.01), (0.0, HALF_PI, 0.0)),
    ), _GREY),
    Link("r_larm", 3.248, (0.0, 0.0, 0.0),
        (0.00265, 0.0, 0.0, 0.00446, 0.0, 0.00446), (
        Cylinder(0.045, 0.125, (0.001, -0.127, 0.0), (HALF_PI, 0.0, 0.0)),
        Box((0.135, 0.15, 0.06), (0.001, -0.051, 0.0)),
    ), _DARK),
    Link("r_ufarm", 4.386, (0.0, 0.065, 0.0),
        (0.00656, 0.0, 0.0, 0.00358, 0.0, 0.00656), (
        Cylinder(0.045, 0.125, (0.0, -0.13, 0.004), (0.0, 1.5708, 0.0)),
        Box((0.135, 0.1, 0.045), (0.001, -0.053, -0.002)),
    ), _GREY),
    Link("r_lfarm", 2.509, (0.0, 0.0, 0.0),
        (0.00265, 0.0, 0.0, 0.00446, 0.0, 0.00446), (
        Cylinder(0.03, 0.05, (0.001, -0.1, -0.01), (HALF_PI, 0.0, 0.0)),
        Box((0.13, 0.09, 0.07), (0.001, -0.05, -0.01)),
    ), _DARK),
    Link("r_hand", 1.0, (0.0, 0.0, 0.0),
        (0.0001, 0.0, 0.0, 0.0001, 0.0, 0.0001), (
        Sphere(0.03, (0.0, -0.15, -0.01)),
    ), _BLACK),
    Link("l_uglut", 1.959, (0.00529262, -0.00344732, 0.00313046),
        (0.00074276, -3.79607e-08, -2.79549e-05, 0.000688179, -3.2735e-08, 0.00041242), (
        Box((0.05, 0.1, 0.1), (0.01, 0.005, 0.0), (0.52539, 0.0, 0.0)),
        Cylinder(0.019841, 0.080842, (0.0, 0.0, 0.0)),
    ), _STEEL),
    Link("l_lglut", 0.898, (0.0133341, 0.0170484, -0.0312052),
        (0.000691326, -2.24344e-05, 2.50508e-06, 0.00126856, 0.000137862, 0.00106487), (
        Box((0.125, 0.05, 0.08), (0.015, 0.026, -0.028)),
        Cylinder(0.02009687, 0.060306, (0.05, 0.027488, -0.067), (HALF_PI, 0.0, 0.0)),
        Cylinder(0.02, 0.144, (0.0115, 0.0, 0.0), (0.0, HALF_PI, 0.0)),
    ), _STEEL),
    Link("l_uleg", 8.204, (0.0, 0.0, -0.21),
        (0.09, 0.0, 0.0, 0.09, 0.0, 0.02), (
        Cylinder(0.09, 0.15, (-0.0199, 0.00585, -0.122)),
        Cylinder(0.07, 0.15, (-0.032, -0.005, -0.224), (0.0, -0.3, 0.0)),
        Cylinder(0.05, 0.15, (0.003, 0.015, -0.254), (-0.15, 0.13, 0.0)),
        Box((0.07, 0.038, 0.15), (-0.007, -0.053, -0.052)),
        Box((0.07, 0.038, 0.14), (-0.017, 0.0595, -0.049)),
    ), _GREY),
    Link("l_lleg", 4.515, (0.001, 0.0, -0.187),
        (0.077, 0.0, -0.003, 0.076, 0.0, 0.01), (
        Cylinder(0.07, 0.4, (0.02, 0.00295, -0.182), (0.0, 0.1, 0.0)),
    ), _GREY),
    Link("l_talus", 0.125, (0.0, 0.0, 0.0),
        (1.01674e-05, 0.0, 0.0, 8.42775e-06, 0.0, 1.30101e-05), (
        Cylinder(0.010181, 0.029542, (0.0, 0.0, 0.0), (0.0, HALF_PI, 0.0)),
        Cylinder(0.010348, 0.010059, (0.0, 0.0, 0.0), (HALF_PI, 0.0, 0.0)),
    ), _STEEL),
    Link("l_foot", 2.41, (0.027, 0.0, -0.067),
        (0.002, 0.0, 0.0, 0.007, 0.0, 0.008), (
        _foot_box(),
    ), _DARK),
    Link("r_uglut", 1.959, (0.00529262, 0.00344732, 0.00313046),
        (0.00074276, 3.79607e-08, -2.79549e-05, 0.000688179, 3.2735e-08, 0.00041242), (
        Box((0.05, 0.1, 0.1), (0.01, -0.005, 0.0), (-0.52539, 0.0, 0.0)),
        Cylinder(0.019841, 0.080842, (0.0, 0.0, 0.0)),
    ), _STEEL),
    Link("r_lglut", 0.898, (0.0133341, -0.0170484, -0.0312052),
        (0.000691326, 2.24344e-05, 2.50508e-06, 0.00126856, -0.000137862, 0.00106487), (
        Box((0.125, 0.05, 0.08), (0.015, -0.026, -0.028)),
        Cylinder(0.02009687, 0.060306, (0.05, -0.027488, -0.067), (HALF_PI, 0.0, 0.0)),
        Cylinder(0.02, 0.142, (0.0105, 0.0, 0.0), (0.0, HALF_PI, 0.0)),
    ), _STEEL),
    Link("r_uleg", 8.204, (0.0, 0.0, -0.21),
        (0.09, 0.0, 0.0, 0.09, 0.0, 0.02), (
        Cylinder(0.09, 0.15, (-0.0199, -0.00585, -0.122)),
        Cylinder(0.07, 0.15, (-0.032, 0.005, -0.224), (0.0, -0.3, 0.0)),
        Cylinder(0.05, 0.15, (0.003, -0.015, -0.254), (0.15, 0.13, 0.0)),
        Box((0.07, 0.038, 0.15), (-0.007, 0.053, -0.052)),
        Box((0.07, 0.038, 0.14), (-0.017, -0.0595, -0.049)),
    ), _GREY),
    Link("r_lleg", 4.515, (0.001, 0.0, -0.187),
        (0.077, 0.0, -0.003, 0.076, 0.0, 0.01), (
        Cylinder(0.07, 0.4, (0.02, -0.00295, -0.182), (0.0, 0.1, 0.0)),
    ), _GREY),
    Link("r_talus", 0.125, (0.0, 0.0, 0.0),
        (1.01674e-05, 0.0, 0.0, 8.42775e-06, 0.0, 1.30101e-05), (
        Cylinder(0.010181, 0.029542, (0.0, 0.0, 0.0), (0.0, HALF_PI, 0.0)),
        Cylinder(0.010348, 0.010059, (0.0, 0.0, 0.0), (HALF_PI, 0.0, 0.0)),
    ), _STEEL),
    Link("r_foot", 2.41, (0.027, 0.0, -0.067),
        (0.002, 0.0, 0.0, 0.007, 0.0, 0.008), (
        _foot_box(),
    ), _DARK),
)

# --------------------------------------------------------------------------------------------
# Joints (all revolute): parent, child, origin xyz [m] (and rpy [rad] where not zero), axis,
# lower, upper [rad], velocity [rad/s], effort [N m], damping [N m s/rad].
# --------------------------------------------------------------------------------------------

_O = (0.0, 0.0, 0.0)
_X = (1.0, 0.0, 0.0)
_Y = (0.0, 1.0, 0.0)
_Z = (0.0, 0.0, 1.0)
_NX = (-1.0, 0.0, 0.0)
_NY = (0.0, -1.0, 0.0)


def _revolute(name: str, parent: str, child: str, xyz: Vec3, axis: Vec3, lower: float, upper: float,
              velocity: float, effort: float, rpy: Vec3 = _O, damping: float = 0.1) -> Joint:
    return Joint(name, parent, child, tuple(float(x) for x in xyz), tuple(float(x) for x in rpy),
                 axis, float(lower), float(upper), float(velocity), float(effort), float(damping))


JOINTS: tuple[Joint, ...] = (
    _revolute("back_bkz", "pelvis", "ltorso", (-0.0125, 0, 0.0), _Z, -0.663225, 0.663225, 12, 106),
    _revolute("back_bky", "ltorso", "mtorso", (0.0, 0, 0.162), _Y, -0.219388, 0.538783, 9, 445),
    _revolute("back_bkx", "mtorso", "utorso", (0.0, 0, 0.05), _X, -0.523599, 0.523599, 12, 300),
    _revolute("neck_ry", "utorso", "head", (0.2546, 0, 0.6215), _Y, -0.602139, 1.14319, 6.28, 5),
    _revolute("l_arm_shz", "utorso", "l_clav", (0.1406, 0.2256, 0.4776), _Z, -1.5708, 0.785398, 12, 87,
              rpy=(0, 0, PI)),
    _revolute("l_arm_shx", "l_clav", "l_scap", (0.0, -0.11, -0.245), _NX, -1.5708, 1.5708, 12, 99),
    _revolute("l_arm_ely", "l_scap", "l_uarm", (0.0, -0.187, -0.016), _NY, 0, 3.14159, 12, 63, damping=0.2),
    _revolute("l_arm_elx", "l_uarm", "l_larm", (0.0, -0.119, 0.0092), _NX, 0, 2.35619, 12, 112, damping=0.2),
    _revolute("l_arm_wry", "l_larm", "l_ufarm", (0.0, -0.187, -0.0092), _NY, 0, 3.14159, 12, 25,
              rpy=(0, PI, 0)),
    _revolute("l_arm_wrx", "l_ufarm", "l_lfarm", (0.0, -0.119, 0.0092), _X, -1.1781, 1.1781, 12, 25),
    _revolute("l_arm_wry2", "l_lfarm", "l_hand", _O, _Y, -0.001, 0.001, 1, 5, rpy=(0, PI, 0)),
    _revolute("r_arm_shz", "utorso", "r_clav", (0.1406, -0.2256, 0.4776), _Z, -0.785398, 1.5708, 12, 87),
    _revolute("r_arm_shx", "r_clav", "r_scap", (0.0, -0.11, -0.245), _X, -1.5708, 1.5708, 12, 99),
    _revolute("r_arm_ely", "r_scap", "r_uarm", (0.0, -0.187, -0.016), _Y, 0, 3.14159, 12, 63, damping=0.2),
    _revolute("r_arm_elx", "r_uarm", "r_larm", (0.0, -0.119, 0.0092), _X, -2.35619, 0, 12, 112, damping=0.2),
    _revolute("r_arm_wry", "r_larm", "r_ufarm", (0.0, -0.187, -0.0092), _Y, 0, 3.14159, 12, 25),
    _revolute("r_arm_wrx", "r_ufarm", "r_lfarm", (0.0, -0.119, 0.0092), _X, -1.1781, 1.1781, 12, 25),
    _revolute("r_arm_wry2", "r_lfarm", "r_hand", _O, _Y, -0.001, 0.001, 1, 5),
    _revolute("l_leg_hpz", "pelvis", "l_uglut", (0.0, 0.089, 0), _Z, -0.174358, 0.786794, 12, 275),
    _revolute("l_leg_hpx", "l_uglut", "l_lglut", _O, _X, -0.523599, 0.523599, 12, 530),
    _revolute("l_leg_hpy", "l_lglut", "l_uleg", _O, _Y, -1.61234, 0.65764, 12, 840),
    _revolute("l_leg_kny", "l_uleg", "l_lleg", (0.0, 0, -0.374), _Y, 0, 2.35637, 12, 890, damping=0.2),
    _revolute("l_leg_aky", "l_lleg", "l_talus", (0.0, 0, -0.422), _Y, -1.0, 0.7, 12, ANKLE_AKY_EFFORT),
    _revolute("l_leg_akx", "l_talus", "l_foot", _O, _X, -0.8, 0.8, 12, ANKLE_AKX_EFFORT),
    _revolute("r_leg_hpz", "pelvis", "r_uglut", (0.0, -0.089, 0), _Z, -0.786794, 0.174358, 12, 275),
    _revolute("r_leg_hpx", "r_uglut", "r_lglut", _O, _X, -0.523599, 0.523599, 12, 530),
    _revolute("r_leg_hpy", "r_lglut", "r_uleg", _O, _Y, -1.61234, 0.65764, 12, 840),
    _revolute("r_leg_kny", "r_uleg", "r_lleg", (0.0, 0, -0.374), _Y, 0, 2.35637, 12, 890, damping=0.2),
    _revolute("r_leg_aky", "r_lleg", "r_talus", (0.0, 0, -0.422), _Y, -1.0, 0.7, 12, ANKLE_AKY_EFFORT),
    _revolute("r_leg_akx", "r_talus", "r_foot", _O, _X, -0.8, 0.8, 12, ANKLE_AKX_EFFORT),
)

LINK_BY_NAME: dict[str, Link] = {lk.name: lk for lk in LINKS}
JOINT_BY_NAME: dict[str, Joint] = {j.name: j for j in JOINTS}

# The 30 actuated joints in pinocchio's joint order for the generated URDF (depth-first from the
# pelvis, children in the order pinocchio's URDF parser visits them). tests/test_model.py checks
# that pinocchio's order equals this tuple.
JOINT_NAMES: tuple[str, ...] = (
    "back_bkz", "back_bky", "back_bkx",
    "l_arm_shz", "l_arm_shx", "l_arm_ely", "l_arm_elx", "l_arm_wry", "l_arm_wrx", "l_arm_wry2",
    "neck_ry",
    "r_arm_shz", "r_arm_shx", "r_arm_ely", "r_arm_elx", "r_arm_wry", "r_arm_wrx", "r_arm_wry2",
    "l_leg_hpz", "l_leg_hpx", "l_leg_hpy", "l_leg_kny", "l_leg_aky", "l_leg_akx",
    "r_leg_hpz", "r_leg_hpx", "r_leg_hpy", "r_leg_kny", "r_leg_aky", "r_leg_akx",
)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(JOINT_NAMES)}

assert sorted(JOINT_NAMES) == sorted(JOINT_BY_NAME), "JOINT_NAMES and JOINTS disagree"
assert NUM_JOINTS == 30


def total_mass() -> float:
    """Sum of the link masses [kg] (173.2 kg, head and sensors included)."""
    return float(sum(lk.mass for lk in LINKS))


def effort_limits() -> np.ndarray:
    """(30,) joint torque limits [N m] in JOINT_NAMES order."""
    return np.array([JOINT_BY_NAME[n].effort for n in JOINT_NAMES])


def velocity_limits() -> np.ndarray:
    """(30,) joint velocity limits [rad/s] in JOINT_NAMES order."""
    return np.array([JOINT_BY_NAME[n].velocity for n in JOINT_NAMES])


def position_limits() -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper): two (30,) arrays of joint position limits [rad] in JOINT_NAMES order."""
    return (np.array([JOINT_BY_NAME[n].lower for n in JOINT_NAMES]),
            np.array([JOINT_BY_NAME[n].upper for n in JOINT_NAMES]))


# --------------------------------------------------------------------------------------------
# URDF writer
# --------------------------------------------------------------------------------------------

ROBOT_NAME = "atlas_v4"
REPO_ROOT = Path(__file__).resolve().parents[2]
URDF_RELATIVE_PATH = Path("build/model/atlas.urdf")


def _f(x: float) -> str:
    return repr(float(x))


def _v(v) -> str:
    return " ".join(_f(x) for x in v)


def _geometry(shape: Shape) -> str:
    if isinstance(shape, Box):
        return f'<box size="{_v(shape.size)}"/>'
    if isinstance(shape, Cylinder):
        return f'<cylinder radius="{_f(shape.radius)}" length="{_f(shape.length)}"/>'
    if isinstance(shape, Sphere):
        return f'<sphere radius="{_f(shape.radius)}"/>'
    raise TypeError(f"unknown shape {shape!r}")


def _link_xml(link: Link) -> list[str]:
    ixx, ixy, ixz, iyy, iyz, izz = link.inertia
    out = [
        f'  <link name="{link.name}">',
        "    <inertial>",
        f'      <origin xyz="{_v(link.com)}" rpy="0 0 0"/>',
        f'      <mass value="{_f(link.mass)}"/>',
        f'      <inertia ixx="{_f(ixx)}" ixy="{_f(ixy)}" ixz="{_f(ixz)}" iyy="{_f(iyy)}" '
        f'iyz="{_f(iyz)}" izz="{_f(izz)}"/>',
        "    </inertial>",
    ]
    for k, shape in enumerate(link.shapes):
        origin = f'<origin xyz="{_v(shape.xyz)}" rpy="{_v(shape.rpy)}"/>'
        out += [
            f'    <visual name="{link.name}_visual_{k}">',
            f"      {origin}",
            f"      <geometry>{_geometry(shape)}</geometry>",
            f'      <material name="{link.name}_colour"><color rgba="{_v(link.colour)}"/></material>',
            "    </visual>",
            f'    <collision name="{link.name}_collision_{k}">',
            f"      {origin}",
            f"      <geometry>{_geometry(shape)}</geometry>",
            "    </collision>",
        ]
    out.append("  </link>")
    return out


def _joint_xml(j: Joint) -> list[str]:
    return [
        f'  <joint name="{j.name}" type="revolute">',
        f'    <parent link="{j.parent}"/>',
        f'    <child link="{j.child}"/>',
        f'    <origin xyz="{_v(j.xyz)}" rpy="{_v(j.rpy)}"/>',
        f'    <axis xyz="{_v(j.axis)}"/>',
        f'    <limit lower="{_f(j.lower)}" upper="{_f(j.upper)}" effort="{_f(j.effort)}" '
        f'velocity="{_f(j.velocity)}"/>',
        f'    <dynamics damping="{_f(j.damping)}" friction="0.0"/>',
        "  </joint>",
    ]


def urdf_text(links: tuple[Link, ...] | None = None) -> str:
    """The URDF of the model, generated from LINKS (or `links`, e.g. perturbed_links) and JOINTS
    (primitive shapes only)."""
    lines = ['<?xml version="1.0"?>',
             "<!-- Generated by services/common/atlas_model.py; do not edit. -->",
             f'<robot name="{ROBOT_NAME}">']
    for link in LINKS if links is None else links:
        lines += _link_xml(link)
    for joint in JOINTS:
        lines += _joint_xml(joint)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class ModelError:
    """A seeded difference between the simulated robot and the model the controller, planner and
    estimator use: every link's mass (and inertia, same shape) scaled by 1 + U(-mass_frac,
    mass_frac), every link's COM moved by up to com_m in a random direction, and a payload_kg point
    mass (a 0.1 m cube's inertia) on the upper torso, payload_offset_m from the torso's COM in a
    random horizontal direction."""

    seed: int
    mass_frac: float = 0.10
    com_m: float = 0.01
    payload_kg: float = 10.0
    payload_offset_m: float = 0.05


def perturbed_links(err: ModelError) -> tuple[tuple[Link, ...], dict]:
    """LINKS with `err` applied, and a description of what was applied (for the run's report)."""
    rng = np.random.default_rng(err.seed)
    out = []
    worst_mass, worst_com = 0.0, 0.0
    for link in LINKS:
        scale = 1.0 + rng.uniform(-err.mass_frac, err.mass_frac)
        d = rng.standard_normal(3)
        d *= rng.uniform(0.0, err.com_m) / max(np.linalg.norm(d), 1e-12)
        com = tuple(float(c) for c in np.asarray(link.com) + d)
        inertia = tuple(scale * i for i in link.inertia)
        mass = link.mass * scale
        if link.name == TORSO_LINK and err.payload_kg > 0.0:
            a = rng.uniform(0.0, 2.0 * math.pi)
            p = np.asarray(com) + err.payload_offset_m * np.array([math.cos(a), math.sin(a), 0.0])
            mp = err.payload_kg
            m_new = mass + mp
            c_new = (mass * np.asarray(com) + mp * p) / m_new
            # inertia about the new COM: the link's and the payload's (a 0.1 m cube), parallel axes
            I = _inertia_matrix(inertia) + np.eye(3) * mp * 0.1**2 / 6.0
            for m_k, c_k in ((mass, np.asarray(com)), (mp, p)):
                r = c_k - c_new
                I = I + m_k * (float(r @ r) * np.eye(3) - np.outer(r, r))
            mass, com = m_new, tuple(float(c) for c in c_new)
            inertia = (I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2])
            payload = {"link": link.name, "kg": mp, "offset_m": err.payload_offset_m,
                       "direction_rad": a}
        worst_mass = max(worst_mass, abs(scale - 1.0))
        worst_com = max(worst_com, float(np.linalg.norm(d)))
        out.append(Link(link.name, mass, com, inertia, link.shapes, link.colour))
    desc = {"seed": err.seed, "mass_frac": err.mass_frac, "com_m": err.com_m,
            "max_mass_change": worst_mass, "max_com_shift_m": worst_com,
            "total_mass_kg": float(sum(lk.mass for lk in out)), "nominal_mass_kg": total_mass(),
            "payload": payload if err.payload_kg > 0.0 else None}
    return tuple(out), desc


def _atomic_write(path: Path, text: str) -> None:
    """Write text to path through a temp file in the same folder and os.replace (atomic)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_urdf(path: str | os.PathLike) -> Path:
    """Write the generated URDF to path (atomically) and return it."""
    path = Path(path)
    _atomic_write(path, urdf_text())
    return path


def urdf_path(root: str | os.PathLike | None = None, model_error: ModelError | None = None) -> Path:
    """Path of build/model/atlas.urdf, (re)generated when missing or stale (content hash); with
    `model_error`, of the perturbed model build/model/atlas_error_<seed>.urdf (the simulator's
    plant when it is to differ from the controller's model).

    root: the folder build/ is under (default: the repository root, found from this file).
    Safe when several processes call it at once: the file is replaced atomically.
    """
    path = Path(REPO_ROOT if root is None else root) / URDF_RELATIVE_PATH
    if model_error is None:
        text = urdf_text()
    else:
        path = path.with_name(f"{path.stem}_error_{model_error.seed}{path.suffix}")
        text = urdf_text(perturbed_links(model_error)[0])
    want = hashlib.sha256(text.encode()).hexdigest()
    try:
        have = hashlib.sha256(path.read_bytes()).hexdigest()
    except FileNotFoundError:
        have = None
    if have != want:
        _atomic_write(path, text)
    return path


# --------------------------------------------------------------------------------------------
# Kinematics from the tables (numpy; no pinocchio needed) and the nominal standing posture
# --------------------------------------------------------------------------------------------


def _rpy_matrix(rpy: Vec3) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _axis_angle(axis: Vec3, angle: float) -> np.ndarray:
    """Rotation matrix of angle [rad] about a unit axis (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def link_pose_in_pelvis(link: str, joint_angles: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """(R_pelvis_link, p_pelvis_link): pose of a link frame in the pelvis frame [-, m].

    joint_angles: joint name -> angle [rad]; missing joints are at 0.
    """
    parent_joint = {j.child: j for j in JOINTS}
    chain = []
    name = link
    while name != PELVIS_LINK:
        j = parent_joint[name]
        chain.append(j)
        name = j.parent
    R, p = np.eye(3), np.zeros(3)
    for j in reversed(chain):
        p = p + R @ np.asarray(j.xyz)
        R = R @ _rpy_matrix(j.rpy) @ _axis_angle(j.axis, joint_angles.get(j.name, 0.0))
    return R, p


# Nominal standing posture (docs/experiments.md: holds under PD): hip pitch, knee, ankle pitch [rad].
# Pitches sum to zero, so the feet are parallel to the pelvis. A small hip roll, undone at the
# ankle, puts the feet at y = +-0.11 m; the arms hang down, slightly out from the body.
STAND_HIP_PITCH = -0.28
STAND_KNEE = 0.4
STAND_ANKLE_PITCH = -0.12
STAND_HIP_ROLL = 0.027
STAND_FOOT_Y = 0.11  # [m], approximate (from STAND_HIP_ROLL)


def nominal_standing_q() -> dict[str, float]:
    """Joint name -> angle [rad] of the nominal standing posture (all 30 joints)."""
    q = {n: 0.0 for n in JOINT_NAMES}
    for side, sign in (("l", 1.0), ("r", -1.0)):
        q[f"{side}_leg_hpy"] = STAND_HIP_PITCH
        q[f"{side}_leg_kny"] = STAND_KNEE
        q[f"{side}_leg_aky"] = STAND_ANKLE_PITCH
        q[f"{side}_leg_hpx"] = sign * STAND_HIP_ROLL
        q[f"{side}_leg_akx"] = -sign * STAND_HIP_ROLL
    q.update(_STAND_ARMS)
    return q


# Arms down beside the body, elbows and wrists slightly bent so that no arm joint sits on a limit
# (the upper arm clears the torso by ~13 cm, the hand is ~0.35 m outside the legs) [rad].
_STAND_ARMS: dict[str, float] = {
    "l_arm_shx": -1.3, "l_arm_ely": 0.3, "l_arm_elx": 0.3, "l_arm_wry": 0.3,
    "r_arm_shx": 1.3, "r_arm_ely": 0.3, "r_arm_elx": -0.3, "r_arm_wry": 0.3,
}


def joint_vector(angles: dict[str, float]) -> np.ndarray:
    """(30,) joint vector in JOINT_NAMES order from a name -> angle dict (missing = 0) [rad]."""
    return np.array([angles.get(n, 0.0) for n in JOINT_NAMES])


def nominal_configuration() -> np.ndarray:
    """(37,) pinocchio q of the nominal stance: both soles flat on z = 0.

    q = [p_world_pelvis (3) m, quat_world_pelvis x y z w (4), joints (30) rad in JOINT_NAMES
    order]. The pelvis is upright at x = y = 0; its height puts the sole centres on z = 0
    (forward kinematics of the tables).
    """
    angles = nominal_standing_q()
    z = []
    for foot in FOOT_LINKS:
        R, p = link_pose_in_pelvis(foot, angles)
        z.append((p + R @ FOOT_SOLE.offset)[2])
    height = -float(np.mean(z))
    q = np.zeros(7 + NUM_JOINTS)
    q[2] = height
    q[6] = 1.0
    q[7:] = joint_vector(angles)
    return q
