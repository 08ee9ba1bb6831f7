"""Cross-validation objectives of paper 000 and their optimisation.

- LooLikelihood: leave-one-out negative log-likelihood of one class density (III.B).  The
  paper's formula omits the log; we minimise the mean negative *log* LOO density.
- ConditionalLooLikelihood: LOO negative log conditional density (cv_ml of the conditional KDE).
- ConditionalLSCV: least-squares cross-validation of Hall, Racine & Li (2004) for
  P(s'|s,a) (III.C), with the integral over s' in closed form (kernels.log_conv_parts).

All objectives take log-bandwidths u = log h (one per kernel group) and return (value,
gradient) with analytic gradients (no library computes these CV objectives with gradients,
hence hand-written).  Each has two engines (issue 21): DENSE reuses pair-distance matrices
computed once per data set (N x N per kernel group: the reference), PAIRS streams the pairs
(pairsum; O(N) memory) and is the default.  The leave-one-out objectives can average over a
seeded subset of query_rows rows, every sample staying a kernel centre, which makes one
evaluation cost O(query_rows x N) (KDEBayesClassifier's large fits).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.special import expit

from .kernels import (
    KernelGroup,
    column_slices,
    conv_parts,
    log_conv_from_parts,
    log_norm,
    sqdist,
    total_dim,
)
from .pairsum import PairSums, query_subset

DENSE = "dense"
PAIRS = "pairs"
ENGINES = (DENSE, PAIRS)
"""How an objective sums over pairs: DENSE keeps one N x N matrix per kernel group (the
reference), PAIRS streams them (pairsum, O(N) memory)."""


def check_engine(engine: str) -> str:
    if engine not in ENGINES:
        raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
    return engine


def check_query_rows(query_rows: int | None) -> int | None:
    if query_rows is not None and int(query_rows) < 2:
        raise ValueError(f"query_rows: expected None or at least 2, got {query_rows}")
    return None if query_rows is None else int(query_rows)


def _dense_scores_all(rows: np.ndarray, n: int) -> None:
    if rows.size != n:
        raise ValueError(f"query_rows: the {DENSE} engine scores all {n} rows, got {rows.size}")


def _pair_matrices(groups: Sequence[KernelGroup], X: np.ndarray) -> list[np.ndarray]:
    return [sqdist(g, X[:, sl], X[:, sl]) for g, sl in zip(groups, column_slices(groups),
                                                            strict=True)]


class LooLikelihood:
    """Mean negative log of the leave-one-out KDE density at each sample.

    NLL(h) = -(1/N) sum_j log( (1/(N-1)) sum_{k != j} prod_g K_{h_g}(X_j, X_k) ).
    statsmodels' KDEMultivariate.loo_likelihood(bw, np.log) equals N * NLL - N log(N - 1).
    engine: DENSE or PAIRS (ENGINES).  query_rows (PAIRS only): above this many samples the
    mean runs over a seeded subset of that many rows j, every sample staying a kernel centre
    (exact at or below it).
    """

    def __init__(self, groups: Sequence[KernelGroup], X: np.ndarray, *, block_rows: int = 512,
                 engine: str = PAIRS, query_rows: int | None = None, seed: int = 0):
        self.groups = tuple(groups)
        self.n = X.shape[0]
        if self.n < 2:
            raise ValueError(f"X: leave-one-out needs at least 2 samples, got {self.n}")
        self.engine = check_engine(engine)
        self.block_rows = int(block_rows)
        self.nfev = 0
        self.rows = query_subset(self.n, check_query_rows(query_rows), seed)
        if self.engine == PAIRS:
            self.pairs = PairSums(self.groups, X[self.rows], X, exclude=self.rows)
        else:
            _dense_scores_all(self.rows, self.n)
            self.D = _pair_matrices(self.groups, X)

    def __call__(self, u: np.ndarray, with_grad: bool = True):
        self.nfev += 1
        h = np.exp(np.asarray(u, dtype=np.float64))
        if self.engine == DENSE:
            return self._dense(h, with_grad)
        norms = [log_norm(g, hg) for g, hg in zip(self.groups, h, strict=True)]
        log_sum, mean_d = self.pairs.log_sums(h, with_grad)
        nll = -(float(np.mean(log_sum)) - math.log(self.n - 1) - sum(v for v, _ in norms))
        if not with_grad:
            return nll
        return nll, -mean_d.mean(axis=0) / (h * h) + np.array([d for _, d in norms])

    def _dense(self, h: np.ndarray, with_grad: bool):
        inv = 1.0 / (2.0 * h * h)
        norms = [log_norm(g, hg) for g, hg in zip(self.groups, h, strict=True)]
        n = self.n
        total = 0.0
        grad = np.zeros(len(self.groups))
        for start in range(0, n, self.block_rows):
            stop = min(start + self.block_rows, n)
            E = np.zeros((stop - start, n))
            for Dg, ig in zip(self.D, inv, strict=True):
                E -= Dg[start:stop] * ig
            rows = np.arange(stop - start)
            E[rows, rows + start] = -np.inf
            mx = E.max(axis=1, keepdims=True)
            P = np.exp(E - mx)
            s = P.sum(axis=1)
            total += float(np.sum(np.log(s) + mx[:, 0]))
            if with_grad:
                for gi, Dg in enumerate(self.D):
                    grad[gi] += float(np.sum((P * Dg[start:stop]).sum(axis=1) / s)) \
                        * (2.0 * inv[gi])
        log_norm_sum = sum(v for v, _ in norms)
        nll = -(total / n - math.log(n - 1) - log_norm_sum)
        if not with_grad:
            return nll
        grad = -(grad / n) + np.array([d for _, d in norms])
        return nll, grad


class ConditionalLooLikelihood:
    """Mean negative log leave-one-out conditional density of Y given X (cv_ml objective).

    statsmodels' KDEMultivariateConditional.loo_likelihood(bw, np.log) equals N * value.
    u = log h for y_groups then x_groups.  engine and query_rows as in LooLikelihood.
    """

    def __init__(self, y_groups: Sequence[KernelGroup], x_groups: Sequence[KernelGroup],
                 Y: np.ndarray, X: np.ndarray, *, block_rows: int = 512, engine: str = PAIRS,
                 query_rows: int | None = None, seed: int = 0):
        self.y_groups, self.x_groups = tuple(y_groups), tuple(x_groups)
        self.n = X.shape[0]
        if self.n < 2:
            raise ValueError(f"X: leave-one-out needs at least 2 samples, got {self.n}")
        self.engine = check_engine(engine)
        self.block_rows = int(block_rows)
        self.nfev = 0
        rows = query_subset(self.n, check_query_rows(query_rows), seed)
        if self.engine == PAIRS:
            YX = np.hstack([Y, X])
            self.pairs_x = PairSums(self.x_groups, X[rows], X, exclude=rows)
            self.pairs_yx = PairSums(self.y_groups + self.x_groups, YX[rows], YX, exclude=rows)
        else:
            _dense_scores_all(rows, self.n)
            self.Dy = _pair_matrices(self.y_groups, Y)
            self.Dx = _pair_matrices(self.x_groups, X)

    def __call__(self, u: np.ndarray, with_grad: bool = True):
        self.nfev += 1
        h = np.exp(np.asarray(u, dtype=np.float64))
        ny = len(self.y_groups)
        ynorm = [log_norm(g, hg) for g, hg in zip(self.y_groups, h[:ny], strict=True)]
        if self.engine == DENSE:
            return self._dense(h, ynorm, with_grad)
        lx, mx = self.pairs_x.log_sums(h[ny:], with_grad)
        lyx, myx = self.pairs_yx.log_sums(h, with_grad)
        val = -(float(np.mean(lyx - lx)) - sum(v for v, _ in ynorm))
        if not with_grad:
            return val
        md = myx.mean(axis=0)
        md[ny:] -= mx.mean(axis=0)
        grad = -md / (h * h)
        grad[:ny] += np.array([d for _, d in ynorm])
        return val, grad

    def _dense(self, h: np.ndarray, ynorm: list, with_grad: bool):
        ny = len(self.y_groups)
        hy, hx = h[:ny], h[ny:]
        n = self.n
        total = 0.0
        grad = np.zeros(len(h))
        for start in range(0, n, self.block_rows):
            stop = min(start + self.block_rows, n)
            rows = np.arange(stop - start)
            Ex = np.zeros((stop - start, n))
            for Dg, hg in zip(self.Dx, hx, strict=True):
                Ex -= Dg[start:stop] / (2.0 * hg * hg)
            Ex[rows, rows + start] = -np.inf
            Exy = Ex.copy()
            for Dg, hg in zip(self.Dy, hy, strict=True):
                Exy -= Dg[start:stop] / (2.0 * hg * hg)
            mx = Ex.max(axis=1, keepdims=True)
            Q = np.exp(Ex - mx)
            q = Q.sum(axis=1)
            mxy = Exy.max(axis=1, keepdims=True)
            R = np.exp(Exy - mxy)
            r = R.sum(axis=1)
            total += float(np.sum((np.log(r) + mxy[:, 0]) - (np.log(q) + mx[:, 0])))
            if with_grad:
                R /= r[:, None]
                Q /= q[:, None]
                for gi, (Dg, hg) in enumerate(zip(self.Dy, hy, strict=True)):
                    grad[gi] -= float(np.sum(R * Dg[start:stop])) / (hg * hg)
                R -= Q
                for gi, (Dg, hg) in enumerate(zip(self.Dx, hx, strict=True)):
                    grad[ny + gi] -= float(np.sum(R * Dg[start:stop])) / (hg * hg)
        val = -(total / n - sum(v for v, _ in ynorm))
        if not with_grad:
            return val
        grad /= n
        grad[:ny] += np.array([d for _, d in ynorm])
        return val, grad


def _x_gradient_block(Wb: np.ndarray, PW: np.ndarray, K: np.ndarray,
                      scaled_sqdists: Iterable[np.ndarray]) -> np.ndarray:
    """One row block's part of LSCV's gradient in the conditioning bandwidths, one entry per
    x group: the block's weights Wb, its W C W products PW and kernel sums K, and per group
    its squared distances over h^2 (the dense and the blocked engine share it)."""
    pw_rows, k_rows = PW.sum(axis=1), K.sum(axis=1)
    out = []
    for G in scaled_sqdists:
        gbar = (Wb * G).sum(axis=1)
        dq = 2.0 * (float(np.sum(PW * G)) - float(gbar @ pw_rows))
        db = float(np.sum(K * G)) - float(gbar @ k_rows)
        out.append(dq - 2.0 * db)
    return np.array(out)


class ConditionalLSCV:
    """Hall-Racine-Li least-squares CV of the conditional density f(y|x) (III.C, ISE).

    CV(h) = (1/N) sum_l [ int f_{-l}(y|X_l)^2 dy - 2 f_{-l}(Y_l|X_l) ]
          = (1/N) sum_l [ w_l^T C w_l - 2 sum_i w_li K_y(Y_l, Y_i) ],
    w_li = K_x(X_l, X_i) / sum_{i' != l} K_x(X_l, X_i') (w_ll = 0), C_ij = int K_y(y, Y_i)
    K_y(y, Y_j) dy in closed form.  This is statsmodels' KDEMultivariateConditional.imse.
    The quadratic term sum_l w_l^T C w_l = <C, W^T W> needs one SYRK (half a GEMM); the
    x-gradient one GEMM W C, done in row blocks.  Full N x N arrays held per evaluation: W, C,
    W^T W (and dC/dlog h with gradients); everything else is row-blocked.
    engine PAIRS holds no N x N array: per block of block_rows rows l it computes W_l and
    W_l C from the coordinates, C in column blocks (memory O(block_rows x N), time O(N^3 /
    block_rows) special-function evaluations: exact, for the subsample a large fit searches on).
    u = log h for y_groups then x_groups.
    """

    def __init__(self, y_groups: Sequence[KernelGroup], x_groups: Sequence[KernelGroup],
                 Y: np.ndarray, X: np.ndarray, *, block_rows: int = 512, engine: str = PAIRS):
        self.y_groups, self.x_groups = tuple(y_groups), tuple(x_groups)
        self.n = X.shape[0]
        if self.n < 3:
            raise ValueError(f"X: least-squares CV needs at least 3 samples, got {self.n}")
        self.engine = check_engine(engine)
        self.block_rows = int(block_rows)
        self.nfev = 0
        if self.engine == PAIRS:
            self.Y, self.X = np.asarray(Y, dtype=np.float64), np.asarray(X, dtype=np.float64)
            return
        self.Dy = _pair_matrices(self.y_groups, Y)
        self.Dx = _pair_matrices(self.x_groups, X)
        # C is symmetric: its special functions (i0e, i1e) are evaluated on the upper triangle
        iu, ju = np.triu_indices(self.n)
        self._up = iu * self.n + ju
        self._lo = ju * self.n + iu
        self._tri_w = np.where(iu == ju, 1.0, 2.0)
        self.Cparts = []
        for g, sl in zip(self.y_groups, column_slices(self.y_groups), strict=True):
            full = conv_parts(g, Y[:, sl], Y[:, sl])
            self.Cparts.append({"lin": full["lin"][iu, ju],
                                "ang": [(rho, cc[iu, ju]) for rho, cc in full["ang"]]})
            del full

    def weights(self, hx: np.ndarray) -> np.ndarray:
        """Leave-one-out conditioning weights w_li (rows sum to 1, zero diagonal)."""
        n = self.n
        E = np.zeros((n, n))
        for Dg, hg in zip(self.Dx, hx, strict=True):
            E -= Dg / (2.0 * hg * hg)
        np.fill_diagonal(E, -np.inf)
        E -= E.max(axis=1, keepdims=True)
        np.exp(E, out=E)
        E /= E.sum(axis=1, keepdims=True)
        return E

    def __call__(self, u: np.ndarray, with_grad: bool = True):
        self.nfev += 1
        h = np.exp(np.asarray(u, dtype=np.float64))
        if self.engine == PAIRS:
            return self._blocked(h, with_grad)
        ny = len(self.y_groups)
        hy, hx = h[:ny], h[ny:]
        n = self.n
        W = self.weights(hx)
        c_tri = np.zeros(self._up.shape[0])
        dlogC = []
        ynorm = []
        for g, parts, hg in zip(self.y_groups, self.Cparts, hy, strict=True):
            ynorm.append(log_norm(g, hg))
            lc, dlc = log_conv_from_parts(g, parts, hg, with_grad=with_grad)
            c_tri += lc
            dlogC.append(dlc)
        np.exp(c_tri, out=c_tri)
        C = np.empty((n, n))
        Cf = C.reshape(-1)
        Cf[self._up] = c_tri
        Cf[self._lo] = c_tri
        S = W.T @ W
        s_tri = S.reshape(-1)[self._up]
        s_tri *= self._tri_w
        del S
        quad = float(c_tri @ s_tri)
        grad = np.zeros(len(h))
        if with_grad:
            for gi, dlc in enumerate(dlogC):
                dlc *= c_tri
                grad[gi] = float(dlc @ s_tri)
        del s_tri, dlogC, c_tri
        lnorm = sum(v for v, _ in ynorm)
        bsum = 0.0
        for start in range(0, n, self.block_rows):
            sl = slice(start, min(start + self.block_rows, n))
            Wb = W[sl]
            K = np.full((Wb.shape[0], n), -lnorm)
            for Dg, hg in zip(self.Dy, hy, strict=True):
                K -= Dg[sl] / (2.0 * hg * hg)
            np.exp(K, out=K)
            K *= Wb
            bsum += float(K.sum())
            if not with_grad:
                continue
            for gi, (Dg, hg) in enumerate(zip(self.Dy, hy, strict=True)):
                db = float(np.sum(K * Dg[sl])) / (hg * hg) - ynorm[gi][1] * float(K.sum())
                grad[gi] -= 2.0 * db
            PW = Wb @ C
            PW *= Wb
            grad[ny:] += _x_gradient_block(
                Wb, PW, K, (Dg[sl] / (hg * hg) for Dg, hg in zip(self.Dx, hx, strict=True)))
        val = (quad - 2.0 * bsum) / n
        if not with_grad:
            return val
        return val, grad / n

    def _blocked(self, h: np.ndarray, with_grad: bool):
        ny = len(self.y_groups)
        hy, hx = h[:ny], h[ny:]
        n, Y, X = self.n, self.Y, self.X
        ysl, xsl = column_slices(self.y_groups), column_slices(self.x_groups)
        ynorm = [log_norm(g, hg) for g, hg in zip(self.y_groups, hy, strict=True)]
        lnorm = sum(v for v, _ in ynorm)
        quad = bsum = 0.0
        grad = np.zeros(len(h))
        for start in range(0, n, self.block_rows):
            rows = np.arange(start, min(start + self.block_rows, n))
            Gx = [sqdist(g, X[rows, sl], X[:, sl]) / (hg * hg)
                  for g, sl, hg in zip(self.x_groups, xsl, hx, strict=True)]
            E = -0.5 * sum(Gx)
            E[np.arange(rows.size), rows] = -np.inf
            E -= E.max(axis=1, keepdims=True)
            Wb = np.exp(E)
            Wb /= Wb.sum(axis=1, keepdims=True)
            WC = np.empty_like(Wb)
            for cstart in range(0, n, self.block_rows):
                cols = slice(cstart, min(cstart + self.block_rows, n))
                logc = np.zeros((n, cols.stop - cstart))
                dlogc = []
                for g, sl, hg in zip(self.y_groups, ysl, hy, strict=True):
                    lc, dlc = log_conv_from_parts(g, conv_parts(g, Y[:, sl], Y[cols, sl]), hg,
                                                  with_grad=with_grad)
                    logc += lc
                    dlogc.append(dlc)
                Cb = np.exp(logc)
                WC[:, cols] = Wb @ Cb
                if with_grad:
                    for gi, dlc in enumerate(dlogc):
                        dlc *= Cb
                        grad[gi] += float(np.sum((Wb @ dlc) * Wb[:, cols]))
            PW = WC
            PW *= Wb
            quad += float(PW.sum())
            Dy = [sqdist(g, Y[rows, sl], Y[:, sl]) for g, sl in zip(self.y_groups, ysl,
                                                                    strict=True)]
            K = np.full((rows.size, n), -lnorm)
            for Dg, hg in zip(Dy, hy, strict=True):
                K -= Dg / (2.0 * hg * hg)
            np.exp(K, out=K)
            K *= Wb
            k_total = float(K.sum())
            bsum += k_total
            if not with_grad:
                continue
            for gi, (Dg, hg) in enumerate(zip(Dy, hy, strict=True)):
                grad[gi] -= 2.0 * (float(np.sum(K * Dg)) / (hg * hg) - ynorm[gi][1] * k_total)
            grad[ny:] += _x_gradient_block(Wb, PW, K, Gx)
        val = (quad - 2.0 * bsum) / n
        if not with_grad:
            return val
        return val, grad / n


@dataclass
class BandwidthResult:
    """Outcome of a bandwidth search."""

    bandwidth: np.ndarray
    objective: float
    nfev: int
    success: bool
    message: str


def minimize_bandwidth(objective: Callable, h0: np.ndarray, *, factor: float = 1e3,
                       max_iter: int = 100, tol: float = 1e-9) -> BandwidthResult:
    """Minimise objective(log h) with L-BFGS-B and analytic gradients, h in [h0/f, h0*f].

    log-bandwidth parametrisation keeps h positive and makes the problem scale-free.
    """
    u0 = np.log(np.asarray(h0, dtype=np.float64))
    lf = math.log(factor)
    bounds = [(v - lf, v + lf) for v in u0]
    nfev0 = getattr(objective, "nfev", 0)
    res = minimize(objective, u0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": max_iter, "ftol": tol, "gtol": 1e-7})
    nfev = getattr(objective, "nfev", nfev0) - nfev0
    return BandwidthResult(bandwidth=np.exp(res.x), objective=float(res.fun), nfev=int(nfev),
                           success=bool(res.success), message=str(res.message))


def start_bandwidths(groups: Sequence[KernelGroup], X: np.ndarray,
                     d_total: int | None = None) -> np.ndarray:
    """Rule-of-thumb starting bandwidths, one per group."""
    from .kernels import rule_of_thumb

    d = total_dim(groups) if d_total is None else d_total
    return np.array([rule_of_thumb(g, X[:, sl], X.shape[0], d)
                     for g, sl in zip(groups, column_slices(groups), strict=True)])


class LooPosteriorLogLoss:
    """Mean leave-one-out log-loss of the KDE Bayes posterior P(pi_1 | x) (a discriminative
    bandwidth criterion; not in paper 000, which fits each class density by its likelihood).

    For training sample j the class densities are the KDEs of both classes with sample j left
    out of its own class, P_{-j}(x | pi_k) = (1/M_kj) sum_{i in k, i != j} prod_g K_{h_kg},
    M_kj = N_k - [y_j = k]; the priors are p_k = N_k / N as in the classifier.  With
    f_j = log p_1 P_{-j}(X_j | pi_1) - log p_0 P_{-j}(X_j | pi_0),

        LL(h) = (1/N) sum_j log(1 + exp(-(2 y_j - 1) f_j)).

    The likelihood of each class density rewards resolving structure of P(x | pi_k) that is
    the same in both classes (e.g. an input that is correlated with another but carries no
    information on the label); that structure cancels in the posterior but its small
    bandwidths make the density ratio noisy where data are sparse.  This criterion scores the
    probabilities themselves.

    u = log h: shared=True one bandwidth per group for both classes (len G), else the
    not-grasped class's G then the grasped class's G (len 2 G).  engine and query_rows as in
    LooLikelihood (the subset's rows j are scored against every trial of both classes).
    """

    def __init__(self, groups: Sequence[KernelGroup], X: np.ndarray, y: np.ndarray, *,
                 shared: bool = False, block_rows: int = 512, engine: str = PAIRS,
                 query_rows: int | None = None, seed: int = 0):
        self.groups = tuple(groups)
        y = np.asarray(y, dtype=bool)
        self.n = X.shape[0]
        if y.shape != (self.n,):
            raise ValueError(f"y: expected {self.n} labels, got shape {y.shape}")
        self.counts = np.array([np.sum(~y), np.sum(y)])
        if np.any(self.counts < 2):
            raise ValueError(f"y: leave-one-out needs at least 2 samples of each class, got "
                             f"{tuple(int(c) for c in self.counts)}")
        self.y = y
        self.shared = bool(shared)
        self.cols = [np.flatnonzero(~y), np.flatnonzero(y)]
        self.engine = check_engine(engine)
        self.block_rows = int(block_rows)
        self.nfev = 0
        self.rows = query_subset(self.n, check_query_rows(query_rows), seed)
        if self.engine == PAIRS:
            self.pairs = []
            for k, cols in enumerate(self.cols):
                own = self.y[self.rows] == bool(k)
                exclude = np.full(self.rows.size, -1)
                exclude[own] = np.searchsorted(cols, self.rows[own])
                self.pairs.append(PairSums(self.groups, X[self.rows], X[cols], exclude))
            return
        _dense_scores_all(self.rows, self.n)
        # per class: its columns of every group's pair matrix, (G, N, N_k) contiguous, so an
        # evaluation reads each once (no column gather per call)
        self.D = [np.stack([sqdist(g, X[:, sl], X[cols][:, sl]) for g, sl in
                            zip(self.groups, column_slices(self.groups), strict=True)])
                  for cols in self.cols]

    def _pair_log_density(self, k: int, h: np.ndarray, with_grad: bool):
        """LOO log P(X_j | pi_k) for the scored rows, and d/d log h_kg (rows x G)."""
        own = self.y[self.rows] == bool(k)
        norms = [log_norm(g, hg) for g, hg in zip(self.groups, h, strict=True)]
        log_sum, mean_d = self.pairs[k].log_sums(h, with_grad)
        L = log_sum - np.log(self.counts[k] - own) - sum(v for v, _ in norms)
        if not with_grad:
            return L, None
        return L, mean_d / (h * h) - np.array([d for _, d in norms])

    def _dense_block(self, hk: list[np.ndarray], start: int, with_grad: bool):
        stop = min(start + self.block_rows, self.n)
        return (np.arange(start, stop), self._class_log_density(0, hk[0], start, stop, with_grad),
                self._class_log_density(1, hk[1], start, stop, with_grad))

    def _class_log_density(self, k: int, h: np.ndarray, start: int, stop: int,
                           with_grad: bool):
        """LOO log P(X_j | pi_k) for rows start:stop, and d/d log h_kg (rows x G)."""
        cols = self.cols[k]
        inv = 1.0 / (2.0 * h * h)
        Dk = self.D[k][:, start:stop]
        E = np.tensordot(-inv, Dk, axes=1)
        rows = np.arange(start, stop)
        own = self.y[rows] == bool(k)
        # position of row j among class k's columns (j is in class k exactly when own)
        pos = np.searchsorted(cols, rows[own])
        E[np.flatnonzero(own), pos] = -np.inf
        m = self.counts[k] - own.astype(np.float64)
        mx = E.max(axis=1, keepdims=True)
        P = np.exp(E - mx)
        s = P.sum(axis=1)
        norms = [log_norm(g, hg) for g, hg in zip(self.groups, h, strict=True)]
        L = np.log(s) + mx[:, 0] - np.log(m) - sum(v for v, _ in norms)
        if not with_grad:
            return L, None
        dL = np.empty((stop - start, len(self.groups)))
        for gi in range(len(self.groups)):
            dL[:, gi] = (np.einsum("ij,ij->i", P, Dk[gi]) / s * (2.0 * inv[gi])
                         - norms[gi][1])
        return L, dL

    def __call__(self, u: np.ndarray, with_grad: bool = True):
        self.nfev += 1
        h = np.exp(np.asarray(u, dtype=np.float64))
        G = len(self.groups)
        hk = [h, h] if self.shared else [h[:G], h[G:]]
        lp = np.log(self.counts / self.counts.sum())
        total = 0.0
        g0, g1 = np.zeros(G), np.zeros(G)
        if self.engine == PAIRS:
            blocks = [(self.rows, self._pair_log_density(0, hk[0], with_grad),
                       self._pair_log_density(1, hk[1], with_grad))]
        else:
            blocks = (self._dense_block(hk, start, with_grad)
                      for start in range(0, self.n, self.block_rows))
        for rows, (L0, d0), (L1, d1) in blocks:
            f = (L1 + lp[1]) - (L0 + lp[0])
            sign = np.where(self.y[rows], 1.0, -1.0)
            total += float(np.sum(np.logaddexp(0.0, -sign * f)))
            if with_grad:
                r = expit(f) - self.y[rows]          # d loss_j / d f_j
                g1 += r @ d1
                g0 -= r @ d0
        val = total / self.rows.size
        if not with_grad:
            return val
        grad = (g0 + g1) if self.shared else np.concatenate([g0, g1])
        return val, grad / self.rows.size
