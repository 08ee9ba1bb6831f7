"""Importance weights 1/(h(x)+C) (eq. 14-15) on cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from grasp_density import importance as imp
from grasp_density import projection
from grasp_density import quaternion as quat
from grasp_density.se3_density import SE3Density


def test_paper_constant_is_single_kernel_peak_over_count() -> None:
    rng = np.random.default_rng(20)
    n = 37
    h = SE3Density().fit(rng.normal(scale=50, size=(n, 3)), quat.uniform(n, rng))
    # independent peak: one kernel evaluated at its own mean, by scipy densities
    mu_q = h.quaternions_[0]
    vmf = stats.vonmises_fisher(mu_q, h.kappa_)
    peak = stats.multivariate_normal(np.zeros(3), 100.0 * np.eye(3)).pdf(np.zeros(3)) * 0.5 * (
        vmf.pdf(mu_q) + vmf.pdf(-mu_q)
    )
    assert imp.paper_constant(h) == pytest.approx(peak / n, rel=1e-10)
    assert imp.resolve_constant(h, 0) == 0.0
    assert imp.resolve_constant(h, 2.5) == 2.5


def test_weights_on_well_separated_particles() -> None:
    """Grasps at the particles of a sparse h: h(x_i) = K_peak / n = C, so w_i = 1 / (2 C)."""
    rng = np.random.default_rng(21)
    n = 10
    p = np.arange(n)[:, None] * np.array([[500.0, 0.0, 0.0]])
    q = quat.uniform(n, rng)
    h = SE3Density().fit(p, q)
    c = imp.paper_constant(h)
    np.testing.assert_allclose(imp.importance_weights(h, p, q), 1.0 / (2.0 * c), rtol=1e-9)
    np.testing.assert_allclose(imp.importance_weights(h, p, q, C=0), 1.0 / c, rtol=1e-9)


def test_weights_match_brute_force_formula() -> None:
    rng = np.random.default_rng(22)
    n = 25
    h = SE3Density(sigma_r_rad=0.3).fit(
        rng.normal(scale=20, size=(n, 3)), quat.uniform(n, rng), rng.uniform(0.2, 1, n)
    )
    x, q = h.sample(200, rng=rng)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ref_h = np.zeros(x.shape[0])
    for mu_t, mu_q, w in zip(h.positions_, h.quaternions_, h.weights_, strict=True):
        vmf = stats.vonmises_fisher(mu_q, h.kappa_)
        ref_h += w * stats.multivariate_normal(mu_t, 100.0 * np.eye(3)).pdf(x) * 0.5 * (
            vmf.pdf(q) + vmf.pdf(-q)
        )
    c = h.peak_kernel_value_ / n
    np.testing.assert_allclose(imp.importance_weights(h, x, q), 1 / (ref_h + c), rtol=1e-9)
    big = imp.importance_weights(h, x, q, C=1e6 * c)
    assert big.max() / big.min() < 1.0 + 1e-5  # large C: p_X ~ h, uniform weights


def _grasp_trials(rng: np.random.Generator, n_trials: int):
    """Proposal h broad around the origin; p(s | x) = exp(-|l - c|^2 / (2 s^2)) (q.e)^2.

    Under a uniform pose prior the success-conditional density is known: positions
    N(c, s^2 I) and an orientation density proportional to (q.e)^2, for which
    E[(q.e)^2] = E_u[t^4] / E_u[t^2] = (1/8) / (1/4) = 1/2 (t a coordinate of uniform S^3).
    """
    g = np.arange(-1, 2) * 30.0
    centres = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    h = SE3Density(sigma_t_mm=30.0, sigma_r_rad=1.6).fit(centres, quat.uniform(27, rng))
    x, q = h.sample(n_trials, rng=rng)
    c_true = np.array([35.0, -30.0, 25.0])
    s = 15.0
    e = np.array([0.0, 0.0, 0.0, 1.0])
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    p_success = np.exp(-np.sum((x - c_true) ** 2, 1) / (2 * s**2)) * (q @ e) ** 2
    ok = rng.random(n_trials) < p_success
    return h, x[ok], q[ok], c_true, s, e


def test_uniform_prior_weights_recover_known_target() -> None:
    rng = np.random.default_rng(23)
    h, x, q, c_true, s, e = _grasp_trials(rng, 150_000)
    w = imp.importance_weights(h, x, q, C=0)
    ess = imp.effective_sample_size(w)
    assert ess > 500
    wn = w / w.sum()
    mean = wn @ x
    se = s / math.sqrt(ess)
    assert np.all(np.abs(mean - c_true) < 5 * se)
    var = wn @ (x - mean) ** 2
    np.testing.assert_allclose(var, s**2, rtol=0.12)
    assert wn @ (q @ e) ** 2 == pytest.approx(0.5, abs=0.03)
    # power: without the weights (T' instead of T'') the proposal biases the estimate
    assert np.max(np.abs(x.mean(axis=0) - c_true)) > 5 * s / math.sqrt(x.shape[0])


def test_empirical_density_recovers_target_density() -> None:
    """Position marginal of the weighted KDE vs the target convolved with the kernel."""
    rng = np.random.default_rng(24)
    h, x, q, c_true, s, _ = _grasp_trials(rng, 150_000)
    sigma = 10.0
    d = imp.empirical_density(h, x, q, C=0, sigma_t_mm=sigma)
    pts = c_true + rng.normal(scale=0.6 * s, size=(30, 3))
    got = projection.position_marginal(d, pts)
    want = stats.multivariate_normal(c_true, (s**2 + sigma**2) * np.eye(3)).pdf(pts)
    np.testing.assert_allclose(got, want, rtol=0.3)
    assert np.median(np.abs(got / want - 1)) < 0.08
    # h itself is a much worse model of the target at those points
    assert np.median(np.abs(projection.position_marginal(h, pts) / want - 1)) > 0.3


def test_paper_constant_moves_weights_towards_uniform() -> None:
    rng = np.random.default_rng(25)
    h, x, q, *_ = _grasp_trials(rng, 20_000)
    w0 = imp.importance_weights(h, x, q, C=0)
    wc = imp.importance_weights(h, x, q, C="paper")
    assert imp.effective_sample_size(wc) > imp.effective_sample_size(w0)
    # the ordering by 1/h is kept
    assert stats.spearmanr(w0, wc).statistic > 0.999


def test_bad_inputs() -> None:
    rng = np.random.default_rng(26)
    h = SE3Density().fit(rng.normal(size=(4, 3)), quat.uniform(4, rng))
    x, q = h.sample(3, rng=rng)
    with pytest.raises(ValueError, match="C:"):
        imp.importance_weights(h, x, q, C=-1.0)
    with pytest.raises(ValueError, match="C:"):
        imp.importance_weights(h, x, q, C=float("nan"))
    with pytest.raises(ValueError, match="C:"):
        imp.importance_weights(h, x, q, C="large")
    with pytest.raises(ValueError, match=r"positions.*no successful"):
        imp.importance_weights(h, np.zeros((0, 3)), np.zeros((0, 4)))
    with pytest.raises(ValueError, match="quaternions"):
        imp.importance_weights(h, x, np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"positions.*h\(x\) is zero"):
        imp.importance_weights(h, [[1e6, 0, 0]], [[0, 0, 0, 1.0]], C=0)
