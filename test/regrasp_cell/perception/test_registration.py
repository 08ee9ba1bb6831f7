"""Global starts, ICP and box push-out on clean geometry with known answers."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.cloud import Box, to_o3d
from regrasp_cell.perception.model import ObjectModel
from regrasp_cell.perception.registration import (
    covering_rotations,
    icp_point_to_plane,
    invert,
    model_cloud,
    pca_rotations,
    pose,
    push_out_of_boxes,
)
from regrasp_cell.perception.symmetry import SymmetryGroup, rotation_angle_rad


@pytest.mark.parametrize(("group", "max_starts"), [(SymmetryGroup.cube(), 8),
                                                    (SymmetryGroup.none(), 90)])
def test_covering_rotations_cover_so3_within_the_icp_basin(group, max_starts):
    starts = covering_rotations(group)
    assert 1 <= len(starts) <= max_starts
    rng = np.random.default_rng(0)
    worst = max(min(rotation_angle_rad(R, S, group) for S in starts)
                for R in Rotation.random(300, random_state=rng).as_matrix())
    assert np.rad2deg(worst) < 45.0


def test_point_to_plane_icp_recovers_a_known_pose_from_a_partial_view():
    model = ObjectModel.cube(0.05, n_points=4000)
    target = model_cloud(model.points, model.normals, 3000)
    # visible part: faces whose normal has a positive x, y or z component
    vis = (model.normals @ np.array([1.0, 1.0, 1.0])) > 0.5
    R = Rotation.from_euler("xyz", [10, -20, 35], degrees=True).as_matrix()
    T_true = pose(R, [0.3, -0.1, 0.2])
    scene = model.points[vis] @ R.T + T_true[:3, 3]
    init = T_true @ pose(Rotation.from_rotvec([0.15, -0.1, 0.2]).as_matrix(), [0.008, -0.006, 0.0])
    T = icp_point_to_plane(to_o3d(scene), target, init, [0.02, 0.01, 0.005], max_iterations=50)
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 5e-4
    assert np.rad2deg(rotation_angle_rad(T[:3, :3], R)) < 0.5
    assert np.allclose(invert(T) @ T, np.eye(4), atol=1e-12)


def test_pca_rotations_recover_an_elongated_box():
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(0.2, 0.06, 0.02)
    mesh.translate([-0.1, -0.03, -0.01])
    model = ObjectModel.from_mesh(mesh, n_points=3000)
    R = Rotation.from_euler("zyx", [40, 25, -60], degrees=True).as_matrix()
    hyps = pca_rotations(model.points @ R.T, model.points)
    assert len(hyps) == 4
    assert min(np.rad2deg(rotation_angle_rad(H, R)) for H in hyps) < 2.0
    assert len(pca_rotations(ObjectModel.cube().points, ObjectModel.cube().points)) == 0


def test_push_out_of_finger_boxes():
    model = ObjectModel.cube(0.05, n_points=2000)
    T = pose(np.eye(3), [0.0, 0.006, 0.0])  # slid 6 mm into the +y finger
    fingers = [Box([0, 0.03, 0], [0.02, 0.01, 0.05]), Box([0, -0.03, 0], [0.02, 0.01, 0.05])]
    out = push_out_of_boxes(T, model.points, fingers, tolerance_m=0.0005)
    assert out[1, 3] == pytest.approx(0.0005, abs=2e-4)
    assert out[0, 3] == pytest.approx(0.0) and out[2, 3] == pytest.approx(0.0)
    untouched = push_out_of_boxes(pose(np.eye(3), [0, 0, 0]), model.points, fingers)
    assert np.allclose(untouched, np.eye(4))
