"""Object symmetry groups and canonicalization of symmetric pose estimates.

A symmetry of an object is a rotation ``g`` about the model origin that maps the model onto
itself, so ``T_world_object`` and ``T_world_object @ G`` (``G`` the 4x4 form of ``g``) describe
the same physical pose. The cube has the 24 proper rotations of the octahedral group.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


def _as_rotations(mats: np.ndarray) -> np.ndarray:
    mats = np.asarray(mats, dtype=float)
    if mats.ndim != 3 or mats.shape[1:] != (3, 3):
        raise ValueError(f"rotations: expected shape (K, 3, 3), got {mats.shape}")
    if not np.allclose(mats @ np.transpose(mats, (0, 2, 1)), np.eye(3), atol=1e-6):
        raise ValueError("rotations: matrices are not orthonormal")
    if not np.allclose(np.linalg.det(mats), 1.0, atol=1e-6):
        raise ValueError("rotations: matrices must have determinant +1")
    return mats


@dataclass(frozen=True)
class SymmetryGroup:
    """A finite group of rotations (object frame) that leave the object model unchanged."""

    rotations: np.ndarray
    name: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotations", _as_rotations(self.rotations))

    @classmethod
    def none(cls) -> SymmetryGroup:
        """The trivial group (an object without symmetries)."""
        return cls(np.eye(3)[None], name="none")

    @classmethod
    def cube(cls) -> SymmetryGroup:
        """The 24 rotations of a cube about its centre (octahedral group O)."""
        return cls(Rotation.create_group("O").as_matrix(), name="cube")

    @classmethod
    def cyclic(cls, n: int, axis: str = "z") -> SymmetryGroup:
        """n-fold rotational symmetry about an object axis (e.g. a square box face)."""
        if n < 1:
            raise ValueError(f"n: expected >= 1, got {n}")
        return cls(Rotation.create_group(f"C{n}", axis=axis).as_matrix(), name=f"C{n}{axis}")

    def __len__(self) -> int:
        return len(self.rotations)


def canonicalize_rotation(
    R_world_object: np.ndarray, R_world_reference: np.ndarray, group: SymmetryGroup
) -> tuple[np.ndarray, int]:
    """Symmetric equivalent ``R @ g`` closest (geodesic angle) to the reference; with its index."""
    R = np.asarray(R_world_object, dtype=float)
    Rr = np.asarray(R_world_reference, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"R_world_object: expected shape (3, 3), got {R.shape}")
    if Rr.shape != (3, 3):
        raise ValueError(f"R_world_reference: expected shape (3, 3), got {Rr.shape}")
    cands = R @ group.rotations
    # trace(Rr^T C) = 1 + 2 cos(angle): the largest trace is the smallest angle
    traces = np.einsum("ij,kij->k", Rr, cands)
    k = int(np.argmax(traces))
    return cands[k], k


def canonicalize_pose(
    T_world_object: np.ndarray, T_world_reference: np.ndarray, group: SymmetryGroup
) -> np.ndarray:
    """The symmetric equivalent of a 4x4 pose whose rotation is closest to the reference's.

    The translation is unchanged because the symmetries are rotations about the model origin.
    """
    T = _as_pose(T_world_object, "T_world_object")
    Tr = _as_pose(T_world_reference, "T_world_reference")
    out = T.copy()
    out[:3, :3], _ = canonicalize_rotation(T[:3, :3], Tr[:3, :3], group)
    return out


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray,
                       group: SymmetryGroup | None = None) -> float:
    """Geodesic angle between two rotations, the minimum over the group's equivalents."""
    g = SymmetryGroup.none() if group is None else group
    rel = np.asarray(R_a, dtype=float).T @ np.asarray(R_b, dtype=float) @ g.rotations
    cos = (np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos.max(), -1.0, 1.0)))


def _as_pose(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: expected a finite 4x4 matrix, got shape {T.shape}")
    return T
