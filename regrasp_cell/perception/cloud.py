"""Point-cloud conversions, NaN handling, box cropping and voxel downsampling."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d


def finite_points(cloud: np.ndarray, name: str = "cloud") -> np.ndarray:
    """(N, 3) float64 array of the rows without NaN/inf; organized (H, W, 3) input is flattened."""
    a = np.asarray(cloud, dtype=float)
    if a.ndim < 2 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected an array of shape (N, 3) or (H, W, 3), got {a.shape}")
    a = a.reshape(-1, 3)
    return a[np.isfinite(a).all(axis=1)]


def to_o3d(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    """Open3D legacy point cloud from (N, 3) arrays."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals))
    return pc


def voxel_downsample(points: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """Centroids of the occupied voxels (Open3D voxel_down_sample); identity for size <= 0."""
    if voxel_size_m <= 0.0 or len(points) == 0:
        return points
    return np.asarray(to_o3d(points).voxel_down_sample(voxel_size_m).points)


@dataclass(frozen=True)
class Box:
    """An oriented box in the world frame: centre (m), full side lengths (m), R_world_box."""

    center: np.ndarray
    extent: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=float).reshape(-1)
        e = np.asarray(self.extent, dtype=float).reshape(-1)
        R = np.asarray(self.rotation, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"center: expected 3 finite values, got {self.center!r}")
        if e.shape != (3,) or not np.all(np.isfinite(e)) or np.any(e < 0):
            raise ValueError(f"extent: expected 3 finite values >= 0, got {self.extent!r}")
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise ValueError(f"rotation: expected a 3x3 rotation matrix, got {self.rotation!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "extent", e)
        object.__setattr__(self, "rotation", R)

    @classmethod
    def from_pose(cls, T_world_box: np.ndarray, extent: Iterable[float]) -> Box:
        """Box centred at the origin of the 4x4 pose T_world_box."""
        T = np.asarray(T_world_box, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T_world_box: expected shape (4, 4), got {T.shape}")
        return cls(T[:3, 3], np.asarray(list(extent), dtype=float), T[:3, :3])

    @classmethod
    def from_bounds(cls, lower: Iterable[float], upper: Iterable[float]) -> Box:
        """Axis-aligned box from its min and max corners."""
        lo = np.asarray(list(lower), dtype=float)
        hi = np.asarray(list(upper), dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi < lo):
            raise ValueError(f"lower/upper: expected 3 values each with upper >= lower, "
                             f"got {lo!r}, {hi!r}")
        return cls((lo + hi) / 2.0, hi - lo)

    def inflated(self, margin_m: float) -> Box:
        """The same box grown by margin_m on every side."""
        return Box(self.center, self.extent + 2.0 * margin_m, self.rotation)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of the points inside (closed) the box."""
        # plain numpy: one matrix product, cheaper than building an Open3D cloud per box
        local = (np.asarray(points, dtype=float) - self.center) @ self.rotation
        return np.all(np.abs(local) <= self.extent / 2.0, axis=1)

    @property
    def T_world_box(self) -> np.ndarray:  # noqa: N802 (transform naming, docs/conventions.md)
        """4x4 pose of the box in the world frame."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.center
        return T


def crop(points: np.ndarray, box: Box | None) -> np.ndarray:
    """Points inside the box (all points when box is None)."""
    return points if box is None else points[box.contains(points)]


def remove_boxes(points: np.ndarray, boxes: Iterable[Box]) -> np.ndarray:
    """Points outside every box (e.g. the gripper fingers holding the object)."""
    keep = np.ones(len(points), dtype=bool)
    for b in boxes:
        keep &= ~b.contains(points)
    return points[keep]
