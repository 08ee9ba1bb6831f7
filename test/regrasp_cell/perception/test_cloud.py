"""Cloud helpers: NaN handling and oriented boxes against brute-force references."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.cloud import Box, crop, finite_points, remove_boxes, voxel_downsample


def test_finite_points_drops_nan_rows_and_flattens_organized_clouds():
    a = np.arange(24, dtype=float).reshape(2, 4, 3)
    a[0, 1, 2] = np.nan
    a[1, 3, 0] = np.inf
    out = finite_points(a)
    assert out.shape == (6, 3)
    assert np.isfinite(out).all()
    with pytest.raises(ValueError, match="cloud"):
        finite_points(np.zeros((5, 2)))


def test_box_contains_against_per_point_transform():
    rng = np.random.default_rng(0)
    R = Rotation.random(random_state=rng)
    c = np.array([0.1, -0.2, 0.3])
    ext = np.array([0.02, 0.05, 0.1])
    box = Box(c, ext, R.as_matrix())
    pts = c + rng.uniform(-0.08, 0.08, (2000, 3))
    ref = np.array([np.all(np.abs(R.inv().apply(p - c)) <= ext / 2) for p in pts])
    assert 0 < ref.sum() < len(pts)
    assert np.array_equal(box.contains(pts), ref)
    assert np.array_equal(crop(pts, box), pts[ref])
    assert np.array_equal(remove_boxes(pts, [box]), pts[~ref])
    grown = box.inflated(0.01)
    assert np.allclose(grown.extent, ext + 0.02)
    assert grown.contains(pts).sum() > ref.sum()


def test_box_nan_points_are_outside_and_validation():
    box = Box.from_bounds([0, 0, 0], [1, 1, 1])
    assert not box.contains(np.array([[np.nan, 0.5, 0.5]]))[0]
    assert np.allclose(Box.from_pose(box.T_world_box, box.extent).center, [0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="extent"):
        Box([0, 0, 0], [1, -1, 1])
    with pytest.raises(ValueError, match="rotation"):
        Box([0, 0, 0], [1, 1, 1], np.ones((3, 3)))


def test_voxel_downsample_keeps_one_point_per_occupied_voxel():
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 0.1, (5000, 3))
    out = voxel_downsample(pts, 0.02)
    # Open3D anchors its voxel grid half a voxel below the minimum corner of the cloud
    occupied = len(np.unique(np.floor((pts - pts.min(axis=0) + 0.01) / 0.02).astype(int), axis=0))
    assert len(out) == occupied
    assert voxel_downsample(pts, 0.0) is pts
