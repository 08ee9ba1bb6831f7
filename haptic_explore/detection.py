"""Object detection and approach planning (paper 003, section 3.1 and Algorithm 1).

Pipeline: crop the cloud to the workspace box; fit the dominant plane by RANSAC; cluster the
points off the plane (DBSCAN) and keep the largest cluster as the one object, rejecting it below
a minimum size (noise, tiny objects); fit a 3-D bounding box aligned with the plane (two in-plane
axes, the plane normal; the object rests on the plane, so the box reaches down to it) and take
its midpoint. Algorithm 1 then checks the approach: the box must
be narrower than the hand's grip size along the grip axis ("Object too wide to grasp") and its
midpoint must stand higher above the plane than the hand's vertical offset z_h ("Hand collision
with surface"); the plan moves first to a safe height above the object, then close to it.

Open3D does the crop, RANSAC and DBSCAN; only the plane-frame box and Algorithm 1 are written
here (the box must be aligned with the table plane, which Open3D's oriented boxes are not).
All lengths are metres, in the frame of the input cloud.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .errors import ApproachError, DetectionError

TOO_WIDE = "Object too wide to grasp"
SURFACE_COLLISION = "Hand collision with surface"


def _as_cloud_points(points: np.ndarray | o3d.geometry.PointCloud) -> np.ndarray:
    if isinstance(points, o3d.geometry.PointCloud):
        points = np.asarray(points.points)
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be an (n, 3) array, got shape {p.shape}")
    return p[np.all(np.isfinite(p), axis=1)]


def crop_workspace(points: np.ndarray | o3d.geometry.PointCloud, workspace_min: np.ndarray,
                   workspace_max: np.ndarray) -> np.ndarray:
    """Points (k, 3) of the cloud inside the axis-aligned workspace box."""
    p = _as_cloud_points(points)
    lo = np.asarray(workspace_min, dtype=float).reshape(3)
    hi = np.asarray(workspace_max, dtype=float).reshape(3)
    if np.any(hi <= lo):
        raise ValueError(f"workspace_max {hi.tolist()} must exceed workspace_min {lo.tolist()}")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    box = o3d.geometry.AxisAlignedBoundingBox(lo, hi)
    return np.asarray(pc.crop(box).points)


@dataclass(frozen=True)
class ObjectDetection:
    """The detected object.

    ``plane``: (a, b, c, d) of the dominant plane with unit normal (a, b, c) towards ``up``;
    ``R_cloud_box``: columns are the box axes (in-plane x, in-plane y, plane normal);
    ``box_min``/``box_max``: box corners in box coordinates (origin = the cloud origin's
    projection onto the plane); ``midpoint``: box centre in the cloud frame; ``extent``: box
    size along its axes; ``top``: highest object point above the plane (m); ``midpoint_height``:
    the midpoint's height above the plane; ``points``: the object's points; ``n_plane_inliers``.
    """

    plane: np.ndarray
    R_cloud_box: np.ndarray
    origin: np.ndarray
    box_min: np.ndarray
    box_max: np.ndarray
    midpoint: np.ndarray
    extent: np.ndarray
    top: float
    midpoint_height: float
    points: np.ndarray
    n_plane_inliers: int

    def box_corners(self) -> np.ndarray:
        """The 8 box corners (8, 3) in the cloud frame."""
        c = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
        local = self.box_min + c * (self.box_max - self.box_min)
        return self.origin + local @ self.R_cloud_box.T


def detect_object(points: np.ndarray | o3d.geometry.PointCloud, *,
                  workspace_min: np.ndarray, workspace_max: np.ndarray,
                  plane_distance_m: float = 0.005, ransac_n: int = 3,
                  ransac_iterations: int = 1000, cluster_eps_m: float = 0.01,
                  min_object_points: int = 100, up: np.ndarray = (0.0, 0.0, 1.0),
                  box_x_axis: np.ndarray = (1.0, 0.0, 0.0), seed: int = 0) -> ObjectDetection:
    """Section 3.1: workspace crop, RANSAC dominant plane, largest off-plane cluster of at least
    ``min_object_points`` points as the object, plane-aligned bounding box and midpoint.

    ``up`` orients the plane normal (object side); ``box_x_axis`` is projected onto the plane to
    give the box's first axis (the grip axis by default)."""
    if plane_distance_m <= 0 or cluster_eps_m <= 0:
        raise ValueError("plane_distance_m and cluster_eps_m must be > 0, got "
                         f"{plane_distance_m}, {cluster_eps_m}")
    if min_object_points < 1:
        raise ValueError(f"min_object_points must be >= 1, got {min_object_points}")
    p = crop_workspace(points, workspace_min, workspace_max)
    if p.shape[0] < max(ransac_n, 3):
        raise DetectionError(f"only {p.shape[0]} points inside the workspace")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    o3d.utility.random.seed(int(seed))
    model, inliers = pc.segment_plane(plane_distance_m, ransac_n, ransac_iterations)
    model = np.asarray(model, dtype=float)
    norm = np.linalg.norm(model[:3])
    if norm == 0 or len(inliers) < 3:
        raise DetectionError("no dominant plane found")
    model = model / norm
    up_v = np.asarray(up, dtype=float).reshape(3)
    if model[:3] @ up_v < 0:
        model = -model
    n = model[:3]
    mask = np.ones(p.shape[0], dtype=bool)
    mask[np.asarray(inliers, dtype=int)] = False
    height = p @ n + model[3]
    mask &= height > plane_distance_m  # outliers on the object side of the plane
    rest = p[mask]
    if rest.shape[0] < min_object_points:
        raise DetectionError(f"no object: {rest.shape[0]} points off the plane, "
                             f"minimum {min_object_points}")
    rest_pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rest))
    labels = np.asarray(rest_pc.cluster_dbscan(cluster_eps_m, min_points=5))
    if labels.size == 0 or labels.max() < 0:
        raise DetectionError("no object: off-plane points form no cluster")
    counts = np.bincount(labels[labels >= 0])
    best = int(np.argmax(counts))
    if counts[best] < min_object_points:
        raise DetectionError(f"no object: largest cluster has {counts[best]} points, "
                             f"minimum {min_object_points}")
    obj = rest[labels == best]

    ex = np.asarray(box_x_axis, dtype=float).reshape(3)
    e1 = ex - (ex @ n) * n
    if np.linalg.norm(e1) < 1e-9:
        raise ValueError("box_x_axis must not be parallel to the plane normal")
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    R = np.column_stack([e1, e2, n])
    origin = -model[3] * n  # the cloud origin projected onto the plane
    q = (obj - origin) @ R
    bmin, bmax = q.min(axis=0), q.max(axis=0)
    bmin[2] = 0.0  # the object rests on the plane: its box reaches down to it
    mid_local = 0.5 * (bmin + bmax)
    midpoint = origin + R @ mid_local
    return ObjectDetection(
        plane=model, R_cloud_box=R, origin=origin, box_min=bmin, box_max=bmax,
        midpoint=midpoint, extent=bmax - bmin, top=float(bmax[2]),
        midpoint_height=float(mid_local[2]), points=obj, n_plane_inliers=len(inliers))


@dataclass(frozen=True)
class ApproachPlan:
    """Two-step approach of Algorithm 1, positions of the hand frame in the cloud frame:
    ``above`` (safe distance over the object), then ``close`` (the saved target pose
    (x_r, y_r, z_r))."""

    above: np.ndarray
    close: np.ndarray


def plan_approach(detection: ObjectDetection, *, grip_size_m: float,
                  hand_offset_m: np.ndarray = (0.0, 0.0, 0.05), safe_height_m: float = 0.10,
                  grip_axis: int = 0) -> ApproachPlan:
    """Algorithm 1. ``grip_size_m`` is the thumb to middle finger distance of the open hand;
    ``hand_offset_m`` = (x_h, y_h, z_h) is the hand frame's offset from the arm, in box axes
    (z_h along the plane normal). Raises ``ApproachError`` with the paper's exact messages.

    x_r = x_o + x_h and y_r = y_o + y_h (box midpoint plus offset); z_r = top + z_h, the camera
    form "top-most part of the object - z_h" with the depth axis pointing at the table."""
    if grip_size_m <= 0:
        raise ValueError(f"grip_size_m must be > 0, got {grip_size_m}")
    if grip_axis not in (0, 1):
        raise ValueError(f"grip_axis must be 0 or 1 (an in-plane box axis), got {grip_axis}")
    if safe_height_m < 0:
        raise ValueError(f"safe_height_m must be >= 0, got {safe_height_m}")
    x_h, y_h, z_h = np.asarray(hand_offset_m, dtype=float).reshape(3)
    if not detection.extent[grip_axis] < grip_size_m:
        raise ApproachError(TOO_WIDE)
    # z_o < (camera-to-table distance - z_h)  <=>  midpoint height above the table > z_h
    if not detection.midpoint_height > z_h:
        raise ApproachError(SURFACE_COLLISION)
    mid = 0.5 * (detection.box_min + detection.box_max)
    close_local = np.array([mid[0] + x_h, mid[1] + y_h, detection.top + z_h])
    above_local = close_local + np.array([0.0, 0.0, safe_height_m])
    R, o = detection.R_cloud_box, detection.origin
    return ApproachPlan(above=o + R @ above_local, close=o + R @ close_local)
