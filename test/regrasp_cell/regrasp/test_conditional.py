"""Kernel conditional density P(s'|s,a,grasped) (paper 000 III.C)."""

import math

import numpy as np
import pytest
from scipy import integrate, stats

from regrasp_cell.regrasp import RHO_MM, ConditionalKDE, FitError, NotFittedError
from regrasp_cell.regrasp.bandwidth import DENSE, ConditionalLSCV
from regrasp_cell.regrasp.rowblocks import InProcess, executing
from regrasp_cell.regrasp.synthetic import make_regrasp_data

TH = np.linspace(-math.pi, math.pi, 256, endpoint=False)


@pytest.fixture(scope="module")
def data():
    d = make_regrasp_data(900, seed=21)
    g = d.grasped
    return d.s[g], d.a[g], d.s_next[g]


@pytest.fixture(scope="module")
def fitted(data):
    s, a, sn = data
    return ConditionalKDE().fit(s[:400], a[:400], sn[:400])


def _grid_integral(m, s, a):
    h3 = m.bandwidth_[0]
    lo, hi = m.Y_[:, :2].min(axis=0) - 8 * h3, m.Y_[:, :2].max(axis=0) + 8 * h3
    xs = np.linspace(lo[0], hi[0], 241)
    ys = np.linspace(lo[1], hi[1], 241)
    f = m.pdf_grid(s, a, (xs, ys, TH))
    return integrate.trapezoid(integrate.trapezoid(f.sum(axis=2) * (2 * math.pi / TH.size),
                                                   ys, axis=1), xs), f, (xs, ys)


def test_fit_is_a_local_minimum_of_lscv(fitted, data):
    s, a, sn = data
    assert fitted.converged_
    h = fitted.bandwidth_
    assert h.shape == (3,) and np.all((h > 0.2) & (h < 50))
    obj = ConditionalLSCV(fitted.y_groups_, fitted.x_groups_, sn[:400],
                          np.hstack([s[:400], a[:400]]))
    best = obj(np.log(h), False)
    assert best == pytest.approx(fitted.cv_score_, rel=1e-9)
    for j in range(3):
        for f in (0.8, 1.25):
            hh = h.copy()
            hh[j] *= f
            assert obj(np.log(hh), False) > best


def test_density_integrates_to_one_over_s_next(fitted, data):
    s, a, _ = data
    for i in (400, 430):
        total, _, _ = _grid_integral(fitted, s[i], a[i])
        assert total == pytest.approx(1.0, rel=1e-5)


def test_pdf_matches_brute_force_formula(data):
    s, a, sn = data
    h3, h4, h5 = 2.0, 3.0, 6.0
    m = ConditionalKDE(bandwidth=[h3, h4, h5]).fit(s[:30], a[:30], sn[:30])

    def ks(u, v, h):
        return (stats.norm.pdf(u[0], v[0], h) * stats.norm.pdf(u[1], v[1], h)
                * stats.vonmises.pdf(u[2], RHO_MM**2 / h**2, loc=v[2]))

    def ka(u, v, h):
        return (stats.norm.pdf(u[0], v[0], h) * stats.norm.pdf(u[1], v[1], h)
                * stats.norm.pdf(u[2], v[2], h / RHO_MM))

    q = sn[40] + np.array([1.0, -0.5, 0.05])
    num = sum(ks(q, sn[i], h3) * ks(s[40], s[i], h4) * ka(a[40], a[i], h5) for i in range(30))
    den = sum(ks(s[40], s[i], h4) * ka(a[40], a[i], h5) for i in range(30))
    assert m.pdf(q, s[40], a[40])[0] == pytest.approx(num / den, rel=1e-9)


def test_pdf_grid_agrees_with_pdf(fitted, data):
    s, a, _ = data
    xs, ys, th = np.array([-3.0, 0.0, 4.0]), np.array([-2.0, 5.0]), np.array([-0.3, 0.1])
    g = fitted.pdf_grid(s[401], a[401], (xs, ys, th))
    X, Y, T = np.meshgrid(xs, ys, th, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), T.ravel()])
    np.testing.assert_allclose(g.ravel(), fitted.pdf(pts, s[401], a[401]), rtol=1e-9)


def test_samples_mean_and_modes(fitted, data):
    s, a, _ = data
    c_s, c_a = s[410], a[410]
    rng = np.random.default_rng(0)
    draws = fitted.sample(c_s, c_a, 40000, rng)
    mean = fitted.mean(c_s, c_a)[0]
    np.testing.assert_allclose(draws[:, :2].mean(axis=0), mean[:2], atol=0.15)
    circ = math.atan2(np.sin(draws[:, 2]).mean(), np.cos(draws[:, 2]).mean())
    assert circ == pytest.approx(mean[2], abs=0.01)
    # sample histogram in x vs the marginal density from the grid
    _, f, (xs, ys) = _grid_integral(fitted, c_s, c_a)
    fx = integrate.trapezoid(f.sum(axis=2) * (2 * math.pi / TH.size), ys, axis=1)
    cdf_grid = integrate.cumulative_trapezoid(fx, xs, initial=0.0)
    for q in (0.25, 0.5, 0.75):
        assert np.quantile(draws[:, 0], q) == pytest.approx(np.interp(q, cdf_grid, xs), abs=0.2)
    modes, dens = fitted.modes(c_s, c_a)
    assert np.all(np.diff(dens) <= 0)
    top = modes[0]
    np.testing.assert_allclose(dens[0], fitted.pdf(top, c_s, c_a)[0], rtol=1e-9)
    assert dens[0] >= f.max() * (1 - 1e-6)
    eps = np.array([1e-4, 1e-4, 1e-5])
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps[j]
        lp = fitted.log_pdf(np.vstack([top + e, top - e]), c_s, c_a)
        assert abs(lp[0] - lp[1]) / (2 * eps[j]) < 1e-3
    np.testing.assert_allclose(fitted.mode(s[410:411], a[410:411])[0], top)
    np.testing.assert_allclose(fitted.predict(s[410:412], a[410:412], kind="mean"),
                               fitted.mean(s[410:412], a[410:412]))


def test_in_process_the_default_fit_is_the_dense_one(fitted, data):
    """No Ray executor: the engine left to engine_for is DENSE, and the fit is the one with
    engine=DENSE given (the default before the choice), to the last bit."""
    s, a, sn = data
    given = ConditionalKDE(engine=DENSE).fit(s[:400], a[:400], sn[:400])
    assert fitted.cv_engine_ == DENSE
    np.testing.assert_array_equal(fitted.bandwidth_, given.bandwidth_)
    assert (fitted.cv_score_, fitted.n_evaluations_) == (given.cv_score_, given.n_evaluations_)
    with executing(InProcess()):  # as fit_on("") runs a fit
        assert ConditionalKDE().cv_objective(fitted.Y_, fitted.X_).engine == DENSE


def test_warm_start_reaches_the_same_optimum(data):
    s, a, sn = data
    n = 350
    cold = ConditionalKDE(warm_start_n=None).fit(s[:n], a[:n], sn[:n])
    warm = ConditionalKDE(warm_start_n=150, seed=1).fit(s[:n], a[:n], sn[:n])
    np.testing.assert_allclose(warm.bandwidth_, cold.bandwidth_, rtol=0.02)
    assert warm.cv_score_ == pytest.approx(cold.cv_score_, rel=1e-4)


def test_plain_mode_and_ml_method(data):
    s, a, sn = data
    m = ConditionalKDE(plain_gaussian=True, method="ml").fit(s[:200], a[:200], sn[:200])
    assert m.bandwidth_.shape == (9,)
    xs = np.linspace(-60, 60, 241)
    f = m.pdf_grid(s[300], a[300], (xs, xs, np.linspace(-3, 3, 241)))
    total = integrate.trapezoid(integrate.trapezoid(integrate.trapezoid(
        f, np.linspace(-3, 3, 241), axis=2), xs, axis=1), xs)
    assert total == pytest.approx(1.0, rel=1e-4)


def test_bad_inputs(fitted, data):
    s, a, sn = data
    with pytest.raises(ValueError, match="s_next: non-finite"):
        fitted.pdf(np.array([[0.0, np.nan, 0.0]]), s[0], a[0])
    with pytest.raises(ValueError, match=r"s_next: expected shape \(n, 3\)"):
        fitted.pdf(np.zeros((2, 4)), s[0], a[0])
    with pytest.raises(ValueError, match="s_next: expected 2 rows"):
        fitted.pdf(np.zeros((3, 3)), s[:2], a[:2])
    with pytest.raises(ValueError, match="theta_rad"):
        ConditionalKDE().fit(s[:5], a[:5], sn[:5] + np.array([0.0, 0.0, 2.0]))
    with pytest.raises(ValueError, match="n: expected a positive integer"):
        fitted.sample(s[0], a[0], 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        fitted.sample(s[0], a[0], 5, 42)
    with pytest.raises(ValueError, match="method"):
        ConditionalKDE(method="x").fit(s[:5], a[:5], sn[:5])
    with pytest.raises(ValueError, match="engine"):
        ConditionalKDE(engine="sparse").fit(s[:5], a[:5], sn[:5])
    with pytest.raises(NotFittedError):
        ConditionalKDE().mean(s[:1], a[:1])
    with pytest.raises(FitError, match="no data"):
        ConditionalKDE().fit([], [], [])
    with pytest.raises(FitError, match="at least 3"):
        ConditionalKDE().fit(s[:2], a[:2], sn[:2])


def test_batched_modes_reach_the_density_of_the_exact_modes() -> None:
    from regrasp_cell.regrasp.conditional import ConditionalKDE
    from regrasp_cell.regrasp.synthetic import make_regrasp_data

    data = make_regrasp_data(800, seed=4)
    g = data.grasped
    model = ConditionalKDE().fit(data.s[g], data.a[g], data.s_next[g])
    probe = make_regrasp_data(25, seed=5)
    batch = model.mode_batch(probe.s, probe.a)
    for i in range(25):
        exact = model.mode(probe.s[i : i + 1], probe.a[i : i + 1]).reshape(1, 3)
        row = (probe.s[i : i + 1], probe.a[i : i + 1])
        assert model.pdf(batch[i : i + 1], *row)[0] >= 0.99 * model.pdf(exact, *row)[0]


def _converged_mode(model, s, a, top_k: int = 128, n_starts: int = 3) -> np.ndarray:
    """mode_batch's fixed point for one condition, iterated far past its tolerance: mean-shift
    on the top_k heaviest components from the n_starts heaviest, the densest end point."""
    w = model.weights(s, a)[0]
    keep = np.argsort(-w)[:top_k]
    wk, Yk = w[keep] / w[keep].sum(), model.Y_[keep]
    coords = [(c, h) for g, h in zip(model.y_groups_, model._hy, strict=True) for c in g.coords]

    def log_resp(p: np.ndarray) -> np.ndarray:
        e = np.log(wk).copy()
        for j, (c, h) in enumerate(coords):
            d = p[j] - Yk[:, j]
            e -= (2.0 * c.scale**2 * (1.0 - np.cos(d)) if c.kind == "angular"
                  else (c.scale * d) ** 2) / (2.0 * h * h)
        return e

    ends = []
    for start in Yk[:n_starts]:
        p = start.copy()
        for _ in range(20_000):
            r = np.exp(log_resp(p) - log_resp(p).max())
            r /= r.sum()
            new = r @ Yk
            for j, (c, _) in enumerate(coords):
                if c.kind == "angular":
                    new[j] = math.atan2(r @ np.sin(Yk[:, j]), r @ np.cos(Yk[:, j]))
            step = np.max(np.abs(new - p))
            p = new
            if step < 1e-12:
                break
        ends.append(p)
    return max(ends, key=lambda p: float(np.logaddexp.reduce(log_resp(p))))


MODE_TOLERANCE = 1e-3
"""mode_batch against its fully converged fixed point (mm for x, y; rad for theta): it stops
at a step of 1e-4, and 1000 modes of the bench model moved by at most 3.2e-4 mm when the
conditions stopped one by one instead of all together."""


def test_batched_modes_equal_the_converged_fixed_point_row_by_row(fitted) -> None:
    probe = make_regrasp_data(40, seed=8)
    batch = fitted.mode_batch(probe.s, probe.a)
    for i in range(len(batch)):
        row = (probe.s[i : i + 1], probe.a[i : i + 1])
        np.testing.assert_allclose(batch[i], _converged_mode(fitted, *row), rtol=0,
                                   atol=MODE_TOLERANCE)
        # each row stops on its own step: its mode is the same in any batch (chunked queries)
        np.testing.assert_array_equal(fitted.mode_batch(*row)[0], batch[i])


def test_fold_brings_samples_of_theta_into_the_query_range(data):
    """Final poses at theta = pi/4 - 0.01 with a wide theta kernel: about half the von Mises
    draws land past pi/4 (the issue's 0.7861); folded by the quarter turn they lie in
    [-pi/4, pi/4)."""
    s, a, sn = data
    near_edge = sn[:200].copy()
    near_edge[:, 2] = math.pi / 4 - 0.01
    model = ConditionalKDE(bandwidth=[3.0, 4.0, 3.0]).fit(s[:200], a[:200], near_edge)
    drawn = model.sample(s[:1], a[:1], 2000, np.random.default_rng(3))
    past = drawn[:, 2] >= math.pi / 4
    assert 0.2 < past.mean() < 0.8
    folded = model.fold(drawn)
    theta = folded[:, 2]
    assert np.all((-math.pi / 4 <= theta) & (theta < math.pi / 4))
    np.testing.assert_allclose(theta[past], drawn[past, 2] - math.pi / 2, atol=1e-12)
    np.testing.assert_array_equal(theta[~past], drawn[~past, 2])
    np.testing.assert_array_equal(folded[:, :2], drawn[:, :2])


def test_above_search_n_the_search_runs_on_a_subsample_with_scaled_bandwidths(data):
    s, a, sn = data
    big = ConditionalKDE(search_n=150, seed=4).fit(s[:300], a[:300], sn[:300])
    rows = np.sort(np.random.default_rng(4).choice(300, size=150, replace=False))
    sub = ConditionalKDE(search_n=None, seed=4).fit(s[rows], a[rows], sn[rows])
    np.testing.assert_allclose(big.bandwidth_, sub.bandwidth_ * (150 / 300) ** (1 / 13),
                               rtol=1e-12)
    assert big.cv_score_ == sub.cv_score_ and big.n_samples_ == 300
    assert big.X_.shape == (300, 6)


def test_streamed_mean_equals_the_mixture_weights_formula(fitted, data):
    s, a, _ = data
    w = fitted.weights(s[400:460], a[400:460])
    Y = fitted.Y_
    expected = np.column_stack([w @ Y[:, 0], w @ Y[:, 1],
                                np.arctan2(w @ np.sin(Y[:, 2]), w @ np.cos(Y[:, 2]))])
    np.testing.assert_allclose(fitted.mean(s[400:460], a[400:460]), expected, rtol=0,
                               atol=1e-12)
