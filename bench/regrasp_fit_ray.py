"""Benchmark: regrasp fits with their CV sums on Ray, against the same fit in process (issue 21).

  .venv/bin/python bench/regrasp_fit_ray.py --quick                 # 2000 trials, ~1 minute
  .venv/bin/python bench/regrasp_fit_ray.py                         # 2000, 4000, 16 000 trials
  .venv/bin/python bench/regrasp_fit_ray.py --ray-address HEAD:6379 # on a cluster

For each N, RegraspModels with the cell's defaults (as `~/fit` and regrasp_report use them) on
N synthetic in-hand trials (regrasp/synthetic.py, seeded), fitted first in this process (the
anchor: numba's threads on every core) and then with the objectives' row-block sums on Ray
(regrasp/rowblocks.py: a pool of one actor per CPU, started per fit as fit_on does), same data,
same seed, same run. Ray itself is started (or joined) once for the run; its start-up is its
own figure, not in the fits. Wall seconds; the 1-minute load average before and after each fit
is printed beside it (the machine is shared), and whether both fits gave identical bandwidths.

Figures (one JSON line each, last): fit_time_s_ray_<N> (ours: the fit on Ray; anchor: the fit
in process; ratio ours / anchor), ray_start_s (anchor: none).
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

from regrasp_cell.regrasp.dataset import RegraspDataset
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.rowblocks import (
    LOCAL,
    RayBlocks,
    check_ray_address,
    executing,
)
from regrasp_cell.regrasp.synthetic import make_regrasp_data

SIZES = {True: (2000,), False: (2000, 4000, 16_000)}
WARM_UP_TRIALS = 300
"""A first small fit in process compiles numba's kernels, so that neither timed fit pays it."""


def dataset(n: int, seed: int) -> RegraspDataset:
    data = make_regrasp_data(n, seed=seed)
    return RegraspDataset(
        condition=np.zeros(n, dtype=int), s=data.s, a=data.a, grasped=data.grasped,
        s_next=data.s_next, s_next_valid=data.grasped.copy(), s_true=data.s,
        s_next_true=data.s_next, s_next_true_valid=data.grasped.copy(),
        trial_id=np.arange(n), campaign=["bench"] * n, outcome=[""] * n)


def timed_fit(data: RegraspDataset, seed: int) -> tuple[float, np.ndarray, float, float]:
    """(wall s, the in-hand classifier's and the conditional's bandwidths, load before,
    load after)."""
    load_before = os.getloadavg()[0]
    started = time.perf_counter()
    models = RegraspModels(seed=seed).fit(data)
    wall = time.perf_counter() - started
    bandwidths = np.concatenate([np.ravel(models.in_hand.bandwidth_),
                                 np.ravel(models.conditional.bandwidth_)])
    return wall, bandwidths, load_before, os.getloadavg()[0]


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
            local_s, local_bw, load0, load1 = timed_fit(data, args.seed)
            executor = RayBlocks(address)
            try:
                with executing(executor):
                    ray_s, ray_bw, load2, load3 = timed_fit(data, args.seed)
            finally:
                executor.close()
            same = bool(np.array_equal(ray_bw, local_bw))
            print(f"N = {n}: in process {local_s:.1f} s (load {load0:.1f} -> {load1:.1f}), "
                  f"on Ray {ray_s:.1f} s (load {load2:.1f} -> {load3:.1f}); "
                  f"{executor.record.describe()}; identical bandwidths: {same}", flush=True)
            figures.append((f"fit_time_s_ray_{n}", ray_s, local_s,
                            {"n": n, "identical_bandwidths": same,
                             "workers": executor.record.workers,
                             "nodes": executor.record.nodes,
                             "objectives_on_ray": executor.record.on_ray,
                             "load_1min": [round(v, 2) for v in (load0, load1, load2, load3)]}))
    finally:
        ray.shutdown()
    for figure, ours, anchor, extra in figures:
        line(figure, ours, anchor, "s", **extra)
    line("ray_start_s", ray_start_s, None, "s", address=address)


if __name__ == "__main__":
    main()
