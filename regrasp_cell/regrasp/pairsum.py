"""Kernel sums over all pairs of query rows and kernel centres in O(N) memory (issue 21).

The CV objectives of III.B and III.C need, for every query row j, the log of a sum over the
centres k of prod_g exp(-D_g(j, k) / (2 h_g^2)) and the kernel-weighted mean of each group's
distance D_g (their gradient in log h).  The dense path (bandwidth.py, engine "dense") keeps
one N x N matrix per group; this module streams the pairs instead, one query row per thread.

Every coordinate is embedded so that its distance is Euclidean: a linear coordinate u with
scale sigma as sigma u, an angular one with radius rho as rho (cos u, sin u) (the chord:
|rho e^{ia} - rho e^{ib}|^2 = 2 rho^2 (1 - cos(a - b)), III.B's D_s term).  Every pair is
summed (log-sum-exp from the row's largest term), so the sums are exact: no truncation, and
coordinates whose bandwidth is larger than their data range need no special case.  Measured
at N = 4000, one thread: 14 ns per pair with gradients, against 47 ns for the dense path.
Hand-written (numba) because no library fuses these sums with their gradients.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from .kernels import KernelGroup, column_slices

_FASTMATH = {"nsz", "contract", "reassoc"}
"""Lets the sums over centres vectorise (their order of addition changes, by rounding only);
exp and log stay exact (no approximate-function flag)."""

PARALLEL_MIN_PAIRS = 4_000_000
"""Sums of fewer pairs run serially: a parallel call for them cost 6x the CPU time (a 260-trial
bundle fit: 62 CPU s in parallel calls, 14 in parallel calls on one thread, 6 serially; the
dense path took 10)."""

NO_EXCLUSION = -1
"""exclude value of a query row that leaves no centre out."""


def embed(groups: Sequence[KernelGroup], X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Features whose squared differences sum to each group's D_g, and each one's group index.

    X holds the groups' columns side by side (kernels.column_slices)."""
    features, owner = [], []
    for gi, (g, sl) in enumerate(zip(groups, column_slices(groups), strict=True)):
        for c, col in zip(g.coords, X[:, sl].T, strict=True):
            if c.kind == "angular":
                features += [c.scale * np.cos(col), c.scale * np.sin(col)]
                owner += [gi, gi]
            else:
                features.append(c.scale * col)
                owner.append(gi)
    return np.ascontiguousarray(np.column_stack(features)), np.asarray(owner, dtype=np.int64)


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
def _row_weights(r, FqT, FcT, weight, excluded):
    """Query row r's kernel weights of every centre over the largest one, their sum and the
    largest exponent: the exponents (minus the weighted squared distances, one feature at a
    time, vectorised; centre `excluded` left out when >= 0), then their exponentials."""
    p, n = FcT.shape
    e = np.zeros(n)
    for f in range(p):
        q = FqT[f, r]
        wf = weight[f]
        for k in range(n):
            diff = q - FcT[f, k]
            e[k] -= diff * diff * wf
    if excluded >= 0:
        e[excluded] = -np.inf
    top = e.max()
    total = 0.0
    for k in range(n):
        e[k] = np.exp(e[k] - top)
        total += e[k]
    return e, total, top


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
def _one_row(r, FqT, FcT, owner, weight, exclude, with_mean, log_sum, mean_d):
    """Query row r: the log-sum-exp of its kernel exponents, then the kernel-weighted sum of
    each group's distance."""
    e, total, top = _row_weights(r, FqT, FcT, weight, exclude[r])
    log_sum[r] = np.log(total) + top
    if with_mean:
        p, n = FcT.shape
        for f in range(p):
            q = FqT[f, r]
            acc = 0.0
            for k in range(n):
                diff = q - FcT[f, k]
                acc += e[k] * diff * diff
            mean_d[r, owner[f]] += acc / total


@numba.njit(parallel=True, cache=True, nogil=True)
def _rows_parallel(FqT, FcT, owner, weight, exclude, n_groups, with_mean):
    m = FqT.shape[1]
    log_sum = np.empty(m)
    mean_d = np.zeros((m, n_groups))
    for r in numba.prange(m):
        _one_row(r, FqT, FcT, owner, weight, exclude, with_mean, log_sum, mean_d)
    return log_sum, mean_d


@numba.njit(cache=True, nogil=True)
def _rows_serial(FqT, FcT, owner, weight, exclude, n_groups, with_mean):
    m = FqT.shape[1]
    log_sum = np.empty(m)
    mean_d = np.zeros((m, n_groups))
    for r in range(m):
        _one_row(r, FqT, FcT, owner, weight, exclude, with_mean, log_sum, mean_d)
    return log_sum, mean_d


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
def _weighted_row(r, FqT, FcT, weight, values, out):
    """Query row r: the kernel-weighted mean of each row of values over the centres."""
    e, total, _ = _row_weights(r, FqT, FcT, weight, -1)
    n = FcT.shape[1]
    for j in range(values.shape[0]):
        acc = 0.0
        for k in range(n):
            acc += e[k] * values[j, k]
        out[r, j] = acc / total


@numba.njit(parallel=True, cache=True, nogil=True)
def _means_parallel(FqT, FcT, weight, values):
    out = np.empty((FqT.shape[1], values.shape[0]))
    for r in numba.prange(FqT.shape[1]):
        _weighted_row(r, FqT, FcT, weight, values, out)
    return out


@numba.njit(cache=True, nogil=True)
def _means_serial(FqT, FcT, weight, values):
    out = np.empty((FqT.shape[1], values.shape[0]))
    for r in range(FqT.shape[1]):
        _weighted_row(r, FqT, FcT, weight, values, out)
    return out


class PairSums:
    """Streams kernel sums of query rows against centres for one set of kernel groups.

    log_sums(h) returns, per query row j, log sum_k prod_g exp(-D_g(j,k) / (2 h_g^2)) over the
    centres k != exclude[j], and the kernel-weighted mean of D_g over the same k (rows x G);
    d/d log h_g of the first is the second divided by h_g^2.
    """

    def __init__(self, groups: Sequence[KernelGroup], queries: np.ndarray, centres: np.ndarray,
                 exclude: np.ndarray | None = None) -> None:
        self.groups = tuple(groups)
        Fq, self.owner = embed(self.groups, queries)
        self.FqT = np.ascontiguousarray(Fq.T)
        self.FcT = np.ascontiguousarray(embed(self.groups, centres)[0].T)
        m = Fq.shape[0]
        self.exclude = (np.full(m, NO_EXCLUSION, dtype=np.int64) if exclude is None
                        else np.ascontiguousarray(exclude, dtype=np.int64))
        if self.exclude.shape != (m,):
            raise ValueError(f"exclude: expected {m} indices, got shape {self.exclude.shape}")

    @property
    def n_rows(self) -> int:
        return self.FqT.shape[1]

    @property
    def n_pairs(self) -> int:
        return self.FqT.shape[1] * self.FcT.shape[1]

    def log_sums(self, h: np.ndarray, with_mean: bool = True, start: int = 0,
                 stop: int | None = None, *, serial: bool = False
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The query rows start:stop (all by default); serial=True keeps to one thread (a Ray
        task holds one CPU), else a large sum runs on numba's threads."""
        weight = 1.0 / (2.0 * np.asarray(h, dtype=np.float64)[self.owner] ** 2)
        stop = self.n_rows if stop is None else stop
        whole = start == 0 and stop == self.n_rows
        FqT = self.FqT if whole else np.ascontiguousarray(self.FqT[:, start:stop])
        small = serial or FqT.shape[1] * self.FcT.shape[1] < PARALLEL_MIN_PAIRS
        rows = _rows_serial if small else _rows_parallel
        return rows(FqT, self.FcT, self.owner, weight, self.exclude[start:stop],
                    len(self.groups), with_mean)


def weighted_means(groups: Sequence[KernelGroup], queries: np.ndarray, centres: np.ndarray,
                   h: np.ndarray, values: np.ndarray) -> np.ndarray:
    """sum_k K_h(q, c_k) values_k / sum_k K_h(q, c_k) per query row q (rows x columns of
    values), the kernel a product over groups; streamed like PairSums (O(rows + N) memory)."""
    Fq, owner = embed(groups, queries)
    Fc, _ = embed(groups, centres)
    weight = 1.0 / (2.0 * np.asarray(h, dtype=np.float64)[owner] ** 2)
    means = _means_serial if Fq.shape[0] * Fc.shape[0] < PARALLEL_MIN_PAIRS else _means_parallel
    return means(np.ascontiguousarray(Fq.T), np.ascontiguousarray(Fc.T), weight,
                 np.ascontiguousarray(np.asarray(values, dtype=np.float64).T))


def query_subset(n: int, query_rows: int | None, seed: int) -> np.ndarray:
    """Rows a CV objective scores: all n, or a seeded sorted subset of query_rows of them
    (every row stays a kernel centre)."""
    if query_rows is None or n <= query_rows:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=int(query_rows), replace=False))
