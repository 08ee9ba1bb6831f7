"""Minimum Volume Bounding Box (MVBB) fitting and decomposition (paper 002, Sec. II).

"Grasp It Like a Pro" approximates the object cloud by boxes with the decomposition of Huebner,
Ruthotto & Kragic (2008): fit a minimum-volume oriented box to all points, then split it
recursively.  For one box, its points are projected onto each of the three face planes; in each
projection the cut line (perpendicular to one in-plane box axis) that minimises the summed areas
of the two axis-aligned sub-rectangles is searched; the 3-D points are split by the plane through
the best cut, both halves are refitted, and the split is kept only when the split rule accepts it.

The parameter t (paper: t = 5e-5, "related to the minimum volume of the bounding boxes", with a
pointer to its ref. [20]).  The paper gives no unit.  Our reading, documented in `SplitRule`:
t is a volume in m^3 (5e-5 m^3 = 50 cm^3, a cube of 36.8 mm edge).  In the Pisa group's
decomposition code that [20] refers to, a split is kept only if both children exceed a minimum
volume and hold more than two points, so the default meaning is "minimum child volume in m^3".
Because a minimum child volume alone never stops splitting a big box whose halves have the same
total volume (a cube), Huebner's own criterion - the relative volume gain 1 - (V1 + V2) / V must
exceed a threshold - is applied as well (`min_rel_gain`).  The other readings (an absolute volume
gain in m^3, or Huebner's relative gain itself) are selectable with `SplitRule.t_meaning`.

All lengths are in metres (SI, clouds come from ROS).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from box_grasping.errors import CloudError

__all__ = [
    "Box",
    "SplitRule",
    "as_cloud",
    "best_cut",
    "decompose",
    "decompose_leaves",
    "fit_box",
]

# A box thinner than this (a planar patch) gets this extent, so volumes and densities stay finite.
MIN_EXTENT_M = 1e-3
# Std along the weakest principal axis below which a subset is treated as planar (no 3-D hull).
PLANAR_STD_M = 1e-5


def as_cloud(points: object, name: str = "points", *, drop_nonfinite: bool = False) -> np.ndarray:
    """Validate an (n, 3) cloud; with `drop_nonfinite` rows holding NaN/inf are removed."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise CloudError(f"{name} must have shape (n, 3), got {arr.shape}")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        if not drop_nonfinite:
            raise CloudError(f"{name} holds {int((~finite).sum())} non-finite rows")
        arr = arr[finite]
    return arr


@dataclass(frozen=True)
class Box:
    """Oriented box: `R`'s columns are the box axes in the cloud frame, `extent` full edge lengths.

    Axes are ordered by decreasing extent (x longest, z shortest) and right-handed.
    """

    center: np.ndarray
    R: np.ndarray
    extent: np.ndarray
    n_points: int = 0
    method: str = ""

    @property
    def volume(self) -> float:
        return float(np.prod(self.extent))

    @property
    def T_world_box(self) -> np.ndarray:  # noqa: N802 (conventions: T_target_source)
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.center
        return T

    @property
    def quaternion_xyzw(self) -> np.ndarray:
        """Orientation of the box axes as a quaternion (x, y, z, w) (for markers)."""
        return Rotation.from_matrix(self.R).as_quat()

    def to_local(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self.center) @ self.R

    def contains(self, points: np.ndarray, margin: float = 1e-9) -> np.ndarray:
        """Boolean mask of the points inside the box (faces inclusive, `margin` in m)."""
        local = self.to_local(points)
        return np.all(np.abs(local) <= self.extent / 2.0 + margin, axis=1)

    def corners(self) -> np.ndarray:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return self.center + (signs * self.extent / 2.0) @ self.R.T


def _right_handed(R: np.ndarray) -> np.ndarray:
    R = np.array(R, dtype=float)
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    return R


def _box_in_frame(points: np.ndarray, R: np.ndarray, min_extent: float) -> tuple:
    """Tight box of `points` with axes `R`: (center, sorted R, floored extent, volume)."""
    origin = points.mean(axis=0)
    local = (points - origin) @ R
    lo, hi = local.min(axis=0), local.max(axis=0)
    ext = hi - lo
    center = origin + R @ ((lo + hi) / 2.0)
    order = np.argsort(-ext, kind="stable")
    R_sorted = _right_handed(R[:, order])
    ext_sorted = np.maximum(ext[order], min_extent)
    return center, R_sorted, ext_sorted, float(np.prod(ext_sorted))


def _fibonacci_directions(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - i / n)  # upper hemisphere suffices for +-extremes
    theta = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


_DIRECTIONS = _fibonacci_directions(20)


def _extreme_points(points: np.ndarray, cap: int) -> np.ndarray:
    """Directional extremes: a small subset of hull vertices whose hull approximates the hull.

    Open3D's minimal box costs O(h^2) in the hull size h (300 ms for a 5k-point cylinder whose
    every point is on the hull); the extremes along 20 directions keep it at a few ms.
    """
    if len(points) <= cap:
        return points
    proj = points @ _DIRECTIONS.T
    idx = np.unique(np.concatenate([proj.argmax(axis=0), proj.argmin(axis=0)]))
    return points[idx]


def _min_area_rectangle_axes(uv: np.ndarray) -> np.ndarray | None:
    """2x2 axes of the minimum-area rectangle of 2-D points (rotating calipers over hull edges).

    Hand-written: neither scipy nor Open3D has a 2-D minimum-area rectangle.
    """
    try:
        hull = ConvexHull(uv)
    except (QhullError, ValueError):
        return None
    h = uv[hull.vertices]
    edges = np.roll(h, -1, axis=0) - h
    lengths = np.linalg.norm(edges, axis=1)
    keep = lengths > 0
    if not keep.any():
        return None
    u = edges[keep] / lengths[keep, None]
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    pu, pv = h @ u.T, h @ v.T
    area = (pu.max(0) - pu.min(0)) * (pv.max(0) - pv.min(0))
    k = int(np.argmin(area))
    return np.stack([u[k], v[k]], axis=1)


def _hull_flush_axes(points: np.ndarray, max_facets: int = 32) -> np.ndarray | None:
    """Axes of the smallest box with a face flush with a facet of the 3-D hull.

    For each of the `max_facets` largest hull facets (normal n), the rectangle in the plane
    orthogonal to n is searched over the directions of all hull edges projected onto that
    plane (the projected 2-D hull's edges are among them: rotating calipers per facet);
    volume = rectangle area x height along n.  This is an approximation of the exact minimum
    (O'Rourke), which may have no face flush with a facet; tests bound it against Open3D's.
    Hand-written: Open3D's minimal box measured 6-40 ms per call here on 40-70 points, this
    vectorised search about 2 ms on the same directional extremes.
    """
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return None
    V = points[hull.vertices]
    tri = points[hull.simplices]
    facet_area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = np.unique(np.round(hull.equations[:, :3], 2), axis=0, return_index=True)[1]
    keep = keep[np.argsort(-facet_area[keep])[:max_facets]]
    N = hull.equations[keep, :3]
    s = hull.simplices
    edges = np.concatenate([s[:, [0, 1]], s[:, [1, 2]], s[:, [2, 0]]])
    D = points[edges[:, 1]] - points[edges[:, 0]]
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    D *= np.where(D[np.arange(len(D)), np.argmax(np.abs(D), axis=1)] < 0, -1.0, 1.0)[:, None]
    D = D[np.unique(np.round(D, 2), axis=0, return_index=True)[1]]
    helper = np.where(np.abs(N[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    U = np.cross(N, helper)
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    W = np.cross(N, U)
    du, dw = D @ U.T, D @ W.T  # (E, F) in-plane components of every edge for every facet
    norm = np.hypot(du, dw)
    degenerate = (norm < 1e-9).T
    norm[norm < 1e-9] = 1.0
    cu, cw = (du / norm).T, (dw / norm).T  # (F, E) unit directions in each facet plane
    A = np.ascontiguousarray(np.stack([U @ V.T, W @ V.T], axis=2))  # (F, v, 2) in-plane
    C = np.ascontiguousarray(np.stack([cu, cw], axis=1))  # (F, 2, E)
    Cp = np.ascontiguousarray(np.stack([-cw, cu], axis=1))
    pa, pb = A @ C, A @ Cp  # (F, v, E)
    area = (pa.max(axis=1) - pa.min(axis=1)) * (pb.max(axis=1) - pb.min(axis=1))  # (F, E)
    area[degenerate] = np.inf
    height = np.ptp(N @ V.T, axis=1)
    vol = area * height[:, None]
    f, e = np.unravel_index(int(np.argmin(vol)), vol.shape)
    if not np.isfinite(vol[f, e]):
        return None
    a = cu[f, e] * U[f] + cw[f, e] * W[f]
    return np.column_stack([a, np.cross(N[f], a), N[f]])


def _open3d_axes(points: np.ndarray) -> np.ndarray | None:
    """Axes of Open3D's minimal OBB, or None when it fails or returns a degenerate box."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    try:
        obb = pc.get_minimal_oriented_bounding_box(robust=False)
    except RuntimeError:
        return None
    R = np.asarray(obb.R, dtype=float)
    ext = np.asarray(obb.extent, dtype=float)
    if not (np.isfinite(R).all() and np.isfinite(ext).all()) or ext.min() <= 0.0:
        return None
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6:
        return None
    return R


def fit_box(
    points: np.ndarray,
    *,
    min_extent: float = MIN_EXTENT_M,
    max_hull_points: int = 40,
    method: Literal["hull", "open3d", "pca"] = "hull",
) -> Box:
    """Minimum-volume oriented box of `points` (n, 3), with fallbacks for degenerate subsets.

    Candidates: the PCA box always; for 3-D subsets the hull-facet-flush box (`method="hull"`)
    or Open3D's minimal OBB (`method="open3d"`, robust=False; None on qhull errors or
    zero-extent boxes), both on the subset itself if it has at most `max_hull_points` points,
    else on its extremes along 20 fixed directions (<= 40 hull points); for planar
    subsets (no 3-D hull) the minimum-area rectangle of the 2-D hull in the PCA plane.  Every
    candidate's extents are recomputed on all points and the smallest volume wins, so the box
    always contains every point and degenerate subsets fall back instead of failing.
    """
    if method not in ("hull", "open3d", "pca"):
        raise ValueError(f"method must be 'hull', 'open3d' or 'pca', got {method!r}")
    pts = as_cloud(points)
    n = len(pts)
    if n == 0:
        raise CloudError("points is empty: cannot fit a box")
    centered = pts - pts.mean(axis=0)
    if n == 1 or np.abs(centered).max() < 1e-12:
        center, R, ext, _ = _box_in_frame(pts, np.eye(3), min_extent)
        return Box(center, R, ext, n, "point")
    _, s, Vt = np.linalg.svd(centered, full_matrices=False)
    V = _right_handed(Vt.T) if Vt.shape[0] == 3 else None
    candidates: list[tuple[np.ndarray, str]] = []
    if V is None:  # n == 2: a segment
        d = centered[np.argmax(np.linalg.norm(centered, axis=1))]
        d = d / np.linalg.norm(d)
        a = np.eye(3)[np.argmin(np.abs(d))]
        e2 = np.cross(d, a)
        e2 /= np.linalg.norm(e2)
        candidates.append((_right_handed(np.stack([d, e2, np.cross(d, e2)], 1)), "pca"))
    else:
        candidates.append((V, "pca"))
        planar = n < 4 or s[2] / np.sqrt(n) < PLANAR_STD_M
        if planar:
            axes2 = _min_area_rectangle_axes(centered @ V[:, :2])
            if axes2 is not None:
                in_plane = V[:, :2] @ axes2
                R = np.column_stack([in_plane, np.cross(in_plane[:, 0], in_plane[:, 1])])
                candidates.append((_right_handed(R), "planar_hull"))
        elif method != "pca":
            ext_pts = _extreme_points(pts, max_hull_points)
            if method == "hull":
                R, name = _hull_flush_axes(ext_pts), "hull_flush"
            else:
                R, name = _open3d_axes(ext_pts), "open3d_minimal"
            if R is not None:
                candidates.append((_right_handed(R), name))
    best = None
    for R, method in candidates:
        center, R_s, ext, vol = _box_in_frame(pts, R, min_extent)
        if best is None or vol < best[3] * (1.0 - 1e-9):
            best = (center, R_s, ext, vol, method)
    center, R_s, ext, _, method = best
    return Box(center, R_s, ext, n, method)


@dataclass(frozen=True)
class SplitRule:
    """When a split of a box into two refitted halves is kept (see the module docstring).

    t: the paper's parameter (5e-5).  t_meaning:
      "min_child_volume_m3" (default): both halves' box volumes >= t m^3;
      "abs_gain_m3": parent volume minus the two halves' volumes >= t m^3;
      "rel_gain": Huebner's relative gain 1 - (V1 + V2) / V >= t.
    Always also required: relative gain >= min_rel_gain and each half holding >= min_points.
    """

    t: float = 5e-5
    t_meaning: Literal["min_child_volume_m3", "abs_gain_m3", "rel_gain"] = "min_child_volume_m3"
    min_rel_gain: float = 0.1
    min_points: int = 10

    def validate(self) -> None:
        if not (np.isfinite(self.t) and self.t >= 0):
            raise ValueError(f"SplitRule.t must be finite and >= 0, got {self.t!r}")
        if self.t_meaning not in ("min_child_volume_m3", "abs_gain_m3", "rel_gain"):
            raise ValueError(f"SplitRule.t_meaning unknown: {self.t_meaning!r}")
        if not (0.0 <= self.min_rel_gain < 1.0):
            raise ValueError(f"SplitRule.min_rel_gain must be in [0, 1), got {self.min_rel_gain}")
        if self.min_points < 1:
            raise ValueError(f"SplitRule.min_points must be >= 1, got {self.min_points}")

    def accepts(self, parent: Box, a: Box, b: Box) -> bool:
        v, v1, v2 = parent.volume, a.volume, b.volume
        rel_gain = 1.0 - (v1 + v2) / v
        if rel_gain < self.min_rel_gain or min(a.n_points, b.n_points) < self.min_points:
            return False
        if self.t_meaning == "min_child_volume_m3":
            return min(v1, v2) >= self.t
        if self.t_meaning == "abs_gain_m3":
            return v - v1 - v2 >= self.t
        return rel_gain >= self.t


@dataclass(frozen=True)
class Cut:
    """Best cut of a box: plane local[axis] = value; `ratio` = (A1 + A2) / A_face in its face."""

    axis: int
    value: float
    ratio: float
    face_normal: int
    n_left: int = 0


def best_cut(local: np.ndarray, min_points: int = 1) -> Cut | None:
    """Huebner's cut search on points in box coordinates (n, 3), O(n log n).

    For each cut axis k (sorted once) and each face plane containing k (the other in-plane axis
    m), prefix/suffix extents give both sub-rectangle areas for every cut between consecutive
    sorted points.  Cuts leaving fewer than `min_points` on a side, or between equal coordinates,
    are excluded.  Hand-written: no library does this sweep.
    """
    n = len(local)
    if n < 2 * min_points or n < 2:
        return None
    best: Cut | None = None
    for k in range(3):
        order = np.argsort(local[:, k], kind="stable")
        xs = local[order, k]
        i = np.arange(n - 1)
        valid = (i + 1 >= min_points) & (n - i - 1 >= min_points) & (xs[1:] > xs[:-1])
        if not valid.any():
            continue
        for m in range(3):
            if m == k:
                continue
            ys = local[order, m]
            face_area = (xs[-1] - xs[0]) * (ys.max() - ys.min())
            if face_area <= 0.0:
                continue
            pmin, pmax = np.minimum.accumulate(ys), np.maximum.accumulate(ys)
            smin = np.minimum.accumulate(ys[::-1])[::-1]
            smax = np.maximum.accumulate(ys[::-1])[::-1]
            area = (xs[:-1] - xs[0]) * (pmax[:-1] - pmin[:-1]) + (xs[-1] - xs[1:]) * (
                smax[1:] - smin[1:]
            )
            ratio = np.where(valid, area / face_area, np.inf)
            j = int(np.argmin(ratio))
            if np.isfinite(ratio[j]) and (best is None or ratio[j] < best.ratio):
                normal = 3 - k - m
                best = Cut(k, float(0.5 * (xs[j] + xs[j + 1])), float(ratio[j]), normal, j + 1)
    return best


def decompose(
    points: np.ndarray,
    *,
    rule: SplitRule | None = None,
    max_boxes: int = 32,
    max_depth: int = 10,
    fit: Callable[[np.ndarray], Box] = fit_box,
    cut_search: Callable[..., Cut | None] | None = None,
) -> list[Box]:
    """MVBB decomposition of an (n, 3) cloud into boxes (leaves of the split tree, depth-first).

    `fit` and `cut_search` default to `fit_box` and `best_cut`; the benchmark passes naive ones
    (Open3D on raw points, brute-force cut search) as the anchor.
    """
    return [box for box, _ in decompose_leaves(points, rule=rule, max_boxes=max_boxes,
                                               max_depth=max_depth, fit=fit,
                                               cut_search=cut_search)]


def decompose_leaves(
    points: np.ndarray,
    *,
    rule: SplitRule | None = None,
    max_boxes: int = 32,
    max_depth: int = 10,
    fit: Callable[[np.ndarray], Box] = fit_box,
    cut_search: Callable[..., Cut | None] | None = None,
) -> list[tuple[Box, np.ndarray]]:
    """`decompose` with each leaf box's own points (the subset it was fitted to): the leaves
    partition the cloud, which the automatic choice of t (planner) scores box by box."""
    cut_search = cut_search or best_cut
    rule = rule or SplitRule()
    rule.validate()
    pts = as_cloud(points)
    if len(pts) == 0:
        raise CloudError("points is empty: nothing to decompose")
    root = fit(pts)
    leaves: list[tuple[Box, np.ndarray]] = []
    stack: list[tuple[Box, np.ndarray, int]] = [(root, pts, 0)]
    while stack:
        box, sub, depth = stack.pop()
        if depth >= max_depth or len(leaves) + len(stack) + 2 > max_boxes:
            leaves.append((box, sub))
            continue
        local = box.to_local(sub)
        cut = cut_search(local, min_points=rule.min_points)
        if cut is None:
            leaves.append((box, sub))
            continue
        left = local[:, cut.axis] <= cut.value
        a, b = fit(sub[left]), fit(sub[~left])
        if rule.accepts(box, a, b):
            stack.append((b, sub[~left], depth + 1))
            stack.append((a, sub[left], depth + 1))
        else:
            leaves.append((box, sub))
    return leaves
