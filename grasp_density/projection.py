"""Projections of SE(3) grasp densities for figures (paper 001, Figs. 3, 4, 12-14).

- ``position_marginal``: d_lambda(x, y, z) = integral of d over orientations (Fig. 3b). The
  orientation kernel integrates to 1 over S^3, so it is the Gaussian mixture of the positions.
- ``orientation_slice``: d([lambda, theta_1]) at a fixed gripper orientation (Figs. 3c-h).
- ``integrated_along_axis``: m(i, j) = integral of d([i, j, z], theta) dz at a fixed orientation
  (Figs. 4, 13, 14). Integrating an isotropic Gaussian along an axis leaves the 2-D Gaussian of
  the other two coordinates, so this is closed form, not a numerical sum.
- ``plane_points``: grid points on a plane (origin + i u + j v) for slices along any plane.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from grasp_density import quaternion as quat
from grasp_density.errors import bad_field
from grasp_density.se3_density import SE3Density, antipodal_vmf_pdf

_BLOCK = 1 << 19


def plane_points(
    origin: ArrayLike, u: ArrayLike, v: ArrayLike, iu: ArrayLike, jv: ArrayLike
) -> NDArray[np.float64]:
    """Points origin + i u + j v (mm) for i in iu, j in jv; shape (len(iu), len(jv), 3)."""
    o = quat.as_positions(origin, "origin")[0]
    uu = quat.as_positions(u, "u")[0]
    vv = quat.as_positions(v, "v")[0]
    a = np.asarray(iu, dtype=np.float64).reshape(-1, 1, 1)
    b = np.asarray(jv, dtype=np.float64).reshape(1, -1, 1)
    return o + a * uu + b * vv


def _gaussian_mixture(
    centres: NDArray, weights: NDArray, sigma: float, points: NDArray
) -> NDArray[np.float64]:
    """sum_i w_i N_k(points; centres_i, sigma^2 I) for k = centres.shape[1], blockwise."""
    k = centres.shape[1]
    norm = (2.0 * math.pi * sigma**2) ** (-k / 2.0)
    inv = 0.5 / sigma**2
    out = np.empty(points.shape[0])
    rows = max(1, _BLOCK // centres.shape[0])
    cc = np.einsum("ij,ij->i", centres, centres)
    for a in range(0, points.shape[0], rows):
        x = points[a : a + rows]
        d2 = np.einsum("ij,ij->i", x, x)[:, None] + cc[None, :] - 2.0 * x @ centres.T
        np.maximum(d2, 0.0, out=d2)
        out[a : a + rows] = np.exp(-inv * d2) @ weights
    return out * norm


def position_marginal(density: SE3Density, positions: ArrayLike) -> NDArray[np.float64]:
    """Orientation-marginal density d_lambda at positions (..., 3) in mm; shape (...)."""
    density._check_fitted()
    p = np.asarray(positions, dtype=np.float64)
    flat = quat.as_positions(p.reshape(-1, 3) if p.size else np.zeros((0, 3)), "positions")
    centre = density.positions_.mean(axis=0)
    vals = _gaussian_mixture(
        density.positions_ - centre, density.weights_, density.sigma_t_mm, flat - centre
    )
    return vals.reshape(p.shape[:-1])


def orientation_slice(
    density: SE3Density, positions: ArrayLike, quaternion: ArrayLike
) -> NDArray[np.float64]:
    """d([lambda, theta]) at positions (..., 3) for one fixed orientation theta (x, y, z, w)."""
    density._check_fitted()
    p = np.asarray(positions, dtype=np.float64)
    q = quat.as_quaternions(quaternion, "quaternion")
    if q.shape[0] != 1:
        raise bad_field("quaternion", "must be one orientation", q)
    flat = quat.as_positions(p.reshape(-1, 3), "positions")
    vals = density.evaluate(flat, np.repeat(q, flat.shape[0], axis=0))
    return vals.reshape(p.shape[:-1])


def integrated_along_axis(
    density: SE3Density,
    a_values: ArrayLike,
    b_values: ArrayLike,
    quaternion: ArrayLike,
    axis: int = 2,
) -> NDArray[np.float64]:
    """m(i, j) = integral over coordinate ``axis`` of d([.., theta]) at fixed orientation.

    a_values, b_values are the grid of the two remaining coordinates, in increasing axis order
    (for axis=2: x then y). Returns shape (len(a_values), len(b_values)), units 1/mm^2 per unit
    S^3 measure.
    """
    density._check_fitted()
    if axis not in (0, 1, 2):
        raise bad_field("axis", "must be 0, 1 or 2", axis)
    q = quat.as_quaternions(quaternion, "quaternion")
    if q.shape[0] != 1:
        raise bad_field("quaternion", "must be one orientation", q)
    a = np.asarray(a_values, dtype=np.float64).reshape(-1)
    b = np.asarray(b_values, dtype=np.float64).reshape(-1)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise bad_field("a_values", "grid values must be finite", a)
    keep = [k for k in range(3) if k != axis]
    rot = antipodal_vmf_pdf(density.quaternions_, q[0], density.kappa_)
    centres = density.positions_[:, keep]
    centre = centres.mean(axis=0)
    grid = np.stack(np.meshgrid(a, b, indexing="ij"), axis=-1).reshape(-1, 2)
    vals = _gaussian_mixture(centres - centre, density.weights_ * rot, density.sigma_t_mm,
                             grid - centre)
    return vals.reshape(a.size, b.size)
