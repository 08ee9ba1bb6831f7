"""Section IV of paper 002 as core functions: placements, perception split, baseline grasps.

- `placements`: 21 objects x 5 seeded random placements (position on the table and yaw), the
  same list for every method; `trial_schedule` interleaves the methods so that both see each
  placement one after the other (a campaign cut short still compares them on equal ground).
- `split_object_environment`: the two depth cameras' fused cloud -> the object cloud (inside
  the workspace, above the table plane, largest cluster) and the environment cloud (the table
  plane's inliers), with RANSAC plane removal (regrasp_cell.perception.segmentation).
- `baseline_grasps`: the geometric baseline in the spirit of the paper's [20] on the top-ranked
  box of the decomposition (box_planner.baseline_center_grasps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from box_grasping.mvbb import Box
from box_grasping.planner import baseline_center_grasps
from regrasp_cell.perception.segmentation import dbscan_clusters, remove_planes
from regrasp_cell.sim.objects import object_mesh

__all__ = [
    "Placement",
    "SplitConfig",
    "baseline_grasps",
    "placements",
    "spawn_height_m",
    "split_object_environment",
    "trial_schedule",
]


@dataclass(frozen=True)
class Placement:
    """Where the operator puts object `name` for its `index`-th trial (m, rad, world frame)."""

    name: str
    index: int
    x_m: float
    y_m: float
    yaw_rad: float
    seed: int


def placements(
    names: list[str], per_object: int, seed: int, x_range_m: tuple[float, float],
    y_range_m: tuple[float, float],
) -> list[Placement]:
    """Uniform positions in the ranges and uniform yaw, one generator per (object, index)."""
    if per_object < 1 or not names:
        raise ValueError(f"need names and per_object >= 1, got {len(names)}, {per_object}")
    for label, (lo, hi) in (("x_range_m", x_range_m), ("y_range_m", y_range_m)):
        if not lo <= hi:
            raise ValueError(f"{label} must be (low, high) with low <= high, got {(lo, hi)}")
    out = []
    for k, name in enumerate(names):
        for j in range(per_object):
            s = seed * 1_000_003 + k * 1009 + j
            rng = np.random.default_rng(s)
            out.append(Placement(name, j, float(rng.uniform(*x_range_m)),
                                 float(rng.uniform(*y_range_m)),
                                 float(rng.uniform(-np.pi, np.pi)), s))
    return out


def trial_schedule(trial_id: int, n_placements: int, methods: list[str]) -> tuple[int, str]:
    """(placement index, method) of a trial: placement-major, methods alternating."""
    if trial_id < 0 or trial_id >= n_placements * len(methods):
        raise ValueError(f"trial_id must be in [0, {n_placements * len(methods)}), got {trial_id}")
    return trial_id // len(methods), methods[trial_id % len(methods)]


def spawn_height_m(name: str, scale: float = 1.0, clearance_m: float = 0.002) -> float:
    """Height of the object frame above the table when it rests upright (operator's placing)."""
    vertices, _ = object_mesh(name, scale)
    return float(-np.min(vertices[:, 2]) + clearance_m)


@dataclass(frozen=True)
class SplitConfig:
    """Perception parameters: workspace box, RANSAC plane and clustering (m)."""

    roi_min_m: tuple[float, float, float] = (0.15, -0.45, -0.02)
    roi_max_m: tuple[float, float, float] = (0.85, 0.45, 0.45)
    plane_distance_m: float = 0.004
    plane_min_points: int = 500
    plane_min_extent_m: float = 0.2
    above_plane_m: float = 0.006
    cluster_eps_m: float = 0.012
    cluster_min_points: int = 10
    touch_m: float = 0.02
    seed: int = 0


def split_object_environment(
    points: np.ndarray, cfg: SplitConfig
) -> tuple[np.ndarray, np.ndarray, str]:
    """(object cloud, environment cloud, note) from a fused cloud in the world frame (m).

    The table is the largest plane RANSAC finds in the workspace; its inliers are the
    environment cloud (kept for the hand's collision check).  Points more than `above_plane_m`
    above it form the object candidates; the object is the largest DBSCAN cluster that stands
    on the table (its lowest point within `touch_m` of the plane), so the arm's links seen by a
    camera are never taken for it.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = np.asarray(cfg.roi_min_m), np.asarray(cfg.roi_max_m)
    pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    if len(pts) < cfg.plane_min_points:
        return np.zeros((0, 3)), np.zeros((0, 3)), f"only {len(pts)} points in the workspace"
    _, planes = remove_planes(pts, distance_m=cfg.plane_distance_m,
                              min_points=cfg.plane_min_points,
                              min_extent_m=cfg.plane_min_extent_m, max_planes=1, seed=cfg.seed)
    if not planes:
        return np.zeros((0, 3)), np.zeros((0, 3)), "no table plane found"
    plane = planes[0]
    sign = 1.0 if np.median(plane.distance(pts)) >= 0 else -1.0  # objects are above the table

    def height(x: np.ndarray) -> np.ndarray:
        return sign * plane.distance(x)

    h = height(pts)
    env = pts[np.abs(h) <= cfg.plane_distance_m]
    above = pts[h > cfg.above_plane_m]
    if len(above) < cfg.cluster_min_points:
        return np.zeros((0, 3)), env, f"{len(above)} points above the table"
    clusters = dbscan_clusters(above, eps_m=cfg.cluster_eps_m, min_points=cfg.cluster_min_points)
    standing = [c for c in clusters if height(c.points).min() <= cfg.touch_m]
    if not standing:
        return np.zeros((0, 3)), env, f"no cluster stands on the table ({len(clusters)} above it)"
    best = max(standing, key=lambda c: c.n_points)
    return best.points, env, (f"{len(clusters)} clusters, {len(standing)} on the table, kept "
                              f"{best.n_points} points")


def baseline_grasps(center: np.ndarray, R: np.ndarray, extent: np.ndarray,
                    up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """(8, 4, 4) baseline TCP poses on one box (axes in R's columns, x longest)."""
    box = Box(np.asarray(center, float), np.asarray(R, float), np.asarray(extent, float))
    return baseline_center_grasps(box, up)
