"""Errors and input validators of the regrasp models (paper 000)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class RegraspModelError(Exception):
    """Base error of regrasp_cell.regrasp."""


class NotFittedError(RegraspModelError):
    """A query was made on a model that has not been fitted (or loaded)."""


class FitError(RegraspModelError):
    """Fitting failed (no data, one class only, degenerate data)."""


def as_matrix(field: str, value: object, n_cols: int, *, min_rows: int = 1) -> np.ndarray:
    """Return `value` as a finite float64 (n, n_cols) array; a single row may be 1-D.

    Raises ValueError naming `field` for wrong shapes, NaN or inf.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{field}: not a numeric array ({exc})") from None
    if arr.ndim == 1 and arr.shape[0] == n_cols:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != n_cols:
        raise ValueError(f"{field}: expected shape (n, {n_cols}), got {arr.shape}")
    if arr.shape[0] < min_rows:
        raise ValueError(f"{field}: expected at least {min_rows} rows, got {arr.shape[0]}")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(f"{field}: non-finite value {arr[row, col]} at row {row}, column {col}")
    return arr


def check_ranges(
    field: str,
    arr: np.ndarray,
    names: Sequence[str],
    lows: Sequence[float],
    highs: Sequence[float],
    tol: float = 1e-9,
) -> None:
    """Raise ValueError naming `field` and the coordinate if a column leaves [low, high]."""
    for j, (name, lo, hi) in enumerate(zip(names, lows, highs, strict=True)):
        col = arr[:, j]
        out = (col < lo - tol) | (col > hi + tol)
        if out.any():
            i = int(np.argmax(out))
            raise ValueError(
                f"{field}: coordinate {name} = {col[i]} at row {i} is outside [{lo}, {hi}]"
            )


def as_labels(field: str, value: object, n: int) -> np.ndarray:
    """Return `value` as a bool vector of length n (accepts bool or 0/1)."""
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(f"{field}: expected shape ({n},), got {arr.shape}")
    if arr.dtype != bool:
        try:
            num = arr.astype(np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{field}: expected booleans or 0/1") from None
        if not np.all((num == 0) | (num == 1)):
            raise ValueError(f"{field}: expected booleans or 0/1, got other values")
        arr = num.astype(bool)
    return arr
