"""The 48 candidate grasps of a box (paper 002, Sec. II, footnote 1) and the face-frame pose math.

Footnote 1: "For each face, two grasps are predicted along the short side and two along the other
side.  Due to the symmetry of the boxes, each grasp is then rotated by 180 deg around the axis
normal to the box face": 6 faces x (2 + 2) x 2 = 48.

Face frame F of face "+a"/"-a" (outward normal s e_a): origin at the face centre, z_F = -s e_a
(into the box, the approach direction), x_F = the in-face box axis the "thumb" is aligned with
(side "short": the face's shorter side, "other": its other side), y_F = z_F x x_F.

Hand frame (Panda, TCP between the fingertip pads): z_h = approach, y_h = finger closing axis,
x_h = y_h x z_h.  Thumb mapping (SoftHand -> parallel jaw): the SoftHand's thumb lies along x_h,
its fingers close towards it across y_h, so "thumb aligned with a side" means the jaws close
across the face's other side.

Expert pose parametrisation y (6-D, the tree's output): TCP position in F in mm and the rotation
vector (rad) of R_F_hand; y = 0 is the canonical grasp (TCP at the face centre, hand axes = F).
Tree input x (3, mm): (extent along x_F, extent along y_F, extent along the normal).

The two predictions per side are the predicted pose and its mirror image in the face's plane
x_F-z_F (a symmetry of the box; the Panda hand is mirror-symmetric about its own x-z plane, so
R -> M R M with M = diag(1, -1, 1) is a proper hand pose); both are then rotated by 180 deg about
the face normal.  For a centred, untilted prediction the mirror pair coincides (duplicates are
kept, as the count of 48 is the paper's).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from box_grasping.mvbb import Box

__all__ = [
    "FACES",
    "SIDES",
    "CandidateSet",
    "CenteredPredictor",
    "PosePredictor",
    "candidate_grasps",
    "canonicalize_face_pose",
    "face_frame",
    "pose_from_vector",
    "pose_to_vector",
    "tree_input",
]

FACES = ("+x", "-x", "+y", "-y", "+z", "-z")
SIDES = ("short", "other")
_M_Y = np.diag([1.0, -1.0, 1.0])
_RZ_PI = np.diag([-1.0, -1.0, 1.0])


class PosePredictor(Protocol):
    def predict(self, X: np.ndarray) -> np.ndarray: ...


def _face_axes(dims: np.ndarray, face: str, side: str) -> tuple[int, int, int, float]:
    if face not in FACES:
        raise ValueError(f"face must be one of {FACES}, got {face!r}")
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, got {side!r}")
    a = "xyz".index(face[1])
    s = 1.0 if face[0] == "+" else -1.0
    b, c = (i for i in range(3) if i != a)
    short, other = (b, c) if dims[b] <= dims[c] else (c, b)
    thumb = short if side == "short" else other
    close = other if side == "short" else short
    return a, thumb, close, s


def face_frame(dims: np.ndarray, face: str, side: str) -> np.ndarray:
    """T_box_face (4x4) for a box with edge lengths `dims` along its x, y, z axes."""
    dims = np.asarray(dims, dtype=float)
    a, thumb, _, s = _face_axes(dims, face, side)
    z = -s * np.eye(3)[a]
    x = np.eye(3)[thumb]
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = s * dims[a] / 2.0 * np.eye(3)[a]
    return T


def tree_input(dims: np.ndarray, face: str, side: str) -> np.ndarray:
    """x = (extent along the thumb axis, across the jaws, along the normal) in mm."""
    dims = np.asarray(dims, dtype=float)
    a, thumb, close, _ = _face_axes(dims, face, side)
    return 1000.0 * np.array([dims[thumb], dims[close], dims[a]])


def pose_to_vector(T_face_hand: np.ndarray) -> np.ndarray:
    """6-D y = (TCP position in mm, rotation vector in rad) of a pose in the face frame."""
    T = np.asarray(T_face_hand, dtype=float)
    return np.concatenate([1000.0 * T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_rotvec()])


def pose_from_vector(y: np.ndarray) -> np.ndarray:
    """Inverse of `pose_to_vector` for (..., 6) arrays; returns (..., 4, 4)."""
    y = np.asarray(y, dtype=float)
    flat = y.reshape(-1, 6)
    T = np.tile(np.eye(4), (len(flat), 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(flat[:, 3:]).as_matrix()
    T[:, :3, 3] = flat[:, :3] / 1000.0
    return T.reshape((*y.shape[:-1], 4, 4))


def _symmetry_images(T: np.ndarray) -> np.ndarray:
    """(4, 4, 4): identity, mirror in x_F-z_F, and both rotated 180 deg about the face normal."""
    out = np.empty((4, 4, 4))
    mirrored = T.copy()
    mirrored[:3, :3] = _M_Y @ T[:3, :3] @ _M_Y
    mirrored[:3, 3] = _M_Y @ T[:3, 3]
    for k, base in enumerate((T, mirrored)):
        out[2 * k] = base
        rot = base.copy()
        rot[:3, :3] = _RZ_PI @ base[:3, :3]
        rot[:3, 3] = _RZ_PI @ base[:3, 3]
        out[2 * k + 1] = rot
    return out


def canonicalize_face_pose(T_face_hand: np.ndarray, square: bool = False) -> np.ndarray:
    """Representative of a demonstrated pose under the face's rotational symmetries.

    Among the images under 180 deg about the face normal (and +-90 deg for a square face) the one
    with the smallest rotation angle from the canonical hand is taken, so the result is within
    90 deg of the canonical grasp and its rotation vector is continuous (no wrap at pi).  The
    mirror images are not folded: a demonstrator's grasp is chiral, the mirror enters the
    candidates instead (`candidate_grasps`).
    """
    T = np.asarray(T_face_hand, dtype=float)
    angles = (0.0, np.pi, np.pi / 2, -np.pi / 2) if square else (0.0, np.pi)
    best, best_angle = T, np.inf
    for ang in angles:
        G = Rotation.from_euler("z", ang).as_matrix()
        R = G @ T[:3, :3]
        angle = Rotation.from_matrix(R).magnitude()
        if angle < best_angle - 1e-12:
            best = T.copy()
            best[:3, :3] = R
            best[:3, 3] = G @ T[:3, 3]
            best_angle = angle
    return best


@dataclass(frozen=True)
class CenteredPredictor:
    """Geometric stand-in for the expert tree: TCP on the face normal through the face centre,
    `depth_mm` into the box (capped at half the box depth), hand axes = face frame."""

    depth_mm: float = 20.0

    def predict(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        y = np.zeros((len(X), 6))
        y[:, 2] = np.minimum(self.depth_mm, X[:, 2] / 2.0)
        return y


@dataclass(frozen=True)
class CandidateSet:
    """The 48 grasps of one box, in the cloud (world) frame, with their provenance."""

    T_world_hand: np.ndarray
    face: np.ndarray
    side: np.ndarray
    image: np.ndarray
    y: np.ndarray

    def __len__(self) -> int:
        return len(self.T_world_hand)


def candidate_grasps(box: Box, predictor: PosePredictor | None = None) -> CandidateSet:
    """DTRPrediction of Algorithm 1: 12 tree queries (6 faces x 2 sides) -> 48 hand poses."""
    predictor = predictor or CenteredPredictor()
    dims = np.asarray(box.extent, dtype=float)
    keys = [(f, s) for f in FACES for s in SIDES]
    X = np.stack([tree_input(dims, f, s) for f, s in keys])
    Y = np.asarray(predictor.predict(X), dtype=float)
    if Y.shape != (len(keys), 6) or not np.isfinite(Y).all():
        raise ValueError(f"predictor.predict must return finite (12, 6), got {Y.shape}")
    T_face_hand = pose_from_vector(Y)
    T_world_box = box.T_world_box
    poses, faces, sides, images, ys = [], [], [], [], []
    for k, (f, s) in enumerate(keys):
        T_world_face = T_world_box @ face_frame(dims, f, s)
        for j, T in enumerate(_symmetry_images(T_face_hand[k])):
            poses.append(T_world_face @ T)
            faces.append(FACES.index(f))
            sides.append(SIDES.index(s))
            images.append(j)
            ys.append(Y[k])
    return CandidateSet(
        np.stack(poses), np.array(faces), np.array(sides), np.array(images), np.stack(ys)
    )
