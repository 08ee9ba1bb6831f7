"""Gaussian process regression for Bayesian optimisation (paper 003, section 3.3.1).

Matern 5/2 kernel with one length scale per input dimension (ARD), a signal variance and a
Gaussian noise variance. Inputs are mapped to the unit cube (by given bounds or by the data's
range), outputs are standardized; hyperparameters maximize the log marginal likelihood with
analytic gradients (L-BFGS-B), from a warm start plus a few seeded random restarts.

Hand-written rather than scikit-learn's ``GaussianProcessRegressor`` because one BO step must fit
and be queried in a few milliseconds: measured here at 50 observations, single thread, a
scikit-learn fit (one restart) takes about 100 ms CPU and a one-point prediction 350 us, against
13 ms (cold, same likelihood optimum) and 55 us here; it also has no gradient of the posterior
with respect to the query point, which the acquisition polish needs. The tests check this GP
against scikit-learn at equal hyperparameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve, lapack
from scipy.optimize import minimize

from .errors import NotFittedError

SQRT5 = math.sqrt(5.0)
LOG_2PI = math.log(2.0 * math.pi)
_JITTER = 1e-10


def _cholesky(K: np.ndarray) -> tuple[np.ndarray, int]:
    """Lower Cholesky factor via LAPACK directly (numpy's wrapper costs twice as much at n=50)."""
    L, info = lapack.dpotrf(K, lower=1, clean=1)
    return L, int(info)


def _cho_inverse(L: np.ndarray) -> np.ndarray:
    """Symmetric inverse of ``L @ L.T`` from its Cholesky factor (LAPACK dpotri)."""
    Li, _ = lapack.dpotri(L, lower=1)  # lower triangle; the upper one stays zero (clean=1)
    S = Li + Li.T
    S.flat[:: S.shape[0] + 1] *= 0.5
    return S


@dataclass(frozen=True)
class Posterior:
    """Posterior of the latent function at query points, in the units of ``y``.

    ``dmean``/``dvar`` are the derivatives with respect to the query point (shape (m, d)), present
    only when asked for.
    """

    mean: np.ndarray
    var: np.ndarray
    dmean: np.ndarray | None = None
    dvar: np.ndarray | None = None

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var)


class GaussianProcess:
    """GP regression, Matern 5/2 ARD kernel, hyperparameters by maximum marginal likelihood.

    Parameters (all keyword-only; hyperparameter values and bounds are in normalized units:
    inputs in the unit cube, outputs standardized to zero mean and unit variance):

    - ``x_bounds``: (d, 2) box used to normalize inputs; ``None`` uses the training data's range.
    - ``length_scale``, ``signal_variance``, ``noise_variance``: initial values (or the fixed
      values when ``optimize=False``).
    - ``length_scale_bounds``, ``signal_variance_bounds``, ``noise_variance_bounds``: search box.
    - ``n_restarts``: random restarts besides the warm start, each the most likely of
      ``screen`` log-uniform draws in the bounds.
    - ``maxiter`` / ``restart_maxiter``: L-BFGS-B iterations from the warm start / a restart.
    - ``optimize``: fit hyperparameters; ``False`` keeps the given values.
    - ``normalize_y``: standardize outputs (mean and population std); else only centre them.
    - ``seed``: seed of the restart generator.

    Learned state: ``theta_`` (log of length scales, signal variance, noise variance, normalized
    units), ``length_scale_`` (original input units), ``signal_variance_`` and
    ``noise_variance_`` (original output units), ``log_marginal_likelihood_value_``.
    """

    def __init__(
        self,
        *,
        x_bounds: np.ndarray | None = None,
        length_scale: float | np.ndarray = 0.3,
        signal_variance: float = 1.0,
        noise_variance: float = 1e-4,
        length_scale_bounds: tuple[float, float] = (1e-2, 1e1),
        signal_variance_bounds: tuple[float, float] = (5e-2, 2e1),
        noise_variance_bounds: tuple[float, float] = (1e-6, 0.5),
        n_restarts: int = 2,
        screen: int = 8,
        optimize: bool = True,
        normalize_y: bool = True,
        maxiter: int = 60,
        restart_maxiter: int = 60,
        seed: int = 0,
    ) -> None:
        self.x_bounds = x_bounds
        self.length_scale = length_scale
        self.signal_variance = signal_variance
        self.noise_variance = noise_variance
        self.length_scale_bounds = length_scale_bounds
        self.signal_variance_bounds = signal_variance_bounds
        self.noise_variance_bounds = noise_variance_bounds
        self.n_restarts = n_restarts
        self.screen = screen
        self.optimize = optimize
        self.normalize_y = normalize_y
        self.maxiter = maxiter
        self.restart_maxiter = restart_maxiter
        self.seed = seed

    # ------------------------------------------------------------------ fitting
    def fit(self, X: np.ndarray, y: np.ndarray, *, warm_start: np.ndarray | None = None
            ) -> GaussianProcess:
        """Fit to inputs ``X`` (n, d) and outputs ``y`` (n,); ``warm_start`` is a previous
        ``theta_`` to start the likelihood search from."""
        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float)
        if X.ndim != 2 or X.shape[0] < 1:
            raise ValueError(f"X must be a non-empty (n, d) array, got shape {X.shape}")
        if y.shape != (X.shape[0],):
            raise ValueError(f"y must have shape ({X.shape[0]},), got {y.shape}")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
            raise ValueError("X and y must be finite (got NaN or inf)")
        n, d = X.shape
        if self.x_bounds is None:
            lo, hi = X.min(axis=0), X.max(axis=0)
        else:
            b = np.asarray(self.x_bounds, dtype=float)
            if b.shape != (d, 2) or np.any(b[:, 1] <= b[:, 0]):
                raise ValueError(f"x_bounds must be (d, 2) with low < high, got {b.tolist()}")
            lo, hi = b[:, 0], b[:, 1]
        scale = np.where(hi - lo > 0, hi - lo, 1.0)
        self.x_offset_ = lo
        self.x_scale_ = scale
        self.y_mean_ = float(y.mean())
        std = float(y.std()) if self.normalize_y else 1.0
        self.y_std_ = std if std > 0 else 1.0
        self.X_train_ = X
        self.y_train_ = y
        self._U = (X - lo) / scale
        self._z = (y - self.y_mean_) / self.y_std_
        diff = self._U[:, None, :] - self._U[None, :, :]
        self._D2 = np.ascontiguousarray(np.moveaxis(diff * diff, 2, 0))  # (d, n, n)

        ls0 = np.broadcast_to(np.asarray(self.length_scale, dtype=float), (d,))
        theta0 = np.log(np.concatenate([ls0, [self.signal_variance, self.noise_variance]]))
        lb = np.log([self.length_scale_bounds[0]] * d
                    + [self.signal_variance_bounds[0], self.noise_variance_bounds[0]])
        ub = np.log([self.length_scale_bounds[1]] * d
                    + [self.signal_variance_bounds[1], self.noise_variance_bounds[1]])
        self._lb, self._ub = lb, ub
        if self.optimize and n >= 2:
            theta = self._optimize(theta0 if warm_start is None else np.asarray(warm_start))
        else:
            theta = theta0
        self._set_theta(theta)
        return self

    def _optimize(self, start: np.ndarray) -> np.ndarray:
        """L-BFGS-B on the negative log marginal likelihood from ``start`` and from
        ``n_restarts`` random points, each the most likely of ``screen`` log-uniform draws
        (screening costs one likelihood evaluation per draw, a full search about thirty)."""
        lb, ub = self._lb, self._ub
        starts = [np.clip(start, lb, ub)]
        if self.n_restarts > 0:
            rng = np.random.default_rng([self.seed, self._z.shape[0]])
            draws = rng.uniform(lb, ub, size=(self.screen * self.n_restarts, lb.shape[0]))
            nll = np.array([self._nll(t) for t in draws])
            starts += list(draws[np.argsort(nll)[: self.n_restarts]])
        best_theta, best_nll = starts[0], np.inf
        for j, t0 in enumerate(starts):
            it = self.maxiter if j == 0 else self.restart_maxiter
            res = minimize(self._nll_and_grad, t0, jac=True, method="L-BFGS-B",
                           bounds=list(zip(lb, ub, strict=True)),
                           options={"maxiter": it, "ftol": 1e-6, "gtol": 1e-4})
            if np.isfinite(res.fun) and res.fun < best_nll:
                best_theta, best_nll = res.x, float(res.fun)
        return np.asarray(best_theta, dtype=float)

    def _nll(self, theta: np.ndarray) -> float:
        s2, noise = math.exp(theta[-2]), math.exp(theta[-1])
        n = self._z.shape[0]
        r, e, _ = self._kernel_parts(theta)
        s = SQRT5 * r
        K = s2 * (1.0 + s + s * s / 3.0) * e
        K.flat[:: n + 1] += noise + _JITTER
        L, info = _cholesky(K)
        if info != 0:
            return 1e25
        v = lapack.dtrtrs(L, self._z, lower=1)[0]
        return float(0.5 * v @ v + np.log(np.diag(L)).sum() + 0.5 * n * LOG_2PI)

    def _kernel_parts(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ls2 = np.exp(2.0 * theta[:-2])
        r2 = self._D2[0] / ls2[0]
        for k in range(1, ls2.shape[0]):
            r2 = r2 + self._D2[k] / ls2[k]
        r = np.sqrt(r2)
        e = np.exp(-SQRT5 * r)
        return r, e, ls2

    def _nll_and_grad(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        s2, noise = math.exp(theta[-2]), math.exp(theta[-1])
        n = self._z.shape[0]
        r, e, ls2 = self._kernel_parts(theta)
        s = SQRT5 * r
        Kf = s2 * (1.0 + s + s * s / 3.0) * e
        K = Kf.copy()
        K.flat[:: n + 1] += noise + _JITTER
        L, info = _cholesky(K)
        if info != 0:
            return 1e25, np.zeros_like(theta)
        Kinv = _cho_inverse(L)
        alpha = Kinv @ self._z
        nll = 0.5 * self._z @ alpha + np.log(np.diag(L)).sum() + 0.5 * n * LOG_2PI
        W = np.outer(alpha, alpha) - Kinv
        G = (5.0 / 3.0) * s2 * (1.0 + s) * e  # dK/dlog(l_k) = G * D2_k / l_k^2
        grad = np.empty_like(theta)
        grad[:-2] = -0.5 * np.einsum("kij,ij->k", self._D2, W * G) / ls2
        grad[-2] = -0.5 * np.einsum("ij,ij->", W, Kf)
        grad[-1] = -0.5 * noise * np.trace(W)
        return float(nll), grad

    def _set_theta(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=float)
        self.theta_ = theta
        s2, noise = math.exp(theta[-2]), math.exp(theta[-1])
        n = self._z.shape[0]
        self._ls = np.exp(theta[:-2])
        self._inv_ls = 1.0 / self._ls
        self._Ut = [np.ascontiguousarray(self._U[:, k]) for k in range(self._U.shape[1])]
        self._s2 = s2
        self._noise = noise
        r, e, _ = self._kernel_parts(theta)
        s = SQRT5 * r
        K = s2 * (1.0 + s + s * s / 3.0) * e
        K.flat[:: n + 1] += noise + _JITTER
        L, info = _cholesky(K)
        if info != 0:
            raise np.linalg.LinAlgError(f"kernel matrix not positive definite at theta={theta}")
        self.L_ = L
        self.alpha_ = cho_solve((L, True), self._z, check_finite=False)
        self.length_scale_ = self._ls * self.x_scale_
        self.signal_variance_ = s2 * self.y_std_**2
        self.noise_variance_ = noise * self.y_std_**2
        self.log_marginal_likelihood_value_ = -self._nll(theta)

    # ------------------------------------------------------------------ queries
    def _check_fitted(self) -> None:
        if not hasattr(self, "alpha_"):
            raise NotFittedError("GaussianProcess is not fitted; call fit(X, y) first")

    def log_marginal_likelihood(self, theta: np.ndarray | None = None,
                                eval_gradient: bool = False) -> float | tuple[float, np.ndarray]:
        """Log marginal likelihood of the standardized outputs at log-hyperparameters
        ``theta`` (default: the fitted ones), optionally with its gradient."""
        self._check_fitted()
        t = self.theta_ if theta is None else np.asarray(theta, dtype=float)
        if t.shape != self.theta_.shape:
            raise ValueError(f"theta must have shape {self.theta_.shape}, got {t.shape}")
        nll, g = self._nll_and_grad(t)
        return (-nll, -g) if eval_gradient else -nll

    def _validate_query(self, X: np.ndarray) -> np.ndarray:
        self._check_fitted()
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != self.X_train_.shape[1]:
            raise ValueError(f"X must be (m, {self.X_train_.shape[1]}), got shape {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("X must be finite (got NaN or inf)")
        return X

    def posterior(self, X: np.ndarray, *, gradient: bool = False,
                  normalized: bool = False) -> Posterior:
        """Latent posterior mean and variance at ``X`` (m, d) (noise excluded), optionally with
        derivatives in the original input units; ``normalized`` keeps standardized outputs."""
        X = self._validate_query(X)
        mean, var, dmean, dvar = self.posterior_unit((X - self.x_offset_) / self.x_scale_,
                                                     gradient=gradient)
        if gradient:
            dmean, dvar = dmean / self.x_scale_, dvar / self.x_scale_
        if normalized:
            return Posterior(mean, var, dmean, dvar)
        a = self.y_std_
        return Posterior(
            mean * a + self.y_mean_, var * a * a,
            None if dmean is None else dmean * a,
            None if dvar is None else dvar * a * a,
        )

    def posterior_unit(self, U: np.ndarray, *, gradient: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Unchecked fast path for the acquisition optimizer: inputs ``U`` (m, d) already in the
        unit-cube coordinates, outputs standardized; returns mean, var, dmean/du, dvar/du."""
        d = U.shape[1]
        diffs = [U[:, k:k + 1] - self._Ut[k] for k in range(d)]  # d x (m, n)
        r2 = (diffs[0] * self._inv_ls[0]) ** 2
        for k in range(1, d):
            r2 += (diffs[k] * self._inv_ls[k]) ** 2
        s = SQRT5 * np.sqrt(r2)
        e = np.exp(-s)
        Ks = self._s2 * (1.0 + s + s * s / 3.0) * e
        mean = Ks @ self.alpha_
        # var = s2 - |L^-1 k|^2 by triangular solves: backward stable, unlike k' K^-1 k with
        # the explicit inverse, which loses ~cond(K) * eps and makes EI gradients noisy
        V = lapack.dtrtrs(self.L_, Ks.T, lower=1)[0]
        var = np.maximum(self._s2 - np.einsum("nm,nm->m", V, V), 1e-12)
        if not gradient:
            return mean, var, None, None
        G = -(5.0 / 3.0) * self._s2 * (1.0 + s) * e  # dKs/du_k = G * diff_k / l_k^2
        KsKinv = lapack.dtrtrs(self.L_, V, lower=1, trans=1)[0].T  # K^-1 k, (m, n)
        GA = G * self.alpha_
        GB = G * KsKinv
        dmean = np.empty((U.shape[0], d))
        dvar = np.empty((U.shape[0], d))
        for k in range(d):
            c = self._inv_ls[k] ** 2
            dmean[:, k] = np.einsum("mn,mn->m", GA, diffs[k]) * c
            dvar[:, k] = -2.0 * c * np.einsum("mn,mn->m", GB, diffs[k])
        return mean, var, dmean, dvar

    def predict(self, X: np.ndarray, return_std: bool = False
                ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Posterior mean (and latent standard deviation) at ``X``, original output units."""
        p = self.posterior(X)
        return (p.mean, p.std) if return_std else p.mean

    def normalize_y_value(self, y: float | np.ndarray) -> float | np.ndarray:
        """Map an output value into the model's standardized units."""
        self._check_fitted()
        return (np.asarray(y, dtype=float) - self.y_mean_) / self.y_std_
