"""GP regression against scikit-learn at the same hyperparameters, gradients by finite
differences, and the quality of the marginal-likelihood fit."""

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

from haptic_explore.errors import NotFittedError
from haptic_explore.gp import _JITTER, GaussianProcess

BOUNDS = np.array([[-5.0, 10.0], [0.0, 15.0]])


def _data(n=40, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(BOUNDS[:, 0], BOUNDS[:, 1], (n, 2))
    y = np.sin(X[:, 0]) + 0.05 * X[:, 1] ** 1.5 + 0.05 * rng.normal(size=n)
    return X, y, rng


def _fixed_gp(X, y):
    return GaussianProcess(x_bounds=BOUNDS, length_scale=np.array([0.15, 0.4]),
                           signal_variance=1.7, noise_variance=3e-3, optimize=False).fit(X, y)


def _sklearn_twin(gp, X, y, white=False):
    # same model: normalized y, Matern 5/2 ARD with the length scales in original units
    k = ConstantKernel(gp.signal_variance_ / gp.y_std_**2, "fixed") * Matern(
        gp.length_scale_, "fixed", nu=2.5)
    noise = gp.noise_variance_ / gp.y_std_**2 + _JITTER
    if white:
        return GaussianProcessRegressor(k + WhiteKernel(noise, "fixed"), alpha=0.0,
                                        optimizer=None, normalize_y=True).fit(X, y)
    return GaussianProcessRegressor(k, alpha=noise, optimizer=None, normalize_y=True).fit(X, y)


def test_posterior_matches_sklearn_at_fixed_hyperparameters():
    X, y, rng = _data()
    gp = _fixed_gp(X, y)
    sk = _sklearn_twin(gp, X, y)
    Xq = rng.uniform(BOUNDS[:, 0] - 1, BOUNDS[:, 1] + 1, (300, 2))
    m, s = gp.predict(Xq, return_std=True)
    m_ref, s_ref = sk.predict(Xq, return_std=True)
    np.testing.assert_allclose(m, m_ref, atol=1e-8, rtol=0)
    np.testing.assert_allclose(s, s_ref, atol=1e-8, rtol=0)
    np.testing.assert_allclose(gp.length_scale_, [0.15 * 15, 0.4 * 15])


def test_log_marginal_likelihood_and_gradient_match_sklearn():
    X, y, _ = _data(seed=1)
    gp = _fixed_gp(X, y)
    sk = _sklearn_twin(gp, X, y, white=True)
    lml_ref, grad_ref = sk.log_marginal_likelihood(sk.kernel_.theta, eval_gradient=False), None
    # sklearn's fixed hyperparameters have no gradient; rebuild with free ones for it
    k = ConstantKernel(gp.signal_variance_ / gp.y_std_**2) * Matern(gp.length_scale_, nu=2.5) \
        + WhiteKernel(gp.noise_variance_ / gp.y_std_**2 + _JITTER)
    sk2 = GaussianProcessRegressor(k, alpha=0.0, optimizer=None, normalize_y=True).fit(X, y)
    lml_ref2, grad_ref = sk2.log_marginal_likelihood(sk2.kernel_.theta, eval_gradient=True)
    lml, grad = gp.log_marginal_likelihood(eval_gradient=True)
    assert lml == pytest.approx(lml_ref, abs=1e-8)
    assert lml == pytest.approx(lml_ref2, abs=1e-8)
    assert gp.log_marginal_likelihood_value_ == pytest.approx(lml_ref, abs=1e-8)
    # sklearn theta order: log C, log l1, log l2, log noise; ours: log l1, log l2, log C, noise.
    # Our noise carries the jitter outside, so its gradient is scaled by noise / (noise + jit).
    noise = gp.noise_variance_ / gp.y_std_**2
    np.testing.assert_allclose(grad[:3], [grad_ref[1], grad_ref[2], grad_ref[0]], rtol=1e-7)
    assert grad[3] == pytest.approx(grad_ref[3] * noise / (noise + _JITTER), rel=1e-7)


def test_fitted_likelihood_is_at_least_sklearns():
    rng = np.random.default_rng(4)
    X = rng.uniform(0, 1, (45, 2))
    y = np.sin(6 * X[:, 0]) * np.cos(3 * X[:, 1]) + 0.02 * rng.normal(size=45)
    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    gp = GaussianProcess(x_bounds=box, n_restarts=2, seed=0).fit(X, y)
    k = ConstantKernel(1.0, (5e-2, 2e1)) * Matern([0.3, 0.3], (1e-2, 1e1), nu=2.5) \
        + WhiteKernel(1e-4, (1e-6, 0.5))
    sk = GaussianProcessRegressor(k, alpha=_JITTER, normalize_y=True, n_restarts_optimizer=2,
                                  random_state=0).fit(X, y)
    assert gp.log_marginal_likelihood_value_ >= sk.log_marginal_likelihood_value_ - 1e-3
    # the same optimum: hyperparameters agree
    np.testing.assert_allclose(np.sort(gp.length_scale_), np.sort(sk.kernel_.k1.k2.length_scale),
                               rtol=0.05)


def test_warm_start_reaches_the_same_optimum():
    X, y, _ = _data(seed=2)
    gp = GaussianProcess(x_bounds=BOUNDS, n_restarts=2).fit(X, y)
    warm = GaussianProcess(x_bounds=BOUNDS, n_restarts=0).fit(X, y, warm_start=gp.theta_ + 0.3)
    assert warm.log_marginal_likelihood_value_ == pytest.approx(
        gp.log_marginal_likelihood_value_, abs=1e-3)


def test_posterior_gradient_matches_finite_differences():
    X, y, rng = _data(seed=3)
    gp = _fixed_gp(X, y)
    Xq = rng.uniform(BOUNDS[:, 0], BOUNDS[:, 1], (6, 2))
    p = gp.posterior(Xq, gradient=True)
    h = 1e-5
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        pp, pm = gp.posterior(Xq + e), gp.posterior(Xq - e)
        np.testing.assert_allclose(p.dmean[:, k], (pp.mean - pm.mean) / (2 * h), rtol=1e-5,
                                   atol=1e-7)
        np.testing.assert_allclose(p.dvar[:, k], (pp.var - pm.var) / (2 * h), rtol=1e-4,
                                   atol=1e-7)


def test_noise_is_learned():
    rng = np.random.default_rng(5)
    X = rng.uniform(0, 1, (50, 1))
    y = np.sin(4 * X[:, 0]) + 0.2 * rng.normal(size=50)
    gp = GaussianProcess(x_bounds=np.array([[0.0, 1.0]])).fit(X, y)
    assert 0.02 < gp.noise_variance_ < 0.08  # true 0.04


def test_validation():
    gp = GaussianProcess()
    with pytest.raises(NotFittedError):
        gp.predict(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="y must have shape"):
        gp.fit(np.zeros((3, 2)), np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        gp.fit(np.array([[0.0, np.nan]]), np.zeros(1))
    X, y, _ = _data()
    gp.fit(X, y)
    with pytest.raises(ValueError, match="X must be"):
        gp.predict(np.zeros((2, 3)))
