"""Hand geometry shared by the cells, in metres: hand poses and the hand's collision volume.

Pose helpers (4x4 ``T_world_hand``, hand z the approach axis): `top_down_hand` (home poses,
drops, top-down grasps), `retreat` (the pre-grasp pose backed off along the approach axis) and
`lifted` (raised in world z).  Used by the regrasp cell (paper 000), grasp-and-drop (paper 001)
and the box planner (paper 002).

Collision test of Algorithm 3 (paper 002, Sec. II-C): points inside boxes approximating the hand.
The paper approximates the hand by one virtual cuboid and discards a grasp when more than a
threshold of object-cloud points (or of environment-cloud points) lie inside it.  For the
Panda's parallel-jaw hand the volume between the open jaws must stay free for the object, so
the default model is three cuboids in the TCP frame (x_h, y_h closing axis, z_h approach, origin
between the fingertip pads): the hand body ("palm") behind the fingers and the two fingers at
full opening; `HandModel.single_box` gives the paper's single cuboid.  Dimensions approximate
franka_panda/panda.urdf (TCP 103.4 mm beyond the flange, finger base 58.4 mm beyond it,
80 mm maximum opening).  Grasp-and-drop (paper 001) uses the same test for its planner check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "HandCollisionChecker",
    "HandModel",
    "count_points_in_hand",
    "lifted",
    "retreat",
    "top_down_hand",
]


def top_down_hand(position_m: object, yaw_rad: float = 0.0) -> np.ndarray:
    """T_world_hand at `position_m` with the approach axis z straight down and the hand x axis
    turned `yaw_rad` about world z from world x (home poses, drops, top-down grasps)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    hand = np.eye(4)
    hand[:3, :3] = [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]]
    hand[:3, 3] = np.asarray(position_m, dtype=float)
    return hand


def retreat(T_world_hand: np.ndarray, distance_m: float) -> np.ndarray:
    """The pre-grasp pose: the hand backed off by `distance_m` along -hand z (its approach axis)."""
    T = np.array(T_world_hand, dtype=float)
    T[:3, 3] -= distance_m * T[:3, 2]
    return T


def lifted(T_world_hand: np.ndarray, height_m: float) -> np.ndarray:
    """The hand raised by `height_m` in world z, orientation kept."""
    T = np.array(T_world_hand, dtype=float)
    T[2, 3] += height_m
    return T


def _cloud(points: object) -> np.ndarray:
    """The (n, 3) finite cloud of `points`, or ValueError naming what is wrong."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {arr.shape}")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise ValueError(f"points holds {int((~finite).sum())} non-finite rows")
    return arr


@dataclass(frozen=True)
class HandModel:
    """Cuboids (centres and full extents, m, in the TCP frame) and the jaw opening."""

    centers: np.ndarray
    extents: np.ndarray
    max_opening_m: float = 0.08

    def __post_init__(self) -> None:
        c = np.asarray(self.centers, dtype=float).reshape(-1, 3)
        e = np.asarray(self.extents, dtype=float).reshape(-1, 3)
        if c.shape != e.shape or len(c) == 0:
            raise ValueError(
                f"HandModel centers/extents must be equal (k, 3), got {c.shape}, {e.shape}"
            )
        if not (np.isfinite(c).all() and np.isfinite(e).all() and (e > 0).all()):
            raise ValueError("HandModel extents must be finite and > 0")
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "extents", e)

    @classmethod
    def panda(
        cls,
        *,
        opening_m: float = 0.08,
        finger_length_m: float = 0.045,
        palm_extent_m: tuple[float, float, float] = (0.065, 0.205, 0.06),
        finger_extent_m: tuple[float, float] = (0.022, 0.018),
        tip_beyond_tcp_m: float = 0.01,
    ) -> HandModel:
        px, py, pz = palm_extent_m
        fx, fy = finger_extent_m
        fz = finger_length_m + tip_beyond_tcp_m
        palm_c = (0.0, 0.0, -finger_length_m - pz / 2.0)
        fz_c = tip_beyond_tcp_m - fz / 2.0
        fy_c = opening_m / 2.0 + fy / 2.0
        centers = np.array([palm_c, (0.0, fy_c, fz_c), (0.0, -fy_c, fz_c)])
        extents = np.array([(px, py, pz), (fx, fy, fz), (fx, fy, fz)])
        return cls(centers, extents, opening_m)

    @classmethod
    def single_box(
        cls, *, extent_m: tuple[float, float, float] = (0.065, 0.205, 0.06),
        offset_m: float = 0.075, opening_m: float = 0.08,
    ) -> HandModel:
        """The paper's single cuboid, centred `offset_m` behind the TCP along -z_h."""
        return cls(np.array([(0.0, 0.0, -offset_m)]), np.array([extent_m]), opening_m)

    @property
    def radius_m(self) -> float:
        """Radius of a sphere about the TCP enclosing every cuboid."""
        return float(np.max(np.linalg.norm(self.centers, axis=1)
                            + 0.5 * np.linalg.norm(self.extents, axis=1)))


class HandCollisionChecker:
    """Counts points of one cloud inside the hand at many poses (PointsInside of Alg. 3).

    The cloud is indexed once in a k-d tree (scipy cKDTree); each cuboid is covered by cells of
    at most `cell_m` whose bounding spheres are ball-queried, and only the points returned are
    tested exactly against the cuboids.  A point inside two cuboids counts once.
    """

    def __init__(self, points: np.ndarray, hand: HandModel | None = None, *, cell_m: float = 0.04):
        self.hand = hand or HandModel.panda()
        self.points = _cloud(points)
        self.tree = cKDTree(self.points) if len(self.points) else None
        centers, radii, inner = [], [], []
        for c, e in zip(self.hand.centers, self.hand.extents, strict=True):
            k = np.maximum(1, np.ceil(e / cell_m).astype(int))
            cell = e / k
            grids = [(np.arange(k[i]) + 0.5) * cell[i] - e[i] / 2.0 + c[i] for i in range(3)]
            g = np.stack(np.meshgrid(*grids, indexing="ij"), axis=-1).reshape(-1, 3)
            centers.append(g)
            radii.append(np.full(len(g), 0.5 * np.linalg.norm(cell) + 1e-9))
            inner.append(np.full(len(g), 0.5 * cell.min() * (1.0 - 1e-9)))
        self._cell_centers = np.concatenate(centers)
        self._cell_radii = np.concatenate(radii)
        self._cell_inner = np.concatenate(inner)
        self._cells_per_box = [len(g) for g in centers]

    def count(self, T_world_hand: np.ndarray, cap: int | None = None) -> np.ndarray:
        """Points inside the hand for each pose (n, 4, 4).

        With `cap`, a count above `cap` may be returned as any number above `cap` (a lower
        bound from the balls inscribed in the cells, which lie inside the cuboids and do not
        overlap within one cuboid); counts up to `cap` are exact.  Enough to apply a threshold.
        """
        T = np.asarray(T_world_hand, dtype=float)
        if T.ndim == 2:
            T = T[None]
        if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"T_world_hand must be finite (n, 4, 4), got {T.shape}")
        counts = np.zeros(len(T), dtype=int)
        if self.tree is None or len(T) == 0:
            return counts
        s = len(self._cell_centers)
        world = np.einsum("nij,sj->nsi", T[:, :3, :3], self._cell_centers) + T[:, None, :3, 3]
        todo = np.arange(len(T))
        if cap is not None:
            sure = self.tree.query_ball_point(
                world.reshape(-1, 3), np.tile(self._cell_inner, len(T)), return_length=True
            ).reshape(len(T), s)
            lower = self._max_disjoint(sure)
            decided = lower > cap
            counts[decided] = lower[decided]
            todo = np.flatnonzero(~decided)
        if len(todo) == 0:
            return counts
        hits = self.tree.query_ball_point(
            world[todo].reshape(-1, 3), np.tile(self._cell_radii, len(todo)), return_sorted=False
        )
        half = self.hand.extents / 2.0
        for j, i in enumerate(todo):
            lists = [h for h in hits[j * s:(j + 1) * s] if h]
            if not lists:
                continue
            idx = np.unique(np.concatenate(lists))
            local = (self.points[idx] - T[i, :3, 3]) @ T[i, :3, :3]
            inside = np.any(np.all(np.abs(local[:, None, :] - self.hand.centers) <= half, axis=2),
                            axis=1)
            counts[i] = int(inside.sum())
        return counts

    def _max_disjoint(self, sure: np.ndarray) -> np.ndarray:
        """Lower bound of the points inside: the largest per-cuboid sum of inscribed-ball counts
        (cuboids may overlap each other, balls of one cuboid do not)."""
        out = np.zeros(len(sure), dtype=int)
        start = 0
        for size in self._cells_per_box:
            out = np.maximum(out, sure[:, start:start + size].sum(axis=1))
            start += size
        return out


def count_points_in_hand(
    points: np.ndarray, T_world_hand: np.ndarray, hand: HandModel | None = None
) -> np.ndarray:
    """Number of `points` (m, 3) inside any of the hand's cuboids, for each pose (n, 4, 4).

    Brute force (every point against every pose); `HandCollisionChecker` gives the same counts
    faster when one cloud is tested against many poses.
    """
    hand = hand or HandModel.panda()
    pts = _cloud(points)
    T = np.asarray(T_world_hand, dtype=float)
    if T.ndim == 2:
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"T_world_hand must be finite (n, 4, 4), got {T.shape}")
    counts = np.zeros(len(T), dtype=int)
    half = hand.extents / 2.0
    for i, Ti in enumerate(T):
        local = (pts - Ti[:3, 3]) @ Ti[:3, :3]
        inside = np.any(np.all(np.abs(local[:, None, :] - hand.centers) <= half, axis=2), axis=1)
        counts[i] = int(inside.sum())
    return counts
