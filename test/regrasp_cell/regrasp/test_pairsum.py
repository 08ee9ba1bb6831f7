"""Streamed (O(N) memory) CV objectives against the dense reference (issue 21)."""

import math

import numpy as np
import pytest
from scipy.special import logsumexp

from regrasp_cell.regrasp.bandwidth import (
    DENSE,
    PAIRS,
    ConditionalLooLikelihood,
    ConditionalLSCV,
    LooLikelihood,
    LooPosteriorLogLoss,
)
from regrasp_cell.regrasp.kernels import (
    action_group,
    column_slices,
    log_norm,
    per_coordinate,
    plain_gaussian,
    sqdist,
    state_group,
)
from regrasp_cell.regrasp.pairsum import PairSums, query_subset
from regrasp_cell.regrasp.synthetic import make_regrasp_data

from .gradient_check import assert_gradient_matches_finite_differences

PAPER = (state_group(), action_group())
PER_COORD = per_coordinate(PAPER)
REL = 1e-10
"""Streamed and dense sums agree to rounding: far inside the 1e-6 the issue asks."""

# per-coordinate bandwidths of an in-hand fit (x, y, theta, d, z, alpha), x and alpha wider
# than their data range
H_FIT = np.array([1487.0, 1.9, 2.1, 2.6, 16.0, 737.0])


def _data(n, seed=3):
    d = make_regrasp_data(n, seed=seed)
    return d, np.hstack([d.s, d.a])


def _both(make, u):
    dense, pairs = make(DENSE), make(PAIRS)
    vd, gd = dense(u)
    vp, gp = pairs(u)
    assert vp == pytest.approx(vd, rel=REL)
    np.testing.assert_allclose(gp, gd, rtol=REL, atol=REL * np.max(np.abs(gd)))
    assert pairs(u, False) == pytest.approx(vp, rel=1e-14)


@pytest.mark.parametrize("groups, h", [
    (PAPER, [2.5, 6.0]),
    (PER_COORD, H_FIT),
    (PER_COORD, [3.0, 3.0, 1e4, 5.0, 5.0, 1e4]),      # theta's von Mises nearly flat
    (plain_gaussian(PAPER), [2.0, 2.5, 0.15, 4.0, 4.0, 0.2]),
])
def test_loo_likelihood_pairs_equal_dense(groups, h):
    _, X = _data(300)
    _both(lambda engine: LooLikelihood(groups, X, engine=engine, block_rows=64),
          np.log(np.asarray(h, dtype=float)))


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("groups, h", [(PAPER, [2.5, 6.0]), (PER_COORD, H_FIT)])
def test_posterior_log_loss_pairs_equal_dense(groups, h, shared):
    d, X = _data(400)
    h = np.asarray(h, dtype=float)
    u = np.log(h if shared else np.concatenate([h, 1.3 * h]))
    _both(lambda engine: LooPosteriorLogLoss(groups, X, d.grasped, shared=shared,
                                             engine=engine, block_rows=97), u)


def test_conditional_objectives_pairs_equal_dense():
    d, X = _data(250)
    g = d.grasped
    yg, xg = (state_group(),), PAPER
    u = np.log([3.0, 4.0, 3.0])
    _both(lambda engine: ConditionalLooLikelihood(yg, xg, d.s_next[g], X[g], engine=engine), u)
    _both(lambda engine: ConditionalLSCV(yg, xg, d.s_next[g], X[g], engine=engine,
                                         block_rows=37), u)
    up = np.log([2.0, 2.5, 0.2, 3.0, 3.0, 0.3, 8.0, 6.0, 0.4])
    _both(lambda engine: ConditionalLSCV(plain_gaussian(yg), plain_gaussian(xg), d.s_next[g],
                                         X[g], engine=engine, block_rows=50), up)


def test_streamed_gradients_match_finite_differences():
    d, X = _data(120)
    assert_gradient_matches_finite_differences(
        LooPosteriorLogLoss(PER_COORD, X, d.grasped, query_rows=50), np.log(np.tile(H_FIT, 2)),
        atol=1e-9)
    assert_gradient_matches_finite_differences(
        ConditionalLSCV((state_group(),), PAPER, d.s_next, X, block_rows=17),
        np.log([3.0, 4.0, 3.0]), atol=1e-9)


def test_row_sums_match_logsumexp_with_far_and_excluded_centres():
    """A query far from every centre (each term under e^-700, below the smallest double) keeps
    its sum: the log-sum-exp starts from the row's own largest term."""
    _, X = _data(60)
    Q = np.vstack([X[:5], X[5] + [1e3, 0, 0, 0, 0, 0]])
    exclude = np.array([0, 1, -1, 3, -1, -1])
    h = np.array([2.0, 6.0])
    log_sum, mean_d = PairSums(PAPER, Q, X, exclude).log_sums(h)
    D = [sqdist(g, Q[:, sl], X[:, sl]) for g, sl in zip(PAPER, column_slices(PAPER),
                                                         strict=True)]
    E = -(D[0] / (2 * h[0] ** 2) + D[1] / (2 * h[1] ** 2))
    for r, k in enumerate(exclude):
        if k >= 0:
            E[r, k] = -np.inf
    np.testing.assert_allclose(log_sum, logsumexp(E, axis=1), rtol=1e-12)
    P = np.exp(E - logsumexp(E, axis=1, keepdims=True))
    np.testing.assert_allclose(mean_d, np.column_stack([(P * Dg).sum(axis=1) for Dg in D]),
                               rtol=1e-9)


def test_query_rows_average_the_subset_rows_against_every_centre():
    _, X = _data(200)
    h = np.array([2.5, 6.0])
    sub = LooLikelihood(PAPER, X, query_rows=40, seed=7)
    rows = query_subset(200, 40, 7)
    assert rows.size == 40 and np.array_equal(sub.rows, rows)
    D = [sqdist(g, X[rows][:, sl], X[:, sl]) for g, sl in zip(PAPER, column_slices(PAPER),
                                                               strict=True)]
    E = -(D[0] / (2 * h[0] ** 2) + D[1] / (2 * h[1] ** 2))
    E[np.arange(40), rows] = -np.inf
    lnorm = sum(log_norm(g, hg)[0] for g, hg in zip(PAPER, h, strict=True))
    expected = -(logsumexp(E, axis=1).mean() - math.log(199) - lnorm)
    assert sub(np.log(h), False) == pytest.approx(expected, rel=1e-12)
    assert LooLikelihood(PAPER, X, query_rows=200)(np.log(h), False) == pytest.approx(
        LooLikelihood(PAPER, X)(np.log(h), False), rel=1e-14)


def test_bad_engine_and_dense_subset_are_refused():
    _, X = _data(20)
    with pytest.raises(ValueError, match="engine"):
        LooLikelihood(PAPER, X, engine="sparse")
    with pytest.raises(ValueError, match="query_rows"):
        LooLikelihood(PAPER, X, engine=DENSE, query_rows=5)
    with pytest.raises(ValueError, match="query_rows"):
        LooLikelihood(PAPER, X, query_rows=1)
