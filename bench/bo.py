"""Benchmark of the haptic explorers (paper 003) against scikit-optimize's gp_minimize EI.

Figures (one JSON line each, docs/conventions.md):
- bo_step_ms / ubo_step_ms: one BO / UBO step (GP fit with hyperparameters + acquisition
  optimization) at 50 observations, median CPU time of repeated steps from the saved
  50-observation state; anchor = skopt gp_minimize(acq_func="EI") CPU time over 50 evaluations
  / 50. CPU time because the machine is shared (wall time inflates with other workers' load);
  bo_step_wall_ms / ubo_step_wall_ms give the wall times of the same runs.
- regret_<function> for each test function (Branin, a bumpy 2-D bowl): final simple regret
  (best observed f minus the global minimum) after 50 evaluations, mean over the seeds (the same
  seeds for both), ours = BayesOpt (EI) with its defaults, anchor = gp_minimize EI with its
  defaults and 10 random initial points; ratio = anchor / ours. The unit text carries the 95 %
  percentile-bootstrap interval of each seed mean, the paired-bootstrap interval of the ratio
  and on how many seeds ours is lower; regret_<function>_ci95_low / _ci95_high give the interval
  ends as figures (ratio null) and regret_<function>_median the seed medians.
- regret_vs_skopt_ei_worst_function: the per-function line with the smallest ratio (no average
  over functions, which would hide a function where ours loses).

Everything runs single-threaded (OMP/OpenBLAS env + threadpoolctl).
Run: .venv/bin/python bench/bo.py [--quick] [--seeds N] [--diagnose bumpy]
(--diagnose: what limits ours on one function, JSON lines, no figures; docs/benchmarks.md)
(default 20 seeds per function, 0..19; --quick: 1 seed, 0, without intervals, under a minute;
 one seed is no evidence: on bumpy, seed 0 is ours' worst of 20 and skopt's third best)
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from haptic_explore.explorer import BayesOpt, Explorer, UnscentedBayesOpt

N_EVALS = 50


def branin(x: np.ndarray) -> float:
    a, b, c, r, s, t = 1.0, 5.1 / (4 * np.pi**2), 5 / np.pi, 6.0, 10.0, 1 / (8 * np.pi)
    return float(a * (x[1] - b * x[0] ** 2 + c * x[0] - r) ** 2 + s * (1 - t) * np.cos(x[0]) + s)


def bumpy(x: np.ndarray) -> float:
    """A bowl with cosine bumps (local minima about 2 apart); global minimum 0 at the origin."""
    x = np.asarray(x, dtype=float)
    return float(0.5 * x @ x + 2.0 * (2.0 - np.cos(3.0 * x[0]) - np.cos(3.0 * x[1])))


FUNCTIONS = {
    # name: (f, bounds, global minimum, offset making the maximized metric non-negative)
    "branin": (branin, [[-5.0, 10.0], [0.0, 15.0]], 0.39788735772973816, 400.0),
    "bumpy": (bumpy, [[-3.0, 4.0], [-3.5, 3.0]], 0.0, 40.0),
}


def run_ours(cls, f, bounds, offset, seed, **kw) -> tuple[Explorer, list[float]]:
    ex = cls(bounds=bounds, n_probes=N_EVALS, seed=seed, **kw)
    times = []
    while not ex.done:
        t = time.perf_counter()
        x = ex.ask()
        times.append(time.perf_counter() - t)
        ex.tell(x, offset - f(x))
    return ex, times


def step_at_50_ms(ex: Explorer, repeats: int = 7) -> tuple[float, float]:
    """Median CPU and wall time (ms) of one step from the 50-observation state."""
    state = ex.to_dict()
    state["params"]["n_probes"] = N_EVALS + 1
    cpu, wall = [], []
    for _ in range(repeats):
        e = Explorer.from_dict(state)
        t, c = time.perf_counter(), time.process_time()
        e.ask()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - t)
    return 1e3 * float(np.median(cpu)), 1e3 * float(np.median(wall))


def run_skopt(f, bounds, seed) -> tuple[float, float, float]:
    """skopt's best value, and its CPU and wall time per step (total / 50) in ms."""
    from skopt import gp_minimize

    t, c = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = gp_minimize(f, [tuple(b) for b in bounds], n_calls=N_EVALS, acq_func="EI",
                          n_initial_points=10, random_state=seed)
    return (float(res.fun), 1e3 * (time.process_time() - c) / N_EVALS,
            1e3 * (time.perf_counter() - t) / N_EVALS)


DIAGNOSIS_VARIANTS = {
    # name: BayesOpt keyword arguments, one setting changed from the defaults at a time
    "default": {}, "n_restarts=5": {"n_restarts": 5}, "xi=0": {"xi": 0.0},
    "xi=0.1": {"xi": 0.1}, "n_polish=8": {"n_polish": 8}, "n_candidates=4096":
    {"n_candidates": 4096}, "n_initial=20": {"n_initial": 20},
}


def diagnose(name: str, seeds: list[int], trace_seeds: list[int]) -> None:
    """What limits ours on one function (issue 22), printed to stdout as JSON lines (no figures):
    the regret of each BayesOpt variant over ``seeds``, then for each of ``trace_seeds`` every
    model step's log marginal likelihood against a 30-restart fit and the chosen point's EI
    against the best of a 201 x 201 grid polished from its 10 best points."""
    from scipy.optimize import minimize

    from haptic_explore.gp import GaussianProcess

    f, bounds, fmin, offset = FUNCTIONS[name]
    for v, kw in DIAGNOSIS_VARIANTS.items():
        r = np.array([offset - float(run_ours(BayesOpt, f, bounds, offset, s, **kw)[0].y_.max())
                      - fmin for s in seeds])
        print(json.dumps({"diagnosis": "variant", "function": name, "variant": v,
                          "seeds": len(seeds), "mean": float(r.mean()),
                          "median": float(np.median(r)), "max": float(r.max()),
                          "worst_seed": seeds[int(r.argmax())]}), flush=True)
    g = np.linspace(0.0, 1.0, 201)
    grid = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    for seed in trace_seeds:
        ex = BayesOpt(bounds=bounds, n_probes=N_EVALS, seed=seed)
        gaps, fracs, near = [], [], 0
        while not ex.done:
            x = ex.ask()
            if ex.n_observed >= ex.n_initial and ex._gp is not None:
                gp = ex._gp
                big = GaussianProcess(x_bounds=ex.bounds_, n_restarts=30, seed=99).fit(ex.X_,
                                                                                        ex.y_)
                gaps.append(big.log_marginal_likelihood_value_
                            - gp.log_marginal_likelihood_value_)
                acq = ex._acquisition(gp)
                u = (x - ex.bounds_[:, 0]) / (ex.bounds_[:, 1] - ex.bounds_[:, 0])
                vals = acq.value_unit(grid)

                def neg(v: np.ndarray, acq=acq) -> tuple[float, np.ndarray]:
                    a, da = acq.value_and_grad_unit(v)
                    return -a, -da

                best = max(-minimize(neg, grid[i], jac=True, method="L-BFGS-B",
                                     bounds=[(0.0, 1.0)] * 2).fun
                           for i in np.argsort(-vals)[:10])
                fracs.append(float(acq.value_unit(u[None])[0]) / best if best > 0 else 1.0)
                near += int(f(x) - fmin < 0.1)
            ex.tell(x, offset - f(x))
        gaps, fracs = np.array(gaps), np.array(fracs)
        print(json.dumps({
            "diagnosis": "trace", "function": name, "seed": seed, "model_steps": len(gaps),
            "lml_short_of_30_restarts_by_gt_0.01": int((gaps > 0.01).sum()),
            "lml_gap_max": float(gaps.max()),
            "acq_ge_0.99_of_dense": int((fracs >= 0.99).sum()),
            "acq_fraction_min": float(fracs.min()), "model_probes_near_optimum": near,
            "final_regret": offset - float(ex.y_.max()) - fmin}), flush=True)


N_BOOT = 10000


def bootstrap_ci(ours: np.ndarray, anchor: np.ndarray, seed: int = 0
                 ) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """95 % percentile-bootstrap intervals of the seed mean of ``ours`` and of ``anchor`` and
    of the ratio mean(anchor) / mean(ours), resampling seeds (paired: one draw picks a seed for
    both methods)."""
    idx = np.random.default_rng(seed).integers(0, ours.shape[0], (N_BOOT, ours.shape[0]))
    mo, ma = ours[idx].mean(axis=1), anchor[idx].mean(axis=1)
    ratio = ma / np.maximum(mo, 1e-300)

    def q(v: np.ndarray) -> tuple[float, float]:
        lo, hi = np.quantile(v, [0.025, 0.975])
        return float(lo), float(hi)

    return q(mo), q(ma), q(ratio)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="1 seed per function (seed 0, no interval; under a minute)")
    ap.add_argument("--seeds", type=int, default=20, help="seeds per function (default 20)")
    ap.add_argument("--diagnose", metavar="FUNCTION", choices=sorted(FUNCTIONS),
                    help="instead of the figures: BayesOpt variants over the seeds and traces "
                         "of the model fit and acquisition on seeds 0, 4, 17 (~10 min)")
    args = ap.parse_args()
    if args.diagnose:
        with threadpool_limits(1):
            diagnose(args.diagnose, list(range(args.seeds)), [0, 4, 17])
        return
    n_seeds = 1 if args.quick else args.seeds
    if n_seeds < 1:
        ap.error("--seeds must be at least 1")
    seeds = list(range(n_seeds))
    log = sys.stderr
    print(f"bench/bo.py: {n_seeds} seed{'s' if n_seeds > 1 else ''} per function "
          f"({seeds[0]}..{seeds[-1]})"
          f"{' (--quick)' if args.quick else ''}; load average {os.getloadavg()[0]:.2f}",
          file=log, flush=True)
    regrets: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    bo_steps, ubo_steps, sk_steps = [], [], []  # (cpu, wall) ms
    with threadpool_limits(1):
        for name, (f, bounds, fmin, offset) in FUNCTIONS.items():
            ours_r, sk_r = [], []
            widths = np.diff(np.asarray(bounds), axis=1).ravel()
            for seed in seeds:
                ex, _ = run_ours(BayesOpt, f, bounds, offset, seed)
                ours_r.append(offset - float(ex.y_.max()) - fmin)
                bo_steps.append(step_at_50_ms(ex))
                uex, _ = run_ours(UnscentedBayesOpt, f, bounds, offset, seed,
                                  input_noise_cov=np.diag((0.02 * widths) ** 2))
                ubo_steps.append(step_at_50_ms(uex))
                best, sk_cpu, sk_wall = run_skopt(f, bounds, seed)
                sk_r.append(best - fmin)
                sk_steps.append((sk_cpu, sk_wall))
                print(f"{name} seed {seed}: regret ours {ours_r[-1]:.4g} skopt {sk_r[-1]:.4g}; "
                      "step ms cpu/wall bo %.1f/%.1f ubo %.1f/%.1f skopt %.1f/%.1f"
                      % (*bo_steps[-1], *ubo_steps[-1], *sk_steps[-1]), file=log, flush=True)
            regrets[name] = (np.asarray(ours_r), np.asarray(sk_r))
    print(f"load average at the end {os.getloadavg()[0]:.2f}", file=log, flush=True)

    def line(figure, ours, anchor, unit, cost=True):
        ratio = None if anchor is None else (anchor / ours if cost else ours / anchor)
        return {"figure": figure, "ours": ours, "anchor": anchor, "unit": unit, "ratio": ratio}

    out = []
    med = {k: np.median(np.asarray(v), axis=0) for k, v in
           (("bo", bo_steps), ("ubo", ubo_steps), ("sk", sk_steps))}
    unit = "ms CPU time per step, single thread (skopt: gp_minimize total / 50)"
    out.append(line("bo_step_ms", float(med["bo"][0]), float(med["sk"][0]), unit))
    out.append(line("ubo_step_ms", float(med["ubo"][0]), float(med["sk"][0]), unit))
    unit = "ms wall time per step, single thread, on the shared machine"
    out.append(line("bo_step_wall_ms", float(med["bo"][1]), float(med["sk"][1]), unit))
    out.append(line("ubo_step_wall_ms", float(med["ubo"][1]), float(med["sk"][1]), unit))
    per_function = []
    for k, (o, s) in regrets.items():
        wins = int(np.sum(o < s))
        if len(seeds) == 1:
            where = f"after {N_EVALS} evals, 1 seed ({seeds[0]})"
            main_line = line(f"regret_{k}", float(o[0]), float(s[0]),
                             f"regret {where}: no interval, not evidence either way")
            per_function.append((k, main_line))
            out.append(main_line)
            continue
        ci_o, ci_s, ci_r = bootstrap_ci(o, s)
        where = f"after {N_EVALS} evals over {len(seeds)} seeds ({seeds[0]}..{seeds[-1]})"
        main_line = line(
            f"regret_{k}", float(o.mean()), float(s.mean()),
            f"regret {where}, seed mean; 95 % percentile bootstrap of the seed mean "
            f"({N_BOOT} resamples): ours [{ci_o[0]:.3g}, {ci_o[1]:.3g}], skopt EI "
            f"[{ci_s[0]:.3g}, {ci_s[1]:.3g}]; ratio [{ci_r[0]:.3g}, {ci_r[1]:.3g}] (paired); "
            f"ours lower on {wins} of {len(seeds)} seeds")
        per_function.append((k, main_line))
        out.append(main_line)
        out.append(line(f"regret_{k}_ci95_low", ci_o[0], ci_s[0],
                        f"regret {where}: lower end of the 95 % bootstrap interval of the "
                        "seed mean"))
        out[-1]["ratio"] = None
        out.append(line(f"regret_{k}_ci95_high", ci_o[1], ci_s[1],
                        f"regret {where}: upper end of the 95 % bootstrap interval of the "
                        "seed mean"))
        out[-1]["ratio"] = None
        out.append(line(f"regret_{k}_median", float(np.median(o)), float(np.median(s)),
                        f"regret {where}, seed median"))
    k, worst = min(per_function, key=lambda kv: kv[1]["ratio"])
    out.insert(4, {**worst, "figure": "regret_vs_skopt_ei_worst_function",
                   "unit": f"the per-function regret line with the smallest ratio: {k}; "
                           + worst["unit"]})
    for d in out:
        print(json.dumps(d))


if __name__ == "__main__":
    main()
