"""P(s' | s, a, grasped) by kernel conditional density estimation (paper 000, III.C).

f(s'|s,a) = sum_i K^s_{h3}(s', s'_i) K^s_{h4}(s, s_i) K^a_{h5}(a, a_i) / sum_i K^s_{h4} K^a_{h5}
over the grasped trials (Hall, Racine & Li 2004).  Bandwidths (h3, h4, h5) by least-squares
cross-validation (the ISE of III.C, closed-form integral over s'); method="ml" uses the
leave-one-out conditional likelihood instead.  Large data sets are searched first on a random
subsample (warm_start_n), whose optimum scaled by (n_sub / N)^(1/(4+d)) starts the full search.
Above search_n trials the whole search runs on a seeded subsample of search_n trials and its
bandwidths are scaled the same way (the LSCV's quadratic term costs O(N^3) exactly; the
issue-21 measurements: a 2000-trial search at N = 8000 gave bandwidths within 5-10 %).

Note: the paper writes K^s_{h3}(s', s_i); the kernel is centred on the observed final pose s'_i.
Modes are found by mean-shift (exact fixed-point iteration of the Gaussian/von Mises mixture,
started from the highest-weight components); the mean of an angle is the circular mean.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np
from scipy.special import logsumexp

from .bandwidth import (
    ConditionalLooLikelihood,
    ConditionalLSCV,
    check_engine,
    engine_for,
    minimize_bandwidth,
    start_bandwidths,
)
from .classifier import validate_block
from .errors import FitError, NotFittedError, as_matrix
from .kernels import (
    RHO_MM,
    KernelGroup,
    column_slices,
    log_norm,
    plain_gaussian,
    sqdist,
    state_action_groups,
    total_dim,
)
from .pairsum import weighted_means


class ConditionalKDE:
    """Kernel conditional density P(s' | s, a, grasped) of paper 000, III.C.

    bandwidth_ holds (h3, h4, h5) in paper mode: s' group, then s and a groups; in
    plain_gaussian mode one bandwidth per coordinate in the same order (3 + 3 + 3).
    """

    MIN_TRIALS = 3
    """Grasped trials with a measured s' fit() needs (sufficiency.CONDITIONAL_MIN_TRIALS)."""

    def __init__(self, *, state: KernelGroup | None = None, action: KernelGroup | None = None,
                 rho_mm: float = RHO_MM, plain_gaussian: bool = False, method: str = "ls",
                 bandwidth: Sequence[float] | None = None, warm_start_n: int | None = 600,
                 seed: int = 0, max_iter: int = 100, block_rows: int = 512,
                 search_n: int | None = 3000, engine: str | None = None) -> None:
        """engine: the CV objectives' pair sums (bandwidth.ENGINES), or None: chosen per
        objective by bandwidth.engine_for, DENSE in process (twice as fast as PAIRS for the
        LSCV at 2000 trials, and at most search_n^2 in size) and PAIRS where the fit runs
        under a Ray executor that takes an objective of its size (rowblocks.RayBlocks), so
        that its row-block sums run there.  cv_engine_ says which the final search used."""
        self.state = state
        self.action = action
        self.rho_mm = rho_mm
        self.plain_gaussian = plain_gaussian
        self.method = method
        self.bandwidth = bandwidth
        self.warm_start_n = warm_start_n
        self.seed = seed
        self.max_iter = max_iter
        self.block_rows = block_rows
        self.search_n = search_n
        self.engine = engine

    def _blocks(self) -> tuple[KernelGroup, KernelGroup]:
        return state_action_groups(self.state, self.action, self.rho_mm)

    def _groups(self):
        st, ac = self._blocks()
        if self.plain_gaussian:
            return plain_gaussian([st]), plain_gaussian([st, ac])
        return (st,), (st, ac)

    def _condition(self, s: object, a: object) -> np.ndarray:
        st, ac = self._blocks()
        S = validate_block("s", s, st)
        A = validate_block("a", a, ac)
        if S.shape[0] != A.shape[0]:
            raise ValueError(f"a: expected {S.shape[0]} rows like s, got {A.shape[0]}")
        return np.hstack([S, A])

    def cv_objective(self, Y: np.ndarray, X: np.ndarray
                     ) -> ConditionalLSCV | ConditionalLooLikelihood:
        """The CV objective fit minimises for method on s' rows Y given conditions X (s, then
        a): its engine self.engine, or engine_for's for its size where it is built."""
        yg, xg = self._groups()
        kind = ConditionalLSCV if self.method == "ls" else ConditionalLooLikelihood
        engine = self.engine if self.engine is not None else engine_for(
            kind.pairs_per_evaluation(X.shape[0], self.block_rows))
        return kind(yg, xg, Y, X, block_rows=self.block_rows, engine=engine)

    def fit(self, s: object, a: object, s_next: object) -> ConditionalKDE:
        """Fit on grasped trials: initial states s, actions a, final states s_next."""
        t0 = time.perf_counter()
        if self.method not in ("ls", "ml"):
            raise ValueError(f"method: expected 'ls' or 'ml', got {self.method!r}")
        if self.engine is not None:
            check_engine(self.engine)
        if np.asarray(s, dtype=object).size == 0:
            raise FitError("fit: no data")
        X = self._condition(s, a)
        st, _ = self._blocks()
        Y = validate_block("s_next", s_next, st)
        if Y.shape[0] != X.shape[0]:
            raise ValueError(f"s_next: expected {X.shape[0]} rows like s, got {Y.shape[0]}")
        n = X.shape[0]
        if n < self.MIN_TRIALS:
            raise FitError(f"fit: need at least {self.MIN_TRIALS} grasped trials, got {n}")
        yg, xg = self._groups()
        n_bw = len(yg) + len(xg)
        d = total_dim(yg) + total_dim(xg)
        nfev = 0
        objective = math.nan
        success = True
        if self.bandwidth is not None:
            bw = np.asarray(self.bandwidth, dtype=np.float64)
            if bw.shape != (n_bw,) or not np.all(np.isfinite(bw)) or np.any(bw <= 0):
                raise ValueError(f"bandwidth: expected {n_bw} positive values, got "
                                 f"{np.asarray(self.bandwidth).tolist()}")
            given = self.cv_objective(Y, X)
            objective, engine = float(given(np.log(bw), False)), given.engine
        elif self.search_n is not None and n > self.search_n:
            rows = np.sort(np.random.default_rng(self.seed).choice(n, size=self.search_n,
                                                                   replace=False))
            sub = ConditionalKDE(**{**self._params(), "search_n": None}).fit(
                X[rows, :st.dim], X[rows, st.dim:], Y[rows])
            bw = sub.bandwidth_ * (self.search_n / n) ** (1.0 / (4.0 + d))
            nfev, objective, success = sub.n_evaluations_, sub.cv_score_, sub.converged_
            engine = sub.cv_engine_
        else:
            h0 = np.concatenate([start_bandwidths(yg, Y, d), start_bandwidths(xg, X, d)])
            if self.warm_start_n is not None and n > self.warm_start_n:
                rng = np.random.default_rng(self.seed)
                idx = rng.choice(n, size=self.warm_start_n, replace=False)
                sub = self.cv_objective(Y[idx], X[idx])
                hs0 = np.concatenate([start_bandwidths(yg, Y[idx], d),
                                      start_bandwidths(xg, X[idx], d)])
                # only a starting point: a looser tolerance is enough
                rs = minimize_bandwidth(sub, hs0, max_iter=self.max_iter, tol=1e-7)
                h0 = rs.bandwidth * (self.warm_start_n / n) ** (1.0 / (4.0 + d))
                self.warm_start_evaluations_ = rs.nfev
            obj = self.cv_objective(Y, X)
            res = minimize_bandwidth(obj, h0, max_iter=self.max_iter)
            bw, nfev, objective, success = res.bandwidth, res.nfev, res.objective, res.success
            engine = obj.engine
        self.y_groups_, self.x_groups_ = yg, xg
        self.bandwidth_ = bw
        self.X_ = X.copy()
        self.Y_ = Y.copy()
        self.cv_score_ = objective
        self.n_evaluations_ = int(nfev)
        self.converged_ = bool(success)
        self.cv_engine_ = engine
        self.n_samples_ = n
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def _params(self) -> dict:
        return {"state": self.state, "action": self.action, "rho_mm": self.rho_mm,
                "plain_gaussian": self.plain_gaussian, "method": self.method,
                "bandwidth": self.bandwidth, "warm_start_n": self.warm_start_n,
                "seed": self.seed, "max_iter": self.max_iter, "block_rows": self.block_rows,
                "search_n": self.search_n, "engine": self.engine}

    # -- queries -------------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "bandwidth_"):
            raise NotFittedError("ConditionalKDE: call fit() or load() first")

    @property
    def _hy(self) -> np.ndarray:
        return self.bandwidth_[: len(self.y_groups_)]

    @property
    def _hx(self) -> np.ndarray:
        return self.bandwidth_[len(self.y_groups_):]

    def _log_weights_x(self, X: np.ndarray) -> np.ndarray:
        E = np.zeros((X.shape[0], self.X_.shape[0]))
        for g, sl, h in zip(self.x_groups_, column_slices(self.x_groups_), self._hx,
                            strict=True):
            E -= sqdist(g, X[:, sl], self.X_[:, sl]) / (2.0 * h * h)
        return E - logsumexp(E, axis=1, keepdims=True)

    def weights(self, s: object, a: object) -> np.ndarray:
        """Mixture weights over the training trials for each condition (rows sum to 1)."""
        self._check_fitted()
        return np.exp(self._log_weights_x(self._condition(s, a)))

    def _log_ky(self, Yq: np.ndarray) -> np.ndarray:
        E = np.zeros((Yq.shape[0], self.Y_.shape[0]))
        for g, sl, h in zip(self.y_groups_, column_slices(self.y_groups_), self._hy,
                            strict=True):
            E -= sqdist(g, Yq[:, sl], self.Y_[:, sl]) / (2.0 * h * h) + log_norm(g, h)[0]
        return E

    def log_pdf(self, s_next: object, s: object, a: object) -> np.ndarray:
        """log f(s'|s, a) row by row; s, a may be one row shared by all s_next rows."""
        self._check_fitted()
        st, _ = self._blocks()
        Yq = as_matrix("s_next", s_next, st.dim)
        X = self._condition(s, a)
        if X.shape[0] == 1 and Yq.shape[0] > 1:
            X = np.repeat(X, Yq.shape[0], axis=0)
        if X.shape[0] != Yq.shape[0]:
            raise ValueError(f"s_next: expected {X.shape[0]} rows like s, got {Yq.shape[0]}")
        out = np.empty(Yq.shape[0])
        for start in range(0, Yq.shape[0], self.block_rows):
            sl = slice(start, start + self.block_rows)
            out[sl] = logsumexp(self._log_weights_x(X[sl]) + self._log_ky(Yq[sl]), axis=1)
        return out

    def pdf(self, s_next: object, s: object, a: object) -> np.ndarray:
        """f(s'|s, a) row by row (mm^-2 rad^-1 in paper mode)."""
        return np.exp(self.log_pdf(s_next, s, a))

    def _coord_bw(self) -> list[tuple]:
        out = []
        for g, h in zip(self.y_groups_, self._hy, strict=True):
            out.extend((c, h) for c in g.coords)
        return out

    def pdf_grid(self, s: object, a: object, axes: Sequence[np.ndarray],
                 min_weight: float = 1e-12) -> np.ndarray:
        """Density of s' on the product grid axes = (x_mm, y_mm, theta_rad) for one (s, a).

        Uses that the kernel factorises over coordinates; components with weight below
        min_weight * max weight are dropped.
        """
        w = self.weights(s, a)
        if w.shape[0] != 1:
            raise ValueError(f"s: pdf_grid takes one condition, got {w.shape[0]}")
        w = w[0]
        cb = self._coord_bw()
        if len(axes) != len(cb):
            raise ValueError(f"axes: expected {len(cb)} grid axes, got {len(axes)}")
        keep = w >= min_weight * w.max()
        w = w[keep]
        Yk = self.Y_[keep]
        factors = []
        for j, ((c, h), ax) in enumerate(zip(cb, axes, strict=True)):
            ax = as_matrix(f"axes[{j}]", np.asarray(ax, dtype=np.float64)[:, None], 1)[:, 0]
            diff = ax[:, None] - Yk[None, :, j]
            dist = (2.0 * c.scale**2 * (1.0 - np.cos(diff)) if c.kind == "angular"
                    else (c.scale * diff) ** 2)
            factors.append(np.exp(-dist / (2.0 * h * h)))
        lnorm = sum(log_norm(g, h)[0] for g, h in zip(self.y_groups_, self._hy, strict=True))
        letters = "pqrstuvw"[: len(factors)]
        spec = "i," + ",".join(f"{ch}i" for ch in letters) + "->" + letters
        return np.einsum(spec, w, *factors, optimize=True) * math.exp(-lnorm)

    def sample(self, s: object, a: object, n: int, rng: np.random.Generator) -> np.ndarray:
        """n draws of s' for one (s, a): pick a trial by weight, then draw from its kernel
        (theta on the whole circle; `fold` brings draws into the input range)."""
        if not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n: expected a positive integer, got {n!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        w = self.weights(s, a)
        if w.shape[0] != 1:
            raise ValueError(f"s: sample takes one condition, got {w.shape[0]}")
        idx = rng.choice(w.shape[1], size=n, p=w[0] / w[0].sum())
        out = self.Y_[idx].copy()
        for j, (c, h) in enumerate(self._coord_bw()):
            if c.kind == "angular":
                out[:, j] = rng.vonmises(out[:, j], c.scale**2 / h**2)
            else:
                out[:, j] += rng.normal(0.0, h / c.scale, size=n)
        return out

    def fold(self, s_next: np.ndarray) -> np.ndarray:
        """s' rows with each angular coordinate of finite input range folded into it
        ([low, high), period high - low: theta by the cube's quarter-turn symmetry into
        [-pi/4, pi/4), where queries must lie); a copy."""
        self._check_fitted()
        out = np.array(s_next, dtype=np.float64)
        for j, (c, _) in enumerate(self._coord_bw()):
            if c.kind == "angular" and math.isfinite(c.low) and math.isfinite(c.high):
                out[:, j] = c.low + np.mod(out[:, j] - c.low, c.high - c.low)
        return out

    def mean(self, s: object, a: object) -> np.ndarray:
        """Mean of s' per condition; angular coordinates get the circular mean direction.
        The mixture weights are streamed (pairsum.weighted_means), never rows x trials."""
        self._check_fitted()
        X = self._condition(s, a)
        cb = self._coord_bw()
        columns = []
        for j, (c, _) in enumerate(cb):
            col = self.Y_[:, j]
            columns += [np.sin(col), np.cos(col)] if c.kind == "angular" else [col]
        means = weighted_means(self.x_groups_, X, self.X_, self._hx, np.column_stack(columns))
        out = np.empty((X.shape[0], self.Y_.shape[1]))
        i = 0
        for j, (c, _) in enumerate(cb):
            if c.kind == "angular":
                out[:, j] = np.arctan2(means[:, i], means[:, i + 1])
                i += 2
            else:
                out[:, j] = means[:, i]
                i += 1
        return out

    def modes(self, s: object, a: object, *, max_starts: int = 20, max_iter: int = 300,
              tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
        """Modes of f(s'|s, a) for one condition by mean-shift; (modes, densities), best first."""
        w = self.weights(s, a)
        if w.shape[0] != 1:
            raise ValueError(f"s: modes takes one condition, got {w.shape[0]}")
        w = w[0]
        keep = w >= 1e-10 * w.max()
        wk, Yk = w[keep], self.Y_[keep]
        cb = self._coord_bw()
        starts = Yk[np.argsort(-wk)[:max_starts]].copy()
        ang = np.array([c.kind == "angular" for c, _ in cb])
        pts = starts
        for _ in range(max_iter):
            logr = np.log(wk)[None, :] + self._log_ky_subset(pts, Yk)
            r = np.exp(logr - logr.max(axis=1, keepdims=True))
            r /= r.sum(axis=1, keepdims=True)
            new = r @ Yk
            for j in np.flatnonzero(ang):
                new[:, j] = np.arctan2(r @ np.sin(Yk[:, j]), r @ np.cos(Yk[:, j]))
            step = np.max(np.abs(new - pts))
            pts = new
            if step < tol:
                break
        dens = np.array([logsumexp(np.log(wk) + self._log_ky_subset(p[None], Yk)[0])
                         for p in pts])
        order = np.argsort(-dens)
        modes, vals = [], []
        hmin = float(np.min(self._hy))
        for i in order:
            p = pts[i]
            if all(self._dist(p, q) > 1e-3 * hmin for q in modes):
                modes.append(p)
                vals.append(math.exp(dens[i]))
        return np.array(modes), np.array(vals)

    def mode_batch(self, s: object, a: object, *, top_k: int = 128, n_starts: int = 3,
                   max_iter: int = 100, tol: float = 1e-4) -> np.ndarray:
        """The main mode of f(s'|s, a) for many conditions at once, by batched mean-shift.

        Per condition only the top_k heaviest mixture components are kept (the rest carry
        negligible weight for the mode; `modes` is the exact single-condition version) and
        mean-shift starts from the n_starts heaviest; the start reaching the highest density
        wins. A condition stops iterating once its own step is below tol, so each row's mode
        does not depend on the other rows of the batch. Written by hand: vectorized over
        conditions, ~100x faster than per-query modes; the sines and cosines of the
        components are computed once (cos(p - y) = cos p cos y + sin p sin y).
        """
        W = self.weights(s, a)
        Q, N = W.shape
        k = min(top_k, N)
        idx = np.argpartition(-W, k - 1, axis=1)[:, :k] if k < N else np.tile(np.arange(N), (Q, 1))
        wk = np.take_along_axis(W, idx, axis=1)
        wk /= wk.sum(axis=1, keepdims=True)
        Yk = self.Y_[idx]  # (Q, k, dims)
        order = np.argsort(-wk, axis=1)[:, :min(n_starts, k)]
        pts = np.take_along_axis(Yk, order[:, :, None], axis=1)  # (Q, S, dims)
        coords = [(c, h, j) for (g, sl, h) in zip(self.y_groups_, column_slices(self.y_groups_),
                                                  self._hy, strict=True)
                  for j, c in zip(range(sl.start, sl.stop), g.coords, strict=True)]
        angular = [j for c, _, j in coords if c.kind == "angular"]
        sin_y = {j: np.sin(Yk[:, :, j]) for j in angular}
        cos_y = {j: np.cos(Yk[:, :, j]) for j in angular}
        log_wk = np.log(np.maximum(wk, 1e-300))[:, None, :]

        def log_resp(points: np.ndarray, rows: np.ndarray) -> np.ndarray:
            E = np.repeat(log_wk[rows], points.shape[1], axis=1)
            Yr = Yk[rows]
            for c, h, j in coords:
                if c.kind == "angular":
                    p = points[:, :, j, None]
                    cos_diff = (np.cos(p) * cos_y[j][rows][:, None, :]
                                + np.sin(p) * sin_y[j][rows][:, None, :])
                    E -= c.scale**2 * (1.0 - cos_diff) / (h * h)
                else:
                    E -= (c.scale * (points[:, :, j, None] - Yr[:, None, :, j])) ** 2 / (
                        2.0 * h * h)
            return E

        active = np.arange(Q)
        for _ in range(max_iter):
            if not active.size:
                break
            logr = log_resp(pts[active], active)
            r = np.exp(logr - logr.max(axis=2, keepdims=True))
            r /= r.sum(axis=2, keepdims=True)
            new = np.einsum("qsk,qkd->qsd", r, Yk[active])
            for j in angular:
                new[:, :, j] = np.arctan2(np.einsum("qsk,qk->qs", r, sin_y[j][active]),
                                          np.einsum("qsk,qk->qs", r, cos_y[j][active]))
            step = np.max(np.abs(new - pts[active]), axis=(1, 2))
            pts[active] = new
            active = active[step >= tol]
        density = logsumexp(log_resp(pts, np.arange(Q)), axis=2)  # (Q, S), up to a constant
        best = np.argmax(density, axis=1)
        return pts[np.arange(Q), best]

    def _dist(self, p: np.ndarray, q: np.ndarray) -> float:
        tot = 0.0
        for j, (c, _) in enumerate(self._coord_bw()):
            d = p[j] - q[j]
            tot += 2.0 * c.scale**2 * (1 - math.cos(d)) if c.kind == "angular" \
                else (c.scale * d) ** 2
        return math.sqrt(tot)

    def _log_ky_subset(self, Yq: np.ndarray, Yk: np.ndarray) -> np.ndarray:
        E = np.zeros((Yq.shape[0], Yk.shape[0]))
        for g, sl, h in zip(self.y_groups_, column_slices(self.y_groups_), self._hy,
                            strict=True):
            E -= sqdist(g, Yq[:, sl], Yk[:, sl]) / (2.0 * h * h) + log_norm(g, h)[0]
        return E

    def mode(self, s: object, a: object) -> np.ndarray:
        """Highest mode of f(s'|s, a) per condition, shape (n, 3)."""
        X = self._condition(s, a)
        st, _ = self._blocks()
        return np.array([self.modes(x[: st.dim], x[st.dim:])[0][0] for x in X])

    def predict(self, s: object, a: object, kind: str = "mode") -> np.ndarray:
        """Point prediction of s' ("mode" or "mean") per condition."""
        if kind == "mode":
            return self.mode(s, a)
        if kind == "mean":
            return self.mean(s, a)
        raise ValueError(f"kind: expected 'mode' or 'mean', got {kind!r}")

    # -- persistence ---------------------------------------------------------------------------
    def to_state(self) -> tuple[dict, dict]:
        self._check_fitted()
        st, ac = self._blocks()
        meta = {"type": "ConditionalKDE",
                "params": {"rho_mm": self.rho_mm, "plain_gaussian": self.plain_gaussian,
                           "method": self.method, "warm_start_n": self.warm_start_n,
                           "seed": self.seed, "max_iter": self.max_iter,
                           "block_rows": self.block_rows, "search_n": self.search_n,
                           "engine": self.engine,
                           "state": st.to_dict(), "action": ac.to_dict()},
                "cv_score": self.cv_score_, "n_evaluations": self.n_evaluations_,
                "converged": self.converged_, "cv_engine": self.cv_engine_,
                "fit_time_s": self.fit_time_s_}
        return meta, {"bandwidth": self.bandwidth_, "X": self.X_, "Y": self.Y_}

    @classmethod
    def from_state(cls, meta: dict, arrays: dict) -> ConditionalKDE:
        p = meta["params"]
        m = cls(state=KernelGroup.from_dict(p["state"]),
                action=KernelGroup.from_dict(p["action"]), rho_mm=p["rho_mm"],
                plain_gaussian=p["plain_gaussian"], method=p["method"],
                warm_start_n=p["warm_start_n"], seed=p["seed"], max_iter=p["max_iter"],
                block_rows=p["block_rows"], search_n=p.get("search_n"),
                engine=p.get("engine"))
        m.y_groups_, m.x_groups_ = m._groups()
        m.bandwidth_ = np.asarray(arrays["bandwidth"], dtype=np.float64)
        m.X_ = np.asarray(arrays["X"], dtype=np.float64)
        m.Y_ = np.asarray(arrays["Y"], dtype=np.float64)
        m.n_samples_ = m.X_.shape[0]
        m.cv_score_ = float(meta["cv_score"])
        m.n_evaluations_ = int(meta["n_evaluations"])
        m.converged_ = bool(meta["converged"])
        m.cv_engine_ = meta.get("cv_engine")  # None: saved before it was recorded
        m.fit_time_s_ = float(meta.get("fit_time_s", math.nan))
        return m
