"""Benchmark of the haptic explorers (paper 003) against scikit-optimize's gp_minimize EI.

Figures (one JSON line each, docs/conventions.md):
- bo_step_ms / ubo_step_ms: one BO / UBO step (GP fit with hyperparameters + acquisition
  optimization) at 50 observations, median CPU time of repeated steps from the saved
  50-observation state; anchor = skopt gp_minimize(acq_func="EI") CPU time over 50 evaluations
  / 50. CPU time because the machine is shared (wall time inflates with other workers' load);
  bo_step_wall_ms / ubo_step_wall_ms give the wall times of the same runs.
- regret_vs_skopt_ei: final simple regret (best observed f minus the global minimum) after 50
  evaluations, mean over seeds, on Branin and a bumpy 2-D function; ours = BayesOpt (EI).
  ours/anchor are the geometric means over the two functions, ratio = anchor / ours.
  Per-function lines follow (regret_branin, regret_bumpy).

Everything runs single-threaded (OMP/OpenBLAS env + threadpoolctl).
Run: .venv/bin/python bench/bo.py [--quick]   (--quick: 1 seed per function instead of 5)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 seed per function (under a minute)")
    args = ap.parse_args()
    seeds = [0] if args.quick else [0, 1, 2, 3, 4]
    log = sys.stderr
    regrets: dict[str, tuple[list[float], list[float]]] = {}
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
            regrets[name] = (ours_r, sk_r)

    def line(figure, ours, anchor, unit, cost=True):
        ratio = None if anchor is None else (anchor / ours if cost else ours / anchor)
        print(json.dumps({"figure": figure, "ours": ours, "anchor": anchor, "unit": unit,
                          "ratio": ratio}))

    med = {k: np.median(np.asarray(v), axis=0) for k, v in
           (("bo", bo_steps), ("ubo", ubo_steps), ("sk", sk_steps))}
    unit = "ms CPU time per step, single thread (skopt: gp_minimize total / 50)"
    line("bo_step_ms", float(med["bo"][0]), float(med["sk"][0]), unit)
    line("ubo_step_ms", float(med["ubo"][0]), float(med["sk"][0]), unit)
    unit = "ms wall time per step, single thread, on the shared machine"
    line("bo_step_wall_ms", float(med["bo"][1]), float(med["sk"][1]), unit)
    line("ubo_step_wall_ms", float(med["ubo"][1]), float(med["sk"][1]), unit)
    means = {k: (float(np.mean(o)), float(np.mean(s))) for k, (o, s) in regrets.items()}
    g_ours = float(np.exp(np.mean([np.log(max(o, 1e-12)) for o, _ in means.values()])))
    g_sk = float(np.exp(np.mean([np.log(max(s, 1e-12)) for _, s in means.values()])))
    line("regret_vs_skopt_ei", g_ours, g_sk, f"regret after {N_EVALS} evals (geometric mean "
         f"over branin, bumpy of the mean over {len(seeds)} seeds)")
    for k, (o, s) in means.items():
        line(f"regret_{k}", o, s, f"regret after {N_EVALS} evals, mean over {len(seeds)} seeds")


if __name__ == "__main__":
    main()
