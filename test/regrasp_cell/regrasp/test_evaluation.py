"""Validation metrics (paper 000 V) against direct computation."""

import math

import numpy as np
import pytest

from regrasp_cell.regrasp import RHO_MM
from regrasp_cell.regrasp.evaluation import (
    accuracy,
    calibration_bins,
    error_histogram,
    holdout_split,
    mean_pose_error,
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
