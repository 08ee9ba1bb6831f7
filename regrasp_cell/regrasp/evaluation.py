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
