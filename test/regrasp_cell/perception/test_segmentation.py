"""Plane removal and DBSCAN clustering against known geometry and scikit-learn's DBSCAN."""

import numpy as np
import pytest
from sklearn.cluster import DBSCAN

from regrasp_cell.perception.cloud import Box
from regrasp_cell.perception.segmentation import dbscan_clusters, remove_planes


def _table_with_blob(rng, n_table=20000):
    table = np.column_stack([rng.uniform(-0.4, 0.4, n_table), rng.uniform(-0.3, 0.3, n_table),
                             rng.normal(0, 0.001, n_table)])
    blob = rng.normal([0.05, 0.0, 0.03], 0.01, (1500, 3))
    return table, blob


def test_remove_planes_finds_the_table_and_keeps_the_object():
    rng = np.random.default_rng(0)
    table, blob = _table_with_blob(rng)
    nan = np.full((3000, 3), np.nan)
    cloud = np.concatenate([table, blob, nan])
    rest, planes = remove_planes(cloud, distance_m=0.005, min_points=500, min_extent_m=0.13)
    assert len(planes) == 1
    assert abs(abs(planes[0].normal[2]) - 1.0) < 1e-3
    assert abs(planes[0].d) < 1e-3
    assert np.isfinite(rest).all()
    kept_blob = np.sum(blob[:, 2] > 0.005)
    assert abs(len(rest) - kept_blob) <= 0.01 * len(blob)


def test_object_face_is_not_taken_for_a_plane():
    rng = np.random.default_rng(1)
    # a lone 50 mm cube face patch (no table): spans 50 mm < min extent
    face = np.column_stack([rng.uniform(0, 0.05, 3000), rng.uniform(0, 0.05, 3000),
                            np.zeros(3000)])
    rest, planes = remove_planes(face, distance_m=0.005, min_points=500, min_extent_m=0.13)
    assert planes == []
    assert len(rest) == len(face)


def test_excluded_boxes_are_not_sampled_as_planes():
    rng = np.random.default_rng(2)
    # a large flat gripper face inside an exclusion box is the only plane
    face = np.column_stack([rng.uniform(-0.2, 0.2, 5000), rng.uniform(-0.2, 0.2, 5000),
                            np.full(5000, 0.3)])
    box = Box([0, 0, 0.3], [0.5, 0.5, 0.02])
    rest, planes = remove_planes(face, distance_m=0.005, min_points=500, min_extent_m=0.13,
                                 exclude=[box])
    assert planes == [] and len(rest) == len(face)


def test_dbscan_matches_scikit_learn():
    rng = np.random.default_rng(3)
    a = rng.normal([0, 0, 0], 0.005, (400, 3))
    b = rng.normal([0.1, 0, 0], 0.005, (250, 3))
    noise = rng.uniform(-0.3, 0.3, (30, 3))
    pts = np.concatenate([a, b, noise])
    clusters = dbscan_clusters(pts, eps_m=0.006, min_points=8)
    ref = DBSCAN(eps=0.006, min_samples=8).fit(pts).labels_
    ref_sizes = sorted(np.bincount(ref[ref >= 0]).tolist(), reverse=True)
    assert [c.n_points for c in clusters] == ref_sizes
    assert np.allclose(clusters[0].centroid, a[ref[:400] >= 0].mean(axis=0), atol=1e-3)
    assert clusters[0].extent_m < 0.05
    assert dbscan_clusters(np.zeros((0, 3)), eps_m=0.01, min_points=5) == []


def test_secondary_planes_must_be_parallel_distinct_support_levels():
    rng = np.random.default_rng(4)
    table, blob = _table_with_blob(rng)
    # a raised platform 0.1 m up: parallel and distinct, so it is removed
    plat = np.column_stack([rng.uniform(-0.4, -0.1, 8000), rng.uniform(-0.2, 0.2, 8000),
                            0.1 + rng.normal(0, 0.001, 8000)])
    rest, planes = remove_planes(np.concatenate([table, plat, blob]), distance_m=0.005,
                                 min_points=500, min_extent_m=0.13)
    assert len(planes) == 2
    assert abs(abs(planes[1].d) - 0.1) < 2e-3
    assert abs(len(rest) - np.sum(blob[:, 2] > 0.005)) <= 0.02 * len(blob)
    # an 8 deg tilted sheet is not a support level; nor is a copy of the table 4 mm up
    xy = rng.uniform(-0.3, 0.3, (8000, 2))
    tilted = np.column_stack([xy, 0.05 + np.tan(np.deg2rad(8)) * xy[:, 0]])
    copy = table[:8000] + np.array([0.0, 0.0, 0.004])
    for extra in (tilted, copy):
        _, planes = remove_planes(np.concatenate([table, extra]), distance_m=0.003,
                                  min_points=500, min_extent_m=0.13)
        assert len(planes) == 1, planes


def test_coarse_dbscan_labels_every_point_of_each_blob():
    from regrasp_cell.perception.segmentation import coarse_dbscan_clusters

    rng = np.random.default_rng(5)
    a = rng.uniform(-0.02, 0.02, (3000, 3))
    b = rng.uniform(-0.02, 0.02, (2000, 3)) + np.array([0.1, 0.0, 0.0])
    noise = rng.uniform(-0.5, 0.5, (20, 3)) + np.array([0.0, 0.0, 1.0])
    pts = np.concatenate([a, b, noise])
    clusters = coarse_dbscan_clusters(pts, voxel_m=0.005, eps_m=0.01, min_points=6)
    assert [c.n_points for c in clusters] == [3000, 2000]
    assert np.allclose(clusters[0].centroid, a.mean(axis=0))
    assert clusters[1].fits_within(0.08) and not clusters[1].fits_within(0.05)
    assert coarse_dbscan_clusters(noise, voxel_m=0.005, eps_m=0.01, min_points=6) == []


def test_plane_support_and_a_row_of_cube_tops_is_not_a_platform():
    from regrasp_cell.perception.segmentation import plane_support

    rng = np.random.default_rng(6)
    rect = np.column_stack([rng.uniform(0, 0.3, 5000), rng.uniform(0, 0.2, 5000),
                            np.zeros(5000)])
    span, occ = plane_support(rect, np.array([0.0, 0.0, 1.0]))
    assert span == pytest.approx(0.9 * 0.2, rel=0.03) and occ == 1.0
    # three 50 mm cube tops 90 mm apart in a row at z = 0.05, above a table
    table, _ = _table_with_blob(rng)
    tops = np.concatenate([np.column_stack([rng.uniform(-0.025, 0.025, 1500) + x0,
                                            rng.uniform(-0.025, 0.025, 1500),
                                            np.full(1500, 0.05)]) for x0 in (-0.09, 0.0, 0.09)])
    rest, planes = remove_planes(np.concatenate([table, tops]), distance_m=0.005,
                                 min_points=500, min_extent_m=0.13)
    assert len(planes) == 1
    assert np.sum(rest[:, 2] > 0.04) == len(tops)
