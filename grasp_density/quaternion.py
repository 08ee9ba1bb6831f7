"""Quaternion and pose helpers for SE(3) grasp densities (paper 001).

Conventions
-----------
- Quaternions are ``(x, y, z, w)`` (ROS, pybullet, ``scipy.spatial.transform.Rotation``).
  Unit quaternions double-cover SO(3): ``q`` and ``-q`` are the same rotation. Functions that
  treat them as the same say so; ``canonical`` picks the representative with ``w >= 0``.
- Positions are in mm (the paper's unit); a pose matrix ``T_target_source`` is 4x4 with its
  translation in mm.

Gripper (grasp) frame
---------------------
A grasp pose is the pose of the open gripper's grasp frame, the frame of the Panda hand's
TCP (``panda_hand_tcp``):

- origin: the point midway between the fingertips, i.e. the point that ends up between the
  fingers when they close;
- ``z`` axis: the approach direction, from the palm towards the fingertips;
- ``y`` axis: the closing direction, the line along which the two fingers move;
- ``x`` axis: ``y x z``, the normal of the plane that contains the fingers.

Rotation by 180 degrees about ``z`` maps a parallel-jaw grasp onto itself physically, but the
densities keep it as a distinct orientation, as the paper does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from grasp_density.errors import bad_field

MIN_QUATERNION_NORM = 1e-6


def as_positions(positions: ArrayLike, field: str = "positions") -> NDArray[np.float64]:
    """Validate positions in mm as a finite float array of shape (n, 3)."""
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim == 1 and p.shape[0] == 3:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise bad_field(field, "must have shape (n, 3)", p)
    if not np.all(np.isfinite(p)):
        raise bad_field(field, "contains non-finite values", p)
    return p


def as_quaternions(quaternions: ArrayLike, field: str = "quaternions") -> NDArray[np.float64]:
    """Validate quaternions (x, y, z, w) of shape (n, 4); return them normalized.

    Zero-length (norm below ``MIN_QUATERNION_NORM``) or non-finite rows are rejected.
    """
    q = np.asarray(quaternions, dtype=np.float64)
    if q.ndim == 1 and q.shape[0] == 4:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 4:
        raise bad_field(field, "must have shape (n, 4) in (x, y, z, w) order", q)
    if not np.all(np.isfinite(q)):
        raise bad_field(field, "contains non-finite values", q)
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(norms < MIN_QUATERNION_NORM)
    if bad.size:
        raise bad_field(field, f"zero-length quaternion at row {int(bad[0])}", q)
    return q / norms[:, None]


def canonical(q: ArrayLike) -> NDArray[np.float64]:
    """Representative with ``w >= 0`` of each quaternion (``q`` and ``-q`` are the same)."""
    q = np.asarray(q, dtype=np.float64)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def multiply(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product ``a * b`` of (x, y, z, w) quaternions, broadcast over leading axes."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def conjugate(q: ArrayLike) -> NDArray[np.float64]:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.array(q, dtype=np.float64)
    q[..., :3] *= -1.0
    return q


def angle_between(q1: ArrayLike, q2: ArrayLike) -> NDArray[np.float64]:
    """Rotation angle in rad between two orientations (``q`` and ``-q`` are the same)."""
    q1 = np.asarray(q1, dtype=np.float64)
    q2 = np.asarray(q2, dtype=np.float64)
    dot = np.abs(np.sum(q1 * q2, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def uniform(n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` quaternions uniform on S^3 (normalized 4-D Gaussians)."""
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def to_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices (n, 3, 3) of quaternions (x, y, z, w)."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64)).as_matrix()


def from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """Quaternions (x, y, z, w) with ``w >= 0`` of rotation matrices (n, 3, 3) or (3, 3)."""
    return canonical(Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat())


def grasp_from_axes(approach: ArrayLike, closing: ArrayLike) -> NDArray[np.float64]:
    """Grasp-frame quaternions from approach (z) and closing (y) directions, shape (n, 3) each.

    The closing direction is made orthogonal to the approach direction (Gram-Schmidt); x = y x z.
    """
    z = np.atleast_2d(np.asarray(approach, dtype=np.float64))
    y = np.atleast_2d(np.asarray(closing, dtype=np.float64))
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    y = y - np.sum(y * z, axis=1, keepdims=True) * z
    y_norm = np.linalg.norm(y, axis=1, keepdims=True)
    if np.any(y_norm < 1e-9):
        raise bad_field("closing", "is parallel to the approach direction")
    y = y / y_norm
    x = np.cross(y, z)
    return from_matrix(np.stack([x, y, z], axis=-1))


def gripper_axes(q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Approach (z) and closing (y) directions, each (n, 3), of grasp-frame quaternions."""
    R = to_matrix(np.atleast_2d(q))
    return R[:, :, 2], R[:, :, 1]


def pose_matrix(position_mm: ArrayLike, q: ArrayLike) -> NDArray[np.float64]:
    """4x4 homogeneous matrix of one pose (position in mm, quaternion x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(q, dtype=np.float64)).as_matrix()
    T[:3, 3] = np.asarray(position_mm, dtype=np.float64)
    return T


def as_transform(T: ArrayLike, field: str = "T") -> NDArray[np.float64]:
    """Validate a rigid 4x4 transform (rotation orthonormal to 1e-6, finite, last row 0 0 0 1)."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise bad_field(field, "must be a 4x4 homogeneous matrix", M)
    if not np.all(np.isfinite(M)):
        raise bad_field(field, "contains non-finite values", M)
    R = M[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise bad_field(field, "rotation block is not a proper rotation", M)
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0]):
        raise bad_field(field, "last row must be 0 0 0 1", M)
    return M
