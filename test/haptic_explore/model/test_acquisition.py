"""EI against Monte Carlo of an independent (scikit-learn) posterior; sigma points and weights
of eq. 3; acquisition gradients by finite differences."""

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern

from haptic_explore.acquisition import (
    Acquisition,
    expected_improvement,
    sigma_offsets,
    sigma_points,
    unscented_expected_improvement,
    unscented_posterior_mean,
)
from haptic_explore.gp import _JITTER, GaussianProcess

BOX = np.array([[0.0, 1.0], [0.0, 2.0]])


def _gp_and_sklearn(seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(BOX[:, 0], BOX[:, 1], (25, 2))
    y = np.exp(-((X[:, 0] - 0.4) ** 2 + (X[:, 1] - 1.2) ** 2) * 4) + 0.3 * X[:, 0]
    gp = GaussianProcess(x_bounds=BOX, length_scale=np.array([0.25, 0.3]), signal_variance=1.2,
                         noise_variance=1e-3, optimize=False).fit(X, y)
    k = ConstantKernel(gp.signal_variance_ / gp.y_std_**2, "fixed") * Matern(
        gp.length_scale_, "fixed", nu=2.5)
    sk = GaussianProcessRegressor(k, alpha=gp.noise_variance_ / gp.y_std_**2 + _JITTER,
                                  optimizer=None, normalize_y=True).fit(X, y)
    return gp, sk, X, y, rng


def _mc_ei(mean, std, best, xi, rng, n=400_000):
    f = mean[:, None] + std[:, None] * rng.standard_normal((mean.shape[0], n))
    imp = np.maximum(f - best - xi, 0.0)
    return imp.mean(axis=1), imp.std(axis=1) / np.sqrt(n)


def test_ei_matches_monte_carlo_of_the_sklearn_posterior():
    gp, sk, _, y, rng = _gp_and_sklearn()
    Xq = rng.uniform(BOX[:, 0], BOX[:, 1], (8, 2))
    m_ref, s_ref = sk.predict(Xq, return_std=True)
    best, xi = float(y.max()), 0.02
    mc, se = _mc_ei(m_ref, s_ref, best, xi, rng)
    m, s = gp.predict(Xq, return_std=True)
    ei = expected_improvement(m, s, best, xi)
    assert np.all(np.abs(ei - mc) <= 4 * se + 1e-6)
    # degenerate std: EI is the plain improvement
    np.testing.assert_allclose(expected_improvement(np.array([2.0, 0.5]), np.zeros(2), 1.0),
                               [1.0, 0.0])


def test_unscented_ei_is_the_weighted_sum_over_sigma_points():
    gp, sk, _, y, rng = _gp_and_sklearn(1)
    S = np.array([[0.01, 0.004], [0.004, 0.02]])
    Xq = rng.uniform(BOX[:, 0], BOX[:, 1], (3, 2))
    best = float(y.max())
    uei = unscented_expected_improvement(gp, Xq, S, best, kappa=1.0, xi=0.0)
    upm = unscented_posterior_mean(gp, Xq, S, kappa=1.0)
    for j, x in enumerate(Xq):
        P, w = sigma_points(x, S, kappa=1.0)
        m_ref, s_ref = sk.predict(P, return_std=True)
        mc, se = _mc_ei(m_ref, s_ref, best, 0.0, rng, n=200_000)
        assert abs(uei[j] - w @ mc) <= 4 * np.sqrt(w**2 @ se**2) + 1e-6
        assert upm[j] == pytest.approx(w @ m_ref, abs=1e-8)


@pytest.mark.parametrize("d,kappa", [(2, 1.0), (2, 0.0), (3, 2.0), (1, 0.5)])
def test_sigma_points_reproduce_mean_and_covariance(d, kappa):
    rng = np.random.default_rng(d)
    A = rng.normal(size=(d, d))
    S = A @ A.T + 0.1 * np.eye(d)
    x = rng.normal(size=d)
    P, w = sigma_points(x, S, kappa=kappa)
    assert P.shape == (2 * d + 1, d)
    assert w[0] == pytest.approx(kappa / (d + kappa))
    np.testing.assert_allclose(w[1:], 1.0 / (2 * (d + kappa)))
    assert w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(P[0], x)
    np.testing.assert_allclose(w @ P, x, atol=1e-12)
    C = (P - x).T @ np.diag(w) @ (P - x)
    np.testing.assert_allclose(C, S, atol=1e-12)
    # x+-i = x +- (sqrt((d + kappa) S))_i: the offsets are the columns of a square root
    R = (P[1::2] - x).T
    np.testing.assert_allclose(R @ R.T, (d + kappa) * S, atol=1e-12)
    np.testing.assert_allclose(P[2::2] - x, -(P[1::2] - x), atol=1e-15)
    # the unscented transform is exact for quadratics: E[x'Ax + b'x] = mu'A mu + tr(AS) + b'mu
    Q = rng.normal(size=(d, d))
    Q = Q + Q.T
    b = rng.normal(size=d)
    vals = np.einsum("ni,ij,nj->n", P, Q, P) + P @ b
    assert w @ vals == pytest.approx(x @ Q @ x + np.trace(Q @ S) + b @ x, rel=1e-10)


def test_sigma_offsets_validate():
    with pytest.raises(ValueError, match="Sigma_x"):
        sigma_offsets(np.eye(3), 1.0, 2)
    with pytest.raises(ValueError, match="kappa"):
        sigma_offsets(np.eye(2), -2.0, 2)
    with pytest.raises(ValueError, match="semi-definite"):
        sigma_offsets(np.diag([1.0, -1.0]), 1.0, 2)


@pytest.mark.parametrize("unscented", [False, True])
def test_acquisition_gradient_matches_finite_differences(unscented):
    gp, _, X, y, rng = _gp_and_sklearn(2)
    kw = {}
    if unscented:
        off, w = sigma_offsets(np.diag([0.004, 0.01]), 1.0, 2)
        kw = {"offsets": off, "weights": w}
    acq = Acquisition(gp, float(y.max()) - 0.1, xi=0.01, **kw)
    h = 1e-6
    for x in rng.uniform(BOX[:, 0] + 0.1, BOX[:, 1] - 0.1, (5, 2)):
        v, g = acq.value_and_grad(x)
        assert v == pytest.approx(acq.value(x[None, :])[0], rel=1e-12)
        fd = [(acq.value((x + e)[None])[0] - acq.value((x - e)[None])[0]) / (2 * h)
              for e in np.eye(2) * h]
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-8)
    # in original units, value() is EI of the standardized posterior: y_std * EI_norm = EI
    x = X[:4] + 0.05
    m, s = gp.predict(x, return_std=True)
    if not unscented:
        ref = expected_improvement(m, s, float(y.max()) - 0.1, 0.01 * gp.y_std_)
        np.testing.assert_allclose(acq.value(x) * gp.y_std_, ref, rtol=1e-9, atol=1e-14)
