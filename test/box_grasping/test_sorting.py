"""Algorithm 2 (box sorting) on hand-made cases."""

import numpy as np
import pytest

from box_grasping.mvbb import Box
from box_grasping.sorting import sort_boxes


def cube_box(center, edge):
    return Box(np.asarray(center, float), np.eye(3), np.full(3, edge))


def test_hand_made_ranking():
    # A: 10 cm cube at the origin with 80 points; B: 2 cm cube at x = 0.3 with 10 points;
    # C: 4 cm cube at y = -0.2 with 10 points.
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.05, 0.05, (80, 3))
    b = rng.uniform(-0.01, 0.01, (10, 3)) + np.array([0.3, 0, 0])
    c = rng.uniform(-0.02, 0.02, (10, 3)) + np.array([0, -0.2, 0])
    cloud = np.vstack([a, b, c])
    boxes = [cube_box((0, 0, 0), 0.1), cube_box((0.3, 0, 0), 0.02), cube_box((0, -0.2, 0), 0.04)]
    r = sort_boxes(cloud, boxes)
    centroid = cloud.mean(axis=0)
    dens = np.array([80 / 1e-3, 10 / 8e-6, 10 / 6.4e-5])
    dist = np.array([np.linalg.norm(np.array(p) - centroid)
                     for p in ((0, 0, 0), (0.3, 0, 0), (0, -0.2, 0))])
    P = 0.5 * ((dens / dens.max()) ** 2 + (dist / dist.max()) ** 2)
    np.testing.assert_allclose(r.density, dens)
    np.testing.assert_allclose(r.distance, dist)
    np.testing.assert_allclose(r.P, P)
    assert list(r.order) == [1, 2, 0]  # decreasing P: small dense outer box first
    assert r.sorted(boxes)[0] is boxes[1]
    np.testing.assert_array_equal(r.points_inside, [80, 10, 10])


def test_density_breaks_distance_ties():
    # Two boxes at equal distance from the centroid: the denser one ranks first.
    cloud = np.vstack([np.full((5, 3), [0.1, 0, 0]), np.full((20, 3), [-0.1, 0, 0])])
    cloud = np.vstack([cloud, np.full((15, 3), [0.1, 0, 0])])  # 20 and 20 points, centroid 0
    boxes = [cube_box((0.1, 0, 0), 0.02), cube_box((-0.1, 0, 0), 0.01)]
    r = sort_boxes(cloud, boxes)
    assert list(r.order) == [1, 0]
    assert r.P[1] == pytest.approx(1.0)
    assert r.P[0] == pytest.approx(0.5 * ((1 / 8) ** 2 + 1.0))


def test_single_box_at_centroid_and_errors():
    cloud = np.random.default_rng(1).uniform(-0.01, 0.01, (50, 3))
    r = sort_boxes(cloud, [cube_box(cloud.mean(axis=0), 0.03)])
    assert list(r.order) == [0] and r.P[0] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="empty"):
        sort_boxes(np.zeros((0, 3)), [cube_box((0, 0, 0), 1)])
    with pytest.raises(ValueError, match="boxes"):
        sort_boxes(cloud, [])
