"""Validation metrics (paper 000 V) against direct computation."""

import math

import numpy as np
import pytest

from regrasp_cell.regrasp import RHO_MM
from regrasp_cell.regrasp.evaluation import (
    accuracy,
    calibration_bins,
    calibration_test,
    error_histogram,
    holdout_split,
    mean_pose_error,
    paired_accuracy_difference,
    pose_errors,
    precision_recall,
)


def test_accuracy_hand_case():
    assert accuracy([True, False, True, False], [0.9, 0.2, 0.4, 0.5]) == 0.5


def test_pose_error_is_sqrt_of_ds():
    pred = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [0.0, 0.0, math.pi]])
    true = np.zeros((3, 3))
    np.testing.assert_allclose(pose_errors(pred, true), [0.0, 5.0, 2 * RHO_MM])
    assert mean_pose_error(pred, true) == pytest.approx((5.0 + 2 * RHO_MM) / 3)


def test_calibration_bins_against_loop():
    rng = np.random.default_rng(0)
    p = rng.uniform(size=500)
    y = rng.uniform(size=500) < p
    cal = calibration_bins(y, p, n_bins=4)
    for b in range(4):
        lo, hi = b / 4, (b + 1) / 4
        sel = (p >= lo) & ((p < hi) if b < 3 else (p <= hi))
        assert cal.counts[b] == sel.sum()
        assert cal.fraction_grasped[b] == pytest.approx(y[sel].mean())
        assert cal.mean_predicted[b] == pytest.approx(p[sel].mean())


def test_precision_recall_against_direct_count():
    rng = np.random.default_rng(1)
    p = rng.uniform(size=200)
    y = rng.uniform(size=200) < p
    pr = precision_recall(y, p)
    for t in (0.3, 0.6):
        i = np.searchsorted(pr.thresholds, t)
        thr = pr.thresholds[i]
        pos = p >= thr
        assert pr.precision[i] == pytest.approx((y & pos).sum() / pos.sum())
        assert pr.recall[i] == pytest.approx((y & pos).sum() / y.sum())
    assert 0.5 < pr.average_precision <= 1.0


def test_error_histogram_and_split():
    e = np.array([0.5, 1.5, 2.5, 9.0, 3.9])
    h = error_histogram(e, bin_width_mm=2.0)
    np.testing.assert_array_equal(h.counts, [2, 2, 0, 0, 1])
    np.testing.assert_allclose(h.cumulative_fraction, [0.4, 0.8, 0.8, 0.8, 1.0])
    tr, te = holdout_split(3304, n_test=1000, rng=np.random.default_rng(0))
    assert len(te) == 1000 and len(tr) == 2304 and not set(tr) & set(te)
    with pytest.raises(ValueError, match="p_grasped"):
        accuracy([True], [1.5])
    with pytest.raises(ValueError, match="n_test"):
        holdout_split(10, n_test=10, rng=np.random.default_rng(0))


def test_paired_difference_of_a_model_with_itself_is_exactly_zero():
    rng = np.random.default_rng(0)
    y = rng.random(300) < 0.6
    p = rng.random(300)
    d = paired_accuracy_difference(y, p, p, rng=rng)
    assert d.difference == d.low == d.high == 0.0


def test_paired_difference_interval_covers_a_known_gap():
    # A is right on 90 % of 1000 trials, B on 80 %: the difference is 0.10 and the 95 %
    # interval (paired bootstrap) is about +- 2 sqrt(var/n) around it
    rng = np.random.default_rng(1)
    y = np.ones(1000, dtype=bool)
    a = (np.arange(1000) % 10 != 0).astype(float)       # 900 right
    b = (np.arange(1000) % 5 != 0).astype(float)        # 800 right, wrong where A is too
    d = paired_accuracy_difference(y, a, b, rng=rng)
    assert d.difference == pytest.approx(0.10)
    half = 1.96 * np.sqrt(0.1 * 0.9 / 1000)             # delta is 0/1 with mean 0.1
    assert d.low == pytest.approx(0.10 - half, abs=0.006)
    assert d.high == pytest.approx(0.10 + half, abs=0.006)
    with pytest.raises(ValueError, match="p_b"):
        paired_accuracy_difference(y, a, b[:10], rng=rng)


def test_calibration_test_separates_calibrated_from_overconfident():
    rng = np.random.default_rng(2)
    p = rng.random(2000)
    y_calibrated = rng.random(2000) < p
    y_coin = rng.random(2000) < 0.5                      # p says more than the coin knows
    ok = calibration_test(y_calibrated, p, rng=rng)
    bad = calibration_test(y_coin, p, rng=rng)
    assert ok.p_value > 0.05 and ok.ece < ok.ece_if_calibrated_p95
    assert bad.p_value < 0.001 and bad.ece > 0.2


def test_calibration_test_ece_equals_the_binned_one():
    rng = np.random.default_rng(3)
    p = rng.random(500)
    y = rng.random(500) < p ** 2
    t = calibration_test(y, p, rng=rng, n_bins=7)
    assert t.ece == pytest.approx(calibration_bins(y, p, 7).expected_calibration_error())
