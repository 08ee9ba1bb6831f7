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
evaluation cost O(query_rows x N) (KDEBayesClassifier's large fits).  The PAIRS engine's sums
over query rows run on an executor (rowblocks: in process, or as Ray tasks when a fit runs
under rowblocks.executing), added block by block in a fixed order, so both give one answer.
engine_for picks DENSE in process and PAIRS where the objective would run on Ray (the
conditional model's choice).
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
from .rowblocks import SUM_BLOCK_ROWS, Executor, add_blocks, block_sums, current_executor

DENSE = "dense"
PAIRS = "pairs"
ENGINES = (DENSE, PAIRS)
"""How an objective sums over pairs: DENSE keeps one N x N matrix per kernel group (the
reference), PAIRS streams them (pairsum, O(N) memory)."""


def check_engine(engine: str) -> str:
    if engine not in ENGINES:
        raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
    return engine


def engine_for(n_pairs: int, executor: Executor | None = None) -> str:
    """The engine of an objective of n_pairs pairs per evaluation (its RowWork's n_pairs; the
    objectives' pairs_per_evaluation): PAIRS where executor (by default
    rowblocks.current_executor(), the one a fit runs under) would run it on Ray, so that its
    row blocks go there; DENSE otherwise, which in one process is the faster engine of the
    conditional model's objectives on the at most ConditionalKDE.search_n trials they search
    on (its LSCV twice as fast at 2000 trials).  Both engines give the same numbers to rounding
    (test_pairsum)."""
    return PAIRS if (executor or current_executor()).on_ray(n_pairs) else DENSE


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


@dataclass
class _LooRows:
    """LooLikelihood's sums over query rows (rowblocks.RowWork): per block, the sum of the
    rows' log kernel sums and of their weighted mean distances."""

    pairs: PairSums
    block_rows: int = SUM_BLOCK_ROWS

    @property
    def n_rows(self) -> int:
        return self.pairs.n_rows

    @property
    def n_pairs(self) -> int:
        return self.pairs.n_pairs

    def terms(self, h: np.ndarray, start: int, stop: int, with_grad: bool,
              serial: bool) -> np.ndarray:
        log_sum, mean_d = self.pairs.log_sums(h, with_grad, start, stop, serial=serial)
        rows = np.column_stack([log_sum, mean_d]) if with_grad else log_sum
        return block_sums(rows, self.block_rows)


class LooLikelihood:
    """Mean negative log of the leave-one-out KDE density at each sample.

    NLL(h) = -(1/N) sum_j log( (1/(N-1)) sum_{k != j} prod_g K_{h_g}(X_j, X_k) ).
    statsmodels' KDEMultivariate.loo_likelihood(bw, np.log) equals N * NLL - N log(N - 1).
    engine: DENSE or PAIRS (ENGINES).  query_rows (PAIRS only): above this many samples the
    mean runs over a seeded subset of that many rows j, every sample staying a kernel centre
    (exact at or below it).  executor (PAIRS only): where the row sums run (rowblocks; by
    default rowblocks.current_executor()); `work` is the data it was given (a RowWork).
    """

    def __init__(self, groups: Sequence[KernelGroup], X: np.ndarray, *, block_rows: int = 512,
                 engine: str = PAIRS, query_rows: int | None = None, seed: int = 0,
                 executor: Executor | None = None):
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
            self.work = _LooRows(self.pairs)
            self._sums = (executor or current_executor()).bind(self.work)
        else:
            _dense_scores_all(self.rows, self.n)
            self.D = _pair_matrices(self.groups, X)

    def __call__(self, u: np.ndarray, with_grad: bool = True):
        self.nfev += 1
        h = np.exp(np.asarray(u, dtype=np.float64))
        if self.engine == DENSE:
            return self._dense(h, with_grad)
        norms = [log_norm(g, hg) for g, hg in zip(self.groups, h, strict=True)]
        total = self._sums(h, with_grad) / self.rows.size
        nll = -(float(total[0]) - math.log(self.n - 1) - sum(v for v, _ in norms))
        if not with_grad:
            return nll
        return nll, -total[1:] / (h * h) + np.array([d for _, d in norms])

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


@dataclass
class _ConditionalLooRows:
    """ConditionalLooLikelihood's sums over query rows (rowblocks.RowWork): per block, the
    log conditional densities, then the weighted mean distances of the joint and of the
    conditioning kernel sums."""

    pairs_x: PairSums
    pairs_yx: PairSums
    n_y: int
    block_rows: int = SUM_BLOCK_ROWS

    @property
    def n_rows(self) -> int:
        return self.pairs_x.n_rows

    @property
    def n_pairs(self) -> int:
        return self.pairs_yx.n_pairs

    def terms(self, h: np.ndarray, start: int, stop: int, with_grad: bool,
              serial: bool) -> np.ndarray:
        lx, mx = self.pairs_x.log_sums(h[self.n_y:], with_grad, start, stop, serial=serial)
        lyx, myx = self.pairs_yx.log_sums(h, with_grad, start, stop, serial=serial)
        rows = np.column_stack([lyx - lx, myx, mx]) if with_grad else lyx - lx
        return block_sums(rows, self.block_rows)


class ConditionalLooLikelihood:
    """Mean negative log leave-one-out conditional density of Y given X (cv_ml objective).

    statsmodels' KDEMultivariateConditional.loo_likelihood(bw, np.log) equals N * value.
    u = log h for y_groups then x_groups.  engine, query_rows and executor as in
    LooLikelihood.
    """

    @staticmethod
    def pairs_per_evaluation(n: int, block_rows: int) -> int:
        """The PAIRS engine's pairs per evaluation on n samples, every row a query (its
        RowWork's n_pairs; block_rows does not change it)."""
        return n * n

    def __init__(self, y_groups: Sequence[KernelGroup], x_groups: Sequence[KernelGroup],
                 Y: np.ndarray, X: np.ndarray, *, block_rows: int = 512, engine: str = PAIRS,
                 query_rows: int | None = None, seed: int = 0,
                 executor: Executor | None = None):
        self.y_groups, self.x_groups = tuple(y_groups), tuple(x_groups)
        self.n = X.shape[0]
        if self.n < 2:
            raise ValueError(f"X: leave-one-out needs at least 2 samples, got {self.n}")
        self.engine = check_engine(engine)
        self.block_rows = int(block_rows)
        self.nfev = 0
        rows = query_subset(self.n, check_query_rows(query_rows), seed)
        self.n_rows = rows.size
        if self.engine == PAIRS:
            YX = np.hstack([Y, X])
            self.work = _ConditionalLooRows(
                PairSums(self.x_groups, X[rows], X, exclude=rows),
                PairSums(self.y_groups + self.x_groups, YX[rows], YX, exclude=rows),
                len(self.y_groups))
            self._sums = (executor or current_executor()).bind(self.work)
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
        total = self._sums(h, with_grad) / self.n_rows
        val = -(float(total[0]) - sum(v for v, _ in ynorm))
        if not with_grad:
            return val
        md = total[1:1 + h.size].copy()
        md[ny:] -= total[1 + h.size:]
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


@dataclass
class _LSCVRows:
    """ConditionalLSCV's blocked sums (rowblocks.RowWork): per block of block_rows rows l,
    its quadratic term sum_l w_l^T C w_l, its sum_l sum_i w_li K_y(Y_l, Y_i) and both
    terms' gradient (C in column blocks: memory O(block_rows x N))."""

    y_groups: tuple[KernelGroup, ...]
    x_groups: tuple[KernelGroup, ...]
    Y: np.ndarray
    X: np.ndarray
    block_rows: int

    @property
    def n_rows(self) -> int:
        return self.X.shape[0]

    @property
    def n_pairs(self) -> int:
        return ConditionalLSCV.pairs_per_evaluation(self.n_rows, self.block_rows)

    def terms(self, h: np.ndarray, start: int, stop: int, with_grad: bool,
              serial: bool) -> np.ndarray:
        """serial: unused (numpy's BLAS threads follow the process's settings; a Ray task of
        one CPU gets one)."""
        return np.vstack([self._block(h, np.arange(b, min(b + self.block_rows, stop)),
                                      with_grad)
                          for b in range(start, stop, self.block_rows)])

    def _block(self, h: np.ndarray, rows: np.ndarray, with_grad: bool) -> np.ndarray:
        ny = len(self.y_groups)
        hy, hx = h[:ny], h[ny:]
        n, Y, X = self.n_rows, self.Y, self.X
        ysl, xsl = column_slices(self.y_groups), column_slices(self.x_groups)
        ynorm = [log_norm(g, hg) for g, hg in zip(self.y_groups, hy, strict=True)]
        lnorm = sum(v for v, _ in ynorm)
        grad = np.zeros(len(h))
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
        quad = float(PW.sum())
        Dy = [sqdist(g, Y[rows, sl], Y[:, sl]) for g, sl in zip(self.y_groups, ysl, strict=True)]
        K = np.full((rows.size, n), -lnorm)
        for Dg, hg in zip(Dy, hy, strict=True):
            K -= Dg / (2.0 * hg * hg)
        np.exp(K, out=K)
        K *= Wb
        k_total = float(K.sum())
        if not with_grad:
            return np.array([quad, k_total])
        for gi, (Dg, hg) in enumerate(zip(Dy, hy, strict=True)):
            grad[gi] -= 2.0 * (float(np.sum(K * Dg)) / (hg * hg) - ynorm[gi][1] * k_total)
        grad[ny:] += _x_gradient_block(Wb, PW, K, Gx)
        return np.concatenate([[quad, k_total], grad])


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
    block_rows) special-function evaluations: exact, for the subsample a large fit searches on);
    its blocks run on executor as in LooLikelihood.
    u = log h for y_groups then x_groups.
    """

    @staticmethod
    def pairs_per_evaluation(n: int, block_rows: int) -> int:
        """The PAIRS engine's kernel pairs per evaluation on n samples: each block of
        block_rows rows computes all n x n of C, and every row its x and y kernels against
        all n."""
        return (-(-n // block_rows) + 2) * n * n

    def __init__(self, y_groups: Sequence[KernelGroup], x_groups: Sequence[KernelGroup],
                 Y: np.ndarray, X: np.ndarray, *, block_rows: int = 512, engine: str = PAIRS,
                 executor: Executor | None = None):
        self.y_groups, self.x_groups = tuple(y_groups), tuple(x_groups)
        self.n = X.shape[0]
        if self.n < 3:
            raise ValueError(f"X: least-squares CV needs at least 3 samples, got {self.n}")
        self.engine = check_engine(engine)
        self.block_rows = int(block_rows)
        self.nfev = 0
        if self.engine == PAIRS:
            self.work = _LSCVRows(self.y_groups, self.x_groups, np.asarray(Y, dtype=np.float64),
                                  np.asarray(X, dtype=np.float64), self.block_rows)
            self._sums = (executor or current_executor()).bind(self.work)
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
        total = self._sums(h, with_grad) / self.n
        val = float(total[0] - 2.0 * total[1])
        if not with_grad:
            return val
        return val, total[2:]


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


def _class_split(h: np.ndarray, n_groups: int, shared: bool) -> list[np.ndarray]:
    """LooPosteriorLogLoss's bandwidths of each class from its u (shared or per class)."""
    return [h, h] if shared else [h[:n_groups], h[n_groups:]]


def _posterior_row_terms(f: np.ndarray, y: np.ndarray, d0: np.ndarray | None,
                         d1: np.ndarray | None) -> np.ndarray:
    """Per scored row: its log-loss from the log-odds f and label y, then (with the class
    log densities' gradients d0, d1) its gradient terms for class 1's and class 0's
    bandwidths."""
    loss = np.logaddexp(0.0, -np.where(y, 1.0, -1.0) * f)
    if d0 is None:
        return loss
    r = (expit(f) - y)[:, None]          # d loss_j / d f_j
    return np.column_stack([loss, r * d1, -r * d0])


@dataclass
class _PosteriorRows:
    """LooPosteriorLogLoss's sums over its scored rows (rowblocks.RowWork): per block, the
    rows' log-loss and its gradient terms (class 1's bandwidths, then class 0's)."""

    groups: tuple[KernelGroup, ...]
    pairs: tuple[PairSums, PairSums]
    y: np.ndarray
    """labels of the scored rows"""
    counts: np.ndarray
    shared: bool
    block_rows: int = SUM_BLOCK_ROWS

    @property
    def n_rows(self) -> int:
        return self.y.size

    @property
    def n_pairs(self) -> int:
        return self.pairs[0].n_pairs + self.pairs[1].n_pairs

    def terms(self, h: np.ndarray, start: int, stop: int, with_grad: bool,
              serial: bool) -> np.ndarray:
        hk = _class_split(h, len(self.groups), self.shared)
        lp = np.log(self.counts / self.counts.sum())
        y = self.y[start:stop]
        L, dL = [], []
        for k in range(2):
            norms = [log_norm(g, hg) for g, hg in zip(self.groups, hk[k], strict=True)]
            log_sum, mean_d = self.pairs[k].log_sums(hk[k], with_grad, start, stop,
                                                     serial=serial)
            L.append(log_sum - np.log(self.counts[k] - (y == bool(k)))
                     - sum(v for v, _ in norms) + lp[k])
            dL.append(mean_d / (hk[k] * hk[k]) - np.array([d for _, d in norms])
                      if with_grad else None)
        return block_sums(_posterior_row_terms(L[1] - L[0], y, dL[0], dL[1]), self.block_rows)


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
    not-grasped class's G then the grasped class's G (len 2 G).  engine, query_rows and
    executor as in LooLikelihood (the subset's rows j are scored against every trial of both
    classes).
    """

    def __init__(self, groups: Sequence[KernelGroup], X: np.ndarray, y: np.ndarray, *,
                 shared: bool = False, block_rows: int = 512, engine: str = PAIRS,
                 query_rows: int | None = None, seed: int = 0,
                 executor: Executor | None = None):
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
            pairs = []
            for k, cols in enumerate(self.cols):
                own = self.y[self.rows] == bool(k)
                exclude = np.full(self.rows.size, -1)
                exclude[own] = np.searchsorted(cols, self.rows[own])
                pairs.append(PairSums(self.groups, X[self.rows], X[cols], exclude))
            self.work = _PosteriorRows(self.groups, (pairs[0], pairs[1]), self.y[self.rows],
                                       self.counts, self.shared)
            self._sums = (executor or current_executor()).bind(self.work)
            return
        _dense_scores_all(self.rows, self.n)
        # per class: its columns of every group's pair matrix, (G, N, N_k) contiguous, so an
        # evaluation reads each once (no column gather per call)
        self.D = [np.stack([sqdist(g, X[:, sl], X[cols][:, sl]) for g, sl in
                            zip(self.groups, column_slices(self.groups), strict=True)])
                  for cols in self.cols]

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
        sums = self._sums if self.engine == PAIRS else self._dense_sums
        total = sums(h, with_grad) / self.rows.size
        if not with_grad:
            return float(total[0])
        g1, g0 = total[1:1 + G], total[1 + G:]
        return float(total[0]), (g0 + g1) if self.shared else np.concatenate([g0, g1])

    def _dense_sums(self, h: np.ndarray, with_grad: bool) -> np.ndarray:
        hk = _class_split(h, len(self.groups), self.shared)
        lp = np.log(self.counts / self.counts.sum())
        parts = []
        for start in range(0, self.n, self.block_rows):
            rows, (L0, d0), (L1, d1) = self._dense_block(hk, start, with_grad)
            terms = _posterior_row_terms((L1 + lp[1]) - (L0 + lp[0]), self.y[rows], d0, d1)
            parts.append(block_sums(terms, terms.shape[0]))
        return add_blocks(np.vstack(parts))
