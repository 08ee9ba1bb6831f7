"""Visibility tests (segment-box slab test, visible model points) and the refinement stage."""

import numpy as np
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.cloud import Box
from regrasp_cell.perception.estimator import PoseEstimator
from regrasp_cell.perception.model import ObjectModel
from regrasp_cell.perception.segmentation import Plane
from regrasp_cell.perception.synthetic import cube_in_hand_scan
from regrasp_cell.perception.visibility import segment_hits_box, visible_model_mask


def test_segment_hits_box_against_dense_sampling():
    rng = np.random.default_rng(0)
    box = Box([0.0, 0.0, 0.0], [0.1, 0.05, 0.02], Rotation.random(random_state=rng).as_matrix())
    a = rng.uniform(-0.15, 0.15, (400, 3))
    b = rng.uniform(-0.15, 0.15, (400, 3))
    ts = np.linspace(0.0, 1.0, 2001)
    ref = np.array([box.contains(p + ts[:, None] * (q - p)).any()
                    for p, q in zip(a, b, strict=True)])
    got = segment_hits_box(a, b, box)
    assert 20 < ref.sum() < 380
    # dense sampling can only miss grazing hits, never invent one
    assert np.all(got[ref])
    assert np.sum(got & ~ref) <= 2


def test_visible_model_points_for_one_camera_above():
    model = ObjectModel.cube(0.05, n_points=3000)
    cam = np.array([[0.0, 0.0, 1.0]])
    vis = visible_model_mask(model.points, model.normals, cam, [], [], max_incidence_deg=70.0)
    top = model.normals[:, 2] > 0.99
    assert np.array_equal(vis, top)
    # a box between the camera and the cube hides everything
    lid = Box([0.0, 0.0, 0.2], [0.2, 0.2, 0.01])
    assert not visible_model_mask(model.points, model.normals, cam, [lid], []).any()
    # a plane band removes the points near the plane
    side = np.array([[1.0, 0.0, 0.0]])
    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.025, 1000, 1.0)  # z = -0.025 (cube bottom)
    vis_side = visible_model_mask(model.points, model.normals, side, [], [plane],
                                  plane_band_m=0.01)
    assert vis_side.any()
    assert model.points[vis_side, 2].min() > -0.025 + 0.01 - 1e-9


def test_visibility_refinement_in_hand_with_cameras_above():
    est = PoseEstimator().fit(ObjectModel.cube(0.05))
    errs = []
    for seed in (81, 82, 83, 84):
        s = cube_in_hand_scan(np.random.default_rng(seed), elevation_deg=45.0)
        views = np.array([T[:3, 3] for T in s.camera_poses])
        r = est.estimate(s.points, remove=s.finger_boxes, reference=s.T_world_hand,
                         viewpoints=views)
        assert r.ok and r.source.endswith("+visibility")
        errs.append(1e3 * np.linalg.norm(r.T_world_object[:3, 3] - s.T_world_object[:3, 3]))
    assert np.median(errs) < 1.5 and max(errs) < 5.0
