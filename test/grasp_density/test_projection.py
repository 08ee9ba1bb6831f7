"""Projections for figures: closed forms vs numerical integration of evaluate()."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from grasp_density import projection
from grasp_density import quaternion as quat
from grasp_density.se3_density import SE3Density


def _density(rng: np.random.Generator, sigma_r: float) -> SE3Density:
    n = 30
    p = rng.normal(scale=25.0, size=(n, 3))
    q = quat.uniform(n, rng)
    q[:10] = q[0] + 0.05 * rng.normal(size=(10, 4))
    return SE3Density(sigma_r_rad=sigma_r, method="dense").fit(p, q, rng.uniform(0.2, 1.0, n))


@pytest.mark.parametrize("axis", [0, 2])
def test_integrated_along_axis_matches_numerical_integral(axis: int) -> None:
    rng = np.random.default_rng(30)
    d = _density(rng, math.radians(15.0))
    theta = d.quaternions_[3]
    a = np.linspace(-60, 60, 7)
    b = np.linspace(-50, 70, 6)
    got = projection.integrated_along_axis(d, a, b, theta, axis=axis)
    z = np.linspace(-150, 150, 1201)
    keep = [k for k in range(3) if k != axis]
    A, B, Z = np.meshgrid(a, b, z, indexing="ij")
    pts = np.empty((*A.shape, 3))
    pts[..., keep[0]] = A
    pts[..., keep[1]] = B
    pts[..., axis] = Z
    vals = projection.orientation_slice(d, pts, theta)
    want = integrate.simpson(vals, x=z, axis=-1)
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-14 * want.max())
    assert want.max() > 0


def test_position_marginal_matches_monte_carlo_over_orientations() -> None:
    rng = np.random.default_rng(31)
    d = _density(rng, 1.5)  # broad rotation kernel: uniform-quaternion Monte Carlo is efficient
    pts = d.positions_[:5] + rng.normal(scale=5.0, size=(5, 3))
    k = 40_000
    q = quat.uniform(k, rng)
    vals = d.evaluate(np.repeat(pts, k, axis=0), np.tile(q, (5, 1))).reshape(5, k)
    mc = vals.mean(axis=1) * 2 * math.pi**2
    se = vals.std(axis=1, ddof=1) / math.sqrt(k) * 2 * math.pi**2
    got = projection.position_marginal(d, pts)
    assert np.all(np.abs(got - mc) < 4 * se)
    assert np.all(se < 0.05 * got)


def test_slice_on_plane_equals_evaluate() -> None:
    rng = np.random.default_rng(32)
    d = _density(rng, math.radians(5.0))
    pts = projection.plane_points([0, 0, 5.0], [1.0, 0, 0], [0, 0.6, 0.8], np.arange(-3, 4) * 10,
                                  np.arange(-2, 3) * 10)
    assert pts.shape == (7, 5, 3)
    np.testing.assert_allclose(pts[6, 4], [30.0, 12.0, 21.0])
    theta = d.quaternions_[0]
    got = projection.orientation_slice(d, pts, theta)
    want = d.evaluate(pts.reshape(-1, 3), np.tile(theta, (35, 1))).reshape(7, 5)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_projection_bad_inputs() -> None:
    rng = np.random.default_rng(33)
    d = _density(rng, 0.2)
    with pytest.raises(ValueError, match="axis"):
        projection.integrated_along_axis(d, [0.0], [0.0], [0, 0, 0, 1.0], axis=3)
    with pytest.raises(ValueError, match="quaternion"):
        projection.integrated_along_axis(d, [0.0], [0.0], [0, 0, 0, 0.0])
    with pytest.raises(ValueError, match="positions"):
        projection.position_marginal(d, [[np.nan, 0, 0]])
