"""Latency of regrasp_model_server's predict service through ROS (one process, loopback DDS).

Figures: predict_latency_p50_ms and predict_latency_p99_ms (one query: p_grasped, mean and mode
of s'), predict_batch1000_ms (median of a batch of 1000 queries, p_grasped, mean and mode);
predict_p_batch1000_ms, predict_mean_batch1000_ms and predict_mode_batch1000_ms (1000 queries
asking for p_grasped only, with the mean of s', with the mode of s'; issue 21's targets 50 and
200 ms are their anchors); no library answers these queries, so the others have no anchor.
predict_p99_during_large_ms: the p99 of one-query predicts
sent one after another while a large predict (LARGE_ROWS rows) runs on the same server; its
anchor is the 50 ms target of issue 18 (the p99 with no large request running is
predict_latency_p99_ms). p_grasped_batch1000_ms compares like with like: P(grasped) of 1000
queries from our classifier (no ROS) vs statsmodels' KDEMultivariate.pdf of both class
densities at fixed bandwidths. --quick uses fewer repetitions and a smaller model.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_DOMAIN_ID", str(110 + os.getpid() % 100))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import PredictRegrasp
from statsmodels.nonparametric.kernel_density import KDEMultivariate

from regrasp_cell.nodes.regrasp_model_server import RegraspModelServer
from regrasp_cell.regrasp.dataset import RegraspDataset
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.synthetic import make_regrasp_data


def fitted_model(folder: Path, n: int) -> Path:
    data = make_regrasp_data(n, seed=0)
    dataset = RegraspDataset(
        condition=np.zeros(n, dtype=int), s=data.s, a=data.a, grasped=data.grasped,
        s_next=data.s_next, s_next_valid=data.grasped.copy(), s_true=data.s,
        s_next_true=data.s_next, s_next_true_valid=data.grasped.copy(),
        trial_id=np.arange(n), campaign=["bench"] * n, outcome=[""] * n,
    )
    return RegraspModels().fit(dataset).save(folder / "model")


P99_TARGET_MS = 50.0
"""Issue 18: while one large request runs, small predicts keep p99 under this."""
PARTS = {"predict_p_batch1000_ms": {"with_mean": False, "with_mode": False},
         "predict_mean_batch1000_ms": {"with_mean": True, "with_mode": False},
         "predict_mode_batch1000_ms": {"with_mean": False, "with_mode": True}}
"""What each batch figure asks for besides p_grasped."""
PART_TARGETS_MS = {"predict_p_batch1000_ms": 50.0, "predict_mean_batch1000_ms": 200.0}
LARGE_ROWS = {True: 3000, False: 20_000}
"""Rows of the large predict, with --quick and without."""


def call(executor, client, request) -> tuple[float, object]:
    started = time.perf_counter()
    future = client.call_async(request)
    while not future.done():
        executor.spin_once(timeout_sec=0.001)
    return (time.perf_counter() - started) * 1000.0, future.result()


def statsmodels_anchor(n_train: int, queries: np.ndarray, bandwidths: np.ndarray) -> float:
    """ms to evaluate both class densities of `queries` with statsmodels (no ROS)."""
    data = make_regrasp_data(n_train, seed=0)
    X = np.hstack([data.s, data.a])
    started = time.perf_counter()
    for grasped in (True, False):
        kde = KDEMultivariate(X[data.grasped == grasped], var_type="c" * 6, bw=bandwidths)
        kde.pdf(queries)
    return (time.perf_counter() - started) * 1000.0


def latencies_during_large(executor, client, request, rows: int) -> np.ndarray:
    """ms of one-query predicts sent one after another while a `rows`-row predict runs."""
    large_request = request(slice(0, 1000))
    large_request.states = list(large_request.states) * (rows // 1000)
    large_request.actions = list(large_request.actions) * (rows // 1000)
    large = client.call_async(large_request)
    latencies = []
    k = 0
    while not large.done():
        latencies.append(call(executor, client, request(slice(k % 1000, k % 1000 + 1)))[0])
        k += 1
    if not large.result().success:
        raise RuntimeError(f"the large predict failed: {large.result().message}")
    print(f"predicts during the large one: {len(latencies)}, p50 {np.median(latencies):.1f} ms, "
          f"max {max(latencies):.1f} ms", file=sys.stderr)
    return np.array(latencies)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--n", type=int, default=2642, help="training trials of the model")
    args = parser.parse_args()
    repeats = 50 if args.quick else 300
    batches = 3 if args.quick else 10
    rclpy.init()
    with tempfile.TemporaryDirectory() as tmp:
        model = fitted_model(Path(tmp), 600 if args.quick else args.n)
        server = RegraspModelServer(
            parameter_overrides=[Parameter("model_path", value=str(model))]
        )
        user = rclpy.create_node("bench_user")
        executor = SingleThreadedExecutor()
        executor.add_node(server)
        executor.add_node(user)
        client = user.create_client(PredictRegrasp, "/regrasp_model_server/predict")
        while not client.service_is_ready():
            executor.spin_once(timeout_sec=0.05)
        probe = make_regrasp_data(1000, seed=1)

        def request(rows: slice, with_mean: bool = True,
                    with_mode: bool = True) -> PredictRegrasp.Request:
            return PredictRegrasp.Request(
                condition=0, states=probe.s[rows].ravel().tolist(),
                actions=probe.a[rows].ravel().tolist(), with_mean=with_mean, with_mode=with_mode,
            )

        call(executor, client, request(slice(0, 1)))  # warm-up
        single = np.array([call(executor, client, request(slice(k % 1000, k % 1000 + 1)))[0]
                           for k in range(repeats)])
        batch = np.array([call(executor, client, request(slice(0, 1000)))[0]
                          for _ in range(batches)])
        parts = {name: float(np.median([call(executor, client, request(slice(0, 1000), **ask))[0]
                                        for _ in range(batches)]))
                 for name, ask in PARTS.items()}
        during = latencies_during_large(executor, client, request, LARGE_ROWS[args.quick])
        classifier = server.models.in_hand
        core = []
        for _ in range(batches):
            started = time.perf_counter()
            classifier.predict_proba(probe.s, probe.a)
            core.append((time.perf_counter() - started) * 1000.0)
        anchor = statsmodels_anchor(600 if args.quick else args.n,
                                    np.hstack([probe.s, probe.a]), np.full(6, 5.0))
        server.destroy_node()
        user.destroy_node()
    rclpy.shutdown()
    p50, p99 = np.percentile(single, [50, 99])
    for name, ours in (
        ("predict_latency_p50_ms", float(p50)),
        ("predict_latency_p99_ms", float(p99)),
        ("predict_batch1000_ms", float(np.median(batch))),
    ):
        print(json.dumps({"figure": name, "ours": round(ours, 3), "anchor": None,
                          "unit": "ms", "ratio": None}))
    for name, ours in parts.items():
        target = PART_TARGETS_MS.get(name)
        print(json.dumps({"figure": name, "ours": round(ours, 3), "anchor": target, "unit": "ms",
                          "ratio": None if target is None else round(target / ours, 3),
                          "anchor_name": None if target is None else "issue 21 target"}))
    ours = float(np.percentile(during, 99))
    print(json.dumps({"figure": "predict_p99_during_large_ms", "ours": round(ours, 3),
                      "anchor": P99_TARGET_MS, "unit": "ms",
                      "ratio": round(P99_TARGET_MS / ours, 3),
                      "anchor_name": f"issue 18 target; {len(during)} predicts during a "
                                     f"{LARGE_ROWS[args.quick]}-row one"}))
    ours = float(np.median(core))
    print(json.dumps({"figure": "p_grasped_batch1000_ms", "ours": round(ours, 3),
                      "anchor": round(anchor, 3), "unit": "ms", "ratio": round(anchor / ours, 3),
                      "anchor_name": "statsmodels KDEMultivariate.pdf, both classes"}))


if __name__ == "__main__":
    main()
