"""Agreement of the two dynamics engines on the generated Atlas model: pinocchio vs PyBullet.

    python -m services.common.model_check [--configs N] [--seed S] [--bench]

prints ONE JSON object: total_mass_kg, nq, nv, joint_names, foot_sole_m {length, width},
max_rel_err_mass_matrix, max_rel_err_gravity (and more, see `check_model`). The relative error of
one configuration is max|A - B| / max|B| (B = pinocchio); the maximum over configurations is
reported. Configurations are seeded random: joints uniform within their limits, base position
random, base orientation uniform on SO(3).

Generalized coordinates. pinocchio (CONTRACTS.md): v = [v_P, w_P, qd], the linear velocity of
the pelvis frame origin and the angular velocity, both in the pelvis frame P, then the joints in
JOINT_NAMES order. PyBullet's floating base is the pelvis *inertial* frame I (origin at the
pelvis COM c = p_P_I, axes rotated by R_P_I onto the principal axes; from getDynamicsInfo), and
its joints are in URDF order. With S the joint permutation (qd_pb = S qd) and [c]x the cross
matrix, the rigid-body relations w_I = R_P_I^T w_P and v_I = R_P_I^T (v_P + w_P x c) give

    angular-first coordinates  u_A = [w_I, v_I, qd_pb] = T_A v,
        T_A = [[0, R^T, 0], [R^T, -R^T [c]x, 0], [0, 0, S]]      (R = R_P_I)
    linear-first coordinates   u_L = [v_I, w_I, qd_pb] = T_L v,
        T_L = [[R^T, -R^T [c]x, 0], [0, R^T, 0], [0, 0, S]]

calculateMassMatrix works in u_A (Bullet's own order). calculateInverseDynamics takes the base
velocity and acceleration in u_A too, but returns the base generalized force linear-first, i.e.
dual to u_L: [force, torque about the COM], both in the frame I. Kinetic energy and power are
invariant, so M_pin = T_A^T M_pb T_A and g_pin = T_L^T g_pb (and, at zero velocity, where
u_A-dot = T_A a, rnea(q, 0, a) = T_L^T ID_pb(q, 0, T_A a)): the full (6+30) x (6+30) matrices
and all 36 gravity entries are compared.

Two PyBullet quirks handled here (verified numerically, both by 1e-12 agreement):
  * calculateMassMatrix takes joint positions only and evaluates at an identity base pose; the
    floating-base mass matrix in body coordinates does not depend on the base pose, so it is
    still comparable at any configuration;
  * calculateInverseDynamics takes [p_W_I, quat, joints], but turns the quaternion into Z-Y-X
    Euler angles (yaw, pitch, roll) and then builds the base rotation as Rx(roll) Ry(pitch)
    Rz(yaw), which is not the quaternion's rotation. `quat_for_pybullet_inverse_dynamics` returns
    the quaternion that makes it use a wanted rotation.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pinocchio as pin
import pybullet as p

from services.common import atlas_model as am
from services.common import pin_model as pm
from services.common.constants import GRAVITY_MPS2


def skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrix [a]x, so that [a]x b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def quat_for_pybullet_inverse_dynamics(R_W_I: np.ndarray) -> np.ndarray:
    """Quaternion (x y z w) to pass to calculateInverseDynamics so that it uses rotation R_W_I.

    PyBullet reads (yaw, pitch, roll) = Z-Y-X Euler angles of the quaternion and builds
    Rx(roll) Ry(pitch) Rz(yaw). Decompose R_W_I = Rx(a) Ry(b) Rz(c) and return the quaternion of
    Rz(c) Ry(b) Rx(a), whose Z-Y-X angles are (c, b, a).
    """
    b = float(np.arcsin(np.clip(R_W_I[0, 2], -1.0, 1.0)))
    a = float(np.arctan2(-R_W_I[1, 2], R_W_I[2, 2]))
    c = float(np.arctan2(-R_W_I[0, 1], R_W_I[0, 0]))
    return pin.Quaternion(pin.rpy.rpyToMatrix(a, b, c)).coeffs().copy()


class PyBulletAtlas:
    """The generated URDF in a PyBullet DIRECT client, with the frame data needed to compare."""

    def __init__(self) -> None:
        self.client = p.connect(p.DIRECT)
        self.body = p.loadURDF(str(am.urdf_path()), flags=p.URDF_USE_INERTIA_FROM_FILE,
                               physicsClientId=self.client)
        p.setGravity(0, 0, -GRAVITY_MPS2, physicsClientId=self.client)
        info = p.getDynamicsInfo(self.body, -1, physicsClientId=self.client)
        self.c_P_I = np.array(info[3])  # pelvis COM in the pelvis frame [m]
        self.R_P_I = np.array(p.getMatrixFromQuaternion(info[4])).reshape(3, 3)
        n = p.getNumJoints(self.body, physicsClientId=self.client)
        self.joint_names = [p.getJointInfo(self.body, k, physicsClientId=self.client)[1].decode()
                            for k in range(n)]
        # S: qd_pb = S qd_pin (PyBullet joint k is pinocchio joint JOINT_INDEX[name_k]).
        self.S = np.zeros((n, am.NUM_JOINTS))
        for k, name in enumerate(self.joint_names):
            self.S[k, am.JOINT_INDEX[name]] = 1.0
        self.masses = [info[0]] + [p.getDynamicsInfo(self.body, k, physicsClientId=self.client)[0]
                                   for k in range(n)]

    def close(self) -> None:
        p.disconnect(self.client)

    def base_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_W_I, R_W_I): PyBullet base pose (pelvis inertial frame) for pinocchio q [m, -]."""
        R_W_P = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        return q[:3] + R_W_P @ self.c_P_I, R_W_P @ self.R_P_I

    def T_angular_first(self) -> np.ndarray:
        """T_A: pinocchio v -> [w_I, v_I, qd_pb] (calculateMassMatrix, inverse-dynamics inputs)."""
        Rt = self.R_P_I.T
        T = np.zeros((6 + am.NUM_JOINTS, 6 + am.NUM_JOINTS))
        T[0:3, 3:6] = Rt
        T[3:6, 0:3] = Rt
        T[3:6, 3:6] = -Rt @ skew(self.c_P_I)
        T[6:, 6:] = self.S
        return T

    def T_linear_first(self) -> np.ndarray:
        """T_L: pinocchio v -> [v_I, w_I, qd_pb] (dual of calculateInverseDynamics' output)."""
        Rt = self.R_P_I.T
        T = np.zeros((6 + am.NUM_JOINTS, 6 + am.NUM_JOINTS))
        T[0:3, 0:3] = Rt
        T[0:3, 3:6] = -Rt @ skew(self.c_P_I)
        T[3:6, 3:6] = Rt
        T[6:, 6:] = self.S
        return T

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """PyBullet's (36, 36) mass matrix in coordinates u_A at pinocchio configuration q."""
        joints = list(self.S @ q[7:])
        return np.array(p.calculateMassMatrix(self.body, joints, physicsClientId=self.client))

    def inverse_dynamics(self, q: np.ndarray, u_dot: np.ndarray | None = None) -> np.ndarray:
        """PyBullet's (36,) generalized forces (dual to u_L) at q, zero velocity, acceleration u_A-dot."""
        p_W_I, R_W_I = self.base_pose(q)
        pos = list(p_W_I) + list(quat_for_pybullet_inverse_dynamics(R_W_I)) + list(self.S @ q[7:])
        zero = [0.0] * (6 + am.NUM_JOINTS)
        acc = zero if u_dot is None else list(u_dot)
        return np.array(p.calculateInverseDynamics(self.body, pos, zero, acc, physicsClientId=self.client))


def random_configuration(rng: np.random.Generator) -> np.ndarray:
    """(37,) q: base position ~N(0, 1) m, uniform orientation, joints uniform within limits."""
    lower, upper = am.position_limits()
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    return np.concatenate([rng.normal(size=3), quat, rng.uniform(lower, upper)])


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def check_model(configs: int = 20, seed: int = 0) -> dict:
    """Compare pinocchio and PyBullet on `configs` random configurations; return the JSON dict.

    Keys: total_mass_kg (pinocchio), total_mass_pybullet_kg, nq, nv, joint_names (pinocchio
    order), foot_sole_m {length, width}, configs, seed, max_rel_err_mass_matrix (full 36x36),
    max_rel_err_gravity (all 36), max_rel_err_inverse_dynamics_accel (PyBullet inverse dynamics
    with a random acceleration against M a + g: checks the input coordinates too).
    """
    model = pm.load_model()
    data = model.createData()
    bullet = PyBulletAtlas()
    try:
        T_A, T_L = bullet.T_angular_first(), bullet.T_linear_first()
        rng = np.random.default_rng(seed)
        err_M, err_g, err_id = [], [], []
        for _ in range(configs):
            q = random_configuration(rng)
            M = pin.crba(model, data, q)
            M = np.triu(M) + np.triu(M, 1).T
            g = pin.computeGeneralizedGravity(model, data, q)
            err_M.append(_rel(T_A.T @ bullet.mass_matrix(q) @ T_A, M))
            err_g.append(_rel(T_L.T @ bullet.inverse_dynamics(q), g))
            a = rng.normal(size=model.nv)  # at zero velocity, u_A-dot = T_A a
            tau = pin.rnea(model, data, q, np.zeros(model.nv), a)
            err_id.append(_rel(T_L.T @ bullet.inverse_dynamics(q, T_A @ a), tau))
        return {
            "total_mass_kg": float(pin.computeTotalMass(model)),
            "total_mass_pybullet_kg": float(sum(bullet.masses)),
            "nq": int(model.nq),
            "nv": int(model.nv),
            "joint_names": list(model.names[2:]),
            "foot_sole_m": {"length": am.FOOT_SOLE.length, "width": am.FOOT_SOLE.width},
            "configs": configs,
            "seed": seed,
            "max_rel_err_mass_matrix": max(err_M),
            "max_rel_err_gravity": max(err_g),
            "max_rel_err_inverse_dynamics_accel": max(err_id),
        }
    finally:
        bullet.close()


def _percentiles_us(samples: list[float]) -> dict:
    s = np.array(samples) * 1e6
    return {"p50": float(np.percentile(s, 50)), "p99": float(np.percentile(s, 99)), "max": float(s.max())}


def stand_in_pybullet(steps: int = 1000, kp: float = 2000.0, kd: float = 50.0) -> dict:
    """Hold the nominal posture on a flat plane with joint PD for `steps` 1 ms steps.

    kp [N m/rad], kd [N m s/rad]: the same gains on every joint; torques clipped to the effort
    limits. Returns the pelvis height at start/end and its minimum [m], the links other than the
    feet that touched the ground, the feet's contact state at the end, and stepSimulation
    wall times [s]. A model check (does the posture hold with these limits), not the simulator.
    """
    q0 = am.nominal_configuration()
    bullet = PyBulletAtlas()
    cid, body = bullet.client, bullet.body
    try:
        p.setTimeStep(1e-3, physicsClientId=cid)
        plane_shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        plane = p.createMultiBody(0.0, plane_shape, physicsClientId=cid)
        p_W_I, R_W_I = bullet.base_pose(q0)
        p.resetBasePositionAndOrientation(body, p_W_I, pin.Quaternion(R_W_I).coeffs(), physicsClientId=cid)
        joint_ids = list(range(len(bullet.joint_names)))
        link_names = {p.getJointInfo(body, k, physicsClientId=cid)[12].decode(): k for k in joint_ids}
        link_by_id = {k: n for n, k in link_names.items()} | {-1: am.PELVIS_LINK}
        foot_ids = {link_names[f] for f in am.FOOT_LINKS}
        q_des = bullet.S @ q0[7:]
        for k in joint_ids:
            p.resetJointState(body, k, q_des[k], physicsClientId=cid)
        p.setJointMotorControlArray(body, joint_ids, p.VELOCITY_CONTROL, forces=[0.0] * len(joint_ids),
                                    physicsClientId=cid)
        effort = bullet.S @ am.effort_limits()
        t_step, pelvis_z, bad_contacts = [], [], set()
        for _ in range(steps):
            states = p.getJointStates(body, joint_ids, physicsClientId=cid)
            qj = np.array([s[0] for s in states])
            vj = np.array([s[1] for s in states])
            tau = np.clip(kp * (q_des - qj) - kd * vj, -effort, effort)
            p.setJointMotorControlArray(body, joint_ids, p.TORQUE_CONTROL, forces=list(tau),
                                        physicsClientId=cid)
            t0 = time.perf_counter()
            p.stepSimulation(physicsClientId=cid)
            t_step.append(time.perf_counter() - t0)
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
            R_W_I_now = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
            R_W_P = R_W_I_now @ bullet.R_P_I.T
            pelvis_z.append(float((np.array(pos) - R_W_P @ bullet.c_P_I)[2]))
            for c in p.getContactPoints(body, plane, physicsClientId=cid):
                if c[3] not in foot_ids:
                    bad_contacts.add(link_by_id[c[3]])
        feet_in_contact = [bool(p.getContactPoints(body, plane, link_names[f], -1, physicsClientId=cid))
                           for f in am.FOOT_LINKS]
    finally:
        bullet.close()
    return {"pelvis_z_start_m": float(q0[2]), "pelvis_z_end_m": pelvis_z[-1],
            "pelvis_z_min_m": min(pelvis_z), "non_foot_contacts": sorted(bad_contacts),
            "feet_in_contact": feet_in_contact, "step_times_s": t_step}


def bench(steps: int = 2000) -> dict:
    """Timing [us] of pinocchio computeAllTerms and of PyBullet stepSimulation (1 ms) while the
    robot stands on a plane under joint PD at the nominal posture. For measurement only."""
    model = pm.load_model()
    data = model.createData()
    q0 = am.nominal_configuration()
    v0 = np.zeros(model.nv)
    t_pin = []
    for _ in range(steps):
        t0 = time.perf_counter()
        pin.computeAllTerms(model, data, q0, v0)
        t_pin.append(time.perf_counter() - t0)
    stand = stand_in_pybullet(steps)
    return {"pinocchio_computeAllTerms_us": _percentiles_us(t_pin),
            "pybullet_stepSimulation_standing_us": _percentiles_us(stand.pop("step_times_s")),
            "standing_steps": steps, **stand}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=20, help="random configurations")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--bench", action="store_true", help="add timing_us (computeAllTerms, step)")
    args = parser.parse_args(argv)
    result = check_model(args.configs, args.seed)
    if args.bench:
        result["timing_us"] = bench()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
