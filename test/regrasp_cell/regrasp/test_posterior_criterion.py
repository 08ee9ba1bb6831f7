"""Discriminative bandwidth criterion of the KDE Bayes classifier (LOO posterior log-loss)."""

import math

import numpy as np
import pytest
from scipy.special import expit

from regrasp_cell.regrasp import KDEBayesClassifier, load_model, save_model
from regrasp_cell.regrasp.bandwidth import LooPosteriorLogLoss
from regrasp_cell.regrasp.kernels import RHO_MM, Coord, KernelGroup, action_group, state_group
from regrasp_cell.regrasp.synthetic import make_regrasp_data

from .gradient_check import assert_gradient_matches_finite_differences

GROUPS = (state_group(), action_group())


def _gauss(x, h):
    return np.exp(-0.5 * (x / h) ** 2) / (math.sqrt(2 * math.pi) * h)


def _brute_log_loss(s, a, y, h):
    """Direct LOO: for trial j, both class KDEs (paper kernels) without j, priors N_k / N."""
    h = np.asarray(h, dtype=float).reshape(2, 2)
    X = np.hstack([s, a])
    prior = np.array([np.sum(~y), np.sum(y)]) / len(y)
    total = 0.0
    for j in range(len(y)):
        dens = []
        for k in range(2):
            rows = [i for i in range(len(y)) if y[i] == bool(k) and i != j]
            hs, ha = h[k]
            kappa = RHO_MM**2 / hs**2
            vals = []
            for i in rows:
                d = X[j] - X[i]
                ks = (_gauss(d[0], hs) * _gauss(d[1], hs)
                      * np.exp(kappa * (math.cos(d[2]) - 1.0))
                      / (2 * math.pi * float(np.i0(kappa) * np.exp(-kappa))))
                ka = _gauss(d[3], ha) * _gauss(d[4], ha) * _gauss(d[5], ha / RHO_MM)
                vals.append(ks * ka)
            dens.append(np.mean(vals))
        p1 = prior[1] * dens[1] / (prior[0] * dens[0] + prior[1] * dens[1])
        total -= math.log(p1 if y[j] else 1.0 - p1)
    return total / len(y)


@pytest.mark.parametrize("shared", [False, True])
def test_log_loss_matches_brute_force_and_finite_differences(shared):
    d = make_regrasp_data(30, seed=5)
    X = np.hstack([d.s, d.a])
    obj = LooPosteriorLogLoss(GROUPS, X, d.grasped, shared=shared, block_rows=7)
    h = np.array([3.0, 6.0]) if shared else np.array([3.0, 6.0, 4.0, 8.0])
    hb = np.concatenate([h, h]) if shared else h
    assert obj(np.log(h), False) == pytest.approx(_brute_log_loss(d.s, d.a, d.grasped, hb),
                                                  rel=1e-10)
    u = np.log(h)
    assert_gradient_matches_finite_differences(obj, u, atol=1e-9)


def test_needs_two_samples_per_class():
    X = np.zeros((5, 6))
    with pytest.raises(ValueError, match="at least 2 samples of each class"):
        LooPosteriorLogLoss(GROUPS, X, np.array([1, 0, 0, 0, 0], dtype=bool))


def _one_dim(name):
    return KernelGroup(name, (Coord(name),))


def _irrelevant_cluster_problem(n, seed):
    """Known P(y | u, v) = expit(u / 4): v is label-independent but sits in tight clusters, so
    each class density has fine structure in v that cancels in the posterior."""
    rng = np.random.default_rng(seed)
    u = rng.normal(0.0, 10.0, n)
    v = rng.choice([-40.0, 0.0, 40.0], n) + rng.normal(0.0, 0.5, n)
    p = expit(u / 4.0)
    y = rng.random(n) < p
    return u[:, None], v[:, None], y, p


def test_posterior_criterion_smooths_out_a_label_independent_input():
    u, v, y, _ = _irrelevant_cluster_problem(500, seed=1)
    kw = dict(state=_one_dim("u"), action=_one_dim("v"))
    lik = KDEBayesClassifier(**kw).fit(u, v, y)
    post = KDEBayesClassifier(criterion="posterior", **kw).fit(u, v, y)
    # the class likelihood resolves the 0.5 wide clusters in v; the posterior criterion
    # widens v's kernel far beyond that (v does not inform y)
    assert np.all(lik.bandwidth_[:, 1] < 1.0)
    assert np.all(post.bandwidth_[:, 1] > 5.0 * lik.bandwidth_[:, 1])
    assert math.isfinite(post.posterior_log_loss_)
    # the chosen bandwidths score at least as well as the paper's on its own objective
    obj = LooPosteriorLogLoss(post.groups_, np.hstack([u, v]), y)
    assert post.posterior_log_loss_ <= obj(np.log(lik.bandwidth_.ravel()), False) + 1e-12
    # and the probabilities are closer to the known P(y | u, v) on fresh data
    ut, vt, _, pt = _irrelevant_cluster_problem(2000, seed=2)
    err_lik = np.mean(np.abs(lik.predict_proba(ut, vt) - pt))
    err_post = np.mean(np.abs(post.predict_proba(ut, vt) - pt))
    assert err_post < 0.8 * err_lik


def test_labels_independent_of_inputs_give_the_prior():
    rng = np.random.default_rng(4)
    n = 400
    u, v = rng.normal(0, 10, (n, 1)), rng.normal(0, 10, (n, 1))
    y = rng.random(n) < 0.7
    m = KDEBayesClassifier(state=_one_dim("u"), action=_one_dim("v"), shared_bandwidth=True,
                           criterion="posterior").fit(u, v, y)
    p = m.predict_proba(rng.normal(0, 10, (200, 1)), rng.normal(0, 10, (200, 1)))
    assert np.all(np.abs(p - m.priors_[1]) < 0.05)


def test_criterion_option_validation_fixed_bandwidth_and_round_trip(tmp_path):
    with pytest.raises(ValueError, match="criterion"):
        KDEBayesClassifier(criterion="brier")
    d = make_regrasp_data(120, seed=6)
    fixed = KDEBayesClassifier(criterion="posterior", bandwidth=[3.0, 6.0]).fit(
        d.s, d.a, d.grasped)
    np.testing.assert_allclose(fixed.bandwidth_, [[3.0, 6.0], [3.0, 6.0]])
    m = KDEBayesClassifier(criterion="posterior").fit(d.s, d.a, d.grasped)
    assert m.bandwidth_.shape == (2, 2) and m.converged_.all()
    save_model(m, tmp_path / "clf")
    m2 = load_model(tmp_path / "clf")
    assert m2.criterion == "posterior"
    assert m2.posterior_log_loss_ == pytest.approx(m.posterior_log_loss_)
    np.testing.assert_allclose(m2.predict_proba(d.s, d.a), m.predict_proba(d.s, d.a))
