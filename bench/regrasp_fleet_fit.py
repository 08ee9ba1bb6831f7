"""A fleet-sized fit through regrasp_model_server's ~/fit while predicts are answered (issue 21).

The server (one process, loopback DDS, as bench/regrasp_service.py) fits N synthetic in-hand
trials (regrasp_cell/regrasp/synthetic.py) through `~/fit` with `evaluate_only` and a 10 %
hold-out, while a client sends one-row predicts (p_grasped, mean and mode of s') one after
another until the fit answers. The campaign reader of the server module is replaced by one
that returns the synthetic trials: a bag campaign of 100 000 trials would be 5 GB of bags to
write first, and reading bags is measured by bench/bag_read.py.

Figures:
- fleet_fit_wall_s: ~/fit's wall time; anchor: the same fit called directly (RegraspModels.fit
  on the same training trials, no ROS, no predicts), in the same run: what the fit alone costs.
- fleet_fit_peak_rss_mb: the process's peak RSS (VmHWM) after the service fit; anchor: issue 21's
  4 GB target (the direct fit runs after it, so it does not count in it).
- predict_p99_during_fit_ms: p99 of the one-row predicts sent during the fit; anchor: the p99
  of the same predicts with no fit running, in the same run.
--quick: 4000 trials (the full run: 100 000).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import FitRegrasp, PredictRegrasp
from regrasp_service import call, fitted_model

from regrasp_cell.nodes import regrasp_model_server
from regrasp_cell.regrasp.dataset import RegraspDataset
from regrasp_cell.regrasp.evaluation import holdout_split
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.synthetic import make_regrasp_data

CAMPAIGN = "fleet"
HOLDOUT_FRACTION = 0.1
SEED = 0
BASELINE_PREDICTS = 200
RSS_TARGET_MB = 4096.0
TRIALS = {True: 4000, False: 100_000}


def synthetic_campaign(n: int) -> RegraspDataset:
    data = make_regrasp_data(n, seed=SEED)
    grasped = data.grasped.copy()
    return RegraspDataset(
        condition=np.zeros(n, dtype=int), s=data.s, a=data.a, grasped=data.grasped,
        s_next=data.s_next, s_next_valid=grasped, s_true=data.s, s_next_true=data.s_next,
        s_next_true_valid=grasped, trial_id=np.arange(n), campaign=[CAMPAIGN] * n,
        outcome=[""] * n)


def peak_rss_mb() -> float:
    line = next(x for x in Path("/proc/self/status").read_text().splitlines()
                if x.startswith("VmHWM"))
    return float(line.split()[1]) / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--trials", type=int, default=None)
    args = parser.parse_args()
    n = args.trials or TRIALS[args.quick]
    campaign = synthetic_campaign(n)
    regrasp_model_server.read_campaigns = lambda folders: (campaign, [])
    rclpy.init()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "bags" / CAMPAIGN).mkdir(parents=True)
        server = regrasp_model_server.RegraspModelServer(parameter_overrides=[
            Parameter("model_path", value=str(fitted_model(root, 600))),
            Parameter("bag_root", value=str(root / "bags"))])
        user = rclpy.create_node("fleet_fit_user")
        executor = SingleThreadedExecutor()
        executor.add_node(server)
        executor.add_node(user)
        predict = user.create_client(PredictRegrasp, "/regrasp_model_server/predict")
        fit = user.create_client(FitRegrasp, "/regrasp_model_server/fit")
        while not (predict.service_is_ready() and fit.service_is_ready()):
            executor.spin_once(timeout_sec=0.05)
        probe = make_regrasp_data(1000, seed=SEED + 1)

        def one_row(k: int) -> PredictRegrasp.Request:
            return PredictRegrasp.Request(condition=0, states=probe.s[k % 1000].tolist(),
                                          actions=probe.a[k % 1000].tolist(),
                                          with_mean=True, with_mode=True)

        idle = np.array([call(executor, predict, one_row(k))[0]
                         for k in range(BASELINE_PREDICTS)])
        load_start = os.getloadavg()[0]
        started = time.perf_counter()
        answer = fit.call_async(FitRegrasp.Request(
            campaigns=[CAMPAIGN], holdout_fraction=HOLDOUT_FRACTION, seed=SEED,
            evaluate_only=True))
        during, failed = [], 0
        while not answer.done():
            ms, result = call(executor, predict, one_row(len(during)))
            during.append(ms)
            failed += not result.success
        fit_wall_s = time.perf_counter() - started
        result = answer.result()
        rss_mb = peak_rss_mb()
        server.destroy_node()
        user.destroy_node()
    rclpy.shutdown()
    if not result.success:
        sys.exit(f"~/fit failed: {result.message}")
    train, _ = holdout_split(n, test_fraction=HOLDOUT_FRACTION, rng=np.random.default_rng(SEED))
    started = time.perf_counter()
    RegraspModels(seed=SEED).fit(campaign.subset(train))
    direct_wall_s = time.perf_counter() - started
    during = np.array(during)
    print(f"# {n} trials ({result.trials_used} fitted, hold-out log-loss "
          f"{result.holdout_log_loss:.3f}): ~/fit {fit_wall_s:.1f} s, direct {direct_wall_s:.1f} s;"
          f" {len(during)} predicts during the fit, {failed} failed, max {during.max():.1f} ms; "
          f"load average {load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end")
    p99, p99_idle = float(np.percentile(during, 99)), float(np.percentile(idle, 99))
    for figure, ours, anchor, unit in (
            ("fleet_fit_wall_s", fit_wall_s, direct_wall_s, "s"),
            ("fleet_fit_peak_rss_mb", rss_mb, RSS_TARGET_MB, "MB"),
            ("predict_p99_during_fit_ms", p99, p99_idle, "ms")):
        print(json.dumps({"figure": figure, "ours": round(ours, 2), "anchor": round(anchor, 2),
                          "unit": unit, "ratio": round(anchor / ours, 3), "trials": n}))


if __name__ == "__main__":
    main()
