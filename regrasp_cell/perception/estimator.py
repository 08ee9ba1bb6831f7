"""PoseEstimator: the perception front door, from a fused world-frame cloud to T_world_object.

Pipeline (issue 3): crop to the region of interest (and around the prior), remove the support
planes by RANSAC (NaN rows drop out there), cut out the gripper boxes, voxelize, cluster by
DBSCAN, pick the object's cluster (nearest the prior or the gripper, else the largest of a size
compatible with the model) and merge the clusters that together still fit the model,
initialize globally (multi-start coarse ICP from orientations covering SO(3) modulo the
symmetry group, PCA hypotheses, optionally FPFH + RANSAC; best fitness wins) or from the
prior, refine by point-to-plane ICP, push the model out of the finger boxes, optionally refine
with the cameras' visibility constraint, and report the symmetric equivalent closest to a
reference orientation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from threadpoolctl import ThreadpoolController

from . import registration as regm
from .cloud import Box, remove_boxes, to_o3d, voxel_downsample
from .errors import EstimationFailedError, FailureReason
from .model import ObjectModel
from .segmentation import (
    Cluster,
    Plane,
    coarse_dbscan_clusters,
    remove_planes,
    robust_diameter,
)
from .symmetry import canonicalize_pose
from .visibility import refine_with_visibility


@dataclass(frozen=True)
class PoseEstimatorConfig:
    """Parameters of PoseEstimator; lengths in m (SI, as the node parameters)."""

    voxel_size_m: float = 0.003
    coarse_voxel_size_m: float = 0.006
    plane_distance_m: float = 0.006
    plane_min_points: int = 500
    plane_min_extent_factor: float = 1.5
    max_planes: int = 2
    cluster_voxel_size_m: float = 0.005
    dbscan_eps_m: float = 0.01
    dbscan_min_points: int = 6
    cluster_max_extent_factor: float = 1.5
    merge_extent_factor: float = 1.1
    min_points: int = 40
    icp_coarse_correspondence_m: float = 0.02
    icp_max_correspondence_m: float = 0.01
    icp_fine_correspondence_m: float = 0.005
    icp_max_iterations: int = 30
    robust_kernel_m: float = 0.004
    fitness_distance_m: float = 0.004
    fitness_threshold: float = 0.6
    model_max_points: int = 3000
    model_coarse_max_points: int = 400
    box_margin_m: float = 0.003
    box_penetration_m: float = 0.001
    prior_crop_margin_m: float = 0.05
    global_top_k: int = 1
    global_fallback: bool = True
    use_fpfh: bool = False
    seed: int = 0

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{f.name}: expected a finite value >= 0, got {v!r}")
        for name in ("voxel_size_m", "plane_distance_m", "dbscan_eps_m", "fitness_distance_m",
                     "icp_max_correspondence_m", "icp_fine_correspondence_m",
                     "icp_coarse_correspondence_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        if self.fitness_threshold > 1.0:
            raise ValueError(f"fitness_threshold: expected <= 1, got {self.fitness_threshold!r}")
        if self.min_points < 3 or self.dbscan_min_points < 1 or self.global_top_k < 1:
            raise ValueError("min_points >= 3, dbscan_min_points >= 1 and global_top_k >= 1 "
                             f"expected, got {self.min_points}, {self.dbscan_min_points}, "
                             f"{self.global_top_k}")


@dataclass(frozen=True)
class PoseEstimate:
    """Result of one estimate; on failure ``reason`` says why and T may hold the rejected pose.

    fitness: fraction of the cluster's (voxelized) points within fitness_distance_m of the
    posed model; inlier_rmse_m: RMS distance of those points; n_points: cluster size after
    voxelization; cluster_index: DBSCAN label of the chosen cluster (-1 if none);
    source: which start won ("prior", "covering", "pca", "fpfh").
    Failure reasons: NO_POINTS when nothing finite is left in the region of interest outside
    the removed boxes; NO_CLUSTER when points remain but, after plane removal, DBSCAN finds no
    cluster of a size compatible with the model; TOO_FEW_POINTS when the object's cluster has
    fewer than min_points points; POOR_FITNESS when the registered model explains less than
    fitness_threshold of the cluster (T_world_object then holds that rejected pose).
    """

    ok: bool
    T_world_object: np.ndarray | None
    fitness: float
    inlier_rmse_m: float
    n_points: int
    cluster_index: int
    n_clusters: int
    reason: FailureReason | None = None
    message: str = ""
    source: str = ""

    @property
    def position(self) -> np.ndarray:
        """Object origin in the world frame (m)."""
        if self.T_world_object is None:
            raise ValueError("T_world_object: no pose in this result")
        return self.T_world_object[:3, 3].copy()

    @property
    def quaternion_xyzw(self) -> np.ndarray:
        """Object orientation as a quaternion (x, y, z, w), scipy's sign convention."""
        if self.T_world_object is None:
            raise ValueError("T_world_object: no pose in this result")
        return Rotation.from_matrix(self.T_world_object[:3, :3]).as_quat()

    def raise_if_failed(self) -> PoseEstimate:
        """Self if ok, else raise EstimationFailedError with the reason."""
        if not self.ok:
            raise EstimationFailedError(self.reason or FailureReason.NO_POINTS, self.message)
        return self


_BLAS: ThreadpoolController | None = None


def _blas_controller() -> ThreadpoolController:
    global _BLAS
    if _BLAS is None:
        _BLAS = ThreadpoolController()
    return _BLAS


def _failure(reason: FailureReason, message: str, *, n_points: int = 0, n_clusters: int = 0,
             cluster_index: int = -1, T: np.ndarray | None = None, fitness: float = 0.0,
             rmse: float = float("nan"), source: str = "") -> PoseEstimate:
    return PoseEstimate(False, T, fitness, rmse, n_points, cluster_index, n_clusters, reason,
                        message, source)


def _check_pose(T: np.ndarray | None, name: str) -> np.ndarray | None:
    if T is None:
        return None
    A = np.asarray(T, dtype=float)
    if A.shape != (4, 4) or not np.all(np.isfinite(A)):
        raise ValueError(f"{name}: expected a finite 4x4 matrix, got shape {A.shape}")
    R = A[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: rotation block is not a rotation matrix")
    return A


class PoseEstimator:
    """Model-based pose estimation of one object in a fused world-frame cloud."""

    def __init__(self, *, config: PoseEstimatorConfig | None = None) -> None:
        self.config = config

    def fit(self, model: ObjectModel) -> PoseEstimator:
        """Validate the configuration and prepare the model clouds and global starts."""
        cfg = PoseEstimatorConfig() if self.config is None else self.config
        if not isinstance(cfg, PoseEstimatorConfig):
            raise ValueError(f"config: expected PoseEstimatorConfig, got {type(cfg).__name__}")
        cfg.validate()
        if not isinstance(model, ObjectModel):
            raise ValueError(f"model: expected ObjectModel, got {type(model).__name__}")
        self.config_ = cfg
        self.model_ = model
        self.diameter_m_ = model.diameter_m
        self.model_fine_ = regm.model_cloud(model.points, model.normals, cfg.model_max_points)
        self.model_coarse_ = regm.model_cloud(model.points, model.normals,
                                              cfg.model_coarse_max_points)
        self.start_rotations_ = regm.covering_rotations(model.symmetry)
        self.model_pts_ = np.asarray(self.model_fine_.points)
        self.model_nrm_ = np.asarray(self.model_fine_.normals)
        self.model_tree_ = cKDTree(self.model_pts_)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise ValueError("PoseEstimator: call fit(model) before estimate()")

    def preprocess(self, cloud: np.ndarray, *, prior: np.ndarray | None = None,
                   crop_box: Box | None = None,
                   remove: Sequence[Box] = ()) -> tuple[np.ndarray, list[Plane]]:
        """Cropped, box-removed, plane-removed finite points, and the planes removed."""
        self._check_fitted()
        cfg = self.config_
        pts = np.asarray(cloud, dtype=float)
        if pts.ndim < 2 or pts.shape[-1] != 3:
            raise ValueError(f"cloud: expected shape (N, 3) or (H, W, 3), got {pts.shape}")
        pts = pts.reshape(-1, 3)
        if prior is not None and cfg.prior_crop_margin_m > 0:
            half = self.diameter_m_ / 2.0 + cfg.prior_crop_margin_m
            pts = pts[np.all(np.abs(pts - prior[:3, 3]) <= half, axis=1)]
        if crop_box is not None:
            pts = pts[crop_box.contains(pts)]
        boxes = [b.inflated(cfg.box_margin_m) for b in remove]
        rest, planes = remove_planes(
            pts, distance_m=cfg.plane_distance_m, min_points=cfg.plane_min_points,
            min_extent_m=cfg.plane_min_extent_factor * self.diameter_m_,
            max_planes=cfg.max_planes, seed=cfg.seed, exclude=boxes)
        if boxes:
            rest = remove_boxes(rest, boxes)
        return rest, planes

    def estimate(self, cloud: np.ndarray, *, prior: np.ndarray | None = None,
                 crop_box: Box | None = None, remove: Sequence[Box] = (),
                 reference: np.ndarray | None = None,
                 viewpoints: np.ndarray | None = None) -> PoseEstimate:
        """Estimate T_world_object from a fused world-frame cloud (N x 3, m; NaN rows allowed).

        prior: 4x4 T_world_object guess (skips global initialization, crops around it);
        crop_box: region of interest; remove: boxes to cut out (fingers, palm), grown by
        box_margin_m; reference: 4x4 pose whose orientation picks the reported symmetric
        equivalent (default: the prior, else the world axes); viewpoints: (K, 3) camera centres
        in the world frame, which switch on the visibility-aware refinement (model surface a
        camera should see must be observed): use it for a held object, whose finger-side faces
        are hidden and can otherwise let the estimate slide.
        """
        # tiny (N x 3) @ (3 x 3) products are far slower with several BLAS threads on a busy
        # machine (measured 119 ms vs 6 ms for 196k points): the estimator runs single-threaded
        with _blas_controller().limit(limits=1, user_api="blas"):
            return self._estimate(cloud, prior=prior, crop_box=crop_box, remove=remove,
                                  reference=reference, viewpoints=viewpoints)

    def _estimate(self, cloud: np.ndarray, *, prior: np.ndarray | None,
                  crop_box: Box | None, remove: Sequence[Box],
                  reference: np.ndarray | None,
                  viewpoints: np.ndarray | None) -> PoseEstimate:
        self._check_fitted()
        cfg = self.config_
        prior = _check_pose(prior, "prior")
        reference = _check_pose(reference, "reference")
        remove = list(remove)
        for b in remove:
            if not isinstance(b, Box):
                raise ValueError(f"remove: expected Box items, got {type(b).__name__}")
        if crop_box is not None and not isinstance(crop_box, Box):
            raise ValueError(f"crop_box: expected a Box, got {type(crop_box).__name__}")
        views = None
        if viewpoints is not None:
            views = np.asarray(viewpoints, dtype=float)
            if (views.ndim != 2 or views.shape[1] != 3 or len(views) == 0
                    or not np.all(np.isfinite(views))):
                raise ValueError(f"viewpoints: expected finite (K >= 1, 3) camera centres, "
                                 f"got shape {views.shape}")
        rest, planes = self.preprocess(cloud, prior=prior, crop_box=crop_box, remove=remove)
        n_planes = len(planes)
        if len(rest) == 0 and n_planes == 0:
            return _failure(FailureReason.NO_POINTS,
                            "no finite points in the region of interest outside the removed boxes")
        pts = voxel_downsample(rest, cfg.voxel_size_m)
        clusters = coarse_dbscan_clusters(pts, voxel_m=cfg.cluster_voxel_size_m,
                                          eps_m=cfg.dbscan_eps_m,
                                          min_points=cfg.dbscan_min_points)
        if not clusters:
            return _failure(FailureReason.NO_CLUSTER,
                            f"no cluster in the {len(pts)} points left after removing "
                            f"{n_planes} plane(s)", n_points=len(pts))
        max_extent = cfg.cluster_max_extent_factor * self.diameter_m_
        fits = [c for c in clusters if c.fits_within(max_extent)]
        if not fits:
            return _failure(FailureReason.NO_CLUSTER,
                            f"{len(clusters)} cluster(s), none within {max_extent:.3f} m "
                            f"(smallest {min(c.extent_m for c in clusters):.3f} m)",
                            n_clusters=len(clusters))
        anchor = prior[:3, 3] if prior is not None else (
            np.mean([b.center for b in remove], axis=0) if remove else None)
        chosen = self._choose(fits, anchor)
        if chosen.n_points < cfg.min_points:
            return _failure(FailureReason.TOO_FEW_POINTS,
                            f"object cluster has {chosen.n_points} points, need {cfg.min_points}",
                            n_points=chosen.n_points, n_clusters=len(clusters),
                            cluster_index=chosen.label)
        best = self._register(chosen, prior, remove)
        if views is not None:
            best = self._refine_visibility(best, chosen, remove, planes, views)
        ref = reference if reference is not None else prior
        T = canonicalize_pose(best.T_world_object, np.eye(4) if ref is None else ref,
                              self.model_.symmetry)
        common = dict(n_points=chosen.n_points, n_clusters=len(clusters),
                      cluster_index=chosen.label)
        if best.fitness < cfg.fitness_threshold:
            return _failure(FailureReason.POOR_FITNESS,
                            f"fitness {best.fitness:.3f} < {cfg.fitness_threshold:.3f}", T=T,
                            fitness=best.fitness, rmse=best.inlier_rmse, source=best.source,
                            **common)
        return PoseEstimate(True, T, best.fitness, best.inlier_rmse, chosen.n_points,
                            chosen.label, len(clusters), None, "", best.source)

    def _refine_visibility(self, best: regm.Alignment, cluster: Cluster, remove: list[Box],
                           planes: list[Plane], views: np.ndarray) -> regm.Alignment:
        cfg = self.config_
        boxes = [b.inflated(cfg.box_margin_m) for b in remove]
        T = refine_with_visibility(best.T_world_object, cluster.points, self.model_pts_,
                                   self.model_nrm_, self.model_tree_,
                                   np.asarray(self.model_coarse_.points),
                                   np.asarray(self.model_coarse_.normals), views, boxes, planes,
                                   max_distance_m=cfg.icp_max_correspondence_m,
                                   robust_k_m=cfg.robust_kernel_m)
        if remove:
            T = regm.push_out_of_boxes(T, self.model_pts_, remove,
                                       tolerance_m=cfg.box_penetration_m)
        fit, rmse = regm.evaluate(to_o3d(cluster.points), self.model_fine_, T,
                                  cfg.fitness_distance_m)
        return regm.Alignment(T, fit, rmse, best.source + "+visibility")

    def _choose(self, clusters: list[Cluster], anchor: np.ndarray | None) -> Cluster:
        """The object's cluster: the largest within a model diameter of the anchor (prior or
        gripper), else the one nearest it; without an anchor the largest.

        Clusters that together still fit the model (union within merge_extent_factor x the
        model diameter) are merged into it: opposite faces seen by opposite cameras, or faces
        separated by the removed fingers, form separate DBSCAN clusters of one object.
        """
        cfg = self.config_
        if anchor is None:
            seed = clusters[0]
        else:
            dist = [float(np.linalg.norm(c.centroid - anchor)) for c in clusters]
            near = [c for c, d in zip(clusters, dist, strict=True) if d <= self.diameter_m_]
            seed = near[0] if near else clusters[int(np.argmin(dist))]
        pts = seed.points
        limit = cfg.merge_extent_factor * self.diameter_m_
        for c in clusters:
            if c is seed or np.linalg.norm(c.centroid - seed.centroid) > self.diameter_m_:
                continue
            cand = np.concatenate([pts, c.points])
            if robust_diameter(cand) <= limit:
                pts = cand
        return seed if pts is seed.points else Cluster.of(seed.label, pts)

    def _refine(self, scene: o3d.geometry.PointCloud, T0: np.ndarray, distances: list[float],
                boxes: list[Box]) -> tuple[np.ndarray, float, float]:
        cfg = self.config_
        T = regm.icp_point_to_plane(scene, self.model_fine_, T0, distances,
                                    max_iterations=cfg.icp_max_iterations,
                                    robust_k_m=cfg.robust_kernel_m)
        if boxes:
            pts = np.asarray(self.model_fine_.points)
            T = regm.push_out_of_boxes(T, pts, boxes, tolerance_m=cfg.box_penetration_m)
            T = regm.icp_point_to_plane(scene, self.model_fine_, T, distances[-1:],
                                        max_iterations=cfg.icp_max_iterations,
                                        robust_k_m=cfg.robust_kernel_m)
            T = regm.push_out_of_boxes(T, pts, boxes, tolerance_m=cfg.box_penetration_m)
        fit, rmse = regm.evaluate(scene, self.model_fine_, T, cfg.fitness_distance_m)
        return T, fit, rmse

    def _register(self, cluster: Cluster, prior: np.ndarray | None,
                  boxes: list[Box]) -> regm.Alignment:
        cfg = self.config_
        scene = to_o3d(cluster.points)
        fine = [cfg.icp_max_correspondence_m, cfg.icp_fine_correspondence_m]
        if prior is not None:
            T, fit, rmse = self._refine(scene, prior, [cfg.icp_coarse_correspondence_m, *fine],
                                        boxes)
            if fit >= cfg.fitness_threshold or not cfg.global_fallback:
                return regm.Alignment(T, fit, rmse, "prior")
        coarse = scene.voxel_down_sample(cfg.coarse_voxel_size_m)
        if len(coarse.points) < 10:
            coarse = scene
        c = cluster.centroid
        starts = [(regm.pose(R, c), "covering") for R in self.start_rotations_]
        starts += [(regm.pose(R, c), "pca")
                   for R in regm.pca_rotations(cluster.points, self.model_.points)]
        if cfg.use_fpfh:
            starts.append((regm.fpfh_ransac(coarse, to_o3d(np.asarray(self.model_coarse_.points)),
                                            cfg.coarse_voxel_size_m, seed=cfg.seed), "fpfh"))
        ranked = regm.multi_start(coarse, self.model_coarse_, self.model_fine_, starts,
                                  coarse_distance_m=cfg.icp_coarse_correspondence_m,
                                  score_distance_m=cfg.fitness_distance_m)
        best: regm.Alignment | None = None
        for a in ranked[: cfg.global_top_k]:
            T, fit, rmse = self._refine(scene, a.T_world_object, fine, boxes)
            if best is None or (fit, -rmse) > (best.fitness, -best.inlier_rmse):
                best = regm.Alignment(T, fit, rmse, a.source)
        if best is None:
            raise ValueError("starts: no global initialization hypothesis")
        return best
