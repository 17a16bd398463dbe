"""What the viewer draws: the static scene (robot links, terrain) and one frame of state.

The robot is drawn from atlas_model's own primitive shapes (boxes, cylinders, spheres: the model
has no meshes), placed by pinocchio forward kinematics of the ground-truth configuration; the
estimated robot is the same shapes as a translucent ghost. A frame is a plain dict (JSON for
the page): link poses, COMs, per-foot CoP and contact force, the footstep plan.
Poses go to the page as 12 numbers: rotation row-major (9) then position (3).
"""

from __future__ import annotations

import ast
import math
import re
import struct
from pathlib import Path

import numpy as np

from services.common import atlas_model as am
from services.common import terrain as terrain_mod
from services.common.status import PLAN_OK
from services.common.walking_plan import quat_to_matrix

ROBOT_LINKS = tuple(link for link in am.LINKS if link.shapes)  # links with something to draw
PELVIS_INDEX = [link.name for link in ROBOT_LINKS].index(am.PELVIS_LINK)
MIN_CONTACT_FORCE_N = 10.0  # below this a foot's CoP is not defined (drawn hidden)
ADJUSTED_TOL_M = 0.005  # a planned foothold this far from its footstep counts as adjusted [m]
ADJUSTED_TOL_RAD = 0.01


class SceneError(RuntimeError):
    """Input the viewer cannot draw (bad terrain spec, ...): the message says which and why."""


def _matrix(xyz, rpy) -> list[float]:
    """4x4 homogeneous transform, row-major, from a position and URDF rpy."""
    T = np.eye(4)
    T[:3, :3] = terrain_mod.rotation_rpy(rpy)
    T[:3, 3] = xyz
    return [round(float(v), 6) for v in T.ravel()]


def robot_description() -> list[dict]:
    """Per drawn link: name, rgb colour, shapes with their pose in the link frame."""
    out = []
    for link in ROBOT_LINKS:
        shapes = []
        for s in link.shapes:
            if isinstance(s, am.Box):
                shapes.append({"type": "box", "size": list(s.size), "pose": _matrix(s.xyz, s.rpy)})
            elif isinstance(s, am.Cylinder):
                shapes.append({"type": "cylinder", "radius": s.radius, "length": s.length,
                               "pose": _matrix(s.xyz, s.rpy)})  # fmt: skip
            else:
                shapes.append({"type": "sphere", "radius": s.radius, "pose": _matrix(s.xyz, s.rpy)})
        out.append({"name": link.name, "colour": list(link.colour[:3]), "shapes": shapes})
    return out


def terrain_description(terrain: terrain_mod.Terrain) -> dict:
    boxes = [{"size": [2 * h for h in b.half_extents], "pose": _matrix(b.centre, b.rpy)}
             for b in terrain.boxes]  # fmt: skip
    return {"name": terrain.name, "params": terrain.params, "boxes": boxes}


def scene_message(terrain: terrain_mod.Terrain, mode: str, t_range=None) -> dict:
    """The page's static scene. mode 'live' or 'replay' (t_range: first and last frame time [s])."""
    return {
        "type": "scene",
        "mode": mode,
        "robot": robot_description(),
        "pelvis_index": PELVIS_INDEX,
        "terrain": terrain_description(terrain),
        "sole": [am.FOOT_SOLE.length, am.FOOT_SOLE.width],
        "t_range": list(t_range) if t_range is not None else None,
    }


# ---- terrain spec: from the options, or from the sim.log beside a log -----------------------

_SIM_LOG_TERRAIN = re.compile(r"\bterrain (\w+) (\{.*?\}), ")


def terrain_from_sim_log(path: Path) -> tuple[str, dict] | None:
    """(name, options) from the simulator's start-up line 'terrain NAME {opts}, ...' (None if absent)."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return None
    m = _SIM_LOG_TERRAIN.search(text)
    if m is None:
        return None
    try:
        opts = ast.literal_eval(m.group(2))
    except (ValueError, SyntaxError):
        return None
    return m.group(1), opts if isinstance(opts, dict) else {}


def make_terrain(name: str, opts: dict | None = None) -> terrain_mod.Terrain:
    try:
        return terrain_mod.make_terrain(name, **(opts or {}))
    except (ValueError, TypeError) as e:
        raise SceneError(f"terrain {name!r} {opts or {}}: {e}") from None


# ---- frames ---------------------------------------------------------------------------------


def msg_utime(data: bytes) -> int:
    """The utime field of an encoded message of any project type that starts with it (all the
    viewer reads do): int64 right after the 8-byte type fingerprint."""
    return struct.unpack_from(">q", data, 8)[0]


def cop_and_force(p_sole, quat_foot, wrench) -> tuple[list[float], list[float]] | None:
    """Centre of pressure on the sole plane and the contact force [N] of one foot, from the world
    wrench about the sole centre; None when the normal force is below MIN_CONTACT_FORCE_N.
    The CoP d (offset from the sole centre, in the sole plane with normal n) has no moment
    tangential to the plane: d = n x tau / (n . f)."""
    f, tau = np.asarray(wrench[:3], float), np.asarray(wrench[3:], float)
    n = quat_to_matrix(quat_foot)[:, 2]
    fn = float(n @ f)
    if fn < MIN_CONTACT_FORCE_N:
        return None
    d = np.cross(n, tau) / fn
    return [round(float(v), 4) for v in np.asarray(p_sole) + d], [round(float(v), 1) for v in f]


def _pose12(R, p) -> list[float]:
    return [round(float(v), 4) for v in np.concatenate([np.asarray(R).ravel(), np.asarray(p)])]


def footstep_list(fp) -> list[list[float]]:
    """footstep_plan_t -> [foot, x, y, z, qx, qy, qz, qw] per step."""
    out = []
    for s in fp.steps:
        q = terrain_mod.quat_from_rpy((s.roll, s.pitch, s.yaw))
        out.append([int(s.foot)] + [round(float(v), 4) for v in list(s.p_world_sole) + list(q)])
    return out


def adjusted_footholds(plan, fp) -> list[list[float]]:
    """The walking plan's landing poses that differ from the footstep plan's (same encoding as
    footstep_list); a plan that answers another footstep plan (plan_id) is compared with nothing
    and all its landings are returned."""
    nominal = footstep_list(fp) if fp is not None and fp.plan_id == plan.plan_id else []
    landing: dict[int, list[float]] = {}  # step index -> end of its last swing phase (the touchdown)
    for ph in plan.phases:
        if ph.swing_foot >= 0:
            k = int(ph.swing_foot)
            pose = list(ph.p_world_foot_end[k]) + list(ph.quat_world_foot_end[k])
            landing[int(ph.step_index)] = [k] + [round(float(v), 4) for v in pose]
    out = []
    for i, land in sorted(landing.items()):
        if 0 <= i < len(nominal):
            ref = nominal[i]
            dp = math.dist(land[1:4], ref[1:4])
            dq = 2 * math.acos(min(1.0, abs(float(np.dot(land[4:8], ref[4:8])))))
            if dp <= ADJUSTED_TOL_M and dq <= ADJUSTED_TOL_RAD:
                continue
        out.append(land)
    return out


class FrameBuilder:
    """Decodes the latest messages and computes one frame (pinocchio FK for the link poses)."""

    def __init__(self):
        import pinocchio as pin

        from services.common import pin_model

        self._pin = pin
        self.model = pin_model.load_model()
        self.data = self.model.createData()
        self.frame_ids = [self.model.getFrameId(link.name, pin.FrameType.BODY) for link in ROBOT_LINKS]

    def link_poses(self, q) -> list[list[float]]:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.nq,) or not np.all(np.isfinite(q)):
            raise ValueError(f"configuration of size {q.size} (expected {self.model.nq}) or not finite")
        self._pin.framesForwardKinematics(self.model, self.data, q)
        return [_pose12(self.data.oMf[i].rotation, self.data.oMf[i].translation) for i in self.frame_ids]

    def build(self, gt, est=None, status=None, fp=None, plan=None) -> dict:
        """Frame from decoded ground_truth_t (required), robot_state_t (estimate), controller_status_t,
        footstep_plan_t and walking_plan_t (each optional: None is not drawn)."""
        feet = []
        for k in range(2):
            cf = cop_and_force(gt.p_world_foot[k], gt.quat_world_foot[k], gt.wrench_world_foot[k])
            feet.append(None if cf is None else {"cop": cf[0], "force": cf[1]})
        frame = {
            "type": "frame",
            "t": round(gt.utime * 1e-6, 4),
            "tick": int(gt.tick),
            "robot": self.link_poses(gt.state.q),
            "ghost": None,
            "com": [round(float(v), 4) for v in gt.p_world_com],
            "com_desired": None,
            "com_measured": None,
            "feet": feet,
            "fell": bool(gt.non_foot_contact),
            "footsteps": footstep_list(fp) if fp is not None else [],
            "adjusted": [],
            "com_plan": [],
        }
        if est is not None:
            try:
                frame["ghost"] = self.link_poses(est.q)
            except ValueError:
                frame["ghost"] = None  # a malformed estimate is not drawn
        if status is not None:
            frame["com_desired"] = [round(float(v), 4) for v in status.p_world_com_desired]
            frame["com_measured"] = [round(float(v), 4) for v in status.p_world_com_measured]
        if plan is not None and plan.status == PLAN_OK:
            frame["adjusted"] = adjusted_footholds(plan, fp)
            stride = max(1, plan.num_knots // 80)
            frame["com_plan"] = [[round(float(v), 3) for v in plan.com_state[i][:3]]
                                 for i in range(0, plan.num_knots, stride)]  # fmt: skip
        return frame
