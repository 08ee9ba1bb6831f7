"""CV objectives of paper 000 vs brute force, numerical integration and statsmodels."""

import math
import warnings

import numpy as np
import pytest
from scipy import integrate, stats

from regrasp_cell.regrasp.bandwidth import (
    ConditionalLooLikelihood,
    ConditionalLSCV,
    LooLikelihood,
    minimize_bandwidth,
    start_bandwidths,
)
from regrasp_cell.regrasp.kernels import RHO_MM, action_group, plain_gaussian, state_group

from .gradient_check import assert_gradient_matches_finite_differences

WIDE = (-math.pi, math.pi)


def _data(n, seed):
    rng = np.random.default_rng(seed)
    s = np.column_stack([rng.normal(0, 3, n), rng.normal(0, 4, n),
                         rng.uniform(-math.pi / 4, math.pi / 4, n)])
    a = np.column_stack([rng.uniform(0, 40, n), rng.uniform(10, 40, n),
                         rng.uniform(0, math.pi / 2, n)])
    sn = s + np.column_stack([rng.normal(0, 2, n), rng.normal(0, 2, n),
                              rng.normal(0, 0.1, n)])
    return s, a, sn


def _kernel_s(s1, s2, h):
    """Paper kernel K^s_h by scipy.stats: normal in x, y times von Mises in theta."""
    kappa = RHO_MM**2 / h**2
    return (stats.norm.pdf(s1[0], s2[0], h) * stats.norm.pdf(s1[1], s2[1], h)
            * stats.vonmises.pdf(s1[2], kappa, loc=s2[2]))


def _kernel_a(a1, a2, h):
    return (stats.norm.pdf(a1[0], a2[0], h) * stats.norm.pdf(a1[1], a2[1], h)
            * stats.norm.pdf(a1[2], a2[2], h / RHO_MM))


def test_loo_nll_matches_brute_force():
    s, a, _ = _data(15, 1)
    h1, h2 = 2.5, 6.0
    obj = LooLikelihood((state_group(), action_group()), np.hstack([s, a]), block_rows=4)
    n = len(s)
    ref = 0.0
    for j in range(n):
        dens = sum(_kernel_s(s[j], s[k], h1) * _kernel_a(a[j], a[k], h2)
                   for k in range(n) if k != j) / (n - 1)
        ref -= math.log(dens) / n
    assert obj(np.log([h1, h2]), False) == pytest.approx(ref, rel=1e-10)


@pytest.mark.parametrize("kind", ["loo", "cond_loo", "lscv", "lscv_plain"])
def test_gradients_match_finite_differences(kind):
    s, a, sn = _data(30, 2)
    X = np.hstack([s, a])
    yg, xg = (state_group(),), (state_group(), action_group())
    if kind == "loo":
        obj, u = LooLikelihood(xg, X, block_rows=7), np.log([3.0, 5.0])
    elif kind == "cond_loo":
        obj = ConditionalLooLikelihood(yg, xg, sn, X, block_rows=7)
        u = np.log([2.0, 3.0, 6.0])
    elif kind == "lscv":
        obj, u = ConditionalLSCV(yg, xg, sn, X, block_rows=7), np.log([2.0, 3.0, 6.0])
    else:
        obj = ConditionalLSCV(plain_gaussian(yg), plain_gaussian(xg), sn, X, block_rows=11)
        u = np.log([2.0, 2.5, 0.2, 3.0, 3.0, 0.3, 8.0, 6.0, 0.4])
    assert_gradient_matches_finite_differences(obj, u, atol=1e-8)


def test_lscv_matches_numerical_integration_oracle():
    """CV = mean_l [ int f_{-l}(y|X_l)^2 dy - 2 f_{-l}(Y_l|X_l) ], integral on a fine grid."""
    s, a, sn = _data(7, 4)
    h3, h4, h5 = 3.0, 4.0, 8.0
    ys = state_group(RHO_MM, theta_range=WIDE)
    obj = ConditionalLSCV((ys,), (ys, action_group()), sn, np.hstack([s, a]))
    n = len(s)
    xs = np.linspace(sn[:, 0].min() - 8 * h3, sn[:, 0].max() + 8 * h3, 121)
    yy = np.linspace(sn[:, 1].min() - 8 * h3, sn[:, 1].max() + 8 * h3, 121)
    th = np.linspace(-math.pi, math.pi, 128, endpoint=False)
    kappa = RHO_MM**2 / h3**2
    total = 0.0
    for ell in range(n):
        idx = [i for i in range(n) if i != ell]
        w = np.array([_kernel_s(s[ell], s[i], h4) * _kernel_a(a[ell], a[i], h5) for i in idx])
        w /= w.sum()
        fx = stats.norm.pdf(xs[:, None], sn[idx, 0], h3)
        fy = stats.norm.pdf(yy[:, None], sn[idx, 1], h3)
        ft = stats.vonmises.pdf(th[:, None], kappa, loc=sn[idx, 2])
        f = np.einsum("i,xi,yi,ti->xyt", w, fx, fy, ft)
        sq = integrate.trapezoid(integrate.trapezoid((f**2).sum(axis=2) * (2 * math.pi / 128),
                                                     yy, axis=1), xs)
        at = sum(wi * _kernel_s(sn[ell], sn[i], h3) for wi, i in zip(w, idx, strict=True))
        total += (sq - 2 * at) / n
    assert obj(np.log([h3, h4, h5]), False) == pytest.approx(total, rel=1e-7)


@pytest.fixture(scope="module")
def sm():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from statsmodels.nonparametric import kernel_density
    return kernel_density


def test_plain_gaussian_matches_statsmodels_at_fixed_bandwidths(sm):
    s, a, sn = _data(25, 5)
    X = np.hstack([s, a])
    n = len(X)
    bw6 = np.array([2.0, 3.0, 0.3, 7.0, 5.0, 0.4])
    bw9 = np.array([1.5, 2.0, 0.2, *bw6])
    pg6 = plain_gaussian((state_group(), action_group()))
    pg3 = plain_gaussian((state_group(),))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kd = sm.KDEMultivariate(X, "cccccc", bw=bw6)
        kc = sm.KDEMultivariateConditional(sn, X, "ccc", "cccccc", bw=bw9)
        ref_ml = kd.loo_likelihood(bw6, np.log)
        ref_cml = kc.loo_likelihood(bw9, np.log)
        ref_ls = kc.imse(bw9)
    ours_ml = n * LooLikelihood(pg6, X)(np.log(bw6), False) - n * math.log(n - 1)
    ours_cml = n * ConditionalLooLikelihood(pg3, pg6, sn, X)(np.log(bw9), False)
    lscv = ConditionalLSCV(pg3, pg6, sn, X, block_rows=6)
    assert ours_ml == pytest.approx(ref_ml, rel=1e-6)
    assert ours_cml == pytest.approx(ref_cml, rel=1e-6)
    assert lscv(np.log(bw9), False) == pytest.approx(ref_ls, rel=1e-6)
    assert lscv(np.log(bw9), True)[0] == pytest.approx(ref_ls, rel=1e-6)


def test_search_finds_statsmodels_cv_ml_optimum_or_better(sm):
    rng = np.random.default_rng(6)
    X = np.column_stack([rng.normal(0, 2, 80), rng.normal(0, 5, 80)])
    from regrasp_cell.regrasp.kernels import Coord, KernelGroup

    groups = (KernelGroup("a", (Coord("u"),)), KernelGroup("b", (Coord("v"),)))
    obj = LooLikelihood(groups, X)
    res = minimize_bandwidth(obj, start_bandwidths(groups, X))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref_bw = sm.KDEMultivariate(X, "cc", bw="cv_ml").bw
    assert res.success
    assert res.objective <= obj(np.log(ref_bw), False) + 1e-9
    np.testing.assert_allclose(res.bandwidth, ref_bw, rtol=0.02)
    assert res.nfev < 40


def test_lscv_smooths_out_an_irrelevant_regressor():
    """Hall, Racine & Li: LSCV smooths an irrelevant x far more than a relevant one."""
    rng = np.random.default_rng(7)
    n = 200
    x1 = rng.uniform(-3, 3, n)
    x2 = rng.uniform(-3, 3, n)
    y = np.sin(x1) * 2 + rng.normal(0, 0.3, n)
    from regrasp_cell.regrasp.kernels import Coord, KernelGroup

    def g(name):
        return KernelGroup(name, (Coord(name),))

    obj = ConditionalLSCV((g("y"),), (g("x1"), g("x2")), y[:, None], np.column_stack([x1, x2]))
    res = minimize_bandwidth(obj, np.array([0.3, 0.5, 0.5]))
    hy, h1, h2 = res.bandwidth
    assert h1 < 0.3 * np.std(x1)
    assert h2 > 1.5 * np.std(x2)
    assert (h2 / np.std(x2)) > 10 * (h1 / np.std(x1))
    assert 0.05 < hy < 0.6
