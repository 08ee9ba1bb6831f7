"""Model-to-scene registration: global initialization hypotheses and point-to-plane ICP.

ICP registers the scene cluster (source) onto the object model (target): every scene point has
a true counterpart on the complete model, whereas model points on faces the cameras did not see
have none, and the model's exact normals serve the point-to-plane error. Open3D computes ICP,
FPFH features and feature-matching RANSAC; what is written here is the choice of starts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from .cloud import Box, to_o3d
from .symmetry import SymmetryGroup, canonicalize_rotation, rotation_angle_rad

reg = o3d.pipelines.registration


@dataclass(frozen=True)
class Alignment:
    """A registration result in the world frame."""

    T_world_object: np.ndarray
    fitness: float
    inlier_rmse: float
    source: str


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 transform from a rotation matrix and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def icp_point_to_plane(scene: o3d.geometry.PointCloud, model: o3d.geometry.PointCloud,
                       T_world_object: np.ndarray, distances_m: Sequence[float], *,
                       max_iterations: int = 30, robust_k_m: float | None = None) -> np.ndarray:
    """Point-to-plane ICP (Open3D), coarse to fine over distances_m; returns T_world_object.

    A Tukey robust kernel of width robust_k_m (if given) down-weights outliers such as finger
    or table remnants in the cluster.
    """
    loss = reg.TukeyLoss(k=robust_k_m) if robust_k_m else reg.L2Loss()
    est = reg.TransformationEstimationPointToPlane(loss)
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                      max_iteration=max_iterations)
    T = invert(T_world_object)
    for d in distances_m:
        T = reg.registration_icp(scene, model, d, T, est, crit).transformation
    return invert(T)


def evaluate(scene: o3d.geometry.PointCloud, model: o3d.geometry.PointCloud,
             T_world_object: np.ndarray, distance_m: float) -> tuple[float, float]:
    """(fitness, inlier RMSE): the fraction of scene points within distance_m of the model."""
    r = reg.evaluate_registration(scene, model, distance_m, invert(T_world_object))
    return float(r.fitness), float(r.inlier_rmse)


def covering_rotations(symmetry: SymmetryGroup, min_separation_deg: float = 15.0) -> np.ndarray:
    """Start orientations that cover SO(3) modulo the object's symmetries.

    The union of the icosahedral (60) and octahedral (24) groups covers SO(3) to within about
    40 deg; taken modulo the symmetry group and thinned to min_separation_deg it leaves 5 starts
    for the cube and about 70 for an object without symmetry, inside ICP's convergence basin
    (about 60 deg for the cube).
    """
    cands = np.concatenate([Rotation.create_group("I").as_matrix(),
                            Rotation.create_group("O").as_matrix()])
    keep: list[np.ndarray] = []
    sep = np.deg2rad(min_separation_deg)
    for R in cands:
        Rc, _ = canonicalize_rotation(R, np.eye(3), symmetry)
        if all(rotation_angle_rad(Rc, K, symmetry) > sep for K in keep):
            keep.append(Rc)
    return np.array(keep)


def pca_rotations(scene_points: np.ndarray, model_points: np.ndarray,
                  min_axis_ratio: float = 1.3) -> np.ndarray:
    """Orientations aligning the scene's principal axes with the model's (4 proper sign choices).

    Empty when either cloud is too isotropic for its principal axes to mean anything (a cube).
    """
    def axes(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w, v = np.linalg.eigh(np.cov((p - p.mean(axis=0)).T))
        return w[::-1], v[:, ::-1]

    ws, Vs = axes(scene_points)
    wm, Vm = axes(model_points)
    ratios = np.concatenate([ws[:2] / np.maximum(ws[1:], 1e-12),
                             wm[:2] / np.maximum(wm[1:], 1e-12)])
    if np.min(ratios) < min_axis_ratio:
        return np.zeros((0, 3, 3))
    out = []
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        A = Vs * np.array([sx, sy, 1.0])
        A[:, 2] = np.cross(A[:, 0], A[:, 1])
        B = Vm.copy()
        B[:, 2] = np.cross(B[:, 0], B[:, 1])
        out.append(A @ B.T)
    return np.array(out)


def fpfh(pc: o3d.geometry.PointCloud, voxel_m: float) -> o3d.pipelines.registration.Feature:
    """FPFH features (Open3D); estimates normals first if the cloud has none."""
    if not pc.has_normals():
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel_m, max_nn=30))
    return reg.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel_m, max_nn=100))


def fpfh_ransac(scene: o3d.geometry.PointCloud, model: o3d.geometry.PointCloud, voxel_m: float,
                *, seed: int = 0, max_iterations: int = 100000,
                confidence: float = 0.999) -> np.ndarray:
    """Global registration by FPFH matching + RANSAC (Open3D); returns T_world_object."""
    o3d.utility.random.seed(seed)
    f_s, f_m = fpfh(scene, voxel_m), fpfh(model, voxel_m)
    dist = 1.5 * voxel_m
    r = reg.registration_ransac_based_on_feature_matching(
        scene, model, f_s, f_m, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(max_iterations, confidence))
    return invert(r.transformation)


def multi_start(scene_coarse: o3d.geometry.PointCloud, model_coarse: o3d.geometry.PointCloud,
                model_fine: o3d.geometry.PointCloud, starts: Sequence[tuple[np.ndarray, str]], *,
                coarse_distance_m: float, score_distance_m: float,
                max_iterations: int = 20) -> list[Alignment]:
    """Coarse ICP from every start; alignments sorted best first by (fitness, -RMSE)."""
    out = []
    for T0, src in starts:
        T = icp_point_to_plane(scene_coarse, model_coarse, T0, [coarse_distance_m],
                               max_iterations=max_iterations)
        fit, rmse = evaluate(scene_coarse, model_fine, T, score_distance_m)
        out.append(Alignment(T, fit, rmse, src))
    out.sort(key=lambda a: (-a.fitness, a.inlier_rmse))
    return out


def model_cloud(points: np.ndarray, normals: np.ndarray,
                max_points: int) -> o3d.geometry.PointCloud:
    """Model cloud with its exact normals, thinned to at most max_points by taking every k-th.

    Thinning by index rather than by voxel keeps the face normals exact at edges (voxel
    averaging would tilt them by up to 45 deg on a cube's edges).
    """
    k = max(1, int(np.ceil(len(points) / max(1, max_points))))
    return to_o3d(points[::k], normals[::k])


def push_out_of_boxes(T_world_object: np.ndarray, model_points: np.ndarray, boxes: Sequence[Box],
                      *, tolerance_m: float = 0.001, iterations: int = 5) -> np.ndarray:
    """Translate the object so the model does not penetrate the boxes (fingers) beyond tolerance.

    Finger boxes hide the faces they touch, so ICP leaves the object free to slide along the
    closing axis; the fingers themselves are the missing constraint. Each box pushes the model
    out along its axis facing the object centre, by the deepest penetration (hand-written: no
    library resolves model-box penetration).
    """
    T = T_world_object.copy()
    for _ in range(iterations):
        shift = np.zeros(3)
        pts = model_points @ T[:3, :3].T + T[:3, 3]
        for b in boxes:
            local = (pts - b.center) @ b.rotation
            half = b.extent / 2.0
            inside = np.all(np.abs(local) <= half, axis=1)
            if not inside.any():
                continue
            c = (T[:3, 3] - b.center) @ b.rotation
            k = int(np.argmax(np.abs(c) / np.maximum(half, 1e-9)))
            sign = 1.0 if c[k] >= 0 else -1.0
            depth = float(np.max(half[k] - sign * local[inside, k]))
            if depth > tolerance_m:
                shift += sign * b.rotation[:, k] * (depth - tolerance_m)
        if not np.any(shift):
            break
        T[:3, 3] += shift
    return T
