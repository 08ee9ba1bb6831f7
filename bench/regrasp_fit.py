"""Benchmark: bandwidth search and CV objectives of the regrasp models (paper 000).

Ours (regrasp_cell.regrasp) vs statsmodels 0.15 (KDEMultivariate / KDEMultivariateConditional)
and a plain dense-numpy reference of the same objectives, single-threaded, process CPU seconds,
on regrasp-shaped synthetic data.

  .venv/bin/python bench/regrasp_fit.py --quick      # under a minute, small N for statsmodels
  .venv/bin/python bench/regrasp_fit.py --n 2642     # full: statsmodels' searches take ~20 min
                                                     # each at N = 2642 (use --n 1000 for ~4 min)

Figures (one JSON line each): classifier_fit_time_s, conditional_fit_time_s (our whole search
with the paper's kernels vs statsmodels' cv_ml search on the same data), objective_eval_ms and
objective_eval_vs_dense_numpy (per objective: classifier cv_ml, conditional cv_ml, conditional
cv_ls, plain-Gaussian mode, same bandwidths), objective_rel_diff (ours vs statsmodels).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from regrasp_cell.regrasp import ConditionalKDE, KDEBayesClassifier
from regrasp_cell.regrasp.bandwidth import (
    ConditionalLooLikelihood,
    ConditionalLSCV,
    LooLikelihood,
)
from regrasp_cell.regrasp.kernels import action_group, plain_gaussian, state_group
from regrasp_cell.regrasp.synthetic import make_regrasp_data

warnings.simplefilter("ignore")
from statsmodels.nonparametric.kernel_density import (  # noqa: E402
    KDEMultivariate,
    KDEMultivariateConditional,
)


# -- dense-numpy reference (statsmodels' definitions, one pair matrix per kernel) ---------------
def _gauss(A, B, bw, conv=False):
    E = np.zeros((A.shape[0], B.shape[0]))
    for d in range(A.shape[1]):
        E += ((A[:, d, None] - B[None, :, d]) / bw[d]) ** 2
    f = 4.0 if conv else 2.0
    return np.exp(-E / f) / np.prod(bw * math.sqrt(f * math.pi))


def dense_cv_ml(X, bw):
    K = _gauss(X, X, bw)
    np.fill_diagonal(K, 0.0)
    return -float(np.sum(np.log(K.sum(axis=1))))


def dense_cond_cv_ml(Y, X, bw):
    k = Y.shape[1]
    Kx = _gauss(X, X, bw[k:])
    np.fill_diagonal(Kx, 0.0)
    Ky = _gauss(Y, Y, bw[:k])
    return -float(np.sum(np.log((Kx * Ky).sum(axis=1) / Kx.sum(axis=1))))


def dense_cond_cv_ls(Y, X, bw):
    k = Y.shape[1]
    Kx = _gauss(X, X, bw[k:])
    np.fill_diagonal(Kx, 0.0)
    Ky = _gauss(Y, Y, bw[:k])
    C = _gauss(Y, Y, bw[:k], conv=True)
    m = Kx.sum(axis=1)
    G = ((Kx @ C) * Kx).sum(axis=1)
    return float(np.mean(G / m**2 - 2.0 * (Kx * Ky).sum(axis=1) / m))


def cpu(fn, repeat=1):
    best = math.inf
    out = None
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t0)
    return best, out


def line(figure, ours, anchor, unit, ratio, **extra):
    d = {"figure": figure, "ours": ours, "anchor": anchor, "unit": unit, "ratio": ratio}
    d.update(extra)
    print(json.dumps(d), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small N, under a minute")
    ap.add_argument("--n", type=int, default=2642, help="full mode: trials for the searches")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    n_fit = 240 if args.quick else args.n
    n_eval = 1000 if args.quick else max(args.n, 1000)
    n_ls_sm = 150 if args.quick else 400
    data = make_regrasp_data(max(n_fit, n_eval, 3304), seed=args.seed)
    rel = []
    with threadpool_limits(1):
        # ---- whole searches, paper kernels (ours) vs statsmodels cv_ml -----------------------
        s, a, y = data.s[:n_fit], data.a[:n_fit], data.grasped[:n_fit]
        t_ours, clf = cpu(lambda: KDEBayesClassifier().fit(s, a, y))
        X = np.hstack([s, a])
        t_sm, _ = cpu(lambda: [KDEMultivariate(X[y == c], "cccccc", bw="cv_ml")
                               for c in (False, True)])
        line("classifier_fit_time_s", t_ours, t_sm, "s", t_sm / t_ours, n=n_fit,
             ours_evaluations=int(clf.n_evaluations_.sum()))
        g = y
        t_ours, cond = cpu(lambda: ConditionalKDE().fit(s[g], a[g], data.s_next[:n_fit][g]))
        t_sm, _ = cpu(lambda: KDEMultivariateConditional(
            data.s_next[:n_fit][g], X[g], "ccc", "cccccc", bw="cv_ml"))
        line("conditional_fit_time_s", t_ours, t_sm, "s", t_sm / t_ours, n=int(g.sum()),
             ours_method="cv_ls", anchor_method="cv_ml",
             ours_evaluations=cond.n_evaluations_ + getattr(cond, "warm_start_evaluations_", 0))

        # ---- one objective evaluation, plain-Gaussian mode, same bandwidths -------------------
        pg6 = plain_gaussian((state_group(), action_group()))
        pg3 = plain_gaussian((state_group(),))
        bw6 = np.array([2.0, 2.5, 0.15, 4.0, 4.0, 0.2])
        bw9 = np.array([2.0, 2.0, 0.08, *bw6])
        gg = data.grasped[:n_eval]
        Xe = np.hstack([data.s[:n_eval], data.a[:n_eval]])[gg]
        Ye = data.s_next[:n_eval][gg]
        ne = Xe.shape[0]
        cases = [
            ("classifier_cv_ml", lambda Y, X_: LooLikelihood(pg6, X_),
             lambda o, n: n * o(np.log(bw6), False) - n * math.log(n - 1),
             lambda Y, X_: dense_cv_ml(X_, bw6),
             lambda Y, X_: KDEMultivariate(X_, "cccccc", bw=bw6).loo_likelihood(bw6, np.log),
             ne),
            ("conditional_cv_ml", lambda Y, X_: ConditionalLooLikelihood(pg3, pg6, Y, X_),
             lambda o, n: n * o(np.log(bw9), False),
             lambda Y, X_: dense_cond_cv_ml(Y, X_, bw9),
             lambda Y, X_: KDEMultivariateConditional(Y, X_, "ccc", "cccccc", bw=bw9)
             .loo_likelihood(bw9, np.log), ne),
            ("conditional_cv_ls", lambda Y, X_: ConditionalLSCV(pg3, pg6, Y, X_),
             lambda o, n: o(np.log(bw9), False),
             lambda Y, X_: dense_cond_cv_ls(Y, X_, bw9),
             lambda Y, X_: KDEMultivariateConditional(Y, X_, "ccc", "cccccc", bw=bw9)
             .imse(bw9), n_ls_sm),
        ]
        for name, make, ev, dense, sm, n_sm in cases:
            obj = make(Ye, Xe)  # pair matrices once per data set, reused across bandwidths
            t_o, v_o = cpu(lambda obj=obj, ev=ev: ev(obj, ne), repeat=3)
            t_d, v_d = cpu(lambda dense=dense: dense(Ye, Xe), repeat=2)
            Ys, Xs = Ye[:n_sm], Xe[:n_sm]
            t_s, v_s = cpu(lambda sm=sm, Ys=Ys, Xs=Xs: sm(Ys, Xs))
            small = make(Ys, Xs)
            t_os, v_os = cpu(lambda small=small, ev=ev, n_sm=n_sm: ev(small, n_sm), repeat=3)
            r = max(abs(v_os - v_s) / abs(v_s), abs(v_o - v_d) / abs(v_d))
            rel.append(r)
            line("objective_eval_ms", 1e3 * t_os, 1e3 * t_s, "ms", t_s / t_os, objective=name,
                 n=n_sm, anchor_name="statsmodels")
            line("objective_eval_vs_dense_numpy", 1e3 * t_o, 1e3 * t_d, "ms", t_d / t_o,
                 objective=name, n=ne, anchor_name="dense numpy")
        line("objective_rel_diff", max(rel), None, "relative", None,
             per_objective=[float(v) for v in rel])
        if not args.quick:
            n = 3304
            t_c, _ = cpu(lambda: KDEBayesClassifier().fit(data.s[:n], data.a[:n],
                                                          data.grasped[:n]))
            gg = data.grasped[:n]
            t_k, _ = cpu(lambda: ConditionalKDE().fit(data.s[:n][gg], data.a[:n][gg],
                                                      data.s_next[:n][gg]))
            line("paper_size_fit_time_s", t_c + t_k, None, "s", None, n=n,
                 classifier_s=t_c, conditional_s=t_k, n_grasped=int(gg.sum()))


if __name__ == "__main__":
    main()
