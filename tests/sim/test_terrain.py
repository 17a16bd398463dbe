"""Terrain geometry: height_at/normal_at agree with PyBullet ray casts on the boxes the sim builds."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from services.common.terrain import make_terrain
from sim.core import build_terrain

CASES = [
    ("flat", {}),
    ("slope", {"angle": 0.15}),
    ("stairs", {"height": 0.12, "run": 0.3, "count": 5}),
    ("rough", {"seed": 4}),
]


@pytest.mark.parametrize(("name", "opts"), CASES)
def test_height_and_normal_match_pybullet_raycast(name, opts):
    terrain = make_terrain(name, **opts)
    cid = pb.connect(pb.DIRECT)
    try:
        ids = set(build_terrain(cid, terrain))
        rng = np.random.default_rng(7)
        x = rng.uniform(-1.0, 14.0, 600)
        y = rng.uniform(-1.4, 1.4, 600)
        starts = np.stack([x, y, np.full_like(x, 5.0)], axis=1)
        ends = np.stack([x, y, np.full_like(x, -5.0)], axis=1)
        hits = pb.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=cid)
        z_ray = np.array([h[3][2] for h in hits])
        n_ray = np.array([h[4] for h in hits])
        assert all(h[0] in ids for h in hits)
        z = terrain.height_at(x, y)
        n = terrain.normal_at(x, y)
        # Bullet's ray cast against boxes is a convex cast with ~1 mm tolerance: most rays agree
        # to 1e-5 m, all walkable faces (n_z > 0.9) to 2 mm. Steep side faces amplify the
        # horizontal tolerance, so there only the face normal is compared.
        walkable = n[:, 2] > 0.9
        assert walkable.mean() > 0.9
        assert np.mean(np.abs(z - z_ray) < 1e-5) > 0.85
        assert np.max(np.abs(z - z_ray)[walkable]) < 2e-3
        # Normals: skip rays that hit within 1 mm of an edge (either face is right there).
        ok = np.ones(x.shape, dtype=bool)
        for dx, dy in ((1e-3, 0.0), (-1e-3, 0.0), (0.0, 1e-3), (0.0, -1e-3)):
            ok &= np.abs(terrain.height_at(x + dx, y + dy) - z) < 1e-3
        assert ok.mean() > 0.8
        assert np.max(np.abs(n[ok] - n_ray[ok])) < 1e-4
    finally:
        pb.disconnect(physicsClientId=cid)


@pytest.mark.parametrize(("name", "opts"), CASES)
def test_start_is_flat_at_zero(name, opts):
    terrain = make_terrain(name, **opts)
    xs, ys = np.meshgrid(np.linspace(-0.8, 0.8, 9), np.linspace(-0.5, 0.5, 5))
    assert np.all(terrain.height_at(xs, ys) == 0.0)
    assert np.allclose(terrain.normal_at(0.0, 0.0), [0.0, 0.0, 1.0])
    assert isinstance(terrain.height_at(0.1, 0.2), float)


def test_slope_geometry():
    angle = 0.12
    t = make_terrain("slope", angle=angle, start_x=1.0, ramp_length=2.0, landing_length=1.0)
    rise = 2.0 * np.tan(angle)
    assert t.height_at(2.0, 0.0) == pytest.approx(0.5 * rise, abs=1e-9)
    assert t.height_at(3.5, 0.3) == pytest.approx(rise, abs=1e-9)  # landing
    assert t.height_at(5.0, 0.0) == pytest.approx(0.5 * rise, abs=1e-9)  # ramp down
    assert t.height_at(7.0, 0.0) == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(t.normal_at(2.0, 0.0), [-np.sin(angle), 0.0, np.cos(angle)])
    assert np.allclose(t.normal_at(5.0, 0.0), [np.sin(angle), 0.0, np.cos(angle)])


def test_stairs_geometry():
    t = make_terrain("stairs", height=0.15, run=0.3, count=4, start_x=1.0, landing_length=1.0)
    for i in range(4):
        assert t.height_at(1.0 + (i + 0.5) * 0.3, 0.0) == pytest.approx(0.15 * (i + 1))
    assert t.height_at(2.2 + 0.9, 0.0) == pytest.approx(0.6)  # top landing
    assert t.height_at(2.2 + 1.1, 0.0) == pytest.approx(0.0)  # after the landing
    no_landing = make_terrain("stairs", count=2, landing_length=0.0)
    assert no_landing.height_at(1.0 + 0.65, 0.0) == pytest.approx(0.0)


def test_stairs_down_after_the_landing():
    t = make_terrain("stairs", height=0.15, run=0.3, count=4, start_x=1.0, landing_length=1.0, descend=True)
    assert t.height_at(2.2 + 0.5, 0.0) == pytest.approx(0.6)  # top landing
    x_down = 1.0 + 4 * 0.3 + 1.0
    for j in range(3):  # treads at 0.45, 0.3, 0.15, then the floor
        assert t.height_at(x_down + (j + 0.5) * 0.3, 0.0) == pytest.approx(0.15 * (3 - j))
    assert t.height_at(x_down + 3 * 0.3 + 0.2, 0.0) == pytest.approx(0.0)
    assert t.params["descend"] is True
    with pytest.raises(ValueError, match="landing"):
        make_terrain("stairs", landing_length=0.0, descend=True)


def test_rough_is_seeded_bounded_and_gapless():
    a, b, c = make_terrain("rough", seed=1), make_terrain("rough", seed=1), make_terrain("rough", seed=2)
    assert a.boxes == b.boxes and a.boxes != c.boxes
    xs, ys = np.meshgrid(np.linspace(1.05, 12.95, 240), np.linspace(-0.8, 0.8, 40))
    z = a.height_at(xs, ys)
    assert 0.05 < z.max() < 0.25
    # Blocks overlap their neighbours, so the floor shows only where a low tilted block's corner
    # dips below z = 0.
    assert np.all(z >= 0.0) and np.mean(z == 0.0) < 0.03
    tilt = np.degrees(np.arccos(np.clip(a.normal_at(xs, ys)[..., 2], -1, 1)))
    walkable = tilt < 10.0  # the rest are exposed block sides where heights step
    assert walkable.mean() > 0.97
    assert 2.0 < np.percentile(tilt[walkable], 99) < 8.0


def test_unknown_terrain_and_bad_options():
    with pytest.raises(ValueError, match="unknown terrain"):
        make_terrain("lava")
    with pytest.raises(ValueError):
        make_terrain("slope", angle=1.2)
    assert np.isnan(make_terrain("flat").height_at(500.0, 0.0))
