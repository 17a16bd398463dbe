"""AtlasSim: the PyBullet Atlas plant, without LCM (the node in sim/node.py is its thin shell).

One tick = one 1 ms `stepSimulation`. Per tick the sim
  1. computes the joint torques from the current command (or the safety fallback) with the true
     joint state:  tau = clip(tau_commanded + kp (q_desired - q) + kd (v_desired - v), +-effort),
  2. applies them in TORQUE_CONTROL and the scripted pelvis push, steps, and
  3. reads the new state once (getJointStates, base pose/twist, link COMs, contact points) into
     plain floats, from which `sensors()` and `ground_truth()` are built.

The plant (documented choices; the controller does not know them exactly):
  * Torque control of all 30 joints: the default velocity motors are switched off
    (VELOCITY_CONTROL, force 0). *Dry joint friction* `joint_friction_Nm` (legs and back 1.0 N m,
    arms 0.3, neck and the locked wry2 0.1) is, by default (`joint_friction_model="regularized"`),
    an explicit torque added to the motor's: tau_f = -Fc clip(v k / Fc, -1, 1), a Coulomb friction
    whose linear band around v = 0 has slope k = Fc / `friction_band_radps`, lowered per joint so
    that k plus the joint damping stays within explicit-Euler stability at 1 ms (see
    `_friction_slopes`); the hands' wry2, too light for that, keep the motor friction below.
    `"motor"` uses PyBullet's velocity motor with target 0 and maximum force Fc on every joint
    (implicit, with true stiction, but 30 more LCP rows: ~2.4x the step's cost).
  * Viscous joint damping from the model (atlas_model.JOINTS[*].damping: 0.1 or 0.2 N m s/rad),
    times `joint_damping_scale`; PyBullet's default link linear/angular damping (0.04) is set to 0.
  * Inertias from the URDF (URDF_USE_INERTIA_FROM_FILE). PyBullet's base pose is the pelvis's
    *inertial* frame (COM, principal axes); it is composed with the inertial offset to get the
    pelvis frame of pinocchio (docs/experiments.md).
  * Contact: rigid (Bullet's LCP with the default ERP 0.2 split-impulse penetration recovery, no
    contact stiffness/damping spring), which holds a flat box foot without the sinking and
    bouncing of a soft spring contact. Foot box from atlas_model.FOOT_SOLE. Lateral friction:
    feet `foot_friction` (0.8) x terrain `terrain_friction` (1.0) -> mu = 0.8 (rubber sole on
    concrete); other links 0.5; restitution 0 everywhere; spinning and rolling friction 0.
    Solver: at most `solver_iterations` (50, PyBullet's default) iterations, fewer once every
    constraint's velocity error is below `solver_residual` [m/s] (PyBullet's 1e-7 by default); cone
    friction.

Safety fallback (paper-independent, docs/CONTRACTS.md "Safety"): when a tick has no fresh command,
the last command is held (re-evaluated with the current state) for at most `hold_s` (50 ms), then
the sim switches to joint damping tau = -kd_damp v with kd_damp = `damping_gain_s` x effort
limit (0.03 s: 26.7 N m s/rad at the knee, 0.75 at the wrists), capped at I_child / dt (explicit
stability; 0.1 N m s/rad at the locked wry2). Before any command: damping.
Both are counted (hold_ticks, damping_ticks).

Sensors (sensors_t) with seeded noise (`NoiseConfig`): joint q, v, tau applied; IMU at the pelvis
(orientation, gyro in the IMU frame, accelerometer = specific force R^T (a - g) in the IMU frame
from the finite-differenced pelvis-origin velocity); 6-axis ankle F/T per foot = the contact
wrench the ground applies to the foot, about the sole centre, in the foot frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from services.common import atlas_model as am
from services.common.constants import (
    FALLBACK_DAMPING_GAIN_S,
    FALLBACK_HOLD_S,
    GRAVITY_MPS2,
    fallback_damping_kd,
)
from services.common.state import NQ, NUM_JOINTS, NV
from services.common.terrain import Terrain, make_terrain
from services.common.walking_plan import quat_mul, quat_to_matrix_tuple

FALL_PELVIS_HEIGHT_M = 0.55  # docs/CONTRACTS.md: fell if the pelvis is this close to the ground [m]
MAX_FRICTION_BAND_RADPS = 1.0  # wider than this, a joint keeps PyBullet's implicit motor friction
FOOT_CONTACT_MIN_N = 1.0  # a foot is "in contact" above this total normal force [N]
_F64 = np.float64  # np.array(list_of_floats, _F64) skips the type discovery: 2x cheaper
_NO_PUSH = np.zeros(3)  # push_force() without scripted pushes (never written to)
_NO_PUSH.flags.writeable = False


class SimError(RuntimeError):
    """The simulation cannot be set up or continued (bad option, model mismatch)."""


class CommandError(ValueError):
    """A joint command that must not be applied (wrong size, NaN/inf)."""


@dataclass(frozen=True)
class NoiseConfig:
    """Sensor noise: white Gaussian std per sample and a constant bias drawn once per run (std).

    Small but realistic for Atlas-class sensors. Units in the names.
    """

    q_std_rad: float = 2e-4
    v_std_radps: float = 5e-3
    tau_std_Nm: float = 1.0
    orientation_std_rad: float = 1e-3  # small random rotation of the IMU orientation estimate
    gyro_std_radps: float = 2e-3
    gyro_bias_std_radps: float = 5e-4
    accel_std_mps2: float = 0.03
    accel_bias_std_mps2: float = 0.02
    ft_force_std_N: float = 2.0
    ft_force_bias_std_N: float = 1.0
    ft_torque_std_Nm: float = 0.2
    ft_torque_bias_std_Nm: float = 0.1

    @staticmethod
    def off() -> NoiseConfig:
        return NoiseConfig(**{k: 0.0 for k in NoiseConfig.__dataclass_fields__})


@dataclass(frozen=True)
class Push:
    """A scripted push on the pelvis COM: start [s] (sim time), world force [N], duration [s]."""

    t_start_s: float
    force_world_N: tuple[float, float, float]
    duration_s: float

    @staticmethod
    def parse(text: str) -> Push:
        """'T:FX,FY,FZ:DURATION' (s, N, s) -> Push."""
        try:
            t, f, d = text.split(":")
            fx, fy, fz = (float(x) for x in f.split(","))
            push = Push(float(t), (fx, fy, fz), float(d))
        except ValueError:
            raise ValueError(f"push {text!r}: expected 'T:FX,FY,FZ:DURATION' (s, N, s)") from None
        if push.duration_s <= 0 or push.t_start_s < 0:
            raise ValueError(f"push {text!r}: start must be >= 0 s and duration > 0 s")
        return push


def _default_friction() -> dict[str, float]:
    out = {}
    for n in am.JOINT_NAMES:
        if "wry2" in n or n.startswith("neck"):
            out[n] = 0.1
        elif "_arm_" in n:
            out[n] = 0.3
        else:
            out[n] = 1.0
    return out


@dataclass(frozen=True)
class SimConfig:
    dt_s: float = 0.001
    terrain: str = "flat"
    terrain_opts: dict = field(default_factory=dict)
    gui: bool = False
    seed: int = 0
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    initial_x_m: float = 0.0
    initial_yaw_rad: float = 0.0
    hold_s: float = FALLBACK_HOLD_S
    damping_gain_s: float = FALLBACK_DAMPING_GAIN_S  # fallback damping kd = this x effort limit [s]
    joint_friction_Nm: dict = field(default_factory=_default_friction)
    joint_friction_model: str = "regularized"  # or "motor" (see the module docstring)
    friction_band_radps: float = 0.01  # regularized friction: |v| below which it is linear [rad/s]
    joint_damping_scale: float = 1.0  # x atlas_model joint damping [-]
    foot_friction: float = 0.8
    terrain_friction: float = 1.0
    other_friction: float = 0.5
    solver_iterations: int = 50
    solver_residual: float = 1e-7  # the LCP stops early below this velocity error [m/s]
    pushes: tuple[Push, ...] = ()
    # The simulated robot differs from the model the other services use (atlas_model.ModelError,
    # seeded): masses, COMs, a payload on the torso. None: the nominal model.
    model_error: am.ModelError | None = None


@dataclass
class JointCommand:
    """A decoded joint_command_t: five (30,) arrays in JOINT_NAMES order."""

    tau: np.ndarray  # feedforward [N m]
    kp: np.ndarray  # [N m / rad]
    kd: np.ndarray  # [N m s / rad]
    q_desired: np.ndarray  # [rad]
    v_desired: np.ndarray  # [rad/s]
    sensor_tick: int = -1
    source: str = ""

    def validate(self) -> JointCommand:
        arrays = (self.tau, self.kp, self.kd, self.q_desired, self.v_desired)
        if all(a.shape == (NUM_JOINTS,) for a in arrays) and np.isfinite(np.concatenate(arrays)).all():
            return self  # the 1 kHz case: one finiteness check for all five; the loop finds what is wrong
        for name in ("tau", "kp", "kd", "q_desired", "v_desired"):
            a = getattr(self, name)
            if a.shape != (NUM_JOINTS,):
                raise CommandError(
                    f"command tick {self.sensor_tick} from {self.source!r}: {name} has shape "
                    f"{a.shape}, expected ({NUM_JOINTS},)"
                )
            bad = ~np.isfinite(a)
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                raise CommandError(
                    f"command tick {self.sensor_tick} from {self.source!r}: {name}[{j}] "
                    f"({am.JOINT_NAMES[j]}) = {a[j]}"
                )
        return self

    @staticmethod
    def zeros() -> JointCommand:
        z = np.zeros(NUM_JOINTS)
        return JointCommand(z.copy(), z.copy(), z.copy(), z.copy(), z.copy())


@dataclass
class Sensors:
    utime: int
    tick: int
    q: np.ndarray  # (30,) [rad]
    v: np.ndarray  # (30,) [rad/s]
    tau: np.ndarray  # (30,) [N m] applied (clipped) motor torque
    quat_world_imu: np.ndarray  # (4,) x y z w
    angular_velocity_imu: np.ndarray  # (3,) [rad/s]
    linear_acceleration_imu: np.ndarray  # (3,) specific force [m/s^2]
    wrench_foot_ft: np.ndarray  # (2, 6) force [N], torque [N m] in the foot frame, about the sole


@dataclass
class GroundTruth:
    utime: int
    tick: int
    q: np.ndarray  # (37,) pinocchio
    v: np.ndarray  # (36,) pinocchio (base twist in the pelvis frame)
    p_world_com: np.ndarray  # (3,) [m]
    v_world_com: np.ndarray  # (3,) [m/s]
    p_world_foot: np.ndarray  # (2, 3) sole centres [m]
    quat_world_foot: np.ndarray  # (2, 4) x y z w
    wrench_world_foot: np.ndarray  # (2, 6) world frame, about the sole centre [N, N m]
    foot_contact: np.ndarray  # (2,) bool
    non_foot_contact: bool
    pelvis_height_m: float
    external_force_world: np.ndarray  # (3,) [N]

    @property
    def fell(self) -> bool:
        """docs/CONTRACTS.md: a non-foot body touches the terrain or the pelvis is below 0.55 m."""
        return bool(self.non_foot_contact or self.pelvis_height_m < FALL_PELVIS_HEIGHT_M)


def build_terrain(client: int, terrain: Terrain, lateral_friction: float = 1.0) -> list[int]:
    """Create the terrain's boxes as static PyBullet bodies (restitution 0); their body ids."""
    ids = []
    for k, box in enumerate(terrain.boxes):
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=box.half_extents, physicsClientId=client)
        rgba = (0.55, 0.6, 0.5, 1.0) if k == 0 else (0.72, 0.62, 0.48, 1.0)
        vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=box.half_extents, rgbaColor=rgba, physicsClientId=client
        )
        bid = pb.createMultiBody(
            0.0, col, vis, basePosition=box.centre, baseOrientation=box.quat, physicsClientId=client
        )
        pb.changeDynamics(
            bid,
            -1,
            lateralFriction=lateral_friction,
            restitution=0.0,
            spinningFriction=0.0,
            rollingFriction=0.0,
            physicsClientId=client,
        )
        ids.append(bid)
    return ids


class AtlasSim:
    """The simulated Atlas. In-process API: reset, set_command, step, sensors, ground_truth,
    add_push, render. Counters in `counters`."""

    def __init__(self, config: SimConfig | None = None, terrain: Terrain | None = None):
        self.config = config or SimConfig()
        c = self.config
        if abs(c.dt_s - 0.001) > 1e-12:
            raise SimError(f"dt {c.dt_s} s: the contract is a 1 ms tick")
        if c.joint_friction_model not in ("regularized", "motor"):
            raise SimError(f"joint_friction_model {c.joint_friction_model!r}: 'regularized' or 'motor'")
        if c.friction_band_radps <= 0:
            raise SimError(f"friction_band_radps {c.friction_band_radps} must be > 0")
        self.terrain = terrain or make_terrain(c.terrain, **c.terrain_opts)
        # one horizontal floor: the ground under the soles is the ground under the pelvis (the fall
        # test's min below needs no more queries, ~10 us each)
        self._one_level = len(self.terrain.boxes) == 1 and self.terrain.boxes[0].rpy == (0.0, 0.0, 0.0)
        self.client = pb.connect(pb.GUI if c.gui else pb.DIRECT)
        if self.client < 0:
            raise SimError("cannot connect to PyBullet")
        self._effort = am.effort_limits()
        self._neg_effort = -self._effort
        self._pushes: list[Push] = list(c.pushes)
        self._build_world()
        self.counters = {"commands_applied": 0, "hold_ticks": 0, "damping_ticks": 0}
        self.reset()

    # ------------------------------------------------------------------ setup
    def _build_world(self) -> None:
        c, cid = self.config, self.client
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0, 0, -GRAVITY_MPS2, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=c.dt_s,
            numSolverIterations=c.solver_iterations,
            solverResidualThreshold=c.solver_residual,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            enableConeFriction=1,
            physicsClientId=cid,
        )
        self.terrain_ids = build_terrain(cid, self.terrain, c.terrain_friction)
        self._terrain_set = set(self.terrain_ids)
        self.model_error = am.perturbed_links(c.model_error)[1] if c.model_error is not None else None
        self.robot = pb.loadURDF(
            str(am.urdf_path(model_error=c.model_error)), flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        name_to_index = {}
        link_to_index = {}
        for i in range(pb.getNumJoints(self.robot, physicsClientId=cid)):
            info = pb.getJointInfo(self.robot, i, physicsClientId=cid)
            if info[2] == pb.JOINT_REVOLUTE:
                name_to_index[info[1].decode()] = i
            link_to_index[info[12].decode()] = i
        missing = [n for n in am.JOINT_NAMES if n not in name_to_index]
        if missing or len(name_to_index) != NUM_JOINTS:
            raise SimError(
                f"URDF joints {sorted(name_to_index)} do not match JOINT_NAMES (missing {missing})"
            )
        self.joint_ids = [name_to_index[n] for n in am.JOINT_NAMES]  # JOINT_NAMES order -> pybullet index
        self.foot_ids = [link_to_index[f] for f in am.FOOT_LINKS]
        self._foot_of_link = {lid: k for k, lid in enumerate(self.foot_ids)}
        self._all_links = list(range(pb.getNumJoints(self.robot, physicsClientId=cid)))
        self._masses = np.array(
            [pb.getDynamicsInfo(self.robot, i, physicsClientId=cid)[0] for i in [-1] + self._all_links]
        )
        self.mass = float(self._masses.sum())
        self._mass_list = self._masses.tolist()
        self._link_masses = self._mass_list[1:]
        self._sole_offset = am.FOOT_SOLE.offset
        # Fallback damping gains, capped so that the explicit -kd v on the lightest child link stays
        # well inside explicit-Euler stability at 1 ms (kd dt / I <= 1; the locked wry2 hands have
        # I = 1e-4 kg m^2, so their cap is 0.1 N m s/rad).
        i_min = np.array(
            [min(pb.getDynamicsInfo(self.robot, j, physicsClientId=cid)[2]) for j in self.joint_ids]
        )
        self._kd_damp = fallback_damping_kd(self._effort, i_min, c.damping_gain_s, c.dt_s)
        # Inertial offset of the base: T_pelvis_inertial, and its inverse for pelvis <- inertial.
        dyn = pb.getDynamicsInfo(self.robot, -1, physicsClientId=cid)
        self._p_pelvis_inertial, self._q_pelvis_inertial = dyn[3], dyn[4]
        self._inv_inertial = pb.invertTransform(self._p_pelvis_inertial, self._q_pelvis_inertial)
        # Plant: damping, friction, contact.
        pb.changeDynamics(
            self.robot,
            -1,
            linearDamping=0.0,
            angularDamping=0.0,
            lateralFriction=c.other_friction,
            restitution=0.0,
            physicsClientId=cid,
        )
        for j in self._all_links:
            foot = j in self._foot_of_link
            pb.changeDynamics(
                self.robot,
                j,
                lateralFriction=c.foot_friction if foot else c.other_friction,
                restitution=0.0,
                spinningFriction=0.0,
                rollingFriction=0.0,
                linearDamping=0.0,
                angularDamping=0.0,
                physicsClientId=cid,
            )
        for n, j in zip(am.JOINT_NAMES, self.joint_ids, strict=True):
            pb.changeDynamics(
                self.robot,
                j,
                jointDamping=am.JOINT_BY_NAME[n].damping * c.joint_damping_scale,
                physicsClientId=cid,
            )
        # Default velocity motors off (force 0) ...
        pb.setJointMotorControlArray(
            self.robot, self.joint_ids, pb.VELOCITY_CONTROL, forces=[0.0] * NUM_JOINTS, physicsClientId=cid
        )
        friction = [float(c.joint_friction_Nm.get(n, 0.0)) for n in am.JOINT_NAMES]
        self._friction_Nm = np.array(friction)
        self._W = self._joint_mobility()
        # ... and re-used as dry friction (target velocity 0, max force = friction torque) on every
        # joint ("motor"), or on the joints too light for an explicit friction band ("regularized").
        motor = np.ones(NUM_JOINTS, bool)
        self._friction_slope = None
        if c.joint_friction_model == "regularized":
            self._friction_slope = self._friction_slopes()
            motor = self._friction_slope == 0.0
        self.friction_motor_joints = [n for n, m in zip(am.JOINT_NAMES, motor, strict=True) if m]
        ids = [j for j, m in zip(self.joint_ids, motor, strict=True) if m]
        if ids and any(f > 0 for f in friction):
            pb.setJointMotorControlArray(
                self.robot,
                ids,
                pb.VELOCITY_CONTROL,
                targetVelocities=[0.0] * len(ids),
                forces=[f for f, m in zip(friction, motor, strict=True) if m],
                physicsClientId=cid,
            )

    def reset(self, q0: np.ndarray | None = None) -> None:
        """Nominal standing configuration (soles on the start surface), zero velocity, tick 0.
        q0: optional pinocchio configuration (37,) instead."""
        c, cid = self.config, self.client
        if q0 is None:
            q0 = am.nominal_configuration().copy()
            yaw = c.initial_yaw_rad
            q0[0] += c.initial_x_m
            q0[2] += self.terrain.height_at(c.initial_x_m, 0.0)
            q0[3:7] = quat_mul([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)], q0[3:7])
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (NQ,):
            raise SimError(f"reset q0 shape {q0.shape}, expected ({NQ},)")
        p_wc, q_wc = pb.multiplyTransforms(
            q0[0:3].tolist(), q0[3:7].tolist(), self._p_pelvis_inertial, self._q_pelvis_inertial
        )
        pb.resetBasePositionAndOrientation(self.robot, p_wc, q_wc, physicsClientId=cid)
        pb.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for k, j in enumerate(self.joint_ids):
            pb.resetJointState(self.robot, j, float(q0[7 + k]), 0.0, physicsClientId=cid)
        self.tick = 0
        self._rng = np.random.default_rng(c.seed)
        n = c.noise
        self._gyro_bias = self._rng.normal(0.0, n.gyro_bias_std_radps, 3)
        self._accel_bias = self._rng.normal(0.0, n.accel_bias_std_mps2, 3)
        self._ft_bias = np.concatenate(
            [
                self._rng.normal(0.0, n.ft_force_bias_std_N, (2, 3)),
                self._rng.normal(0.0, n.ft_torque_bias_std_Nm, (2, 3)),
            ],
            axis=1,
        )
        self._gyro_bias_list = self._gyro_bias.tolist()
        self._accel_bias_list = self._accel_bias.tolist()
        self._ft_bias_list = self._ft_bias.tolist()
        J = NUM_JOINTS
        self._noise_std = np.concatenate(
            [
                np.full(J, n.q_std_rad),
                np.full(J, n.v_std_radps),
                np.full(J, n.tau_std_Nm),
                np.full(3, n.orientation_std_rad),
                np.full(3, n.gyro_std_radps),
                np.full(3, n.accel_std_mps2),
                np.tile(np.r_[np.full(3, n.ft_force_std_N), np.full(3, n.ft_torque_std_Nm)], 2),
            ]
        )
        self._command: JointCommand | None = None  # fresh command for the next step
        self._last_command: JointCommand | None = None
        self._ticks_without_command = 0
        self._tau = np.zeros(NUM_JOINTS)
        self._tau_list = self._tau.tolist()
        self._v_pelvis_prev = None
        for k in self.counters:
            self.counters[k] = 0
        self._read_state()

    def add_push(self, push: Push | str) -> None:
        """Schedule a pelvis push (Push or 'T:FX,FY,FZ:DURATION')."""
        self._pushes.append(Push.parse(push) if isinstance(push, str) else push)

    # ------------------------------------------------------------------ stepping
    @property
    def utime(self) -> int:
        return self.tick * 1000

    @property
    def t(self) -> float:
        return self.tick * self.config.dt_s

    def set_command(self, command: JointCommand | None, validated: bool = False) -> None:
        """The command for the next step (validated; CommandError if unusable). None: no fresh
        command this tick (the safety fallback decides). validated: the caller has checked it
        (sim.messages.decode_command does), so the 1 kHz path does not check it twice."""
        self._command = command if command is None or validated else command.validate()

    def _torques(self) -> np.ndarray:
        cmd = self._command
        if cmd is not None:
            self._last_command, self._ticks_without_command = cmd, 0
            self.counters["commands_applied"] += 1
        else:
            self._ticks_without_command += 1
            if self._last_command is not None and self._ticks_without_command * self.config.dt_s <= (
                self.config.hold_s + 1e-9
            ):
                cmd = self._last_command
                self.counters["hold_ticks"] += 1
            else:
                self.counters["damping_ticks"] += 1
                tau = -self._kd_damp * self._v
                return np.minimum(np.maximum(tau, self._neg_effort), self._effort)  # np.clip, 4x cheaper
        tau = cmd.tau + cmd.kp * (cmd.q_desired - self._q) + cmd.kd * (cmd.v_desired - self._v)
        return np.minimum(np.maximum(tau, self._neg_effort), self._effort)

    def push_force(self, t: float | None = None) -> np.ndarray:
        """Sum of the scripted pushes active at sim time t [s] (default now), world frame [N]."""
        t = self.t if t is None else t
        f = np.zeros(3)
        for push in self._pushes:
            if push.t_start_s <= t + 1e-9 < push.t_start_s + push.duration_s:
                f += push.force_world_N
        return f

    def _joint_mobility(self) -> np.ndarray:
        """W (30, 30): the joints' block of M^-1 (floating base free; PyBullet's mass matrix at the
        nominal stance), the joint accelerations per unit joint torque. Contact only makes the
        robot heavier, so W bounds what one explicit step of a joint torque can do."""
        cid = self.client
        q0 = am.nominal_configuration()
        dof_index = {}  # pybullet joint index -> column of its DoF in the mass matrix (after 6 base)
        for i in range(pb.getNumJoints(self.robot, physicsClientId=cid)):
            if pb.getJointInfo(self.robot, i, physicsClientId=cid)[2] != pb.JOINT_FIXED:
                dof_index[i] = len(dof_index)
        q_dofs = [0.0] * len(dof_index)
        for k, j in enumerate(self.joint_ids):
            q_dofs[dof_index[j]] = float(q0[7 + k])
        M = np.array(pb.calculateMassMatrix(self.robot, q_dofs, physicsClientId=cid))
        cols = [6 + dof_index[j] for j in self.joint_ids]
        return np.linalg.inv(M)[np.ix_(cols, cols)]

    def explicit_gain_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp_max, kd_max), (30,) each [N m/rad], [N m s/rad]: joint PD gains the sim can apply
        explicitly at 1 ms with one step of each joint alone monotone (kd dt W_jj <= 0.5) and its
        stiffness well inside symplectic Euler's limit (kp dt^2 W_jj <= 0.5). Commands above them
        oscillate or diverge (the light wrists and hands first)."""
        dt, w = self.config.dt_s, np.diag(self._W)
        return 0.5 / (dt * dt * w), 0.5 / (dt * w)

    def _friction_slopes(self) -> np.ndarray:
        """(30,) slopes k_j [N m s/rad] of the regularized friction's linear band.

        Explicit friction is stable and does not chatter while every mode of one explicit step
        decays monotonically. With W = `_joint_mobility()`:
          per joint, k_j = min(Fc_j / band, 0.5 / (dt W_jj) - d_j), at least 0 (d_j the damping);
          then all k scaled by one factor so that the coupled modes (e.g. back yaw with both hip
          rolls) keep the largest eigenvalue of dt K^1/2 W K^1/2 <= 0.5.
        Light distal joints get a wider band; a joint whose band would exceed
        MAX_FRICTION_BAND_RADPS (the hands' wry2) keeps the implicit motor friction."""
        c, W = self.config, self._W
        damping = np.array([am.JOINT_BY_NAME[n].damping * c.joint_damping_scale for n in am.JOINT_NAMES])
        budget = 0.5 / (c.dt_s * np.diag(W)) - damping
        k = np.maximum(0.0, np.minimum(self._friction_Nm / c.friction_band_radps, budget))
        k[k * MAX_FRICTION_BAND_RADPS < self._friction_Nm] = 0.0  # left to the motor friction
        sk = np.sqrt(k)
        lam = float(np.linalg.eigvalsh(c.dt_s * (sk[:, None] * W * sk[None, :])).max())
        return k * min(1.0, 0.5 / lam) if lam > 0 else k

    def friction_torque(self, v: np.ndarray) -> np.ndarray:
        """(30,) regularized dry friction at joint velocities v [N m]: -Fc clip(v k / Fc, -1, 1)."""
        f = self._friction_Nm
        return -np.minimum(np.maximum(self._friction_slope * v, -f), f)

    def step(self) -> None:
        """Advance one tick (1 ms) with the command set by set_command (consumed)."""
        cid = self.client
        self._tau = self._torques()
        self._tau_list = self._tau.tolist()
        self._command = None
        # The motor torque (what the joint torque sensors measure) plus the joint's own friction.
        applied = self._tau_list if self._friction_slope is None else (
            self._tau + self.friction_torque(self._v)).tolist()
        pb.setJointMotorControlArray(
            self.robot, self.joint_ids, pb.TORQUE_CONTROL, forces=applied, physicsClientId=cid
        )
        f = self._push
        if f is not _NO_PUSH and f.any():
            pb.applyExternalForce(
                self.robot, -1, f.tolist(), list(self._p_base_com), pb.WORLD_FRAME, physicsClientId=cid
            )
        pb.stepSimulation(physicsClientId=cid)
        self.tick += 1
        self._read_state()

    # ------------------------------------------------------------------ state
    # The read path runs every tick, so it works on plain floats (a numpy call on a 3-vector costs
    # as much as ~20 float operations). Each formula keeps the operation order of the array code it
    # replaced (R.T @ x, sequential sums; numpy's R @ x is kept as is), so the values are
    # bit-identical: tests/sim/test_read_path.py runs the old code (tests/sim/reference_read.py).
    def _read_state(self) -> None:
        """Read everything once per tick (also draws this tick's sensor noise)."""
        cid, robot = self.client, self.robot
        js = pb.getJointStates(robot, self.joint_ids, physicsClientId=cid)
        q, v = [s[0] for s in js], [s[1] for s in js]
        self._q_list, self._v_list = q, v
        self._qvt = qvt = np.array(q + v + self._tau_list, _F64)  # q, v, applied tau: noise added once
        self._q, self._v = qvt[:NUM_JOINTS], qvt[NUM_JOINTS : 2 * NUM_JOINTS]
        p_wc, q_wc = pb.getBasePositionAndOrientation(robot, physicsClientId=cid)
        v_wc, (wx, wy, wz) = pb.getBaseVelocity(robot, physicsClientId=cid)
        p_wp, q_wp = pb.multiplyTransforms(p_wc, q_wc, *self._inv_inertial)
        self._p_base_com = p_wc
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_matrix_tuple(*q_wp)
        # Pelvis-origin velocity (world) = base COM velocity + w x (p_pelvis - p_com).
        rx, ry, rz = p_wp[0] - p_wc[0], p_wp[1] - p_wc[1], p_wp[2] - p_wc[2]
        ux = v_wc[0] + (wy * rz - wz * ry)
        uy = v_wc[1] + (wz * rx - wx * rz)
        uz = v_wc[2] + (wx * ry - wy * rx)
        prev = self._v_pelvis_prev
        if prev is None:
            ax = ay = az = 0.0
        else:
            dt = self.config.dt_s
            ax, ay, az = (ux - prev[0]) / dt, (uy - prev[1]) / dt, (uz - prev[2]) / dt
        self._v_pelvis_prev = (ux, uy, uz)
        ax, ay, az = ax + 0.0, ay + 0.0, az + GRAVITY_MPS2  # a - g; "+ 0.0" turns -0.0 into 0.0
        self._p_pelvis, self._quat_pelvis = p_wp, q_wp
        # In the pelvis frame (R^T x): linear velocity, angular velocity, specific force.
        self._pelvis_vel_acc = (
            r00 * ux + r10 * uy + r20 * uz,
            r01 * ux + r11 * uy + r21 * uz,
            r02 * ux + r12 * uy + r22 * uz,
            r00 * wx + r10 * wy + r20 * wz,
            r01 * wx + r11 * wy + r21 * wz,
            r02 * wx + r12 * wy + r22 * wz,
            r00 * ax + r10 * ay + r20 * az,
            r01 * ax + r11 * ay + r21 * az,
            r02 * ax + r12 * ay + r22 * az,
        )
        # COM from the PyBullet link COMs (the same URDF inertials pinocchio loads), summed in order.
        ls = pb.getLinkStates(
            robot, self._all_links, computeLinkVelocity=1, computeForwardKinematics=1, physicsClientId=cid
        )
        m0 = self._mass_list[0]
        cx, cy, cz = m0 * p_wc[0], m0 * p_wc[1], m0 * p_wc[2]
        vx, vy, vz = m0 * v_wc[0], m0 * v_wc[1], m0 * v_wc[2]
        for mi, st in zip(self._link_masses, ls, strict=True):
            p, v = st[0], st[6]
            cx, cy, cz = cx + mi * p[0], cy + mi * p[1], cz + mi * p[2]
            vx, vy, vz = vx + mi * v[0], vy + mi * v[1], vz + mi * v[2]
        mass = self.mass
        self._com_vcom = (cx / mass, cy / mass, cz / mass, vx / mass, vy / mass, vz / mass)
        # Sole frames: foot link frame (worldLinkFrame) composed with the sole offset.
        feet = [ls[lid] for lid in self.foot_ids]
        self._quat_foot = [st[5] for st in feet]
        self._R_foot = [quat_to_matrix_tuple(*st[5]) for st in feet]
        # Both feet's R @ offset in one (6, 3) @ (3,): the same bits as two (3, 3) products.
        Rf = np.array(self._R_foot[0] + self._R_foot[1], _F64).reshape(6, 3)
        p = (np.array(feet[0][4] + feet[1][4], _F64) + Rf @ self._sole_offset).tolist()
        self._p_sole = soles = [p[0:3], p[3:6]]
        # Contacts: wrench on each foot (world, about the sole centre), other links touching.
        w = [[0.0] * 6, [0.0] * 6]
        fz = [0.0, 0.0]
        self._non_foot_contact = False
        terrain, foot_of_link = self._terrain_set, self._foot_of_link
        contacts = pb.getContactPoints(bodyA=robot, physicsClientId=cid)
        for _, _, body, link, _, pc, _, (nx, ny, nz), _, fn, f1, (ax, ay, az), f2, (bx, by, bz) in contacts:
            if body not in terrain:
                continue
            foot = foot_of_link.get(link)
            if foot is None:
                self._non_foot_contact = True
                continue
            # Force on A (the robot) = normal force along the normal on B (pointing to A) + friction.
            fx = fn * nx + f1 * ax + f2 * bx
            fy = fn * ny + f1 * ay + f2 * by
            fzw = fn * nz + f1 * az + f2 * bz
            sx, sy, sz = soles[foot]
            rx, ry, rz = pc[0] - sx, pc[1] - sy, pc[2] - sz
            w0, w1, w2, w3, w4, w5 = w[foot]
            w[foot] = [
                w0 + fx, w1 + fy, w2 + fzw,
                w3 + (ry * fzw - rz * fy), w4 + (rz * fx - rx * fzw), w5 + (rx * fy - ry * fx),
            ]  # fmt: skip
            fz[foot] += fn
        self._wrench_world = w
        self._fz = fz
        self._push = self.push_force() if self._pushes else _NO_PUSH
        # above the lowest ground under the pelvis and the soles: over a stair edge the ground right
        # under the pelvis is the upper tread while the robot steps down to the lower one
        hg = self.terrain.height_at
        ground = hg(p_wp[0], p_wp[1])
        if not self._one_level:
            ground = min(ground, hg(soles[0][0], soles[0][1]), hg(soles[1][0], soles[1][1]))
        self._pelvis_height = float(p_wp[2] - ground)
        # This tick's white sensor noise: one standard-normal draw scaled per channel.
        nz = self._rng.standard_normal(self._noise_std.size)
        nz *= self._noise_std
        self._nz_qvt = nz[: 3 * NUM_JOINTS]
        self._nz_tail = nz[3 * NUM_JOINTS :].tolist()  # orientation, gyro, accel, F/T

    def sensors(self) -> Sensors:
        """What Atlas's sensors measure at the current tick (noise and bias included)."""
        J = NUM_JOINTS
        e0, e1, e2, g0, g1, g2, n0, n1, n2, *nz_ft = self._nz_tail
        # IMU orientation: the pelvis's times a small random rotation (rotation vector e), normalised.
        a = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if a < 1e-12:
            bx = by = bz = 0.0
            bw = 1.0
        else:
            s = math.sin(0.5 * a) / a
            bx, by, bz, bw = e0 * s, e1 * s, e2 * s, math.cos(0.5 * a)
        qx, qy, qz, qw = self._quat_pelvis
        cx = qw * bx + qx * bw + qy * bz - qz * by
        cy = qw * by - qx * bz + qy * bw + qz * bx
        cz = qw * bz + qx * by - qy * bx + qz * bw
        cw = qw * bw - qx * bx - qy * by - qz * bz
        norm = math.sqrt(cx * cx + cy * cy + cz * cz + cw * cw)
        # IMU orientation, gyro, accelerometer (value + bias + noise), then F/T = R_foot^T (world force,
        # world torque) + bias + noise: one array of 22.
        t, gb, ab = self._pelvis_vel_acc, self._gyro_bias_list, self._accel_bias_list
        out = [cx / norm, cy / norm, cz / norm, cw / norm,
               (t[3] + gb[0]) + g0, (t[4] + gb[1]) + g1, (t[5] + gb[2]) + g2,
               (t[6] + ab[0]) + n0, (t[7] + ab[1]) + n1, (t[8] + ab[2]) + n2]  # fmt: skip
        for k in range(2):
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._R_foot[k]
            w, b = self._wrench_world[k], self._ft_bias_list[k]
            for i in (0, 3):
                x, y, z = w[i], w[i + 1], w[i + 2]
                o = 6 * k + i
                out.append(((r00 * x + r10 * y + r20 * z) + b[i]) + nz_ft[o])
                out.append(((r01 * x + r11 * y + r21 * z) + b[i + 1]) + nz_ft[o + 1])
                out.append(((r02 * x + r12 * y + r22 * z) + b[i + 2]) + nz_ft[o + 2])
        qvt, imu = self._qvt + self._nz_qvt, np.array(out, _F64)
        return Sensors(
            utime=self.tick * 1000,
            tick=self.tick,
            q=qvt[0:J],
            v=qvt[J : 2 * J],
            tau=qvt[2 * J :],
            quat_world_imu=imu[0:4],
            angular_velocity_imu=imu[4:7],
            linear_acceleration_imu=imu[7:10],
            wrench_foot_ft=imu[10:22].reshape(2, 6),
        )

    def ground_truth(self) -> GroundTruth:
        """The exact state at the current tick (pinocchio convention) and contact information."""
        t, fz = self._pelvis_vel_acc, self._fz
        (s0, s1), (q0, q1), (w0, w1) = self._p_sole, self._quat_foot, self._wrench_world
        x = np.array([*self._p_pelvis, *self._quat_pelvis, *self._q_list, *t[0:6], *self._v_list,
                      *self._com_vcom, *s0, *s1, *q0, *q1, *w0, *w1], _F64)  # fmt: skip
        return GroundTruth(
            utime=self.tick * 1000,
            tick=self.tick,
            q=x[0:NQ],
            v=x[NQ : NQ + NV],
            p_world_com=x[NQ + NV : NQ + NV + 3],
            v_world_com=x[NQ + NV + 3 : NQ + NV + 6],
            p_world_foot=x[NQ + NV + 6 : NQ + NV + 12].reshape(2, 3),
            quat_world_foot=x[NQ + NV + 12 : NQ + NV + 20].reshape(2, 4),
            wrench_world_foot=x[NQ + NV + 20 :].reshape(2, 6),
            foot_contact=np.array((fz[0] > FOOT_CONTACT_MIN_N, fz[1] > FOOT_CONTACT_MIN_N)),
            non_foot_contact=self._non_foot_contact,
            pelvis_height_m=self._pelvis_height,
            external_force_world=self._push.copy(),
        )

    @property
    def damping_gains(self) -> np.ndarray:
        """(30,) fallback joint-damping gains kd_damp [N m s/rad] (tau = -kd_damp v)."""
        return self._kd_damp.copy()

    @property
    def applied_torque(self) -> np.ndarray:
        """Motor torques (30,) applied in the last step [N m] (exact, no noise)."""
        return self._tau.copy()

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        width: int = 480,
        height: int = 360,
        distance_m: float = 3.6,
        yaw_deg: float = 50.0,
        pitch_deg: float = -15.0,
    ) -> np.ndarray:
        """(height, width, 3) uint8 RGB frame from a camera following the pelvis (TinyRenderer)."""
        cid = self.client
        target = [float(self._p_pelvis[0]), float(self._p_pelvis[1]), float(self._p_pelvis[2]) - 0.1]
        view = pb.computeViewMatrixFromYawPitchRoll(
            target, distance_m, yaw_deg, pitch_deg, 0.0, 2, physicsClientId=cid
        )
        proj = pb.computeProjectionMatrixFOV(50.0, width / height, 0.05, 50.0, physicsClientId=cid)
        img = pb.getCameraImage(
            width,
            height,
            view,
            proj,
            renderer=pb.ER_TINY_RENDERER,
            shadow=1,
            lightDirection=[1.0, 0.5, 2.0],
            physicsClientId=cid,
        )
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
        return rgba[:, :, :3].copy()

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> AtlasSim:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
