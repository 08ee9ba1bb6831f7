"""Candidate box selection: Algorithm 2 "Box Sorting" of paper 002 (Sec. II-A).

Density[i] = points of PointCloud inside Boxes[i] / Volume[i]; Distance[i] = distance of the box
centre from the cloud centroid (arithmetic mean of all points); both normalised by their maxima;
P[i] = (NormDens[i]^2 + NormDist[i]^2) / 2; boxes ranked by decreasing P ("favours the outermost
box" and boxes with more points per volume).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from box_grasping.mvbb import Box, as_cloud

__all__ = ["BoxRanking", "sort_boxes"]


@dataclass(frozen=True)
class BoxRanking:
    """Result of Algorithm 2; `order[0]` indexes the candidate box in the input list."""

    order: np.ndarray
    P: np.ndarray
    density: np.ndarray
    distance: np.ndarray
    points_inside: np.ndarray

    def sorted(self, boxes: list[Box]) -> list[Box]:
        return [boxes[i] for i in self.order]


def sort_boxes(point_cloud: np.ndarray, boxes: list[Box]) -> BoxRanking:
    """Algorithm 2 on `point_cloud` (n, 3) and `boxes`; ties keep the input order.

    A normaliser of 0 (all distances 0, e.g. a single box centred on the centroid) gives
    normalised values of 0 instead of 0/0.
    """
    pts = as_cloud(point_cloud, "point_cloud")
    if len(pts) == 0:
        raise ValueError("point_cloud is empty: Algorithm 2 needs its centroid")
    if len(boxes) == 0:
        raise ValueError("boxes is empty: nothing to sort")
    centroid = pts.mean(axis=0)
    volume = np.array([b.volume for b in boxes])
    inside = np.array([int(b.contains(pts).sum()) for b in boxes])
    density = inside / volume
    distance = np.array([float(np.linalg.norm(b.center - centroid)) for b in boxes])
    norm_dens = density / density.max() if density.max() > 0 else np.zeros_like(density)
    norm_dist = distance / distance.max() if distance.max() > 0 else np.zeros_like(distance)
    P = 0.5 * (norm_dens**2 + norm_dist**2)
    order = np.argsort(-P, kind="stable")
    return BoxRanking(order, P, density, distance, inside)
