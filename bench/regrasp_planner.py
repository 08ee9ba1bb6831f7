"""Latency of the regrasp planner (issue 24) on the data-driven models, one core.

Figures: plan_latency_ms_k1, _k2, _k3 (median over start states of the CPU time of
`plan_regrasps` on one thread with the default PlannerConfig, K = 1, 2, 3 regrasps, as the
node serves it: with config/regrasp_planner.yaml's feasibility guard and a fresh candidate
seed per plan, as the closed-loop cell asks), each
against the anchor of the same search over the models' own queries
(KDEBayesClassifier.predict_proba over every (particle, action) row, ConditionalKDE.sample
once per row); plan_latency_ms_k3_vs_target against issue 24's 100 ms.
The models are paper-sized (3304 regrasp-shaped synthetic trials, synthetic.make_regrasp_data)
with fixed bandwidths of the size the evidence run's fit chose (docs/regrasp_evidence.md), so
that no bandwidth search runs here: the cost of a query depends on the number of training
trials and kernel groups, not on the bandwidths' values.  --quick: fewer start states.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import yaml
from threadpoolctl import threadpool_limits

from regrasp_cell.regrasp import ConditionalKDE, KDEBayesClassifier
from regrasp_cell.regrasp.dataset import IN_HAND
from regrasp_cell.regrasp.goal_report import guard_from_parameters
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.planner import GoalRegion, PlannerConfig, plan_regrasps
from regrasp_cell.regrasp.synthetic import make_regrasp_data
from regrasp_cell.regrasp.task import ActionSpace
from regrasp_cell.regrasp.transition import LearnedTransition, fold_states

PAPER_TRIALS = 3304
TARGET_MS = 100.0
"""Issue 24: a plan of K = 3 regrasps in under this on one core."""
CLASSIFIER_BANDWIDTHS_MM = np.array([[60.0, 4.0, 2.4, 6.0, 20.0, 30.0],
                                     [60.0, 4.0, 2.4, 8.0, 20.0, 30.0]])
"""Per class x, y, theta, d, z, alpha (mm): the evidence run's in-hand fit in round numbers."""
CONDITIONAL_BANDWIDTHS_MM = [4.0, 5.0, 8.0]
GOAL = GoalRegion(0.0, -10.0, 0.0, 8.0, 6.0, 0.2)
GUARD = guard_from_parameters(yaml.safe_load(
    (Path(__file__).resolve().parents[1] / "config" / "regrasp_planner.yaml").read_text())[
    "regrasp_planner"]["ros__parameters"])


def paper_sized_models() -> RegraspModels:
    data = make_regrasp_data(PAPER_TRIALS, seed=0, d_range=(0.0, 60.0), z_range=(15.0, 60.0))
    g = data.grasped
    models = RegraspModels()
    models.in_hand = KDEBayesClassifier(per_coordinate=True,
                                        bandwidth=CLASSIFIER_BANDWIDTHS_MM).fit(
        data.s, data.a, data.grasped)
    models.conditional = ConditionalKDE(bandwidth=CONDITIONAL_BANDWIDTHS_MM).fit(
        data.s[g], data.a[g], data.s_next[g])
    return models


class RowByRowTransition:
    """The anchor: the same protocol answered by the models' own queries, row by row."""

    def __init__(self, models: RegraspModels) -> None:
        self.models = models

    def transition(self, s, a, rng):
        S, A = fold_states(s), np.asarray(a, dtype=float)
        Sp, Ap = np.repeat(S, len(A), axis=0), np.tile(A, (len(S), 1))
        p = self.models.p_grasped(IN_HAND, Sp, Ap)
        conditional = self.models.conditional_for(IN_HAND)
        s_next = np.vstack([conditional.sample(Sp[k], Ap[k], 1, rng) for k in range(len(Sp))])
        shape = (len(S), len(A))
        return p.reshape(shape), fold_states(s_next).reshape(*shape, 3)


def latencies_ms(model, starts: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per start state: CPU ms of one plan (one thread, so one core's time whatever else
    shares the machine) and its predicted success probability."""
    ms, p = [], []
    for i, s in enumerate(starts):
        started = time.process_time()
        plan = plan_regrasps(model, s, GOAL, max_regrasps=k, success_threshold=0.5,
                             space=ActionSpace(), config=PlannerConfig(), guard=GUARD,
                             candidate_seed=i)
        ms.append((time.process_time() - started) * 1000.0)
        p.append(plan.success_probability)
    return np.array(ms), np.array(p)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    with threadpool_limits(1):
        figures = measure(quick=args.quick)
    for name, ours, anchor in figures:
        print(json.dumps({"figure": name, "ours": round(ours, 2), "anchor": round(anchor, 2),
                          "unit": "ms", "ratio": round(anchor / ours, 2)}))


def measure(*, quick: bool) -> list[tuple[str, float, float]]:
    """(figure, ours, anchor) of every figure, on one thread."""
    n_starts, n_anchor = (6, 1) if quick else (30, 3)
    models = paper_sized_models()
    rng = np.random.default_rng(7)
    starts = np.column_stack([rng.normal(0, 3, n_starts), rng.normal(0, 4, n_starts),
                              rng.uniform(-math.pi / 4, math.pi / 4, n_starts)])
    ours_model, anchor_model = LearnedTransition(models), RowByRowTransition(models)
    latencies_ms(ours_model, starts[:1], 1)  # warm-up
    figures = []
    for k in (1, 2, 3):
        ours, p = latencies_ms(ours_model, starts, k)
        anchor, _ = latencies_ms(anchor_model, starts[:n_anchor], k)
        print(f"K = {k}: ours p50 {np.median(ours):.1f} ms, max {ours.max():.1f} ms; "
              f"predicted success p50 {np.median(p):.2f}; anchor {np.median(anchor):.0f} ms",
              file=sys.stderr)
        figures.append((f"plan_latency_ms_k{k}", float(np.median(ours)),
                        float(np.median(anchor))))
    figures.append(("plan_latency_ms_k3_vs_target", figures[-1][1], TARGET_MS))
    return figures


if __name__ == "__main__":
    main()
