"""Visibility-aware refinement: ICP that also asks the model's visible surface to be observed.

Scene-to-model ICP cannot see a model sliding along directions where the scene gives no
constraint (a held cube whose finger-side faces are hidden and whose top is shadowed by the
palm). The cameras do constrain it: model surface that faces a camera, and is not hidden behind
the gripper boxes, must have scene points on it. This stage minimizes both terms jointly,
    sum_i w_i (n_j . (R m_j + t - s_i))^2         scene point s_i -> nearest model point m_j
  + lam sum_k v_k |R m_k + t - s_l|^2             visible model point m_k -> nearest scene point
with Gauss-Newton steps on a small rotation about the object centre. Hand-written: Open3D's
ICP has no two-sided (scene and visible-model) objective; scipy's cKDTree does the look-ups.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .cloud import Box
from .segmentation import Plane


def segment_hits_box(origins: np.ndarray, ends: np.ndarray, box: Box) -> np.ndarray:
    """Whether each segment origin->end passes through the box (slab test)."""
    o = (origins - box.center) @ box.rotation
    e = (ends - box.center) @ box.rotation
    d = e - o
    half = box.extent / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / d
        t2 = (half - o) / d
    lo = np.where(np.abs(d) < 1e-12, np.where(np.abs(o) <= half, -np.inf, np.inf),
                  np.minimum(t1, t2))
    hi = np.where(np.abs(d) < 1e-12, np.where(np.abs(o) <= half, np.inf, -np.inf),
                  np.maximum(t1, t2))
    t_in = np.max(lo, axis=1)
    t_out = np.min(hi, axis=1)
    return (t_in <= t_out) & (t_out >= 0.0) & (t_in <= 1.0)


def visible_model_mask(m_w: np.ndarray, n_w: np.ndarray, viewpoints: np.ndarray,
                       occluders: Sequence[Box], planes: Sequence[Plane], *,
                       max_incidence_deg: float = 70.0, plane_band_m: float = 0.008) -> np.ndarray:
    """Model points (world frame) that some camera should see.

    A point counts when it faces a camera within max_incidence_deg, the line of sight misses
    every occluder box, and it is not within plane_band_m of a removed support plane (those
    scene points were cut away with the plane). Self-occlusion is judged by facing only,
    exact for convex models.
    """
    cos_max = np.cos(np.deg2rad(max_incidence_deg))
    vis = np.zeros(len(m_w), dtype=bool)
    for c in viewpoints:
        ray = c - m_w
        dist = np.linalg.norm(ray, axis=1)
        ok = np.sum(n_w * ray, axis=1) > cos_max * dist
        for b in occluders:
            idx = np.flatnonzero(ok)
            if len(idx):
                ok[idx[segment_hits_box(m_w[idx], np.broadcast_to(c, (len(idx), 3)), b)]] = False
        vis |= ok
    for p in planes:
        vis &= np.abs(p.distance(m_w)) > plane_band_m
    return vis


def refine_with_visibility(T_world_object: np.ndarray, scene: np.ndarray,
                           model_points: np.ndarray, model_normals: np.ndarray,
                           model_tree: cKDTree, visible_points: np.ndarray,
                           visible_normals: np.ndarray, viewpoints: np.ndarray,
                           occluders: Sequence[Box] = (), planes: Sequence[Plane] = (), *,
                           max_distance_m: float = 0.01, visible_distance_m: float = 0.03,
                           robust_k_m: float = 0.004, weight: float = 1.0,
                           iterations: int = 20) -> np.ndarray:
    """Joint scene-to-model point-to-plane and visible-model-to-scene point-to-point ICP.

    model_points/normals (with model_tree, a cKDTree of model_points) serve the scene-to-model
    term; the sparser visible_points/normals the visibility term, which is the costly one.
    """
    T = T_world_object.copy()
    scene_tree = cKDTree(scene)
    for _ in range(iterations):
        R, t = T[:3, :3], T[:3, 3]
        # scene -> model (point-to-plane with the model's normals, Tukey weights)
        d_s, j = model_tree.query((scene - t) @ R, distance_upper_bound=max_distance_m)
        ok = np.isfinite(d_s)
        m1 = model_points[j[ok]] @ R.T + t
        n1 = model_normals[j[ok]] @ R.T
        s1 = scene[ok]
        r1 = np.sum(n1 * (m1 - s1), axis=1)
        w1 = np.where(np.abs(r1) < robust_k_m, (1 - (r1 / robust_k_m) ** 2) ** 2, 0.0)
        J1 = np.hstack([np.cross(m1 - t, n1), n1])
        # visible model -> scene (point-to-point, Cauchy weights)
        m_w = visible_points @ R.T + t
        n_w = visible_normals @ R.T
        vis = visible_model_mask(m_w, n_w, viewpoints, occluders, planes)
        d_v, k = scene_tree.query(m_w[vis], distance_upper_bound=visible_distance_m)
        okv = np.isfinite(d_v)
        m2 = m_w[vis][okv]
        r2 = m2 - scene[k[okv]]
        w2 = 1.0 / (1.0 + (np.linalg.norm(r2, axis=1) / robust_k_m) ** 2)
        if len(w1) + len(w2) < 6:
            break
        # normalize the two terms so `weight` is their ratio whatever the point counts
        w1 = w1 / max(w1.sum(), 1e-12)
        w2 = weight * w2 / max(w2.sum(), 1e-12)
        a = m2 - t
        H = (J1.T * w1) @ J1
        g = (J1.T * w1) @ r1
        # point-to-point Jacobian rows: d/dx (a + w x a + tau) = [-skew(a), I] per axis
        skew = np.zeros((len(a), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2] = -a[:, 2], a[:, 1]
        skew[:, 1, 0], skew[:, 1, 2] = a[:, 2], -a[:, 0]
        skew[:, 2, 0], skew[:, 2, 1] = -a[:, 1], a[:, 0]
        J2 = np.concatenate([-skew, np.broadcast_to(np.eye(3), skew.shape)], axis=2)
        H += np.einsum("k,kai,kaj->ij", w2, J2, J2)
        g += np.einsum("k,kai,ka->i", w2, J2, r2)
        x = -np.linalg.solve(H + 1e-12 * np.eye(6), g)
        dR = Rotation.from_rotvec(x[:3]).as_matrix()
        T[:3, :3] = dR @ R
        T[:3, 3] = t + x[3:]
        if np.linalg.norm(x[:3]) < 1e-6 and np.linalg.norm(x[3:]) < 1e-6:
            break
    return T
