"""The cell's P(grasped | s, a) against the general-purpose classifiers people would otherwise
fit to the same trials (scikit-learn).

"ours" is the cell's classifier (RegraspModels.fit_classifier with the report's options: paper
000's KDE Bayes classifier, III.B, with the posterior criterion and per-coordinate bandwidths);
"III.B" the paper's classifier exactly.  The anchors, each on the same training trials and
standardized inputs (x, y, rho theta, d, z, rho alpha; the platform pose in place of s on the
platform):

- gradient_boosting: HistGradientBoostingClassifier, defaults;
- gaussian_process: GaussianProcessClassifier, constant x RBF kernel with one length scale per
  input (ARD), Laplace approximation, hyper-parameters by the marginal likelihood;
- knn: KNeighborsClassifier, k from {5, 10, 20, 40} by 5-fold cross-validated log-loss;
- logistic: LogisticRegression (linear in the inputs), the floor.

Per hold-out (validation.split: 1000 test trials, seeds 0..splits-1) and condition it prints
accuracy, test log-loss, ECE with the consistency-resampling p-value, fit and prediction CPU
time; with --simulator also the nominal simulator (every test trial replayed) and each
learner's accuracy minus the simulator's with a paired bootstrap interval, as in the report.
It tells how much of the gap to the nominal simulator (docs/regrasp_evidence.md) is the KDE's
and how much any learner on these trials has.

  .venv/bin/python bench/regrasp_learners.py --bag-root bags --simulator   # ~40 min
  .venv/bin/python bench/regrasp_learners.py --bag-root bags --quick

--quick: every 6th trial, the seed-0 hold-out (under a minute).  Ends with one JSON line per
figure: ratio = ours / anchor for accuracy (> 1: ours more accurate), anchor / ours for
log-loss and CPU time (> 1: ours better).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessClassifier
from sklearn.gaussian_process.kernels import RBF, ConstantKernel
from sklearn.linear_model import LogisticRegression
from sklearn.model_selection import GridSearchCV, StratifiedKFold
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from regrasp_calibration import (  # the same trials, hold-outs and scores
    CONDITIONS,
    campaign_arguments,
    campaign_data,
    report,
    score,
)

from regrasp_cell.regrasp import evaluation as ev
from regrasp_cell.regrasp.dataset import RegraspDataset
from regrasp_cell.regrasp.kernels import RHO_MM
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.validation import ValidationConfig, paper_classifier, split

KNN_NEIGHBOURS = (5, 10, 20, 40)
OURS = "ours"
PAPER = "III.B"
SIMULATION = "simulation"


def features(rows: RegraspDataset) -> np.ndarray:
    """Inputs for the scikit-learn learners: angles scaled by rho (mm) as in D_s and D_a."""
    X = np.hstack([rows.s, rows.a])
    X[:, 2] *= RHO_MM
    X[:, 5] *= RHO_MM
    return X


def _kde(paper: bool) -> Callable[..., Callable]:
    def fit(condition: int, rows: RegraspDataset, seed: int):
        if paper:
            model = paper_classifier(rows, condition)
        else:
            options = ValidationConfig(seed=seed).model_options()
            model = RegraspModels(**options).fit_classifier(condition, rows)
        return lambda test: model.predict_proba(test.s, test.a)
    return fit


def _sklearn(make: Callable[[int, int], object]) -> Callable:
    def fit(condition: int, rows: RegraspDataset, seed: int):
        X = features(rows)
        model = make_pipeline(StandardScaler(), make(X.shape[1], seed))
        with warnings.catch_warnings():  # GP length scales of ignored inputs hit their bound
            warnings.simplefilter("ignore", ConvergenceWarning)
            model.fit(X, rows.grasped)
        return lambda test: model.predict_proba(features(test))[:, 1]
    return fit


LEARNERS: dict[str, Callable] = {
    OURS: _kde(paper=False),
    PAPER: _kde(paper=True),
    "gradient_boosting": _sklearn(lambda dim, seed: HistGradientBoostingClassifier(
        random_state=seed)),
    "gaussian_process": _sklearn(lambda dim, seed: GaussianProcessClassifier(
        ConstantKernel() * RBF(np.ones(dim)), random_state=seed)),
    "knn": _sklearn(lambda dim, seed: GridSearchCV(
        KNeighborsClassifier(), {"n_neighbors": KNN_NEIGHBOURS}, scoring="neg_log_loss",
        cv=StratifiedKFold(5, shuffle=True, random_state=seed))),
    "logistic": _sklearn(lambda dim, seed: LogisticRegression()),
}
ANCHORS = ("gradient_boosting", "gaussian_process", "knn", "logistic", PAPER)


def replay_tests(data: RegraspDataset, seeds: list[int]) -> np.ndarray:
    """The nominal simulator's grasped (0/1) for every trial in any hold-out (NaN elsewhere),
    each trial replayed once."""
    from regrasp_cell.regrasp.simulator_baseline import SimulatorBaseline

    rows = np.unique(np.concatenate([split(data, ValidationConfig(seed=s))[1] for s in seeds]))
    grasped = np.full(len(data), np.nan)
    simulator = SimulatorBaseline()
    t0 = time.time()
    try:
        for condition, cname in CONDITIONS:
            mine = rows[data.condition[rows] == condition]
            grasped[mine] = simulator.predict(condition, data.s[mine], data.a[mine])[0]
            print(f"simulator replayed {len(mine)} {cname} trials, {time.time() - t0:.0f} s",
                  flush=True)
    finally:
        simulator.close()
    return grasped


def run(data: RegraspDataset, seeds: list[int], simulated: np.ndarray | None) -> list[dict]:
    rows = []
    for seed in seeds:
        train, test = split(data, ValidationConfig(seed=seed))
        tr, te = data.subset(train), data.subset(test)
        for condition, cname in CONDITIONS:
            fit_rows = tr.subset(tr.condition_rows(condition))
            test_rows = te.subset(te.condition_rows(condition))
            p_sim = None
            if simulated is not None:
                p_sim = simulated[test[te.condition_rows(condition)]]
                r = score(test_rows.grasped, p_sim, seed)
                r.update(seed=seed, condition=cname, learner=SIMULATION, n_test=len(test_rows))
                rows.append(r)
                print(f"split {seed} {cname:8s} {SIMULATION:17s} acc {r['accuracy']:.3f}",
                      flush=True)
            for name, learner in LEARNERS.items():
                t0 = time.process_time()
                predict = learner(condition, fit_rows, seed)
                t1 = time.process_time()
                p = predict(test_rows)
                t2 = time.process_time()
                r = score(test_rows.grasped, p, seed)
                r.update(seed=seed, condition=cname, learner=name, n_train=len(fit_rows),
                         n_test=len(test_rows), fit_cpu_s=t1 - t0, predict_cpu_s=t2 - t1)
                versus = ""
                if p_sim is not None:
                    d = ev.paired_accuracy_difference(test_rows.grasped, p, p_sim,
                                                      rng=np.random.default_rng(seed))
                    r.update(minus_simulation=d.difference, minus_simulation_low=d.low,
                             minus_simulation_high=d.high)
                    versus = f" minus sim {d.difference:+.3f} [{d.low:+.3f}, {d.high:+.3f}]"
                rows.append(r)
                print(f"split {seed} {cname:8s} {name:17s} acc {r['accuracy']:.3f} "
                      f"log-loss {r['log_loss']:.3f} ECE {r['ece']:.3f} p {r['p_value']:.2f} "
                      f"fit {r['fit_cpu_s']:6.1f} s predict {r['predict_cpu_s']:.2f} s"
                      f"{versus}", flush=True)
    return rows


def figures(rows: list[dict], seeds: list[int]) -> list[dict]:
    def mean(cname: str, learner: str, key: str) -> float:
        return float(np.mean([r[key] for r in rows
                              if r["condition"] == cname and r["learner"] == learner]))

    where = f"split{seeds[0]}" if len(seeds) == 1 else f"mean_of_{len(seeds)}_splits"
    units = {"accuracy": "fraction correct", "log_loss": "nats per test trial",
             "fit_cpu_s": "CPU s per fit"}
    out = []
    for _, cname in CONDITIONS:
        if any(r["learner"] == SIMULATION for r in rows):
            ours, theirs = mean(cname, OURS, "accuracy"), mean(cname, SIMULATION, "accuracy")
            out.append({"figure": f"{cname}_accuracy_vs_simulation_{where}", "ours": ours,
                        "anchor": theirs, "unit": "fraction correct", "ratio": ours / theirs})
        for anchor in ANCHORS:
            for key, unit in units.items():
                ours, theirs = mean(cname, OURS, key), mean(cname, anchor, key)
                ratio = ours / theirs if key == "accuracy" else theirs / ours
                out.append({"figure": f"{cname}_{key}_vs_{anchor}_{where}", "ours": ours,
                            "anchor": theirs, "unit": unit, "ratio": ratio})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = campaign_arguments(__doc__.splitlines()[0])
    ap.add_argument("--simulator", action="store_true",
                    help="also replay every test trial in the nominal simulator (~0.4 s each)")
    args = ap.parse_args(argv)
    data, seeds = campaign_data(args)
    rows = run(data, seeds, replay_tests(data, seeds) if args.simulator else None)
    return report(args, rows, figures(rows, seeds))


if __name__ == "__main__":
    sys.exit(main())
