"""The simulator's state read path as it was before the per-tick speedups (issue 14), frozen as
the reference the fast path must reproduce bit for bit (tests/sim/test_read_path.py)."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from services.common import atlas_model as am
from services.common.constants import GRAVITY_MPS2
from services.common.state import NQ, NV
from sim.core import FOOT_CONTACT_MIN_N, AtlasSim, GroundTruth, Sensors


def _quat_to_rot(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ]
    )


def _quat_mul(a, b) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _small_rotation_quat(rv: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(rv))
    if a < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    s = math.sin(0.5 * a) / a
    return np.array([rv[0] * s, rv[1] * s, rv[2] * s, math.cos(0.5 * a)])


class ReferenceAtlasSim(AtlasSim):
    """AtlasSim with the old _read_state / sensors / ground_truth (the plant itself is shared)."""

    def _read_state(self) -> None:
        cid, robot = self.client, self.robot
        js = pb.getJointStates(robot, self.joint_ids, physicsClientId=cid)
        self._q = np.array([s[0] for s in js])
        self._v = np.array([s[1] for s in js])
        p_wc, q_wc = pb.getBasePositionAndOrientation(robot, physicsClientId=cid)
        v_wc, w_w = pb.getBaseVelocity(robot, physicsClientId=cid)
        p_wp, q_wp = pb.multiplyTransforms(p_wc, q_wc, *self._inv_inertial)
        R = _quat_to_rot(*q_wp)
        p_wp, w_w = np.array(p_wp), np.array(w_w)
        self._p_base_com = p_wc
        r = p_wp - np.array(p_wc)
        v_wp = np.array(v_wc) + np.array(
            [w_w[1] * r[2] - w_w[2] * r[1], w_w[2] * r[0] - w_w[0] * r[2], w_w[0] * r[1] - w_w[1] * r[0]]
        )
        self._p_pelvis, self._quat_pelvis, self._R_pelvis = p_wp, np.array(q_wp), R
        self._v_lin_pelvis, self._w_pelvis = R.T @ v_wp, R.T @ w_w
        prev = getattr(self, "_ref_v_prev", None) if self.tick > 0 else None
        a_w = np.zeros(3) if prev is None else (v_wp - prev) / self.config.dt_s
        self._ref_v_prev = v_wp
        self._specific_force = R.T @ (a_w + np.array([0.0, 0.0, GRAVITY_MPS2]))
        ls = pb.getLinkStates(
            robot, self._all_links, computeLinkVelocity=1, computeForwardKinematics=1, physicsClientId=cid
        )
        m = self._mass_list
        cx, cy, cz = m[0] * p_wc[0], m[0] * p_wc[1], m[0] * p_wc[2]
        vx, vy, vz = m[0] * v_wc[0], m[0] * v_wc[1], m[0] * v_wc[2]
        for mi, st in zip(m[1:], ls, strict=True):
            p, v = st[0], st[6]
            cx, cy, cz = cx + mi * p[0], cy + mi * p[1], cz + mi * p[2]
            vx, vy, vz = vx + mi * v[0], vy + mi * v[1], vz + mi * v[2]
        self._com = np.array([cx, cy, cz]) / self.mass
        self._vcom = np.array([vx, vy, vz]) / self.mass
        self._p_sole = np.zeros((2, 3))
        self._quat_foot = np.zeros((2, 4))
        self._R_foot = np.zeros((2, 3, 3))
        for k, lid in enumerate(self.foot_ids):
            s = ls[lid]
            Rf = _quat_to_rot(*s[5])
            self._R_foot[k] = Rf
            self._quat_foot[k] = s[5]
            self._p_sole[k] = np.array(s[4]) + Rf @ am.FOOT_SOLE.offset
        w = [[0.0] * 6, [0.0] * 6]
        fz = [0.0, 0.0]
        self._non_foot_contact = False
        soles = self._p_sole.tolist()
        for cp in pb.getContactPoints(bodyA=robot, physicsClientId=cid):
            if cp[2] not in self._terrain_set:
                continue
            foot = self._foot_of_link.get(cp[3])
            if foot is None:
                self._non_foot_contact = True
                continue
            fn, n, f1, d1, f2, d2 = cp[9], cp[7], cp[10], cp[11], cp[12], cp[13]
            fx = fn * n[0] + f1 * d1[0] + f2 * d2[0]
            fy = fn * n[1] + f1 * d1[1] + f2 * d2[1]
            fzw = fn * n[2] + f1 * d1[2] + f2 * d2[2]
            s0 = soles[foot]
            rx, ry, rz = cp[5][0] - s0[0], cp[5][1] - s0[1], cp[5][2] - s0[2]
            wf = w[foot]
            wf[0] += fx
            wf[1] += fy
            wf[2] += fzw
            wf[3] += ry * fzw - rz * fy
            wf[4] += rz * fx - rx * fzw
            wf[5] += rx * fy - ry * fx
            fz[foot] += fn
        self._wrench_world = np.array(w)
        self._fz = np.array(fz)
        self._push = self.push_force()
        ground = min(float(self.terrain.height_at(float(x), float(y)))
                     for x, y in ((p_wp[0], p_wp[1]), (soles[0][0], soles[0][1]), (soles[1][0], soles[1][1])))
        self._pelvis_height = float(p_wp[2] - ground)
        self._ref_draw_noise()

    def _ref_draw_noise(self) -> None:
        nz = self._rng.standard_normal(self._noise_std.size) * self._noise_std
        J = am.NUM_JOINTS
        self._nz_q, self._nz_v, self._nz_tau = nz[0:J], nz[J : 2 * J], nz[2 * J : 3 * J]
        self._nz_rot, self._nz_gyro, self._nz_acc = (
            nz[3 * J : 3 * J + 3],
            nz[3 * J + 3 : 3 * J + 6],
            nz[3 * J + 6 : 3 * J + 9],
        )
        self._nz_ft = nz[3 * J + 9 :].reshape(2, 6)

    def sensors(self) -> Sensors:
        ft = np.zeros((2, 6))
        for k in range(2):
            RT = self._R_foot[k].T
            ft[k, :3] = RT @ self._wrench_world[k, :3]
            ft[k, 3:] = RT @ self._wrench_world[k, 3:]
        quat = _quat_mul(self._quat_pelvis, _small_rotation_quat(self._nz_rot))
        return Sensors(
            utime=self.utime,
            tick=self.tick,
            q=self._q + self._nz_q,
            v=self._v + self._nz_v,
            tau=self._tau + self._nz_tau,
            quat_world_imu=quat / np.linalg.norm(quat),
            angular_velocity_imu=self._w_pelvis + self._gyro_bias + self._nz_gyro,
            linear_acceleration_imu=self._specific_force + self._accel_bias + self._nz_acc,
            wrench_foot_ft=ft + self._ft_bias + self._nz_ft,
        )

    def ground_truth(self) -> GroundTruth:
        q = np.concatenate([self._p_pelvis, self._quat_pelvis, self._q])
        v = np.concatenate([self._v_lin_pelvis, self._w_pelvis, self._v])
        assert q.shape == (NQ,) and v.shape == (NV,)
        return GroundTruth(
            utime=self.utime,
            tick=self.tick,
            q=q,
            v=v,
            p_world_com=self._com.copy(),
            v_world_com=self._vcom.copy(),
            p_world_foot=self._p_sole.copy(),
            quat_world_foot=self._quat_foot.copy(),
            wrench_world_foot=self._wrench_world.copy(),
            foot_contact=self._fz > FOOT_CONTACT_MIN_N,
            non_foot_contact=self._non_foot_contact,
            pelvis_height_m=self._pelvis_height,
            external_force_world=self._push.copy(),
        )
