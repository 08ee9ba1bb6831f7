"""Validation figures of paper 000, section V, from arrays.

Table I: classification accuracy; Table II: mean pose error sqrt(D_s) in mm; Fig. 5: calibration
bins; Fig. 6: precision-recall; Figs. 7-8: error histogram and cumulative histogram.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from sklearn.metrics import average_precision_score, precision_recall_curve

from .errors import as_labels, as_matrix
from .kernels import RHO_MM


def holdout_split(n: int, *, n_test: int | None = 1000, test_fraction: float | None = None,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random hold-out (the paper: 1000 test trials); returns (train_idx, test_idx)."""
    if test_fraction is not None:
        if not 0.0 < test_fraction < 1.0:
            raise ValueError(f"test_fraction: expected in (0, 1), got {test_fraction}")
        n_test = round(n * test_fraction)
    if n_test is None or not 0 < n_test < n:
        raise ValueError(f"n_test: expected 0 < n_test < {n}, got {n_test}")
    perm = rng.permutation(n)
    return np.sort(perm[n_test:]), np.sort(perm[:n_test])


def _probs(field: str, p: object, n: int | None = None) -> np.ndarray:
    arr = as_matrix(field, np.asarray(p, dtype=np.float64).reshape(-1, 1), 1)[:, 0]
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{field}: expected {n} values, got {arr.shape[0]}")
    if np.any((arr < 0) | (arr > 1)):
        raise ValueError(f"{field}: probabilities must lie in [0, 1]")
    return arr


def accuracy(grasped: object, p_grasped: object, threshold: float = 0.5) -> float:
    """Table I: fraction of trials where (p >= threshold) equals the outcome."""
    p = _probs("p_grasped", p_grasped)
    y = as_labels("grasped", grasped, p.shape[0])
    return float(np.mean((p >= threshold) == y))


def pose_errors(s_pred: object, s_true: object, rho_mm: float = RHO_MM) -> np.ndarray:
    """sqrt(D_s(s_pred, s_true)) in mm per trial (Table II, Figs. 7-8)."""
    P = as_matrix("s_pred", s_pred, 3)
    T = as_matrix("s_true", s_true, 3)
    if P.shape != T.shape:
        raise ValueError(f"s_true: expected shape {P.shape} like s_pred, got {T.shape}")
    d2 = (P[:, 0] - T[:, 0]) ** 2 + (P[:, 1] - T[:, 1]) ** 2 \
        + 2.0 * rho_mm**2 * (1.0 - np.cos(P[:, 2] - T[:, 2]))
    return np.sqrt(d2)


def mean_pose_error(s_pred: object, s_true: object, rho_mm: float = RHO_MM) -> float:
    """Table II: mean sqrt(D_s) in mm."""
    return float(np.mean(pose_errors(s_pred, s_true, rho_mm)))


@dataclass
class Calibration:
    """Fig. 5: per probability bin, mean predicted p, observed grasp fraction, count."""

    edges: np.ndarray
    mean_predicted: np.ndarray
    fraction_grasped: np.ndarray
    counts: np.ndarray

    def expected_calibration_error(self) -> float:
        ok = self.counts > 0
        w = self.counts[ok] / self.counts.sum()
        return float(np.sum(w * np.abs(self.mean_predicted[ok] - self.fraction_grasped[ok])))


def calibration_bins(grasped: object, p_grasped: object, n_bins: int = 10) -> Calibration:
    """Bin predictions into equal-width bins on [0, 1]; empty bins give NaN."""
    p = _probs("p_grasped", p_grasped)
    y = as_labels("grasped", grasped, p.shape[0]).astype(np.float64)
    if n_bins < 1:
        raise ValueError(f"n_bins: expected >= 1, got {n_bins}")
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    idx = np.clip(np.digitize(p, edges[1:-1], right=False), 0, n_bins - 1)
    counts = np.bincount(idx, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mp = np.bincount(idx, weights=p, minlength=n_bins) / counts
        fy = np.bincount(idx, weights=y, minlength=n_bins) / counts
    return Calibration(edges, mp, fy, counts)


@dataclass
class PrecisionRecall:
    """Fig. 6: precision-recall curve of 'grasped' and its average precision."""

    precision: np.ndarray
    recall: np.ndarray
    thresholds: np.ndarray
    average_precision: float


def precision_recall(grasped: object, p_grasped: object) -> PrecisionRecall:
    p = _probs("p_grasped", p_grasped)
    y = as_labels("grasped", grasped, p.shape[0])
    prec, rec, thr = precision_recall_curve(y, p)
    return PrecisionRecall(prec, rec, thr, float(average_precision_score(y, p)))


@dataclass
class ErrorHistogram:
    """Figs. 7-8: counts per error bin and the cumulative fraction at each right edge."""

    edges: np.ndarray
    counts: np.ndarray
    cumulative_fraction: np.ndarray


def error_histogram(errors_mm: object, bin_width_mm: float = 2.0,
                    max_mm: float | None = None) -> ErrorHistogram:
    e = as_matrix("errors_mm", np.asarray(errors_mm, dtype=np.float64).reshape(-1, 1), 1)[:, 0]
    if np.any(e < 0):
        raise ValueError("errors_mm: errors must be non-negative")
    top = float(max_mm) if max_mm is not None else max(bin_width_mm,
                                                       math.ceil(e.max() / bin_width_mm)
                                                       * bin_width_mm)
    edges = np.arange(0.0, top + 0.5 * bin_width_mm, bin_width_mm)
    counts, _ = np.histogram(np.minimum(e, top), bins=edges)
    return ErrorHistogram(edges, counts, np.cumsum(counts) / e.shape[0])


@dataclass
class PairedDifference:
    """Accuracy of model A minus model B on the same test trials, with a paired bootstrap
    confidence interval (trials resampled together, so both models see the same draws)."""

    difference: float
    low: float
    high: float
    level: float


def paired_accuracy_difference(
    grasped: object, p_a: object, p_b: object, *, rng: np.random.Generator,
    n_boot: int = 2000, level: float = 0.95, threshold: float = 0.5,
) -> PairedDifference:
    """Paired bootstrap of acc(A) - acc(B) (the evidence that one model is at least as
    accurate as another: the interval's lower end)."""
    a = _probs("p_a", p_a)
    b = _probs("p_b", p_b, a.shape[0])
    y = as_labels("grasped", grasped, a.shape[0])
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: expected in (0, 1), got {level}")
    delta = ((a >= threshold) == y).astype(float) - ((b >= threshold) == y).astype(float)
    idx = rng.integers(0, delta.size, size=(n_boot, delta.size))
    boot = delta[idx].mean(axis=1)
    tail = 0.5 * (1.0 - level)
    lo, hi = np.quantile(boot, [tail, 1.0 - tail])
    return PairedDifference(float(delta.mean()), float(lo), float(hi), level)


@dataclass
class CalibrationTest:
    """Consistency-resampling test of calibration (Broecker & Smith 2007): the observed ECE
    against the ECEs of outcomes drawn from the predicted probabilities themselves."""

    ece: float
    ece_if_calibrated_p95: float
    p_value: float


def calibration_test(
    grasped: object, p_grasped: object, *, rng: np.random.Generator,
    n_bins: int = 10, n_resamples: int = 2000,
) -> CalibrationTest:
    """p_value = fraction of resamples (y* ~ Bernoulli(p)) whose ECE is at least the observed
    one; a small p_value means the probabilities are not calibrated."""
    p = _probs("p_grasped", p_grasped)
    ece = calibration_bins(grasped, p, n_bins).expected_calibration_error()
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    idx = np.clip(np.digitize(p, edges[1:-1], right=False), 0, n_bins - 1)
    sum_p = np.bincount(idx, weights=p, minlength=n_bins)
    y_star = rng.random((n_resamples, p.size)) < p
    # per-resample grasp counts per bin, by one matrix product with the bin indicator
    onehot = np.zeros((p.size, n_bins))
    onehot[np.arange(p.size), idx] = 1.0
    sum_y = y_star.astype(float) @ onehot
    ece_star = np.abs(sum_p - sum_y).sum(axis=1) / p.size
    return CalibrationTest(
        ece, float(np.quantile(ece_star, 0.95)), float(np.mean(ece_star >= ece - 1e-12))
    )
