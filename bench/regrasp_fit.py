"""Benchmark: bandwidth search and CV objectives of the regrasp models (paper 000).

Ours (regrasp_cell.regrasp) vs statsmodels 0.15 (KDEMultivariate / KDEMultivariateConditional)
and a plain dense-numpy reference of the same objectives, single-threaded, process CPU seconds,
on regrasp-shaped synthetic data.

  .venv/bin/python bench/regrasp_fit.py --quick      # under a minute, small N for statsmodels
  .venv/bin/python bench/regrasp_fit.py --n 2642     # full: statsmodels' searches take ~20 min
                                                     # each at N = 2642 (use --n 1000 for ~4 min)

  .venv/bin/python bench/regrasp_fit.py --scale [--quick]   # issue 21: fleet-scale fits

--scale fits RegraspModels (the cell's default options, as ~/fit uses them) on 1k ... 100k
synthetic in-hand trials, each fit in its own process: fit_time_s_<n> and fit_peak_rss_mb_<n>
(wall s, with the process CPU s and the load average beside it, and peak RSS; ours beside the
dense reference, the exact search over every trial with
N x N pair matrices, where that fits), fit_growth_exponent (least-squares slope of log time over
log N above 10 000 trials) and objective_rel_diff_vs_dense (every CV objective and gradient,
streamed vs dense, at a few N <= 8000).  --quick: 1k only, ours and the dense reference.
The exponent is fitted to process CPU s (the machine is shared; wall s too, beside it).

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
import resource
import subprocess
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


SCALE_SIZES = {False: (1000, 4000, 16_000, 64_000, 100_000), True: (1000,)}
DENSE_MAX = {False: 4000, True: 1000}
"""Largest fit of the dense reference: 648 s and 5.5 GB at 8000 trials (issue 21), too much
for the shared machine."""
EXACTNESS_SIZES = {False: {"classifier": (2000, 8000), "conditional": (1000, 3000)},
                   True: {"classifier": (1500,), "conditional": (600,)}}
"""N of the streamed-vs-dense objective checks; the dense LSCV holds ~10 N^2 arrays."""
GROWTH_ABOVE = 10_000


def one_fit(n: int, reference: bool, seed: int) -> dict:
    """Fit RegraspModels on n synthetic in-hand trials in this process; wall s, peak RSS MB."""
    from regrasp_cell.regrasp.bandwidth import DENSE
    from regrasp_cell.regrasp.dataset import RegraspDataset
    from regrasp_cell.regrasp.models import RegraspModels

    data = make_regrasp_data(n, seed=seed)
    dataset = RegraspDataset(
        condition=np.zeros(n, dtype=int), s=data.s, a=data.a, grasped=data.grasped,
        s_next=data.s_next, s_next_valid=data.grasped.copy(), s_true=data.s,
        s_next_true=data.s_next, s_next_true_valid=data.grasped.copy(),
        trial_id=np.arange(n), campaign=["bench"] * n, outcome=[""] * n)
    options = {"engine": DENSE, "large_fits": False} if reference else {}
    before = resource.getrusage(resource.RUSAGE_SELF)
    cpu_before = before.ru_utime + before.ru_stime
    started = time.perf_counter()
    models = RegraspModels(seed=seed, **options).fit(dataset)
    wall = time.perf_counter() - started
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {"n": n, "wall_s": wall, "peak_rss_mb": peak_rss_mb(),
            "cpu_s": usage.ru_utime + usage.ru_stime - cpu_before,
            "classifier_bandwidths_mm": np.ravel(models.in_hand.bandwidth_).tolist(),
            "conditional_bandwidths_mm": models.conditional.bandwidth_.tolist()}


def peak_rss_mb() -> float:
    """This process's peak resident set (VmHWM: unlike ru_maxrss it does not carry over the
    parent's peak from before the exec)."""
    for row in Path("/proc/self/status").read_text().splitlines():
        if row.startswith("VmHWM:"):
            return float(row.split()[1]) / 1024.0
    raise RuntimeError("no VmHWM in /proc/self/status")


def fit_in_child(n: int, reference: bool, seed: int) -> dict:
    cmd = [sys.executable, __file__, "--one", str(n), "--seed", str(seed)]
    if reference:
        cmd.append("--reference")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def rel_diff(a, b) -> float:
    a, b = np.atleast_1d(a), np.atleast_1d(b)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300))


def objective_rel_diffs(sizes: dict, seed: int) -> list[dict]:
    """Streamed vs dense value and gradient of every CV objective, the cell's kernels."""
    from regrasp_cell.regrasp.bandwidth import DENSE, PAIRS, LooPosteriorLogLoss
    from regrasp_cell.regrasp.kernels import per_coordinate

    out = []
    paper = (state_group(), action_group())
    yg, xg = (state_group(),), paper
    h_coord = np.log(np.array([1487.0, 1.9, 2.1, 2.6, 16.0, 737.0, 56.0, 1.3, 2.2, 2.8, 19.0,
                               26.7]))
    for n in sizes["classifier"]:
        d = make_regrasp_data(n, seed=seed)
        X = np.hstack([d.s, d.a])
        cases = [("posterior_per_coordinate", lambda e, X=X, d=d: LooPosteriorLogLoss(
                     per_coordinate(paper), X, d.grasped, engine=e), h_coord),
                 ("class_likelihood", lambda e, X=X, d=d: LooLikelihood(
                     paper, X[d.grasped], engine=e), np.log([2.5, 6.0]))]
        out += [_compare(name, n, make, u, DENSE, PAIRS) for name, make, u in cases]
    for n in sizes["conditional"]:
        d = make_regrasp_data(2 * n, seed=seed)
        g = d.grasped
        X, Y = np.hstack([d.s, d.a])[g][:n], d.s_next[g][:n]
        u = np.log([3.0, 4.2, 2.9])
        cases = [("conditional_lscv", lambda e, X=X, Y=Y: ConditionalLSCV(
                     yg, xg, Y, X, engine=e, block_rows=1024), u),
                 ("conditional_loo_likelihood", lambda e, X=X, Y=Y: ConditionalLooLikelihood(
                     yg, xg, Y, X, engine=e), u)]
        out += [_compare(name, X.shape[0], make, u, DENSE, PAIRS) for name, make, u in cases]
    return out


def _compare(name, n, make, u, dense, pairs) -> dict:
    t0 = time.perf_counter()
    vd, gd = make(dense)(u)
    t_dense = time.perf_counter() - t0
    t0 = time.perf_counter()
    vp, gp = make(pairs)(u)
    t_pairs = time.perf_counter() - t0
    return {"objective": name, "n": n, "value": rel_diff(vp, vd), "gradient": rel_diff(gp, gd),
            "dense_s": t_dense, "ours_s": t_pairs}


def scale(args) -> None:
    load = os.getloadavg()
    print(f"load average at start: {load}", file=sys.stderr)
    if args.sizes is None:
        diffs = objective_rel_diffs(EXACTNESS_SIZES[args.quick], args.seed)
        worst = max(max(d["value"], d["gradient"]) for d in diffs)
        line("objective_rel_diff_vs_dense", worst, 1e-6, "relative", None, per_objective=diffs,
             anchor_name="issue 21 bound")
    sizes = (SCALE_SIZES[args.quick] if args.sizes is None
             else [int(v) for v in args.sizes.split(",")])
    times, cpu = {}, {}
    for n in sizes:
        ours = fit_in_child(n, False, args.seed)
        ref = fit_in_child(n, True, args.seed) if n <= DENSE_MAX[args.quick] else None
        times[n], cpu[n] = ours["wall_s"], ours["cpu_s"]
        tag = f"{n // 1000}k"
        extra = {"n": n, "load_average": os.getloadavg()[0], "cpu_s": ours["cpu_s"],
                 "reference_cpu_s": None if ref is None else ref["cpu_s"],
                 "classifier_bandwidths_mm": ours["classifier_bandwidths_mm"],
                 "conditional_bandwidths_mm": ours["conditional_bandwidths_mm"]}
        if ref is not None:
            extra["reference_classifier_bandwidths_mm"] = ref["classifier_bandwidths_mm"]
            extra["reference_conditional_bandwidths_mm"] = ref["conditional_bandwidths_mm"]
        line(f"fit_time_s_{tag}", ours["wall_s"], None if ref is None else ref["wall_s"], "s",
             None if ref is None else ref["wall_s"] / ours["wall_s"],
             anchor_name="dense reference (exact search, N x N matrices)", **extra)
        line(f"fit_peak_rss_mb_{tag}", ours["peak_rss_mb"],
             None if ref is None else ref["peak_rss_mb"], "MB",
             None if ref is None else ref["peak_rss_mb"] / ours["peak_rss_mb"], n=n,
             anchor_name="dense reference")
    big = sorted(n for n in times if n > GROWTH_ABOVE)
    if len(big) >= 2:
        def slope(values: dict) -> float:
            return float(np.polyfit(np.log(big), np.log([values[n] for n in big]), 1)[0])

        line("fit_growth_exponent", slope(cpu), 1.3, "exponent", None, sizes=big,
             wall_exponent=slope(times), anchor_name="issue 21 target (at most)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small N, under a minute")
    ap.add_argument("--n", type=int, default=2642, help="full mode: trials for the searches")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scale", action="store_true", help="issue 21: fits of 1k ... 100k trials")
    ap.add_argument("--sizes", help="--scale: comma-separated trial counts instead of "
                    "1k ... 100k (and no exactness check)")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--reference", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(one_fit(args.one, args.reference, args.seed)))
        return
    if args.scale:
        scale(args)
        return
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
