"""Acquisition functions: expected improvement and its unscented version (paper 003, 3.3.2).

Everything here maximizes (the grasp metric is a quality to be made large). The unscented
transform follows eq. 3: for an input-noise Gaussian N(x, Sigma_x) in d dimensions the 2d + 1
sigma points are x0 = x and x+-i = x +- (sqrt((d + kappa) Sigma_x))_i, with weights
w0 = kappa / (d + kappa) and wi = 1 / (2 (d + kappa)); the matrix square root is the lower
Cholesky factor and ``( )_i`` its i-th column. Unscented EI is sum_i w_i EI(x_i) (Nogueira et al.
2016), the unscented posterior mean sum_i w_i mu(x_i).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from .gp import GaussianProcess

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _phi(z: np.ndarray) -> np.ndarray:
    return _INV_SQRT_2PI * np.exp(-0.5 * z * z)


def expected_improvement(mean: np.ndarray, std: np.ndarray, y_best: float,
                         xi: float = 0.0) -> np.ndarray:
    """EI of a Gaussian N(mean, std^2) over ``y_best + xi`` (maximization):
    E[max(f - y_best - xi, 0)] = (mean - y_best - xi) Phi(z) + std phi(z)."""
    mean = np.asarray(mean, dtype=float)
    std = np.asarray(std, dtype=float)
    if np.any(std < 0):
        raise ValueError("std must be non-negative")
    imp = mean - y_best - xi
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(std > 0, imp / np.where(std > 0, std, 1.0), 0.0)
    ei = np.where(std > 0, imp * ndtr(z) + std * _phi(z), np.maximum(imp, 0.0))
    return np.maximum(ei, 0.0)


def _ei_and_grad(mean: np.ndarray, var: np.ndarray, dmean: np.ndarray | None,
                 dvar: np.ndarray | None, y_best: float, xi: float
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    std = np.sqrt(var)
    imp = mean - y_best - xi
    z = imp / std
    cdf, pdf = ndtr(z), _phi(z)
    ei = np.maximum(imp * cdf + std * pdf, 0.0)
    if dmean is None or dvar is None:
        return ei, None
    # dEI/dmean = Phi(z), dEI/dstd = phi(z), dstd = dvar / (2 std)
    grad = cdf[:, None] * dmean + (pdf / (2.0 * std))[:, None] * dvar
    return ei, grad


def sigma_points(x: np.ndarray, Sigma_x: np.ndarray, kappa: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Sigma points (2d + 1, d) and weights (2d + 1,) of N(x, Sigma_x), eq. 3.

    Order: x0, then x+1, x-1, x+2, x-2, ... The weighted mean of the points is x and their
    weighted covariance is Sigma_x exactly.
    """
    x = np.asarray(x, dtype=float)
    offsets, weights = sigma_offsets(Sigma_x, kappa, x.shape[-1])
    return x[None, :] + offsets, weights


def sigma_offsets(Sigma_x: np.ndarray, kappa: float, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (2d + 1, d) from the mean and weights of the sigma points of eq. 3."""
    S = np.asarray(Sigma_x, dtype=float)
    if S.shape != (d, d):
        raise ValueError(f"Sigma_x must be ({d}, {d}), got shape {S.shape}")
    if not np.allclose(S, S.T):
        raise ValueError("Sigma_x must be symmetric")
    if not (kappa > -d):
        raise ValueError(f"kappa must exceed -d = {-d}, got {kappa}")
    try:
        root = np.linalg.cholesky((d + kappa) * S)
    except np.linalg.LinAlgError:
        evals, evecs = np.linalg.eigh((d + kappa) * S)
        if np.any(evals < -1e-12 * max(1.0, float(np.abs(evals).max()))):
            raise ValueError("Sigma_x must be positive semi-definite") from None
        root = evecs * np.sqrt(np.clip(evals, 0.0, None))
    offsets = np.zeros((2 * d + 1, d))
    offsets[1::2] = root.T
    offsets[2::2] = -root.T
    weights = np.full(2 * d + 1, 1.0 / (2.0 * (d + kappa)))
    weights[0] = kappa / (d + kappa)
    return offsets, weights


def unscented_expected_improvement(gp: GaussianProcess, X: np.ndarray, Sigma_x: np.ndarray,
                                   y_best: float, *, kappa: float = 1.0, xi: float = 0.0
                                   ) -> np.ndarray:
    """Unscented EI at each row of ``X`` (m, d): sum_i w_i EI(x_i) over the sigma points of
    N(x, Sigma_x); ``y_best``, ``xi`` and the result are in the units of ``y``."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    offsets, w = sigma_offsets(Sigma_x, kappa, X.shape[1])
    P = (X[:, None, :] + offsets[None, :, :]).reshape(-1, X.shape[1])
    mean, std = gp.predict(P, return_std=True)
    ei = expected_improvement(mean, std, y_best, xi).reshape(X.shape[0], -1)
    return ei @ w


def unscented_posterior_mean(gp: GaussianProcess, X: np.ndarray, Sigma_x: np.ndarray, *,
                             kappa: float = 1.0) -> np.ndarray:
    """Unscented expected outcome sum_i w_i mu(x_i) at each row of ``X`` (m, d)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    offsets, w = sigma_offsets(Sigma_x, kappa, X.shape[1])
    P = (X[:, None, :] + offsets[None, :, :]).reshape(-1, X.shape[1])
    return gp.predict(P).reshape(X.shape[0], -1) @ w


class Acquisition:
    """EI or unscented EI of a fitted GP in its standardized output units, with the gradient
    with respect to the query point, for candidate scoring and L-BFGS-B polishing.

    ``offsets``/``weights`` = None gives plain EI; otherwise sigma-point offsets from
    ``sigma_offsets``. ``y_best`` is in original output units.
    """

    def __init__(self, gp: GaussianProcess, y_best: float, *, xi: float = 0.01,
                 offsets: np.ndarray | None = None, weights: np.ndarray | None = None) -> None:
        self.gp = gp
        self.z_best = float(gp.normalize_y_value(y_best))
        self.xi = xi
        self.offsets = offsets
        self.weights = weights

    def _points(self, X: np.ndarray) -> np.ndarray:
        if self.offsets is None:
            return X
        return (X[:, None, :] + self.offsets[None, :, :]).reshape(-1, X.shape[1])

    def value(self, X: np.ndarray) -> np.ndarray:
        """Acquisition at rows of ``X`` (m, d)."""
        X = np.atleast_2d(X)
        p = self.gp.posterior(self._points(X), normalized=True)
        ei, _ = _ei_and_grad(p.mean, p.var, None, None, self.z_best, self.xi)
        if self.offsets is None:
            return ei
        return ei.reshape(X.shape[0], -1) @ self.weights

    def value_unit(self, U: np.ndarray) -> np.ndarray:
        """Acquisition at rows of ``U`` (m, d) given in the GP's unit-cube coordinates."""
        mean, var, _, _ = self.gp.posterior_unit(self._points(U))
        ei, _ = _ei_and_grad(mean, var, None, None, self.z_best, self.xi)
        if self.offsets is None:
            return ei
        return ei.reshape(U.shape[0], -1) @ self.weights

    def value_and_grad_unit(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        """Acquisition and gradient at one point ``u`` (d,) in unit-cube coordinates (the
        sigma-point ``offsets`` must then be in unit-cube coordinates too)."""
        P = self._points(u[None, :])
        mean, var, dmean, dvar = self.gp.posterior_unit(P, gradient=True)
        ei, g = _ei_and_grad(mean, var, dmean, dvar, self.z_best, self.xi)
        if self.offsets is None:
            return float(ei[0]), g[0]
        return float(self.weights @ ei), self.weights @ g

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Acquisition and its gradient at one point ``x`` (d,)."""
        X = np.asarray(x, dtype=float)[None, :]
        p = self.gp.posterior(self._points(X), gradient=True, normalized=True)
        ei, g = _ei_and_grad(p.mean, p.var, p.dmean, p.dvar, self.z_best, self.xi)
        if self.offsets is None:
            return float(ei[0]), g[0]
        return float(self.weights @ ei), self.weights @ g
