"""Object models for model-based pose estimation: surface points and normals in the object frame."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import open3d as o3d

from .symmetry import SymmetryGroup


@dataclass(frozen=True)
class ObjectModel:
    """Surface samples (m, object frame, origin at the symmetry centre) with outward normals."""

    points: np.ndarray
    normals: np.ndarray
    symmetry: SymmetryGroup = field(default_factory=SymmetryGroup.none)
    name: str = "object"

    def __post_init__(self) -> None:
        p = np.asarray(self.points, dtype=float)
        n = np.asarray(self.normals, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 4 or not np.all(np.isfinite(p)):
            raise ValueError(f"points: expected a finite (M >= 4, 3) array, got shape {p.shape}")
        if n.shape != p.shape or not np.all(np.isfinite(n)):
            raise ValueError(f"normals: expected a finite array of shape {p.shape}, got {n.shape}")
        lens = np.linalg.norm(n, axis=1)
        if np.any(lens < 1e-9):
            raise ValueError("normals: zero-length normals")
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "normals", n / lens[:, None])

    @classmethod
    def from_mesh(cls, mesh: o3d.geometry.TriangleMesh, *, n_points: int = 4000,
                  symmetry: SymmetryGroup | None = None, name: str = "object",
                  seed: int = 0) -> ObjectModel:
        """Sample a mesh uniformly by area (Open3D), with the triangle normals."""
        if len(mesh.triangles) == 0:
            raise ValueError("mesh: has no triangles")
        if n_points < 4:
            raise ValueError(f"n_points: expected >= 4, got {n_points}")
        m = o3d.geometry.TriangleMesh(mesh)
        m.compute_triangle_normals()
        o3d.utility.random.seed(seed)
        pc = m.sample_points_uniformly(n_points, use_triangle_normal=True)
        return cls(np.asarray(pc.points), np.asarray(pc.normals),
                   SymmetryGroup.none() if symmetry is None else symmetry, name)

    @classmethod
    def cube(cls, size_m: float = 0.05, *, n_points: int = 4000, seed: int = 0) -> ObjectModel:
        """A cube centred at its origin with the 24-element cube symmetry group."""
        if not size_m > 0.0:
            raise ValueError(f"size_m: expected > 0, got {size_m}")
        mesh = o3d.geometry.TriangleMesh.create_box(size_m, size_m, size_m)
        mesh.translate(-np.full(3, size_m / 2.0))
        return cls.from_mesh(mesh, n_points=n_points, symmetry=SymmetryGroup.cube(),
                             name="cube", seed=seed)

    def save(self, path: str | Path) -> None:
        """Write points, normals, symmetry rotations and name to an .npz file (no pickle)."""
        np.savez(path, points=self.points, normals=self.normals,
                 symmetry=self.symmetry.rotations, symmetry_name=np.array(self.symmetry.name),
                 name=np.array(self.name))

    @classmethod
    def load(cls, path: str | Path) -> ObjectModel:
        """Read a model written by save."""
        with np.load(path, allow_pickle=False) as z:
            group = SymmetryGroup(z["symmetry"], name=str(z["symmetry_name"]))
            return cls(z["points"], z["normals"], group, str(z["name"]))

    @property
    def diameter_m(self) -> float:
        """Diagonal of the model's axis-aligned bounding box (an upper bound of its diameter)."""
        return float(np.linalg.norm(np.ptp(self.points, axis=0)))
