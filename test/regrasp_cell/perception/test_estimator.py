"""PoseEstimator end to end on seeded synthetic scans, and its failure reasons."""

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.cloud import Box
from regrasp_cell.perception.errors import EstimationFailedError, FailureReason
from regrasp_cell.perception.estimator import PoseEstimator, PoseEstimatorConfig
from regrasp_cell.perception.model import ObjectModel
from regrasp_cell.perception.state import regrasp_state
from regrasp_cell.perception.symmetry import SymmetryGroup, rotation_angle_rad
from regrasp_cell.perception.synthetic import cube_in_hand_scan, cube_on_table_scan

CUBE = SymmetryGroup.cube()


@pytest.fixture(scope="module")
def estimator():
    return PoseEstimator().fit(ObjectModel.cube(0.05))


def _errors(T_est, T_true):
    mm = 1e3 * np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])
    deg = np.rad2deg(rotation_angle_rad(T_est[:3, :3], T_true[:3, :3], CUBE))
    return mm, deg


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_cube_on_table_from_random_poses(estimator, seed):
    s = cube_on_table_scan(np.random.default_rng(seed))
    r = estimator.estimate(s.points)
    assert r.ok, r.message
    mm, deg = _errors(r.T_world_object, s.T_world_object)
    assert mm < 1.5 and deg < 1.5
    assert r.fitness > 0.9 and r.inlier_rmse_m < 0.003 and r.n_points > 300


def test_cube_on_the_platform(estimator):
    s = cube_on_table_scan(np.random.default_rng(21), platform=True)
    r = estimator.estimate(s.points)
    assert r.ok, r.message
    mm, deg = _errors(r.T_world_object, s.T_world_object)
    assert mm < 1.5 and deg < 1.5


@pytest.mark.parametrize("seed", [31, 32])
def test_cube_held_in_the_hand_with_fingers_removed(estimator, seed):
    s = cube_in_hand_scan(np.random.default_rng(seed))
    r = estimator.estimate(s.points, remove=s.finger_boxes, reference=s.T_world_hand)
    assert r.ok, r.message
    mm, deg = _errors(r.T_world_object, s.T_world_object)
    assert mm < 2.0 and deg < 2.0
    est, true = regrasp_state(s.T_world_hand, r.T_world_object), regrasp_state(
        s.T_world_hand, s.T_world_object)
    assert est.in_plane and true.in_plane
    assert abs(est.x_mm - true.x_mm) < 2.0 and abs(est.y_mm - true.y_mm) < 2.0
    assert abs(np.sin(2 * (est.theta_rad - true.theta_rad))) < np.deg2rad(2.0)


def test_finger_points_left_in_lower_the_fitness(estimator):
    # without the boxes the finger faces join the cube's cluster and the model cannot explain
    # them; the robust ICP still finds the cube, but fitness drops well below the clean value
    s = cube_in_hand_scan(np.random.default_rng(33))
    clean = estimator.estimate(s.points, remove=s.finger_boxes)
    dirty = estimator.estimate(s.points)
    assert clean.ok and dirty.T_world_object is not None
    assert dirty.n_points > clean.n_points
    assert dirty.fitness < clean.fitness - 0.2


def test_prior_and_reference_pick_the_symmetric_equivalent(estimator):
    s = cube_on_table_scan(np.random.default_rng(41))
    T_true = s.T_world_object
    prior = T_true.copy()
    prior[:3, :3] = Rotation.from_rotvec([0.1, -0.15, 0.2]).as_matrix() @ T_true[:3, :3]
    prior[:3, 3] += [0.008, -0.006, 0.004]
    r = estimator.estimate(s.points, prior=prior)
    assert r.ok and r.source == "prior"
    # the reported matrix itself (not only modulo symmetry) is the one nearest the prior
    assert np.rad2deg(rotation_angle_rad(r.T_world_object[:3, :3], T_true[:3, :3])) < 1.5
    turned = T_true.copy()
    turned[:3, :3] = T_true[:3, :3] @ Rotation.from_euler("z", 90, degrees=True).as_matrix()
    r2 = estimator.estimate(s.points, reference=turned)
    assert np.rad2deg(rotation_angle_rad(r2.T_world_object[:3, :3], turned[:3, :3])) < 1.5
    q = r2.quaternion_xyzw
    assert np.allclose(Rotation.from_quat(q).as_matrix(), r2.T_world_object[:3, :3])


def test_nan_and_organized_input(estimator):
    s = cube_on_table_scan(np.random.default_rng(51))
    organized = np.stack(s.views)  # (4, H, W, 3) with NaN holes
    assert np.isnan(organized).any()
    r = estimator.estimate(organized.reshape(-1, organized.shape[-2], 3))
    assert r.ok
    assert _errors(r.T_world_object, s.T_world_object)[0] < 1.5


def test_crop_box_selects_the_object(estimator):
    s = cube_on_table_scan(np.random.default_rng(52))
    c = s.T_world_object[:3, 3]
    r = estimator.estimate(s.points, crop_box=Box(c, [0.3, 0.3, 0.2]))
    assert r.ok and _errors(r.T_world_object, s.T_world_object)[0] < 1.5
    away = estimator.estimate(s.points, crop_box=Box(c + np.array([0.2, 0, 0.2]), [0.1, 0.1, 0.1]))
    assert not away.ok and away.reason is FailureReason.NO_POINTS


def test_failure_reasons(estimator):
    r = estimator.estimate(np.zeros((0, 3)))
    assert r.reason is FailureReason.NO_POINTS and not r.ok
    assert estimator.estimate(np.full((100, 3), np.nan)).reason is FailureReason.NO_POINTS
    with pytest.raises(EstimationFailedError, match="no_points"):
        r.raise_if_failed()
    rng = np.random.default_rng(0)
    n = 40000
    plane = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n),
                             rng.normal(0, 0.0015, n)])
    r = estimator.estimate(plane)
    assert r.reason is FailureReason.NO_CLUSTER, r.message
    few = plane.copy()
    few[:20] = rng.normal([0, 0, 0.03], 0.003, (20, 3))
    r = estimator.estimate(np.concatenate([plane[20:], few[:20]]))
    assert r.reason is FailureReason.TOO_FEW_POINTS, r.message


def test_poor_fitness_for_the_wrong_object(estimator):
    # a 90 mm-long thin rod has the cube's cluster size but not its shape
    rod = o3d.geometry.TriangleMesh.create_cylinder(radius=0.006, height=0.08)
    o3d.utility.random.seed(0)
    pts = np.asarray(rod.sample_points_uniformly(3000).points) + np.array([0, 0, 0.05])
    pts += np.random.default_rng(0).normal(0, 0.0005, pts.shape)
    r = estimator.estimate(pts)
    assert r.reason is FailureReason.POOR_FITNESS, (r.reason, r.fitness)
    assert r.T_world_object is not None and r.fitness < 0.6


def test_validation():
    with pytest.raises(ValueError, match="fit"):
        PoseEstimator().estimate(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="voxel_size_m"):
        PoseEstimator(config=PoseEstimatorConfig(voxel_size_m=-1.0)).fit(ObjectModel.cube())
    est = PoseEstimator().fit(ObjectModel.cube())
    with pytest.raises(ValueError, match="cloud"):
        est.estimate(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="prior"):
        est.estimate(np.zeros((10, 3)), prior=np.eye(3))


def test_fpfh_start_runs_and_agrees():
    s = cube_on_table_scan(np.random.default_rng(61))
    est = PoseEstimator(config=PoseEstimatorConfig(use_fpfh=True)).fit(ObjectModel.cube())
    r = est.estimate(s.points)
    assert r.ok
    assert _errors(r.T_world_object, s.T_world_object)[0] < 1.5


def test_two_cubes_the_prior_picks_its_own(estimator):
    from regrasp_cell.perception.synthetic import box_mesh, ring_of_cameras, scan_scene

    rng = np.random.default_rng(71)
    poses = []
    for x, yaw in ((-0.06, 0.3), (0.06, -0.5)):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
        T[:3, 3] = [x, 0.01, 0.025]
        poses.append(T)
    T_table = np.eye(4)
    T_table[2, 3] = -0.02
    parts = [(box_mesh([0.05] * 3), T) for T in poses] + [(box_mesh([1.2, 0.8, 0.04]), T_table)]
    views = scan_scene(parts, ring_of_cameras(4, [0, 0, 0.025]), rng)
    cloud = np.concatenate([v.reshape(-1, 3) for v in views])
    for T_true in poses:
        prior = T_true.copy()
        prior[:3, 3] += [0.01, -0.01, 0.0]
        r = estimator.estimate(cloud, prior=prior)
        assert r.ok and r.n_clusters >= 1
        assert _errors(r.T_world_object, T_true)[0] < 1.5


def test_separate_faces_of_one_cube_are_merged(estimator):
    # four faces with their edges cut away (as fingers and occlusions do) are four DBSCAN
    # clusters; only together do they fix the pose
    rng = np.random.default_rng(91)
    R = Rotation.from_euler("xyz", [20, -30, 50], degrees=True).as_matrix()
    c = np.array([0.1, 0.2, 0.3])
    faces = []
    for axis, sign in ((0, 1), (0, -1), (1, 1), (2, 1)):
        uv = rng.uniform(-0.013, 0.013, (600, 2))
        p = np.zeros((600, 3))
        p[:, axis] = sign * 0.025
        p[:, [k for k in range(3) if k != axis]] = uv
        faces.append(p)
    pts = np.concatenate(faces) @ R.T + c + rng.normal(0, 0.0005, (2400, 3))
    T_true = np.eye(4)
    T_true[:3, :3], T_true[:3, 3] = R, c
    r = estimator.estimate(pts)
    assert r.ok, r.message
    from regrasp_cell.perception.cloud import voxel_downsample

    assert r.n_clusters == 4
    assert r.n_points == len(voxel_downsample(pts, estimator.config_.voxel_size_m))
    mm, deg = _errors(r.T_world_object, T_true)
    assert mm < 1.0 and deg < 1.0


def test_argument_validation_names_the_argument(estimator):
    cloud = np.zeros((10, 3))
    with pytest.raises(ValueError, match="crop_box"):
        estimator.estimate(cloud, crop_box=(0, 0, 0))
    with pytest.raises(ValueError, match="remove"):
        estimator.estimate(cloud, remove=[np.eye(4)])
    with pytest.raises(ValueError, match="viewpoints"):
        estimator.estimate(cloud, viewpoints=np.zeros((0, 3)))
    with pytest.raises(ValueError, match="viewpoints"):
        estimator.estimate(cloud, viewpoints=[[0.0, np.nan, 1.0]])
    with pytest.raises(ValueError, match="reference"):
        estimator.estimate(cloud, reference=np.full((4, 4), np.nan))
