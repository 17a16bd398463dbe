"""The project's Atlas model: tables, generated URDF, pinocchio model, agreement with PyBullet."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from services.common import atlas_model as am
from services.common import model_check as mc
from services.common import pin_model as pm

# The 30 actuated joints of Atlas v4 (with the MultiSense head), as named in the reference.
REFERENCE_JOINTS = {
    "back_bkz", "back_bky", "back_bkx", "neck_ry",
    *(f"{s}_arm_{j}" for s in "lr" for j in ("shz", "shx", "ely", "elx", "wry", "wrx", "wry2")),
    *(f"{s}_leg_{j}" for s in "lr" for j in ("hpz", "hpx", "hpy", "kny", "aky", "akx")),
}
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model():
    return pm.load_model()


@pytest.fixture(scope="module")
def check():
    return mc.check_model(configs=20, seed=0)


def test_pinocchio_and_pybullet_agree_on_full_dynamics(check):
    assert check["nq"] == 37 and check["nv"] == 36
    assert check["max_rel_err_mass_matrix"] < 1e-6
    assert check["max_rel_err_gravity"] < 1e-6
    assert check["max_rel_err_inverse_dynamics_accel"] < 1e-6


def test_coordinate_map_is_needed():
    """Guard against a vacuous comparison: without the base-coordinate maps the models disagree."""
    model = pm.load_model()
    data = model.createData()
    bullet = mc.PyBulletAtlas()
    try:
        q = mc.random_configuration(np.random.default_rng(7))
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        S = bullet.T_angular_first()
        S[:6, :6] = np.eye(6)  # joints permuted, base taken as if it were pinocchio's
        assert mc._rel(S.T @ bullet.mass_matrix(q) @ S, M) > 1e-2
        g = pin.computeGeneralizedGravity(model, data, q)
        pos = list(q[:3]) + list(q[3:7]) + list(bullet.S @ q[7:])  # the naive quaternion
        g_naive = np.array(mc.p.calculateInverseDynamics(bullet.body, pos, [0.0] * 36, [0.0] * 36,
                                                         physicsClientId=bullet.client))
        assert mc._rel(bullet.T_linear_first().T @ g_naive, g) > 1e-2
    finally:
        bullet.close()


def test_total_mass_is_173_2_kg(model, check):
    assert am.total_mass() == pytest.approx(173.2, rel=0.005)
    assert pin.computeTotalMass(model) == pytest.approx(173.2, rel=0.005)
    assert check["total_mass_pybullet_kg"] == pytest.approx(173.2, rel=0.005)
    assert am.LINK_BY_NAME["head"].mass > 1.0  # the MultiSense head is included


def test_joint_names_are_the_reference_ones_in_pinocchio_order(model, check):
    assert len(am.JOINT_NAMES) == 30
    assert set(am.JOINT_NAMES) == REFERENCE_JOINTS
    assert tuple(model.names[2:]) == am.JOINT_NAMES
    assert tuple(check["joint_names"]) == am.JOINT_NAMES
    assert model.joints[1].shortname() == "JointModelFreeFlyer"
    for i, name in enumerate(am.JOINT_NAMES):
        j = model.joints[model.getJointId(name)]
        assert (j.idx_q, j.idx_v) == (7 + i, 6 + i) == (pm.q_index(name), pm.v_index(name))
    qs, vs = pm.joint_index_slices()
    assert (qs.start, qs.stop, vs.start, vs.stop) == (7, 37, 6, 36)


def test_ankle_effort_limits_are_atlas_real_ones(model):
    tau = am.effort_limits()
    for side in "lr":
        assert tau[am.JOINT_INDEX[f"{side}_leg_akx"]] == 360.0
        assert tau[am.JOINT_INDEX[f"{side}_leg_aky"]] == 740.0
    # ... and they reach the generated URDF and pinocchio
    np.testing.assert_array_equal(model.effortLimit[6:], tau)
    np.testing.assert_array_equal(model.velocityLimit[6:], am.velocity_limits())
    lower, upper = am.position_limits()
    np.testing.assert_array_equal(model.lowerPositionLimit[7:], lower)
    np.testing.assert_array_equal(model.upperPositionLimit[7:], upper)
    for side in "lr":  # the locked wrist joint is kept, locked to +-0.001 rad
        k = am.JOINT_INDEX[f"{side}_arm_wry2"]
        assert (lower[k], upper[k]) == (-0.001, 0.001)


def test_urdf_is_primitive_and_foot_box_comes_from_foot_sole():
    root = ET.parse(am.urdf_path()).getroot()
    assert root.find(".//mesh") is None
    assert len(root.findall("joint")) == 30 and len(root.findall("link")) == len(am.LINKS)
    s = am.FOOT_SOLE
    for foot in am.FOOT_LINKS:
        boxes = root.findall(f"./link[@name='{foot}']/collision/geometry/box")
        assert len(boxes) == 1
        size = [float(x) for x in boxes[0].get("size").split()]
        assert size == [s.length, s.width, s.thickness]
        origin = root.find(f"./link[@name='{foot}']/collision/origin")
        xyz = np.array([float(x) for x in origin.get("xyz").split()])
        np.testing.assert_allclose(xyz - [0, 0, s.thickness / 2], s.offset, atol=1e-12)
    for link in root.findall("link"):  # every visual has a colour (frames are rendered)
        for vis in link.findall("visual"):
            assert vis.find("material/color") is not None


def test_nominal_configuration_puts_both_soles_flat_on_the_ground(model):
    data = model.createData()
    q = am.nominal_configuration()
    assert q.shape == (37,)
    pin.framesForwardKinematics(model, data, q)
    lower, upper = am.position_limits()
    assert np.all(q[7:] >= lower) and np.all(q[7:] <= upper)
    for k, sole in enumerate(pm.SOLE_FRAMES):
        M = data.oMf[pm.frame_id(sole)]
        assert abs(M.translation[2]) < 1e-9
        np.testing.assert_allclose(M.rotation, np.eye(3), atol=1e-9)
        assert M.translation[1] == pytest.approx(0.11 if k == 0 else -0.11, abs=0.01)
        # the sole frame sits on the bottom face of the foot, at the sole centre
        foot = data.oMf[model.getFrameId(am.FOOT_LINKS[k])]
        np.testing.assert_allclose(foot.actInv(M).translation, am.FOOT_SOLE.offset, atol=1e-12)
    assert 0.84 < q[2] < 0.87  # docs/experiments.md: ~0.853 m
    # the centre of mass is over the support polygon
    com = pin.centerOfMass(model, data, q)
    soles = [data.oMf[pm.frame_id(s)].translation for s in pm.SOLE_FRAMES]
    assert abs(com[0] - soles[0][0]) < am.FOOT_SOLE.length / 2
    for name in (am.PELVIS_LINK, am.TORSO_LINK, am.IMU_LINK):
        assert model.existFrame(name)


def test_nominal_posture_stands_in_pybullet():
    """Under a plain joint PD with the real limits the posture holds: pelvis stays up, only the
    feet touch the ground (a robot that sinks or falls fails)."""
    r = mc.stand_in_pybullet(steps=1000)
    assert r["non_foot_contacts"] == []
    assert r["feet_in_contact"] == [True, True]
    assert r["pelvis_z_min_m"] > r["pelvis_z_start_m"] - 0.02
    assert abs(r["pelvis_z_end_m"] - r["pelvis_z_start_m"]) < 0.02


def test_urdf_path_regenerates_when_missing_or_stale(tmp_path):
    path = am.urdf_path(tmp_path)
    assert path == tmp_path / "build/model/atlas.urdf" and path.read_text() == am.urdf_text()
    stamp = path.stat().st_mtime_ns
    os.utime(path, ns=(stamp - 10**9, stamp - 10**9))
    am.urdf_path(tmp_path)  # fresh: not rewritten
    assert path.stat().st_mtime_ns == stamp - 10**9
    path.write_text(am.urdf_text().replace('effort="740.0"', 'effort="92.0"'))  # stale
    am.urdf_path(tmp_path)
    assert path.read_text() == am.urdf_text()
    path.unlink()
    assert am.urdf_path(tmp_path).read_text() == am.urdf_text()
    assert am.urdf_path() == REPO / "build/model/atlas.urdf"


def test_urdf_path_is_safe_from_concurrent_processes(tmp_path):
    """Four processes delete and regenerate the file in a loop; every read sees the whole text."""
    code = (
        "import sys\nfrom services.common import atlas_model as am\n"
        "want, ok = am.urdf_text(), 0\n"
        "for _ in range(100):\n"
        "    p = am.urdf_path(sys.argv[1])\n"
        "    try:\n"
        "        assert p.read_text() == want, 'partial or wrong URDF read'\n"
        "        ok += 1\n"
        "        p.unlink()\n"
        "    except FileNotFoundError:\n"
        "        pass\n"
        "assert ok > 0\n"
    )
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], cwd=REPO) for _ in range(4)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0, 0, 0]
    assert am.urdf_path(tmp_path).read_text() == am.urdf_text()
    assert [f.name for f in (tmp_path / "build/model").iterdir()] == ["atlas.urdf"]  # no temp files left
