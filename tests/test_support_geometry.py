"""services.common.support: the support polygon's hull and its half-plane rows (known answers)."""

import math

import numpy as np
import pytest

from services.common.support import convex_hull, halfplanes, sole_corners_world


def test_hull_of_two_side_by_side_soles_is_their_bounding_rectangle():
    a = sole_corners_world([0.0, 0.1, 0.0], np.eye(3), 0.26, 0.13)
    b = sole_corners_world([0.0, -0.1, 0.0], np.eye(3), 0.26, 0.13)
    hull = convex_hull(np.vstack([a, b]))
    assert len(hull) == 4
    np.testing.assert_allclose(sorted(map(tuple, hull)),
                               sorted([(-0.13, -0.165), (0.13, -0.165), (0.13, 0.165), (-0.13, 0.165)]))
    # counter-clockwise: positive area
    x, y = hull[:, 0], hull[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(0.26 * 0.33)


def test_halfplanes_give_the_signed_distance_outside_each_edge():
    square = convex_hull([(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 0.5)])
    A, b = halfplanes(square)
    np.testing.assert_allclose(np.linalg.norm(A, axis=1), 1.0)
    for p, d in (((0.5, 0.5), -0.5), ((1.2, 0.5), 0.2), ((0.5, -0.3), 0.3), ((0.1, 0.5), -0.1)):
        assert (A @ np.asarray(p) - b).max() == pytest.approx(d)
    A2, b2 = halfplanes(square, margin=0.1)
    assert (A2 @ np.array([0.95, 0.5]) - b2).max() == pytest.approx(0.05)


def test_a_pitched_sole_projects_shorter():
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    corners = sole_corners_world([0.0, 0.0, 0.0], R, 0.26, 0.13)
    assert np.ptp(corners[:, 0]) == pytest.approx(0.26 * c)
    assert np.ptp(corners[:, 1]) == pytest.approx(0.13)
