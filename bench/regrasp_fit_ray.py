"""Benchmark: regrasp fits with their CV sums on Ray, against the same fit in process (issue 21).

  .venv/bin/python bench/regrasp_fit_ray.py --quick                 # 2000 trials, ~2 minutes
  .venv/bin/python bench/regrasp_fit_ray.py                         # 2000, 4000, 16 000 trials
  .venv/bin/python bench/regrasp_fit_ray.py --ray-address HEAD:6379 # on a cluster

For each N, RegraspModels with the cell's defaults (as `~/fit` and regrasp_report use them) on
N synthetic in-hand trials (regrasp/synthetic.py, seeded), fitted first in this process (the
anchor: numba's threads on every core) and then with the objectives' row-block sums on Ray
(regrasp/rowblocks.py: a pool of one actor per CPU, started per fit as fit_on does), same data,
same seed, same run. Ray itself is started (or joined) once for the run; its start-up is its
own figure, not in the fits. Wall seconds; the 1-minute load average before and after each fit
is printed beside it (the machine is shared), and whether both fits gave identical bandwidths
(and how far apart they are).  Within the same two fits, the model of s' (ConditionalKDE, LSCV)
times its own fit: in process on its dense engine, on Ray on the streamed one with its row
blocks on the actors where its objective is large enough (bandwidth.engine_for).

Before the fits, one evaluation (value and gradient) of the classifier's posterior criterion
over all N trials (per-coordinate bandwidths, the objective a large fit spends its time in),
best of EVAL_REPEATS: on the actor pool, as plain Ray tasks that fetch the objective's data
from the object store at each call (the design rowblocks did not choose), and in process; and
one evaluation of the LSCV of the model of s' over the grasped trials, best of
LSCV_EVAL_REPEATS, streamed on the actors against dense in process (each engine where a fit
uses it).

Figures (one JSON line each, last): fit_time_s_ray_<N> (ours: the fit on Ray; anchor: the fit
in process; ratio ours / anchor), eval_ms_ray_<N> (ours: one evaluation on the actors;
anchor: in process), eval_ms_actors_vs_tasks_<N> (ours: actors; anchor: plain tasks),
conditional_fit_time_s_ray_<N> (ours: the conditional's fit within the fit on Ray; anchor:
within the fit in process), eval_ms_lscv_ray_<N> (ours: one LSCV evaluation on the actors;
anchor: dense in process), ray_start_s (anchor: none).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from regrasp_cell.regrasp.bandwidth import DENSE, PAIRS, LooPosteriorLogLoss
from regrasp_cell.regrasp.conditional import ConditionalKDE
from regrasp_cell.regrasp.dataset import RegraspDataset
from regrasp_cell.regrasp.kernels import action_group, per_coordinate, state_group
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.rowblocks import (
    CALLS_PER_ACTOR,
    LOCAL,
    InProcess,
    RayBlocks,
    add_blocks,
    check_ray_address,
    executing,
)
from regrasp_cell.regrasp.synthetic import make_regrasp_data

SIZES = {True: (2000,), False: (2000, 4000, 16_000)}
WARM_UP_TRIALS = 300
"""A first small fit in process compiles numba's kernels, so that neither timed fit pays it."""
EVAL_REPEATS = 5
LSCV_EVAL_REPEATS = 3
"""An LSCV evaluation over 1000 trials takes about a second: three are enough for a best."""
H_EVAL = np.tile([1487.0, 1.9, 2.1, 2.6, 16.0, 737.0], 2)
"""Per-coordinate bandwidths of an in-hand fit, both classes (test_pairsum's)."""
H_LSCV = np.array([3.0, 4.0, 3.0])
"""(h3, h4, h5) of the LSCV evaluation (test_rowblocks_ray's)."""


def dataset(n: int, seed: int) -> RegraspDataset:
    data = make_regrasp_data(n, seed=seed)
    return RegraspDataset(
        condition=np.zeros(n, dtype=int), s=data.s, a=data.a, grasped=data.grasped,
        s_next=data.s_next, s_next_valid=data.grasped.copy(), s_true=data.s,
        s_next_true=data.s_next, s_next_true_valid=data.grasped.copy(),
        trial_id=np.arange(n), campaign=["bench"] * n, outcome=[""] * n)


def timed_fit(data: RegraspDataset, seed: int
              ) -> tuple[float, np.ndarray, RegraspModels, float, float]:
    """(wall s, the in-hand classifier's and the conditional's bandwidths, the models, load
    before, load after)."""
    load_before = os.getloadavg()[0]
    started = time.perf_counter()
    models = RegraspModels(seed=seed).fit(data)
    wall = time.perf_counter() - started
    bandwidths = np.concatenate([np.ravel(models.in_hand.bandwidth_),
                                 np.ravel(models.conditional.bandwidth_)])
    return wall, bandwidths, models, load_before, os.getloadavg()[0]


def best_ms(evaluate, repeats: int = EVAL_REPEATS) -> float:
    evaluate()  # the first call starts the actors or workers
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        evaluate()
        times.append(time.perf_counter() - started)
    return 1000.0 * min(times)


def _task_terms(work, h: np.ndarray, start: int, stop: int) -> np.ndarray:
    return work.terms(h, start, stop, True, True)


def evaluation_ms(data: RegraspDataset, executor: RayBlocks) -> dict[str, float]:
    """One evaluation of the posterior criterion: on the actors, as plain tasks, in process."""
    import ray

    groups = per_coordinate((state_group(), action_group()))
    X = np.hstack([data.s, data.a])
    u = np.log(H_EVAL)
    on_actors = LooPosteriorLogLoss(groups, X, data.grasped, executor=executor)
    in_process = LooPosteriorLogLoss(groups, X, data.grasped, executor=InProcess())
    work = in_process.work
    ref = ray.put(work)
    task = ray.remote(num_cpus=1)(_task_terms)
    n_blocks = -(-work.n_rows // work.block_rows)
    calls = min(n_blocks, executor.record.workers * CALLS_PER_ACTOR)
    edges = [work.block_rows * (n_blocks * t // calls) for t in range(calls)]
    ranges = list(zip(edges, [*edges[1:], work.n_rows], strict=True))

    def as_tasks() -> np.ndarray:
        return add_blocks(np.vstack(ray.get([task.remote(ref, np.exp(u), a, b)
                                             for a, b in ranges])))

    actors_ms = best_ms(lambda: on_actors(u))
    executor.close()  # the actors' CPUs, for the tasks
    return {"actors": actors_ms, "tasks": best_ms(as_tasks),
            "in_process": best_ms(lambda: in_process(u))}


def lscv_evaluation_ms(data: RegraspDataset, executor: RayBlocks) -> dict[str, float]:
    """One LSCV evaluation of the model of s' (its defaults) over the grasped trials: streamed
    on the actors, dense in process."""
    model = ConditionalKDE()
    keep = data.grasped
    Y, X = data.s_next[keep], np.hstack([data.s[keep], data.a[keep]])
    u = np.log(H_LSCV)
    with executing(executor):
        on_actors = model.cv_objective(Y, X)
    actors_ms = best_ms(lambda: on_actors(u), LSCV_EVAL_REPEATS)
    executor.close()
    dense = model.cv_objective(Y, X)
    assert (on_actors.engine, dense.engine) == (PAIRS, DENSE)
    return {"actors": actors_ms, "in_process": best_ms(lambda: dense(u), LSCV_EVAL_REPEATS)}


def rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b) / np.abs(b)))


def line(figure: str, ours: float, anchor: float | None, unit: str, **extra: object) -> None:
    ratio = None if anchor is None else ours / anchor
    print(json.dumps({"figure": figure, "ours": ours, "anchor": anchor, "unit": unit,
                      "ratio": ratio, **extra}), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2000 trials only")
    ap.add_argument("--sizes", help="comma-separated trial counts instead of the defaults")
    ap.add_argument("--ray-address", default=LOCAL, help="a cluster's address, or local")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    address = check_ray_address(args.ray_address, "--ray-address")
    sizes = (tuple(int(v) for v in args.sizes.split(",")) if args.sizes
             else SIZES[args.quick])
    import ray

    from regrasp_cell.shards.campaign import start_ray

    RegraspModels(seed=args.seed).fit(dataset(WARM_UP_TRIALS, args.seed))
    started = time.perf_counter()
    start_ray(address)
    ray_start_s = time.perf_counter() - started
    figures = []
    try:
        for n in sizes:
            data = dataset(n, args.seed)
            evals = evaluation_ms(data, RayBlocks(address, min_pairs=0))
            print(f"N = {n}: one evaluation {evals['actors']:.0f} ms on the actors, "
                  f"{evals['tasks']:.0f} ms as tasks, {evals['in_process']:.0f} ms in process "
                  f"(load {os.getloadavg()[0]:.1f})", flush=True)
            figures.append((f"eval_ms_ray_{n}", evals["actors"], evals["in_process"],
                            {"n": n}))
            figures.append((f"eval_ms_actors_vs_tasks_{n}", evals["actors"], evals["tasks"],
                            {"n": n}))
            grasped = int(data.grasped.sum())
            lscv = lscv_evaluation_ms(data, RayBlocks(address, min_pairs=0))
            print(f"N = {n}: one LSCV evaluation over {grasped} grasped trials "
                  f"{lscv['actors']:.0f} ms on the actors, {lscv['in_process']:.0f} ms dense "
                  f"in process (load {os.getloadavg()[0]:.1f})", flush=True)
            figures.append((f"eval_ms_lscv_ray_{n}", lscv["actors"], lscv["in_process"],
                            {"n": n, "grasped": grasped}))
            local_s, local_bw, local, load0, load1 = timed_fit(data, args.seed)
            executor = RayBlocks(address)
            try:
                with executing(executor):
                    ray_s, ray_bw, remote, load2, load3 = timed_fit(data, args.seed)
            finally:
                executor.close()
            same = bool(np.array_equal(ray_bw, local_bw))
            loads = [round(v, 2) for v in (load0, load1, load2, load3)]
            print(f"N = {n}: in process {local_s:.1f} s (load {load0:.1f} -> {load1:.1f}), "
                  f"on Ray {ray_s:.1f} s (load {load2:.1f} -> {load3:.1f}); "
                  f"{executor.record.describe()}; identical bandwidths: {same} "
                  f"(at most {rel_diff(ray_bw, local_bw):.1e} relative apart)", flush=True)
            figures.append((f"fit_time_s_ray_{n}", ray_s, local_s,
                            {"n": n, "identical_bandwidths": same,
                             "bandwidth_rel_diff": rel_diff(ray_bw, local_bw),
                             "workers": executor.record.workers,
                             "nodes": executor.record.nodes,
                             "objectives_on_ray": executor.record.on_ray,
                             "load_1min": loads}))
            c_local, c_remote = local.conditional, remote.conditional
            print(f"N = {n}: the model of s' on {grasped} grasped trials: in process "
                  f"{c_local.fit_time_s_:.1f} s ({c_local.cv_engine_}), on Ray "
                  f"{c_remote.fit_time_s_:.1f} s ({c_remote.cv_engine_}); bandwidths at most "
                  f"{rel_diff(c_remote.bandwidth_, c_local.bandwidth_):.1e} relative apart",
                  flush=True)
            figures.append((f"conditional_fit_time_s_ray_{n}", c_remote.fit_time_s_,
                            c_local.fit_time_s_,
                            {"n": n, "grasped": grasped,
                             "engines": [c_remote.cv_engine_, c_local.cv_engine_],
                             "evaluations": [c_remote.n_evaluations_, c_local.n_evaluations_],
                             "bandwidth_rel_diff": rel_diff(c_remote.bandwidth_,
                                                            c_local.bandwidth_),
                             "load_1min": loads}))
    finally:
        ray.shutdown()
    for figure, ours, anchor, extra in figures:
        line(figure, ours, anchor, "ms" if figure.startswith("eval_ms") else "s", **extra)
    line("ray_start_s", ray_start_s, None, "s", address=address)


if __name__ == "__main__":
    main()
