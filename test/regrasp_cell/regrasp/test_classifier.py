"""KDE Bayes classifier (paper 000 III.B)."""

import math

import numpy as np
import pytest
from scipy import stats

from regrasp_cell.regrasp import (
    RHO_MM,
    FitError,
    KDEBayesClassifier,
    NotFittedError,
    platform_pose_group,
)
from regrasp_cell.regrasp.evaluation import calibration_bins
from regrasp_cell.regrasp.synthetic import make_regrasp_data


@pytest.fixture(scope="module")
def data():
    return make_regrasp_data(2000, seed=11)


@pytest.fixture(scope="module")
def fitted(data):
    n = 1400
    return KDEBayesClassifier().fit(data.s[:n], data.a[:n], data.grasped[:n])


def test_priors_counts_and_bandwidths(fitted, data):
    y = data.grasped[:1400]
    assert tuple(fitted.class_counts_) == (int((~y).sum()), int(y.sum()))
    np.testing.assert_allclose(fitted.priors_, fitted.class_counts_ / 1400)
    assert fitted.bandwidth_.shape == (2, 2)
    assert np.all((fitted.bandwidth_ > 0.3) & (fitted.bandwidth_ < 30))
    assert fitted.converged_.all()
    assert np.all(fitted.n_evaluations_ < 40)


def test_calibrated_on_problem_with_known_probability(fitted, data):
    s, a, p_true, y = data.s[1400:], data.a[1400:], data.p_true[1400:], data.grasped[1400:]
    p = fitted.predict_proba(s, a)
    # a 6-D KDE on 1400 trials: far better than the prior alone, near the Bayes rule
    prior_err = np.mean(np.abs(fitted.priors_[1] - p_true))
    assert np.mean(np.abs(p - p_true)) < min(0.15, 0.4 * prior_err)
    bayes_acc = np.mean((p_true >= 0.5) == y)
    assert np.mean((p >= 0.5) == y) > bayes_acc - 0.06
    cal = calibration_bins(y, p, n_bins=5)
    oracle = calibration_bins(y, p_true, n_bins=5)
    assert cal.expected_calibration_error() < oracle.expected_calibration_error() + 0.04


def test_posterior_matches_brute_force_bayes_rule():
    d = make_regrasp_data(40, seed=3)
    h = np.array([[2.0, 5.0], [3.0, 7.0]])
    m = KDEBayesClassifier(bandwidth=h).fit(d.s, d.a, d.grasped)
    kappa = [RHO_MM**2 / h[k, 0] ** 2 for k in range(2)]

    def dens(k, s, a):
        S, A = d.s[d.grasped == bool(k)], d.a[d.grasped == bool(k)]
        tot = 0.0
        for sj, aj in zip(S, A, strict=True):
            tot += (stats.norm.pdf(s[0], sj[0], h[k, 0]) * stats.norm.pdf(s[1], sj[1], h[k, 0])
                    * stats.vonmises.pdf(s[2], kappa[k], loc=sj[2])
                    * stats.norm.pdf(a[0], aj[0], h[k, 1]) * stats.norm.pdf(a[1], aj[1], h[k, 1])
                    * stats.norm.pdf(a[2], aj[2], h[k, 1] / RHO_MM))
        return tot / len(S)

    q = make_regrasp_data(5, seed=4)
    p = m.predict_proba(q.s, q.a)
    n1 = d.grasped.sum()
    for i in range(5):
        f0, f1 = dens(0, q.s[i], q.a[i]), dens(1, q.s[i], q.a[i])
        ref = n1 * f1 / (n1 * f1 + (40 - n1) * f0)
        assert p[i] == pytest.approx(ref, rel=1e-8, abs=1e-12)
    np.testing.assert_allclose(np.exp(m.class_log_density(q.s[:1], q.a[:1]))[0],
                               [dens(0, q.s[0], q.a[0]), dens(1, q.s[0], q.a[0])], rtol=1e-9)


def test_shared_bandwidth_and_plain_mode(data):
    s, a, y = data.s[:300], data.a[:300], data.grasped[:300]
    m = KDEBayesClassifier(shared_bandwidth=True).fit(s, a, y)
    np.testing.assert_allclose(m.bandwidth_[0], m.bandwidth_[1])
    pm = KDEBayesClassifier(plain_gaussian=True).fit(s, a, y)
    assert pm.bandwidth_.shape == (2, 6)
    p = pm.predict_proba(data.s[300:400], data.a[300:400])
    assert np.all((p >= 0) & (p <= 1))


def test_platform_condition_reuses_the_class():
    rng = np.random.default_rng(5)
    n = 300
    pose = np.column_stack([rng.normal(0, 5, n), rng.normal(20, 5, n),
                            rng.uniform(-math.pi / 4, math.pi / 4, n)])
    act = np.column_stack([rng.uniform(0, 40, n), rng.uniform(10, 40, n),
                           rng.uniform(0, math.pi / 2, n)])
    y = np.abs(act[:, 0] - pose[:, 1]) < 10
    m = KDEBayesClassifier(state=platform_pose_group(RHO_MM)).fit(pose, act, y)
    p = m.predict_proba(pose, act)
    assert np.mean((p >= 0.5) == y) > 0.85


def test_bad_inputs_name_the_field(fitted):
    s = np.zeros((3, 3))
    a = np.tile([10.0, 20.0, 0.5], (3, 1))
    with pytest.raises(ValueError, match="s: non-finite"):
        fitted.predict_proba(np.array([[np.nan, 0, 0]]), a[:1])
    with pytest.raises(ValueError, match="a: non-finite"):
        fitted.predict_proba(s[:1], np.array([[np.inf, 0, 0]]))
    with pytest.raises(ValueError, match=r"a: expected shape \(n, 3\)"):
        fitted.predict_proba(s, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="a: expected 3 rows"):
        fitted.predict_proba(s, a[:2])
    with pytest.raises(ValueError, match="theta_rad"):
        fitted.predict_proba(np.array([[0, 0, 1.2]]), a[:1])
    with pytest.raises(ValueError, match="grasped"):
        KDEBayesClassifier().fit(s, a, [0, 1, 2])
    with pytest.raises(FitError, match="no data"):
        KDEBayesClassifier().fit(np.zeros((0, 3)), np.zeros((0, 3)), [])
    with pytest.raises(ValueError, match="ptheta_rad"):
        KDEBayesClassifier(state=platform_pose_group()).fit(np.array([[0, 0, 3.0]] * 4),
                                                            np.tile(a[0], (4, 1)), [1, 0, 1, 0])
    with pytest.raises(FitError, match="each class"):
        KDEBayesClassifier().fit(s, a, [True, True, True])
    with pytest.raises(NotFittedError):
        KDEBayesClassifier().predict_proba(s, a)
    with pytest.raises(ValueError, match="bandwidth"):
        KDEBayesClassifier(bandwidth=[1.0, -2.0]).fit(np.zeros((4, 3)), np.tile(a[0], (4, 1)),
                                                      [True, False, True, False])


@pytest.mark.parametrize("criterion", ["likelihood", "posterior"])
def test_a_large_fit_refines_the_subsample_optimum_and_predicts_as_well(data, criterion):
    """Above warm_start_n trials: the bandwidths minimise the query-row CV objective over all
    trials (started from the scaled subsample optimum), and the held-out log-loss is that of
    the exact search."""
    from regrasp_cell.regrasp.bandwidth import LooLikelihood, LooPosteriorLogLoss

    n = 900
    s, a, y = data.s[:n], data.a[:n], data.grasped[:n]
    large = KDEBayesClassifier(criterion=criterion, warm_start_n=300, query_rows=250,
                               seed=2).fit(s, a, y)
    exact = KDEBayesClassifier(criterion=criterion, warm_start_n=None).fit(s, a, y)
    X = np.hstack([s, a])
    u = np.log(large.bandwidth_)
    if criterion == "posterior":
        obj = LooPosteriorLogLoss(large.groups_, X, y, query_rows=250, seed=2)
        grad = obj(u.ravel())[1]
    else:
        grad = np.concatenate([LooLikelihood(large.groups_, Xk, query_rows=250, seed=2)(uk)[1]
                               for Xk, uk in zip((X[~y], X[y]), u, strict=True)])
    assert np.max(np.abs(grad)) < 1e-3
    test = slice(1400, 2000)

    def loss(model):
        p = np.clip(model.predict_proba(data.s[test], data.a[test]), 1e-12, 1 - 1e-12)
        yt = data.grasped[test]
        return -np.mean(np.where(yt, np.log(p), np.log(1 - p)))

    assert loss(large) == pytest.approx(loss(exact), abs=0.02)
