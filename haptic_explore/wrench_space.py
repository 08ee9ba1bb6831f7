"""Grasp metrics (paper 003, section 3.2): force wrench space volume Q_v (eq. 2) and the 6-D
Miller-Allen grasp wrench space (epsilon, volume, force closure).

Q_v is the volume of the convex hull of the fingertip 3-D force vectors together with the
origin (Miller and Allen 1999 as used by paper 003); it is 0 with fewer than 3 active contacts or
when the hull is degenerate (all forces and the origin in one plane).

The grasp wrench space (GWS) follows Miller and Allen 1999 / GraspIt!: each contact's Coulomb
friction cone is approximated by ``n_edges`` unit-normal-force edges f_j = n + mu t_j, every edge
gives the wrench [f; (p - c) x f / r] with c the torque origin and r the torque scale (default
the largest contact distance from c), and the GWS is the convex hull of all edge wrenches (the
L1 wrench space). epsilon is the distance from the origin to the nearest hull facet, positive
only when the origin is strictly inside (force closure); the volume is the 6-D hull volume.
Both hulls come from scipy.spatial.ConvexHull (Qhull).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError


def _as_points(a: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim == 1 and a.size == 3:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be an (n, 3) array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (got NaN or inf)")
    return a


def active_contacts(forces: np.ndarray, *, min_force_n: float = 1e-6) -> np.ndarray:
    """Boolean mask of contacts whose force magnitude exceeds ``min_force_n`` (N)."""
    f = _as_points(forces, "forces")
    return np.linalg.norm(f, axis=1) > min_force_n


def force_wrench_space_volume(forces: np.ndarray, *, min_force_n: float = 1e-6) -> float:
    """Q_v (eq. 2): volume (N^3) of the convex hull of the active fingertip force vectors
    (n, 3) together with the origin; 0.0 with fewer than 3 active contacts or a flat hull."""
    f = _as_points(forces, "forces")
    if min_force_n < 0:
        raise ValueError(f"min_force_n must be >= 0, got {min_force_n}")
    f = f[np.linalg.norm(f, axis=1) > min_force_n]
    if f.shape[0] < 3:
        return 0.0
    pts = np.vstack([f, np.zeros((1, 3))])
    try:
        return float(ConvexHull(pts).volume)
    except QhullError:
        return 0.0


@dataclass(frozen=True)
class GraspWrenchSpace:
    """Miller-Allen quality of a grasp: ``epsilon`` (distance from the origin to the nearest GWS
    facet, 0 unless force closure), ``volume`` (6-D hull volume), ``force_closure`` flag, and
    the ``torque_scale`` r used."""

    epsilon: float
    volume: float
    force_closure: bool
    torque_scale: float


def friction_cone_edges(normal: np.ndarray, mu: float, n_edges: int = 8) -> np.ndarray:
    """Edges (n_edges, 3) of the linearized friction cone around the unit contact ``normal``
    (pointing into the object): n + mu (cos a t1 + sin a t2), unit normal component."""
    n = np.asarray(normal, dtype=float).reshape(3)
    norm = np.linalg.norm(n)
    if not np.isfinite(norm) or norm == 0:
        raise ValueError(f"normal must be a finite non-zero 3-vector, got {n.tolist()}")
    n = n / norm
    if mu < 0 or not np.isfinite(mu):
        raise ValueError(f"mu must be finite and >= 0, got {mu}")
    if n_edges < 3:
        raise ValueError(f"n_edges must be >= 3, got {n_edges}")
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    a = 2.0 * np.pi * np.arange(n_edges) / n_edges
    return n[None, :] + mu * (np.cos(a)[:, None] * t1 + np.sin(a)[:, None] * t2)


def contact_wrenches(points: np.ndarray, normals: np.ndarray, *, mu: float = 0.5,
                     n_edges: int = 8, center: np.ndarray | None = None,
                     torque_scale: float | None = None) -> tuple[np.ndarray, float]:
    """Edge wrenches (n * n_edges, 6) [f; (p - c) x f / r] of point contacts with friction, and
    the torque scale r used (default: the largest |p - c|; c defaults to the contacts' mean)."""
    p = _as_points(points, "points")
    nrm = _as_points(normals, "normals")
    if nrm.shape != p.shape:
        raise ValueError(f"normals must match points' shape {p.shape}, got {nrm.shape}")
    c = p.mean(axis=0) if center is None else np.asarray(center, dtype=float).reshape(3)
    rel = p - c
    if torque_scale is None:
        r = float(np.linalg.norm(rel, axis=1).max())
        r = r if r > 0 else 1.0
    else:
        r = float(torque_scale)
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"torque_scale must be finite and > 0, got {torque_scale}")
    out = []
    for pi, ni in zip(rel, nrm, strict=True):
        f = friction_cone_edges(ni, mu, n_edges)
        out.append(np.hstack([f, np.cross(pi[None, :], f) / r]))
    return np.vstack(out), r


def grasp_wrench_space(points: np.ndarray, normals: np.ndarray, *, mu: float = 0.5,
                       n_edges: int = 8, center: np.ndarray | None = None,
                       torque_scale: float | None = None, tol: float = 1e-9
                       ) -> GraspWrenchSpace:
    """Miller-Allen epsilon and volume of the 6-D GWS of contacts at ``points`` (n, 3) (m) with
    inward unit ``normals`` (n, 3), friction coefficient ``mu`` and ``n_edges`` cone edges.
    Degenerate wrench sets (too few contacts, flat hull) give zeros and no force closure."""
    W, r = contact_wrenches(points, normals, mu=mu, n_edges=n_edges, center=center,
                            torque_scale=torque_scale)
    if W.shape[0] < 7 or np.linalg.matrix_rank(W, tol=1e-10) < 6:
        return GraspWrenchSpace(0.0, 0.0, False, r)
    try:
        hull = ConvexHull(W)
    except QhullError:
        return GraspWrenchSpace(0.0, 0.0, False, r)
    # facet equations: unit normal a, offset b, inside a.x + b <= 0; distance of 0 is -b
    dist = -hull.equations[:, -1]
    eps = float(dist.min())
    closure = eps > tol
    return GraspWrenchSpace(eps if closure else 0.0, float(hull.volume), bool(closure), r)
