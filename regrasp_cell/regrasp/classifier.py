"""P(grasped | s, a) by kernel density estimation with Bayes' discriminant rule (III.B).

Two class densities P(s, a | pi_i) = (1/N_i) sum_j K^s_{h1}(s, s_j) K^a_{h2}(a, a_j), priors
p_i = N_i / N, P(pi_1 | s, a) = p_1 P(s,a|pi_1) / sum_j p_j P(s,a|pi_j).  Bandwidths (h1, h2)
per class by minimising the leave-one-out negative log-likelihood of that class's samples (the
paper's NLL is defined per class; it omits the log, we use it).  With shared_bandwidth=True one
(h1, h2) minimises the sum of both classes' NLL weighted by N_i.

criterion="posterior" (an option, not in the paper) instead chooses the bandwidths by the
leave-one-out log-loss of the posterior P(pi_1 | s, a) itself (bandwidth.LooPosteriorLogLoss),
started from the paper's bandwidths.  The class-density likelihood rewards small bandwidths
wherever a class density has fine structure, also structure that both classes share and that
cancels in the posterior (on the platform: the pick offset d tracks the cube's distance from
the edge, and most cube poses sit in a tight cluster); the posterior criterion scores only what
the classifier outputs, so its probabilities are not made overconfident by that structure.

per_coordinate=True (an option, not in the paper) gives each coordinate its own bandwidth
with the paper's kernel for it (kernels.per_coordinate).  With the posterior criterion the
search can then widen the kernel of a coordinate the outcome does not depend on (in hand the
cube's x along the fingers and the approach angle alpha) instead of blurring the ones it does.

The same class serves the platform condition: pass the platform-pose and pick-action groups.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np
from scipy.special import expit

from .bandwidth import (
    PAIRS,
    LooLikelihood,
    LooPosteriorLogLoss,
    check_engine,
    minimize_bandwidth,
    start_bandwidths,
)
from .errors import FitError, NotFittedError, as_labels, as_matrix, check_ranges
from .kernels import (
    RHO_MM,
    KernelGroup,
    log_norm,
    per_coordinate,
    plain_gaussian,
    state_action_groups,
)
from .pairsum import PairSums


def groups_ranges(groups: Sequence[KernelGroup]):
    names = [c.name for g in groups for c in g.coords]
    return names, [c.low for g in groups for c in g.coords], [c.high for g in groups
                                                               for c in g.coords]


def validate_block(field: str, value: object, group: KernelGroup) -> np.ndarray:
    arr = as_matrix(field, value, group.dim)
    check_ranges(field, arr, *groups_ranges([group]))
    return arr


class KDEBayesClassifier:
    """KDE Bayes classifier P(grasped | s, a) of paper 000, III.B.

    state/action: kernel groups (default D_s and D_a with rho = cube radius of gyration).
    plain_gaussian: one Gaussian per coordinate with its own bandwidth (statsmodels' kernel).
    per_coordinate: one bandwidth per coordinate with the paper's kernels (von Mises in theta).
    bandwidth: fixed bandwidths (shape (n_groups,) or (2, n_groups)) instead of the CV search.
    criterion: "likelihood" (the paper's, III.B: each class density's LOO likelihood) or
        "posterior" (LOO log-loss of P(grasped | s, a), started from the paper's bandwidths;
        shared_bandwidth applies to both).
    engine: how the CV objectives sum over pairs (bandwidth.ENGINES; "pairs" streams them in
        O(N) memory, "dense" is the N x N reference).
    warm_start_n, query_rows: above warm_start_n trials the search runs exactly on a seeded
        stratified subsample of warm_start_n trials; its bandwidths, scaled by
        (warm_start_n / N)^(1/(4+d)), start one search over all N trials as kernel centres
        whose CV mean is over query_rows seeded rows (the fit's time then grows like N).
    """

    CRITERIA = ("likelihood", "posterior")
    MIN_CLASS_TRIALS = 2
    """Trials of each class fit() needs: leave-one-out scores each trial by the other trials of
    its class (sufficiency.MIN_TRIALS_PER_CLASS, the rule RegraspModels and the report use)."""

    def __init__(self, *, state: KernelGroup | None = None, action: KernelGroup | None = None,
                 rho_mm: float = RHO_MM, plain_gaussian: bool = False,
                 per_coordinate: bool = False, shared_bandwidth: bool = False,
                 bandwidth: Sequence[float] | None = None,
                 criterion: str = "likelihood", block_rows: int = 512,
                 max_iter: int = 100, engine: str = PAIRS, warm_start_n: int | None = 4000,
                 query_rows: int = 2000, seed: int = 0) -> None:
        if criterion not in self.CRITERIA:
            raise ValueError(f"criterion: expected one of {self.CRITERIA}, got {criterion!r}")
        if plain_gaussian and per_coordinate:
            raise ValueError("per_coordinate: plain_gaussian already has one bandwidth per "
                             "coordinate; set only one of them")
        self.criterion = criterion
        self.state = state
        self.action = action
        self.rho_mm = rho_mm
        self.plain_gaussian = plain_gaussian
        self.per_coordinate = per_coordinate
        self.shared_bandwidth = shared_bandwidth
        self.bandwidth = bandwidth
        self.block_rows = block_rows
        self.max_iter = max_iter
        self.engine = engine
        self.warm_start_n = warm_start_n
        self.query_rows = query_rows
        self.seed = seed

    # -- configuration -------------------------------------------------------------------------
    def _blocks(self) -> tuple[KernelGroup, KernelGroup]:
        return state_action_groups(self.state, self.action, self.rho_mm)

    def _groups(self) -> tuple[KernelGroup, ...]:
        st, ac = self._blocks()
        if self.plain_gaussian:
            return plain_gaussian([st, ac])
        return per_coordinate([st, ac]) if self.per_coordinate else (st, ac)

    def _stack(self, s: object, a: object) -> np.ndarray:
        st, ac = self._blocks()
        S = validate_block("s", s, st)
        A = validate_block("a", a, ac)
        if S.shape[0] != A.shape[0]:
            raise ValueError(f"a: expected {S.shape[0]} rows like s, got {A.shape[0]}")
        return np.hstack([S, A])

    # -- fitting -------------------------------------------------------------------------------
    def fit(self, s: object, a: object, grasped: object) -> KDEBayesClassifier:
        """Fit both class densities and their bandwidths; returns self."""
        t0 = time.perf_counter()
        if np.asarray(s, dtype=object).size == 0:
            raise FitError("fit: no data")
        X = self._stack(s, a)
        y = as_labels("grasped", grasped, X.shape[0])
        groups = self._groups()
        counts = np.array([np.sum(~y), np.sum(y)])
        if np.any(counts < self.MIN_CLASS_TRIALS):
            raise FitError(f"fit: need at least {self.MIN_CLASS_TRIALS} samples of each class, "
                           f"got counts "
                           f"(not grasped, grasped) = {tuple(int(c) for c in counts)}")
        check_engine(self.engine)
        Xc = [X[~y], X[y]]
        G = len(groups)
        large = (self.bandwidth is None and self.warm_start_n is not None
                 and X.shape[0] > self.warm_start_n)
        opts = {"block_rows": self.block_rows, "engine": self.engine, "seed": self.seed,
                "query_rows": self.query_rows if large else None}
        info = {"nfev": [0, 0], "objective": [math.nan, math.nan], "success": [True, True]}
        posterior = None
        if self.bandwidth is not None:
            bw = np.asarray(self.bandwidth, dtype=np.float64)
            if bw.shape == (G,):
                bw = np.vstack([bw, bw])
            if bw.shape != (2, G) or not np.all(np.isfinite(bw)) or np.any(bw <= 0):
                raise ValueError(f"bandwidth: expected {G} (or 2 x {G}) positive values, "
                                 f"got {np.asarray(self.bandwidth).tolist()}")
        elif large:
            bw, posterior = self._fit_large(groups, X, y, Xc, opts, info)
        elif self.shared_bandwidth:
            joint, objs = self._joint_likelihood(groups, Xc, counts, opts)
            res = minimize_bandwidth(joint, start_bandwidths(groups, X), max_iter=self.max_iter)
            bw = np.vstack([res.bandwidth, res.bandwidth])
            info["nfev"] = [objs[0].nfev, objs[1].nfev]
            info["success"] = [res.success, res.success]
        else:
            bws = []
            for k, Xi in enumerate(Xc):
                res = minimize_bandwidth(LooLikelihood(groups, Xi, **opts),
                                         start_bandwidths(groups, Xi), max_iter=self.max_iter)
                bws.append(res.bandwidth)
                info["nfev"][k] = res.nfev
                info["success"][k] = res.success
            bw = np.vstack(bws)
        if self.criterion == "posterior" and self.bandwidth is None and not large:
            bw, posterior = self._fit_posterior(groups, X, y, bw, opts)
        self.posterior_log_loss_ = math.nan
        if posterior is not None:
            self.posterior_log_loss_ = posterior.objective
            info["nfev"] = [n + posterior.nfev for n in info["nfev"]]
            info["success"] = [ok and posterior.success for ok in info["success"]]
        # cv_nll_: the class-density LOO NLL at the bandwidths used
        info["objective"] = [float(LooLikelihood(groups, Xi, **opts)(np.log(b), False))
                             for Xi, b in zip(Xc, bw, strict=True)]
        self.groups_ = groups
        self.bandwidth_ = bw
        self.X_ = [Xc[0].copy(), Xc[1].copy()]
        self.class_counts_ = counts.astype(np.int64)
        self.priors_ = counts / counts.sum()
        self.cv_nll_ = np.asarray(info["objective"], dtype=np.float64)
        self.n_evaluations_ = np.asarray(info["nfev"], dtype=np.int64)
        self.converged_ = np.asarray(info["success"], dtype=bool)
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    @staticmethod
    def _joint_likelihood(groups, Xc, counts, opts):
        """Both classes' LOO NLL weighted by N_k / N, for one shared set of bandwidths, and
        the two objectives (their nfev)."""
        objs = [LooLikelihood(groups, Xi, **opts) for Xi in Xc]
        w = counts / counts.sum()

        def joint(u, with_grad=True):
            parts = [o(u, with_grad) for o in objs]
            if not with_grad:
                return float(sum(wi * p for wi, p in zip(w, parts, strict=True)))
            return (float(sum(wi * p[0] for wi, p in zip(w, parts, strict=True))),
                    sum(wi * p[1] for wi, p in zip(w, parts, strict=True)))

        return joint, objs

    def _fit_large(self, groups, X, y, Xc, opts, info):
        """Search on a stratified subsample of warm_start_n trials, then once over all trials
        from its scaled bandwidths (query_rows CV rows); (bandwidths, posterior result)."""
        rng = np.random.default_rng(self.seed)
        n = X.shape[0]
        take = []
        for rows in (np.flatnonzero(~y), np.flatnonzero(y)):
            m = min(rows.size, max(2 * self.MIN_CLASS_TRIALS,
                                   round(self.warm_start_n * rows.size / n)))
            take.append(rng.choice(rows, size=m, replace=False))
        sub_rows = np.sort(np.concatenate(take))
        dim = self._blocks()[0].dim
        params = {k: getattr(self, k) for k in (
            "state", "action", "rho_mm", "plain_gaussian", "per_coordinate",
            "shared_bandwidth", "criterion", "block_rows", "max_iter", "engine", "seed")}
        sub = KDEBayesClassifier(warm_start_n=None, **params).fit(
            X[sub_rows, :dim], X[sub_rows, dim:], y[sub_rows])
        h0 = sub.bandwidth_ * (sub_rows.size / n) ** (1.0 / (4.0 + X.shape[1]))
        info["nfev"] = [int(v) for v in sub.n_evaluations_]
        if self.criterion == "posterior":
            obj = LooPosteriorLogLoss(groups, X, y, shared=self.shared_bandwidth, **opts)
            res = minimize_bandwidth(obj, h0[0] if self.shared_bandwidth else h0.ravel(),
                                     max_iter=self.max_iter)
            h = res.bandwidth
            return (np.vstack([h, h]) if self.shared_bandwidth
                    else h.reshape(2, len(groups))), res
        if self.shared_bandwidth:
            counts = np.array([Xc[0].shape[0], Xc[1].shape[0]])
            joint, objs = self._joint_likelihood(groups, Xc, counts, opts)
            res = minimize_bandwidth(joint, h0[0], max_iter=self.max_iter)
            info["nfev"] = [v + o.nfev for v, o in zip(info["nfev"], objs, strict=True)]
            info["success"] = [res.success, res.success]
            return np.vstack([res.bandwidth, res.bandwidth]), None
        bws = []
        for k, Xi in enumerate(Xc):
            res = minimize_bandwidth(LooLikelihood(groups, Xi, **opts), h0[k],
                                     max_iter=self.max_iter)
            bws.append(res.bandwidth)
            info["nfev"][k] += res.nfev
            info["success"][k] = res.success
        return np.vstack(bws), None

    def _fit_posterior(self, groups, X, y, bw_likelihood, opts):
        """Minimise the LOO posterior log-loss from the paper's bandwidths and from the rule
        of thumb; the better of the two optima."""
        obj = LooPosteriorLogLoss(groups, X, y, shared=self.shared_bandwidth, **opts)
        if self.shared_bandwidth:
            starts = [bw_likelihood[0], start_bandwidths(groups, X)]
        else:
            rot = start_bandwidths(groups, X)
            starts = [bw_likelihood.ravel(), np.concatenate([rot, rot])]
        best = None
        for h0 in starts:
            res = minimize_bandwidth(obj, h0, max_iter=self.max_iter)
            if best is None or res.objective < best.objective:
                best = res
        G = len(groups)
        h = best.bandwidth
        return (np.vstack([h, h]) if self.shared_bandwidth else h.reshape(2, G)), best

    # -- queries -------------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "bandwidth_"):
            raise NotFittedError("KDEBayesClassifier: call fit() or load() first")

    def class_log_density(self, s: object, a: object) -> np.ndarray:
        """log P(s, a | pi_i) for both classes, shape (n, 2) (column 1 = grasped); the kernel
        sums are streamed (pairsum), so memory stays O(n + N)."""
        self._check_fitted()
        X = self._stack(s, a)
        out = np.empty((X.shape[0], 2))
        for k in range(2):
            Xk, h = self.X_[k], self.bandwidth_[k]
            lnorm = sum(log_norm(g, hg)[0] for g, hg in zip(self.groups_, h, strict=True))
            log_sum, _ = PairSums(self.groups_, X, Xk).log_sums(h, with_mean=False)
            out[:, k] = log_sum - math.log(Xk.shape[0]) - lnorm
        return out

    def decision_function(self, s: object, a: object) -> np.ndarray:
        """log-odds log(p_1 P(s,a|grasped)) - log(p_0 P(s,a|not grasped))."""
        L = self.class_log_density(s, a)
        lp = np.log(self.priors_)
        return (L[:, 1] + lp[1]) - (L[:, 0] + lp[0])

    def predict_proba(self, s: object, a: object) -> np.ndarray:
        """P(grasped | s, a), shape (n,)."""
        return expit(self.decision_function(s, a))

    def predict(self, s: object, a: object, threshold: float = 0.5) -> np.ndarray:
        """Bayes discriminant rule (threshold 0.5 picks the larger posterior)."""
        return self.predict_proba(s, a) >= threshold

    # -- persistence ---------------------------------------------------------------------------
    def to_state(self) -> tuple[dict, dict]:
        """(json-able metadata, arrays) for model_io."""
        self._check_fitted()
        st, ac = self._blocks()
        meta = {"type": "KDEBayesClassifier",
                "params": {"rho_mm": self.rho_mm, "plain_gaussian": self.plain_gaussian,
                           "per_coordinate": self.per_coordinate,
                           "shared_bandwidth": self.shared_bandwidth,
                           "criterion": self.criterion, "block_rows": self.block_rows,
                           "max_iter": self.max_iter, "engine": self.engine,
                           "warm_start_n": self.warm_start_n, "query_rows": self.query_rows,
                           "seed": self.seed,
                           "state": st.to_dict(), "action": ac.to_dict()},
                "fit_time_s": self.fit_time_s_,
                "posterior_log_loss": _enc_nan(self.posterior_log_loss_)}
        arrays = {"bandwidth": self.bandwidth_, "X0": self.X_[0], "X1": self.X_[1],
                  "class_counts": self.class_counts_, "cv_nll": self.cv_nll_,
                  "n_evaluations": self.n_evaluations_, "converged": self.converged_}
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict, arrays: dict) -> KDEBayesClassifier:
        p = meta["params"]
        m = cls(state=KernelGroup.from_dict(p["state"]),
                action=KernelGroup.from_dict(p["action"]), rho_mm=p["rho_mm"],
                plain_gaussian=p["plain_gaussian"],
                per_coordinate=p.get("per_coordinate", False),
                shared_bandwidth=p["shared_bandwidth"],
                criterion=p.get("criterion", "likelihood"), block_rows=p["block_rows"],
                max_iter=p["max_iter"], engine=p.get("engine", PAIRS),
                warm_start_n=p.get("warm_start_n"), query_rows=p.get("query_rows", 2000),
                seed=p.get("seed", 0))
        m.groups_ = m._groups()
        m.bandwidth_ = np.asarray(arrays["bandwidth"], dtype=np.float64)
        m.X_ = [np.asarray(arrays["X0"]), np.asarray(arrays["X1"])]
        m.class_counts_ = np.asarray(arrays["class_counts"])
        m.priors_ = m.class_counts_ / m.class_counts_.sum()
        m.cv_nll_ = np.asarray(arrays["cv_nll"])
        m.n_evaluations_ = np.asarray(arrays["n_evaluations"])
        m.converged_ = np.asarray(arrays["converged"])
        m.fit_time_s_ = float(meta.get("fit_time_s", math.nan))
        m.posterior_log_loss_ = float(meta.get("posterior_log_loss") or math.nan)
        return m


def _enc_nan(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)
