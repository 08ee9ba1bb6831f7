"""Calibration of the KDE Bayes classifier P(grasped | s, a): bandwidth choices compared.

Paper 000 (III.B) picks each class density's bandwidths h1, h2 by its leave-one-out likelihood
("likelihood", the anchor).  The options criterion="posterior" (bandwidths by the leave-one-out
log-loss of the posterior P(grasped | s, a)) and per_coordinate=True (one bandwidth per
coordinate) give "posterior" and "posterior_per_coordinate" ("ours", the cell's default).
On the recorded campaign, both
conditions, the report's hold-out (validation.split, seed 0: 1000 test trials) and, in the full
run, further random hold-outs (seeds 1..splits-1), it prints accuracy, ECE (10 bins), the
consistency-resampling p-value (evaluation.calibration_test, rng seeded with the split seed;
the report's p-value draws from the same seed after its bootstrap, so it differs in the second
decimal at most), the test log-loss and the median effective number of training trials behind
a prediction, n_eff = (sum w)^2 / sum w^2 of the kernel weights of the grasped class.

  .venv/bin/python bench/regrasp_calibration.py --bag-root bags      # ~5 min
  .venv/bin/python bench/regrasp_calibration.py --bag-root bags --quick

--quick: every 6th trial of the campaign, the seed-0 hold-out only, ours and the anchor
(under a minute).
Ends with one JSON line per figure: {"figure", "ours", "anchor", "unit", "ratio"}; ratio > 1
means ours is better: anchor / ours for ECE, log-loss and rejected hold-outs, ours / anchor
for accuracy and n_eff. The calibration p-value gets ratio null: a larger p-value is weaker
evidence of miscalibration, not better calibration (its count of rejections at 0.05 over the
hold-outs is the figure with a direction).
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
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from regrasp_cell.regrasp import evaluation as ev
from regrasp_cell.regrasp.classifier import KDEBayesClassifier
from regrasp_cell.regrasp.dataset import IN_HAND, PLATFORM, RegraspDataset, read_campaigns
from regrasp_cell.regrasp.kernels import column_slices, platform_pose_group, sqdist
from regrasp_cell.regrasp.models import choose_per_coordinate
from regrasp_cell.regrasp.validation import ValidationConfig, split

CONDITIONS = ((IN_HAND, "in_hand"), (PLATFORM, "platform"))
VARIANTS = {
    "likelihood": {},                                   # the paper's criterion (the default)
    "posterior": {"criterion": "posterior"},
    "posterior_per_coordinate": {"criterion": "posterior", "per_coordinate": True},
    "likelihood_shared": {"shared_bandwidth": True},
    "posterior_shared": {"shared_bandwidth": True, "criterion": "posterior"},
    "plain_likelihood": {"plain_gaussian": True},
    "plain_posterior": {"plain_gaussian": True, "criterion": "posterior"},
}
QUICK_VARIANTS = ("posterior_per_coordinate", "likelihood")  # (ours, anchor)
FULL_VARIANTS = ("posterior_per_coordinate", "likelihood", "posterior")
QUICK_EVERY = 6
HIGHER_IS_BETTER = ("_accuracy_", "_n_eff_")
NO_DIRECTION = ("_p_value_",)


# -- data -------------------------------------------------------------------------------------
def load(folders: list[Path], every: int) -> RegraspDataset:
    """The campaigns' usable trials (as the report reads them), optionally every k-th."""
    missing = [str(f) for f in folders if not (f / "index.jsonl").exists()]
    if missing:
        sys.exit(f"no recorded campaign at {', '.join(missing)}: record one first "
                 "(docs/regrasp_evidence.md) or pass --bag-root and campaign names")
    data, _ = read_campaigns(folders)
    return data.subset(np.arange(len(data))[::every]) if every > 1 else data


# -- metrics ----------------------------------------------------------------------------------
def n_eff_grasped(model: KDEBayesClassifier, s: np.ndarray, a: np.ndarray) -> np.ndarray:
    """(sum w)^2 / sum w^2 of the grasped class's kernel weights at each query."""
    X = np.hstack([s, a])
    Xk, h = model.X_[1], model.bandwidth_[1]
    E = np.zeros((X.shape[0], Xk.shape[0]))
    for g, sl, hg in zip(model.groups_, column_slices(model.groups_), h, strict=True):
        E -= sqdist(g, X[:, sl], Xk[:, sl]) / (2.0 * hg * hg)
    w = np.exp(E - E.max(axis=1, keepdims=True))
    return w.sum(axis=1) ** 2 / (w * w).sum(axis=1)


def score(y: np.ndarray, p: np.ndarray, seed: int) -> dict:
    """Accuracy, ECE and its consistency-resampling p-value, test log-loss (p clipped 1e-12)."""
    t = ev.calibration_test(y, p, rng=np.random.default_rng(seed))
    p = np.clip(p, 1e-12, 1.0 - 1e-12)
    return {"accuracy": ev.accuracy(y, p), "ece": t.ece, "p_value": t.p_value,
            "log_loss": float(-np.mean(np.where(y, np.log(p), np.log1p(-p))))}


def evaluate(model: KDEBayesClassifier, test: RegraspDataset, seed: int) -> dict:
    p = model.predict_proba(test.s, test.a)
    y = test.grasped
    cb = ev.calibration_bins(y, p)
    return {**score(y, p, seed),
            "n_eff": float(np.median(n_eff_grasped(model, test.s, test.a))),
            "mid_range": int(np.sum((p > 0.1) & (p < 0.9))),
            "bins": [[round(float(m), 3), round(float(f), 3), int(c)] for m, f, c in
                     zip(cb.mean_predicted, cb.fraction_grasped, cb.counts, strict=True)],
            "bandwidth": np.round(np.ravel(model.bandwidth_), 3).tolist()}


def run(data: RegraspDataset, seeds: list[int], variants: tuple[str, ...]) -> list[dict]:
    rows = []
    for seed in seeds:
        train, test = split(data, ValidationConfig(seed=seed))
        tr, te = data.subset(train), data.subset(test)
        for condition, cname in CONDITIONS:
            a = tr.subset(tr.condition_rows(condition))
            b = te.subset(te.condition_rows(condition))
            state = platform_pose_group() if condition == PLATFORM else None
            for v in variants:
                t0 = time.process_time()
                options = dict(VARIANTS[v])
                if options.get("per_coordinate"):  # the cell's rule (RegraspModels)
                    options["per_coordinate"] = choose_per_coordinate(
                        a.s, a.a, a.grasped, state=state, criterion=options["criterion"],
                        min_class_trials=ValidationConfig().per_coordinate_min_class_trials,
                        seed=seed)
                m = KDEBayesClassifier(state=state, **options).fit(a.s, a.a, a.grasped)
                r = evaluate(m, b, seed)
                r.update(seed=seed, condition=cname, variant=v, n_train=len(a), n_test=len(b),
                         fit_cpu_s=time.process_time() - t0)
                rows.append(r)
                print(f"split {seed} {cname:8s} {v:18s} acc {r['accuracy']:.3f} "
                      f"ECE {r['ece']:.3f} p {r['p_value']:.3f} log-loss {r['log_loss']:.3f} "
                      f"n_eff {r['n_eff']:6.1f} mid-range {r['mid_range']:3d}/{len(b)} "
                      f"fit {r['fit_cpu_s']:.1f}s h {r['bandwidth']}", flush=True)
    return rows


def figures(rows: list[dict], seeds: list[int]) -> list[dict]:
    def get(seed, cname, v, key):
        return next(r[key] for r in rows if r["seed"] == seed and r["condition"] == cname
                    and r["variant"] == v)

    units = {"ece": "ECE (10 bins)", "p_value": "p-value (consistency resampling)",
             "accuracy": "fraction correct", "log_loss": "nats per test trial",
             "n_eff": "median effective training trials (grasped class)"}
    out = []
    for _, cname in CONDITIONS:
        for key, unit in units.items():
            ours, anchor = (get(seeds[0], cname, v, key) for v in QUICK_VARIANTS)
            out.append({"figure": f"{cname}_{key}_split{seeds[0]}", "ours": ours,
                        "anchor": anchor, "unit": unit})
        if len(seeds) > 1:
            for key in ("ece", "accuracy", "log_loss"):
                ours, anchor = (float(np.mean([get(s, cname, v, key) for s in seeds]))
                                for v in QUICK_VARIANTS)
                out.append({"figure": f"{cname}_{key}_mean_of_{len(seeds)}_splits",
                            "ours": ours, "anchor": anchor, "unit": units[key]})
            ours, anchor = (int(sum(get(s, cname, v, "p_value") < 0.05 for s in seeds))
                            for v in QUICK_VARIANTS)
            out.append({"figure": f"{cname}_splits_with_calibration_rejected_p_lt_0.05",
                        "ours": ours, "anchor": anchor, "unit": f"of {len(seeds)} hold-outs"})
    for f in out:  # rates (higher is better): ours / anchor; costs: anchor / ours
        if any(k in f["figure"] for k in NO_DIRECTION):
            f["ratio"] = None
            continue
        higher_better = any(k in f["figure"] for k in HIGHER_IS_BETTER)
        num, den = (f["ours"], f["anchor"]) if higher_better else (f["anchor"], f["ours"])
        f["ratio"] = num / den if den else None
    return out


def campaign_arguments(description: str) -> argparse.ArgumentParser:
    """Arguments of the benches over the recorded evidence campaign (this one and
    regrasp_learners.py)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("campaigns", nargs="*", default=["regrasp_paper", "regrasp_paper_b"])
    ap.add_argument("--bag-root", type=Path, default=Path("bags"))
    ap.add_argument("--quick", action="store_true", help="every 6th trial, one hold-out")
    ap.add_argument("--splits", type=int, default=5, help="hold-outs (seeds 0..n-1), full run")
    ap.add_argument("--json-out", type=Path, default=None, help="also write all rows here")
    return ap


def campaign_data(args: argparse.Namespace) -> tuple[RegraspDataset, list[int]]:
    """The campaigns' trials (every QUICK_EVERY-th with --quick) and the hold-out seeds."""
    folders = [args.bag_root / c for c in args.campaigns]
    every = QUICK_EVERY if args.quick else 1
    t0 = time.time()
    data = load(folders, every)
    hand = int(np.sum(data.condition == IN_HAND))
    print(f"{len(data)} usable trials ({hand} in hand, {len(data) - hand} platform) from "
          f"{', '.join(map(str, folders))}{f' (every {every}th)' if args.quick else ''}, "
          f"{time.time() - t0:.0f} s", flush=True)
    return data, [0] if args.quick else list(range(max(1, args.splits)))


def report(args: argparse.Namespace, rows: list[dict], figures: list[dict]) -> int:
    """Every row to --json-out (if given), then one JSON line per figure."""
    if args.json_out is not None:
        args.json_out.write_text(json.dumps(rows, indent=1))
    for f in figures:
        print(json.dumps(f))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = campaign_arguments(__doc__.splitlines()[0])
    ap.add_argument("--all-variants", action="store_true",
                    help="also shared and plain-Gaussian variants (plain posterior: ~25 s a fit)")
    args = ap.parse_args(argv)
    data, seeds = campaign_data(args)
    variants = QUICK_VARIANTS if args.quick else FULL_VARIANTS
    if args.all_variants and not args.quick:
        variants = tuple(VARIANTS)
    rows = run(data, seeds, variants)
    return report(args, rows, figures(rows, seeds))


if __name__ == "__main__":
    sys.exit(main())
