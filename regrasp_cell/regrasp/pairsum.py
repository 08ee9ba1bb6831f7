"""Kernel sums over all pairs of query rows and kernel centres in O(N) memory (issue 21).

The CV objectives of III.B and III.C need, for every query row j, the log of a sum over the
centres k of prod_g exp(-D_g(j, k) / (2 h_g^2)) and the kernel-weighted mean of each group's
distance D_g (their gradient in log h).  The dense path (bandwidth.py, engine "dense") keeps
one N x N matrix per group; this module streams the pairs instead, one query row per thread.

Every coordinate is embedded so that its distance is Euclidean: a linear coordinate u with
scale sigma as sigma u, an angular one with radius rho as rho (cos u, sin u) (the chord:
|rho e^{ia} - rho e^{ib}|^2 = 2 rho^2 (1 - cos(a - b)), III.B's D_s term).  A pair whose
exponent falls more than CUTOFF below the row's running maximum is dropped before its exp:
it and every other dropped pair weigh under exp(-CUTOFF) of the largest term, so the sum of a
row changes by less than N exp(-CUTOFF) relative (1e-13 at N = 1e5), and coordinates whose
bandwidth is larger than their data range need no special case (their exponent stays near 0).
Hand-written (numba) because no library fuses these sums with their gradients.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from .kernels import KernelGroup, column_slices

CUTOFF = 40.0
"""Pairs below exp(-CUTOFF) of a row's largest term are dropped (see the module docstring)."""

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


@numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def _row_sums(Fq, Fc, owner, weight, exclude, cutoff, n_groups, with_mean):
    """Features in order of weight (1 / (2 h^2) of their group), largest first."""
    m, p = Fq.shape
    n = Fc.shape[0]
    log_sum = np.empty(m)
    mean_d = np.zeros((m, n_groups))
    for r in numba.prange(m):
        top = -np.inf
        total = 0.0
        acc = np.zeros(n_groups)
        q = Fq[r]
        skip = exclude[r]
        for k in range(n):
            if k == skip:
                continue
            c = Fc[k]
            e = 0.0
            f = 0
            while f < p:
                diff = q[f] - c[f]
                e -= diff * diff * weight[f]
                if e < top - cutoff:
                    break
                f += 1
            if f < p:
                continue
            if e > top:
                rescale = np.exp(top - e)
                total *= rescale
                if with_mean:
                    acc *= rescale
                top = e
            w = np.exp(e - top)
            total += w
            if with_mean:
                for f in range(p):
                    diff = q[f] - c[f]
                    acc[owner[f]] += w * diff * diff
        log_sum[r] = np.log(total) + top
        if with_mean:
            mean_d[r] = acc / total
    return log_sum, mean_d


class PairSums:
    """Streams kernel sums of query rows against centres for one set of kernel groups.

    log_sums(h) returns, per query row j, log sum_k prod_g exp(-D_g(j,k) / (2 h_g^2)) over the
    centres k != exclude[j], and the kernel-weighted mean of D_g over the same k (rows x G);
    d/d log h_g of the first is the second divided by h_g^2.
    """

    def __init__(self, groups: Sequence[KernelGroup], queries: np.ndarray, centres: np.ndarray,
                 exclude: np.ndarray | None = None) -> None:
        self.groups = tuple(groups)
        self.Fq, self.owner = embed(self.groups, queries)
        self.Fc, _ = embed(self.groups, centres)
        m = self.Fq.shape[0]
        self.exclude = (np.full(m, NO_EXCLUSION, dtype=np.int64) if exclude is None
                        else np.ascontiguousarray(exclude, dtype=np.int64))
        if self.exclude.shape != (m,):
            raise ValueError(f"exclude: expected {m} indices, got shape {self.exclude.shape}")
        self.feature_var = self.Fc.var(axis=0)

    def log_sums(self, h: np.ndarray, with_mean: bool = True) -> tuple[np.ndarray, np.ndarray]:
        inv2h2 = 1.0 / (2.0 * np.asarray(h, dtype=np.float64) ** 2)
        weight = inv2h2[self.owner]
        # most discriminating features first: the cutoff then drops far pairs soonest
        order = np.argsort(-(weight * self.feature_var))
        return _row_sums(np.ascontiguousarray(self.Fq[:, order]),
                         np.ascontiguousarray(self.Fc[:, order]), self.owner[order],
                         weight[order], self.exclude, CUTOFF, len(self.groups), with_mean)


def query_subset(n: int, query_rows: int | None, seed: int) -> np.ndarray:
    """Rows a CV objective scores: all n, or a seeded sorted subset of query_rows of them
    (every row stays a kernel centre)."""
    if query_rows is None or n <= query_rows:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=int(query_rows), replace=False))
