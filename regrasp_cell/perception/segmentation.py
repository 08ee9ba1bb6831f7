"""Support-plane removal (RANSAC) and Euclidean clustering (DBSCAN) into object candidates."""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.distance import pdist

from .cloud import Box, remove_boxes, to_o3d


@dataclass(frozen=True)
class Plane:
    """Plane n . p + d = 0 with unit normal n, and how many points it explained."""

    normal: np.ndarray
    d: float
    n_inliers: int
    extent_m: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances of points to the plane (m)."""
        return points @ self.normal + self.d


def plane_support(inliers: np.ndarray, normal: np.ndarray, grid: int = 10) -> tuple[float, float]:
    """(smaller in-plane span, occupied fraction) of a plane's inliers.

    Spans are 5th-95th percentile ranges along the inliers' in-plane principal axes, so
    scattered noise cannot fake a table; the occupancy is the fraction of a grid x grid
    partition of that rectangle holding at least one inlier (a real support plane is dense,
    the tops of separate objects are not).
    """
    if len(inliers) < 3:
        return 0.0, 0.0
    q = inliers - inliers.mean(axis=0)
    q = q - np.outer(q @ normal, normal)
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    uv = q @ vt[:2].T
    lo, hi = np.percentile(uv, [5.0, 95.0], axis=0)
    span = hi - lo
    if np.min(span) <= 0.0:
        return 0.0, 0.0
    inside = np.all((uv >= lo) & (uv <= hi), axis=1)
    cells = np.minimum(((uv[inside] - lo) / span * grid).astype(int), grid - 1)
    occupied = len(np.unique(cells[:, 0] * grid + cells[:, 1]))
    return float(np.min(span)), occupied / float(grid * grid)


def remove_planes(
    points: np.ndarray,
    *,
    distance_m: float,
    min_points: int,
    min_extent_m: float,
    max_planes: int = 2,
    sample_size: int = 3000,
    iterations: int = 200,
    seed: int = 0,
    exclude: Sequence[Box] = (),
    parallel_tolerance_deg: float = 3.0,
    min_occupancy: float = 0.5,
) -> tuple[np.ndarray, list[Plane]]:
    """Remove up to max_planes large planes (table, platform top); return the rest and the planes.

    ``points`` may contain NaN rows; they are dropped along the way, so a raw fused cloud needs
    no separate NaN pass. RANSAC (Open3D segment_plane) runs on a random subsample of at most
    sample_size finite points and the inlier test is then applied to all points, which keeps
    the cost flat in the cloud size. A plane is removed only if it holds at least min_points
    points, the bulk of its inliers spans at least min_extent_m in both in-plane directions
    and covers at least min_occupancy of that rectangle (see plane_support), so neither a face
    of the object nor the coplanar tops of a row of cubes is taken for the table. Points
    inside the exclude boxes (the gripper) are kept out of the RANSAC sample so that a flat
    gripper face is never taken for a support plane.
    Planes after the first (a platform on the table) must be parallel to it within
    parallel_tolerance_deg and at least 2 distance_m away from it: a tilted plane through an
    object face and scattered table remnants, or a second copy of the table from a slightly
    miscalibrated view, is not a support level.
    """
    rng = np.random.default_rng(seed)
    o3d.utility.random.seed(seed)
    planes: list[Plane] = []
    rest = np.asarray(points, dtype=float)
    for _ in range(max_planes):
        if len(rest) < max(3, min_points):
            break
        idx = rng.integers(0, len(rest), 2 * sample_size) if len(rest) > sample_size else None
        sample = rest if idx is None else rest[idx]
        sample = sample[np.isfinite(sample).all(axis=1)]
        if len(exclude):
            sample = remove_boxes(sample, exclude)
        sample = sample[:sample_size]
        if len(sample) < 3:
            break
        model, inl_sample = to_o3d(sample).segment_plane(distance_m, 3, iterations)
        n = np.asarray(model[:3], dtype=float)
        norm = np.linalg.norm(n)
        if not np.isfinite(norm) or norm == 0.0 or len(inl_sample) < 3:
            break
        plane_n, plane_d = n / norm, float(model[3]) / norm
        dist = np.abs(rest @ plane_n + plane_d)
        keep = dist > distance_m  # False for NaN rows as well
        n_in = int(np.count_nonzero(dist <= distance_m))
        if n_in < min_points:
            break
        extent, occupancy = plane_support(sample[np.asarray(inl_sample)], plane_n)
        if extent < min_extent_m or occupancy < min_occupancy:
            break
        if planes:
            first = planes[0]
            cos = abs(float(first.normal @ plane_n))
            if cos < np.cos(np.deg2rad(parallel_tolerance_deg)):
                break
            offset = abs(plane_d - np.sign(first.normal @ plane_n) * first.d)
            if offset < 2.0 * distance_m:
                break
        planes.append(Plane(plane_n, plane_d, n_in, extent))
        rest = rest[keep]
    return rest[np.isfinite(rest).all(axis=1)], planes


def robust_diameter(points: np.ndarray, keep: float = 98.0) -> float:
    """Largest distance between two points, after dropping the (100 - keep) % farthest from
    the centroid; rotation invariant, unlike a box diagonal (scipy ConvexHull + pdist)."""
    if len(points) < 2:
        return 0.0
    d = np.linalg.norm(points - points.mean(axis=0), axis=1)
    p = points[d <= np.percentile(d, keep)]
    with contextlib.suppress(QhullError):  # a flat or degenerate set keeps all its points
        p = p[ConvexHull(p).vertices]
    if len(p) > 2000:
        p = p[:: int(np.ceil(len(p) / 2000))]
    return float(pdist(p).max()) if len(p) >= 2 else 0.0


@dataclass(frozen=True)
class Cluster:
    """One DBSCAN cluster: label, points, centroid and box diagonal (an upper bound of size)."""

    label: int
    points: np.ndarray
    centroid: np.ndarray
    box_diagonal_m: float

    @property
    def n_points(self) -> int:
        return len(self.points)

    @cached_property
    def extent_m(self) -> float:
        """Robust diameter (rotation invariant; computed on first use)."""
        return robust_diameter(self.points)

    def fits_within(self, limit_m: float) -> bool:
        """Whether the robust diameter is at most limit_m (skips the hull when the box fits)."""
        return self.box_diagonal_m <= limit_m or self.extent_m <= limit_m

    @classmethod
    def of(cls, label: int, points: np.ndarray) -> Cluster:
        """Cluster from its points."""
        return cls(label, points, points.mean(axis=0),
                   float(np.linalg.norm(np.ptp(points, axis=0))))


def dbscan_clusters(points: np.ndarray, *, eps_m: float, min_points: int) -> list[Cluster]:
    """DBSCAN clusters (Open3D cluster_dbscan), largest first; noise points are dropped."""
    if len(points) == 0:
        return []
    labels = np.asarray(to_o3d(points).cluster_dbscan(eps_m, min_points, print_progress=False))
    out = []
    for lab in range(int(labels.max()) + 1 if labels.size else 0):
        pts = points[labels == lab]
        if len(pts):
            out.append(Cluster.of(lab, pts))
    out.sort(key=lambda c: -c.n_points)
    return out


def coarse_dbscan_clusters(points: np.ndarray, *, voxel_m: float, eps_m: float,
                           min_points: int) -> list[Cluster]:
    """DBSCAN on a voxel-downsampled copy; every point takes its nearest coarse point's label.

    Clustering cost grows faster than the point count, so labelling a coarse copy and
    spreading the labels back (scipy cKDTree) keeps the full-resolution clusters at a fraction
    of the cost. voxel_m <= 0 clusters the points themselves.
    """
    if voxel_m <= 0.0 or len(points) == 0:
        return dbscan_clusters(points, eps_m=eps_m, min_points=min_points)
    coarse = np.asarray(to_o3d(points).voxel_down_sample(voxel_m).points)
    labels_c = np.asarray(to_o3d(coarse).cluster_dbscan(eps_m, min_points, print_progress=False))
    if labels_c.size == 0 or labels_c.max() < 0:
        return []
    _, idx = cKDTree(coarse).query(points)
    labels = labels_c[idx]
    out = [Cluster.of(lab, points[labels == lab]) for lab in range(int(labels.max()) + 1)
           if np.any(labels == lab)]
    out.sort(key=lambda c: -c.n_points)
    return out
