"""Validation report of paper 000 (Tables I-II, Figs. 5-9) as PNG figures + Markdown + JSON.

Inputs are arrays per condition ("in hand", "platform"): outcomes, each model's P(grasped),
and for grasped trials the true and each model's predicted final pose.  Deterministic models
(geometric, simulator) give 0/1 probabilities.  Models that could not be fitted (too few
training trials, regrasp.sufficiency) are listed per condition with their reason and counts,
and their table cells read "not fitted".  Every section says which split its numbers come from:
the sealed test trials (scored once) or cross-validation inside the training trials (the
model choices).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.stats import binomtest

from . import evaluation as ev
from .kernels import RHO_MM
from .sealed import SEALED_TEST, TRAIN_CV
from .sufficiency import CLASSIFIER, S_NEXT

INTERVAL_LEVEL = 0.95
"""Confidence level of Table I's accuracy intervals (Wilson score, scipy.stats.binomtest)."""


@dataclass
class ConditionResult:
    """Hold-out predictions of one condition; s_pred rows align with s_true rows.

    `majority_grasped`: the larger class among the condition's training trials (True:
    grasped), the trivial predictor Table I shows beside the models; None: not known."""

    name: str
    grasped: np.ndarray
    p_grasped: dict[str, np.ndarray]
    s_true: np.ndarray | None = None
    s_pred: dict[str, np.ndarray] = field(default_factory=dict)
    majority_grasped: bool | None = None


@dataclass
class DensityExample:
    """Fig. 9: s' density on a grid (x_mm, y_mm, theta_rad) with the true and predicted pose."""

    axes: tuple[np.ndarray, np.ndarray, np.ndarray]
    density: np.ndarray
    s_true: np.ndarray
    s_pred: np.ndarray


def density_example(model, s, a, s_true, *, n_grid: int = 80, n_theta: int = 64,
                    margin_mm: float = 15.0) -> DensityExample:
    """Grid the conditional model's density around its data for one (s, a)."""
    w = model.weights(s, a)[0]
    keep = w >= 1e-6 * w.max()
    Y = model.Y_[keep]
    lo = Y[:, :2].min(axis=0) - margin_mm
    hi = Y[:, :2].max(axis=0) + margin_mm
    axes = (np.linspace(lo[0], hi[0], n_grid), np.linspace(lo[1], hi[1], n_grid),
            np.linspace(-math.pi, math.pi, n_theta, endpoint=False))
    dens = model.pdf_grid(s, a, axes)
    return DensityExample(axes, dens, np.asarray(s_true, dtype=float).reshape(3),
                          model.predict(s, a)[0])


DATA_DRIVEN = "data-driven"
MAJORITY = "majority class"
"""Table I's row of the trivial predictor: always the larger class of the training trials."""


def _evidence(y: np.ndarray, p_grasped: dict[str, np.ndarray], seed: int) -> dict:
    """Data-driven vs each baseline (paired bootstrap of the accuracy difference) and the
    calibration test of the data-driven probabilities."""
    if DATA_DRIVEN not in p_grasped:
        return {}
    rng = np.random.default_rng(seed)
    out: dict = {"accuracy_difference": {}}
    for m, p in p_grasped.items():
        if m != DATA_DRIVEN:
            d = ev.paired_accuracy_difference(y, p_grasped[DATA_DRIVEN], p, rng=rng)
            out["accuracy_difference"][m] = {"difference": d.difference, "low": d.low,
                                             "high": d.high, "level": d.level}
    t = ev.calibration_test(y, p_grasped[DATA_DRIVEN], rng=rng)
    out["calibration_test"] = {"ece": t.ece, "ece_if_calibrated_p95": t.ece_if_calibrated_p95,
                               "p_value": t.p_value}
    return out


def with_majority(c: ConditionResult) -> dict[str, np.ndarray]:
    """The condition's P(grasped) per model, with the majority-class predictor's (a constant
    0/1 from the training trials' larger class) when it is known."""
    p_grasped = dict(c.p_grasped)
    if c.majority_grasped is not None:
        p_grasped[MAJORITY] = np.full(np.shape(c.grasped), float(c.majority_grasped))
    return p_grasped


def accuracy_interval(y: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Wilson score interval (INTERVAL_LEVEL) of the accuracy of p on outcomes y."""
    correct = int(np.sum((np.asarray(p) >= 0.5) == y))
    ci = binomtest(correct, int(y.size)).proportion_ci(INTERVAL_LEVEL, method="wilson")
    return float(ci.low), float(ci.high)


SPLITS = {"table_i_accuracy": SEALED_TEST, "table_i_interval": SEALED_TEST,
          "table_ii_mean_pose_error_mm": SEALED_TEST, "calibration": SEALED_TEST,
          "precision_recall": SEALED_TEST, "pose_error_histogram": SEALED_TEST,
          "counts": SEALED_TEST, "evidence": SEALED_TEST, "choices": TRAIN_CV}
"""The split each summary section's numbers come from."""


def summarize(conditions: list[ConditionResult], *, rho_mm: float = RHO_MM,
              n_bins: int = 10, seed: int = 0) -> dict:
    """Numbers of Tables I-II and Figs. 5-8 for each condition and model (the majority-class
    predictor among them), and the evidence (data-driven vs every other model, calibration
    test); `seed` drives the resampling."""
    out: dict = {"table_i_accuracy": {}, "table_i_interval": {},
                 "table_ii_mean_pose_error_mm": {}, "calibration": {},
                 "precision_recall": {}, "pose_error_histogram": {}, "counts": {},
                 "evidence": {}, "splits": dict(SPLITS)}
    for c in conditions:
        y = np.asarray(c.grasped, dtype=bool)
        p_grasped = with_majority(c)
        out["counts"][c.name] = {"trials": int(y.size), "grasped": int(y.sum())}
        out["evidence"][c.name] = _evidence(y, p_grasped, seed)
        out["table_i_accuracy"][c.name] = {m: ev.accuracy(y, p) for m, p in p_grasped.items()}
        out["table_i_interval"][c.name] = {m: list(accuracy_interval(y, p))
                                           for m, p in p_grasped.items()}
        out["calibration"][c.name] = {}
        out["precision_recall"][c.name] = {}
        for m, p in p_grasped.items():
            cal = ev.calibration_bins(y, p, n_bins)
            out["calibration"][c.name][m] = {
                "mean_predicted": _nan_list(cal.mean_predicted),
                "fraction_grasped": _nan_list(cal.fraction_grasped),
                "counts": cal.counts.tolist(), "ece": cal.expected_calibration_error()}
            out["precision_recall"][c.name][m] = {
                "average_precision": ev.precision_recall(y, p).average_precision}
        if c.s_true is not None and c.s_pred:
            out["table_ii_mean_pose_error_mm"][c.name] = {}
            out["pose_error_histogram"][c.name] = {}
            for m, sp in c.s_pred.items():
                e = _pose_errors(sp, c.s_true, rho_mm)
                h = ev.error_histogram(e, 2.0, max_mm=40.0)
                out["table_ii_mean_pose_error_mm"][c.name][m] = float(e.mean())
                out["pose_error_histogram"][c.name][m] = {
                    "edges_mm": h.edges.tolist(), "counts": h.counts.tolist(),
                    "fraction_below_10mm": float(np.mean(e < 10.0))}
    return out


def _pose_errors(s_pred: np.ndarray, s_true: np.ndarray, rho_mm: float) -> np.ndarray:
    """sqrt(D_s) errors over the trials the model predicted an s' for (a simulator that drops
    the cube predicts none)."""
    s_pred = np.asarray(s_pred, dtype=float)
    known = np.all(np.isfinite(s_pred), axis=1)
    return ev.pose_errors(s_pred[known], np.asarray(s_true, dtype=float)[known], rho_mm)


def _nan_list(a: np.ndarray) -> list:
    return [None if not np.isfinite(v) else float(v) for v in a]


_ACCURACY_CELL = "{0[0]:.1%} [{0[1][0]:.1%}, {0[1][1]:.1%}]"


def _split_lines(split: Mapping) -> list[str]:
    """Where the test trials come from and how a reader recomputes them."""
    if not split:
        return []
    return [f"Split: {split['test_trials']} {SEALED_TEST} trials and {split['train_trials']} "
            f"training trials; a trial is a test trial when the {split['hash']} of its seed "
            f"falls below test_fraction {split['test_fraction']:g} (regrasp.sealed; declared "
            f"by: {split['source']}). Model choices are made by cross-validation on the "
            f"training trials only [{TRAIN_CV}]; every other number is from the {SEALED_TEST} "
            f"trials, scored once."]


def _choice_lines(choices: Mapping[str, dict]) -> list[str]:
    """The classifier variant chosen per condition, with every variant's CV scores."""
    if not choices:
        return []
    md = ["", f"## Choices [{TRAIN_CV}]", "",
          "Each condition's classifier: the variant of lowest cross-validated log-loss of "
          "P(grasped | s, a) on the training trials (folds stratified by class, bandwidths "
          "refitted in every fold); the accuracy threshold is 0.5 (not chosen).", "",
          "| condition | variant | CV log-loss | CV accuracy | chosen |", "|---|---|---|---|---|"]
    for c, ch in choices.items():
        if "cv_log_loss" not in ch:
            md.append(f"| {c} | {ch.get('configured', ch['options'])} | - | - | "
                      f"configured: {ch['reason']} |")
            continue
        for v, loss in ch["cv_log_loss"].items():
            md.append(f"| {c} | {v} | {loss:.3f} | {ch['cv_accuracy'][v]:.1%} | "
                      f"{'yes' if v == ch['variant'] else ''} |")
    return md


def _left_out(not_fitted: Mapping[str, list[dict]], kind: str) -> dict[str, set[str]]:
    """Per condition, the report columns its not-fitted models of this kind leave out."""
    return {c: {m for n in notes if n.get("kind") == kind for m in n.get("columns", ())}
            for c, notes in not_fitted.items()}


def _table(rows: dict, fmt: str, left_out: Mapping[str, set[str]] | None = None) -> list[str]:
    """Markdown table, conditions by models; a column left out of a condition (not fitted)
    reads "not fitted" there."""
    left_out = left_out or {}
    models = sorted({m for r in rows.values() for m in r}
                    | {m for c in rows for m in left_out.get(c, ())})
    lines = ["| | " + " | ".join(models) + " |", "|---" * (len(models) + 1) + "|"]
    for cond, r in rows.items():
        cells = [fmt.format(r[m]) if m in r else
                 "not fitted" if m in left_out.get(cond, ()) else "-" for m in models]
        lines.append(f"| {cond} | " + " | ".join(cells) + " |")
    return lines


def write_report(conditions: list[ConditionResult], out_dir: str | Path, *,
                 density: DensityExample | None = None, title: str = "Regrasp validation",
                 rho_mm: float = RHO_MM,
                 not_fitted: Mapping[str, list[dict]] | None = None,
                 split: Mapping | None = None,
                 choices: Mapping[str, dict] | None = None) -> Path:
    """Write fig5..fig9 PNGs, summary.json and report.md into out_dir; returns report.md.

    not_fitted: per condition name, the models not fitted (validation.Validation.not_fitted:
    records with "reason", "counts", "minimum" and the "columns" they leave out); listed in
    report.md and summary.json ("not_fitted"), their table cells read "not fitted".
    split: the sealed split (SealedSplit.to_dict); choices: per condition the classifier
    choice made on the training trials (validation.Validation.choices)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summ = summarize(conditions, rho_mm=rho_mm)
    summ["split"] = dict(split or {})
    summ["choices"] = {c: dict(v) for c, v in (choices or {}).items()}
    summ["not_fitted"] = {c: list(notes) for c, notes in (not_fitted or {}).items() if notes}
    left_out = _left_out(summ["not_fitted"], CLASSIFIER)  # Table I, calibration
    pose_left_out = _left_out(summ["not_fitted"], S_NEXT)  # Table II
    figs = []

    # one panel per condition; the 0/1 baselines have no curve (their ECE is in the table)
    fig, axes = plt.subplots(1, max(len(conditions), 1),
                             figsize=(4.5 * max(len(conditions), 1), 4.5), squeeze=False)
    if not conditions:
        axes[0][0].text(0.5, 0.5, "no held-out trials", ha="center", va="center")
    for ax, c in zip(axes[0], conditions, strict=False):
        ax.plot([0, 1], [0, 1], "k--", lw=1, label="ideal")
        for m, p in c.p_grasped.items():
            if np.all((p == 0) | (p == 1)):
                continue
            cal = ev.calibration_bins(c.grasped, p, 10)
            ok = cal.counts > 0
            line, = ax.plot(cal.mean_predicted[ok], cal.fraction_grasped[ok], "-", label=m)
            ax.scatter(cal.mean_predicted[ok], cal.fraction_grasped[ok],
                       s=8 + 200 * cal.counts[ok] / cal.counts.sum(), color=line.get_color())
        ax.set(xlabel="predicted P(grasped)", ylabel="observed fraction grasped",
               title=f"Fig. 5 calibration, {c.name}", xlim=(-0.02, 1.02), ylim=(-0.02, 1.02))
        ax.legend(fontsize=7, loc="upper left")
    figs.append(_save(fig, out / "fig5_calibration.png"))

    fig, ax = plt.subplots(figsize=(5, 5))
    for c in conditions:
        for m, p in c.p_grasped.items():
            pr = ev.precision_recall(c.grasped, p)
            ax.plot(pr.recall, pr.precision, label=f"{c.name}: {m} (AP {pr.average_precision:.2f})")
    ax.set(xlabel="recall", ylabel="precision", title="Fig. 6 precision-recall")
    if conditions:
        ax.legend(fontsize=7)
    figs.append(_save(fig, out / "fig6_precision_recall.png"))

    pose_conds = [c for c in conditions if c.s_true is not None and c.s_pred]
    if pose_conds:
        for name, cumulative in (("fig7_error_histogram.png", False),
                                 ("fig8_error_cumulative.png", True)):
            fig, axes = plt.subplots(1, len(pose_conds), figsize=(5 * len(pose_conds), 4),
                                     squeeze=False)
            for ax, c in zip(axes[0], pose_conds, strict=True):
                for m, sp in c.s_pred.items():
                    e = _pose_errors(sp, c.s_true, rho_mm)
                    h = ev.error_histogram(e, 2.0, max_mm=40.0)
                    yv = h.cumulative_fraction if cumulative else h.counts / e.size
                    ax.step(h.edges[1:], yv, where="pre", label=m)
                panel = "Fig. 8 cumulative error" if cumulative else "Fig. 7 error histogram"
                ax.set(xlabel="pose error sqrt(D_s) (mm)",
                       ylabel="cumulative fraction" if cumulative else "fraction",
                       title=f"{panel}, {c.name}")
                ax.legend(fontsize=7)
            figs.append(_save(fig, out / name))

    if density is not None:
        xs, ys, th = density.axes
        marg = density.density.sum(axis=2) * (2 * math.pi / th.size)
        fig, ax = plt.subplots(figsize=(5, 5))
        ax.imshow(marg.T, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), aspect="auto",
                  cmap="viridis")
        ax.plot(*density.s_pred[:2], "D", color="w", ms=6, label="predicted")
        ax.plot(*density.s_true[:2], "*", color="r", ms=14, label="true")
        ax.set(xlabel="x' (mm)", ylabel="y' (mm)", title="Fig. 9 P(s'|s,a) (theta marginal)")
        ax.legend(fontsize=7)
        figs.append(_save(fig, out / "fig9_density.png"))

    (out / "summary.json").write_text(json.dumps(summ, indent=2))
    md = [f"# {title}", ""]
    md += _split_lines(summ["split"])
    md += ["", f"Test counts [{SEALED_TEST}]: " + (", ".join(
        f"{k}: {v['trials']} trials, {v['grasped']} grasped" for k, v in summ["counts"].items())
        or "no test trials")]
    md += _choice_lines(summ["choices"])
    md += _not_fitted_lines(summ["not_fitted"])
    md += ["", f"## Table I: classification accuracy [{SEALED_TEST}]", "",
           f"Each cell: accuracy [{INTERVAL_LEVEL:.0%} Wilson interval]; \"{MAJORITY}\" always "
           "predicts the larger class of the condition's training trials.", ""]
    md += _table({c: {m: (v, summ["table_i_interval"][c][m]) for m, v in r.items()}
                  for c, r in summ["table_i_accuracy"].items()}, _ACCURACY_CELL, left_out)
    if summ["table_ii_mean_pose_error_mm"]:
        md += ["", f"## Table II: mean pose error sqrt(D_s) (mm) [{SEALED_TEST}]", ""]
        md += _table(summ["table_ii_mean_pose_error_mm"], "{:.1f}", pose_left_out)
    md += ["", f"## Calibration (expected calibration error, 10 bins) [{SEALED_TEST}]", ""]
    md += _table({c: {m: v["ece"] for m, v in r.items()}
                  for c, r in summ["calibration"].items()}, "{:.3f}", left_out)
    md += _evidence_lines(summ["evidence"])
    md += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figs]
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    return path


def _not_fitted_lines(not_fitted: Mapping[str, list[dict]]) -> list[str]:
    """One line per model not fitted: its condition, reason (counts, minimum), columns."""
    if not not_fitted:
        return []
    md = ["", "## Not fitted", "",
          "Models whose training trials were too few for their estimator; their columns are "
          "left out, the other models are scored as usual.", ""]
    for c, notes in not_fitted.items():
        for n in notes:
            columns = ", ".join(n.get("columns", ()))
            md.append(f"- {c}: {n['reason']}" + (f" (left out: {columns})" if columns else ""))
    return md


def _verdict(d: dict) -> str:
    if d["low"] > 0:
        return "better"
    if d["high"] < 0:
        return "worse"
    return "no significant difference"


def _evidence_lines(evidence: dict) -> list[str]:
    """The evidence section: is the data-driven model at least as accurate as each baseline,
    and are its probabilities calibrated?"""
    rows = [(c, e) for c, e in evidence.items() if e]
    if not rows:
        return []
    md = ["", f"## Evidence [{SEALED_TEST}]", "",
          "Accuracy of the data-driven model minus each other model's on the same test "
          "trials (paired bootstrap, 95 % interval); calibration of the data-driven model by "
          "consistency resampling (p-value "
          "of the observed ECE among ECEs of outcomes drawn from the predicted probabilities; "
          "p >= 0.05: consistent with calibrated).", "",
          "| condition | versus | difference | 95 % interval | verdict |", "|---|---|---|---|---|"]
    for c, e in rows:
        for m, d in e["accuracy_difference"].items():
            md.append(f"| {c} | {m} | {d['difference']:+.1%} | [{d['low']:+.1%}, "
                      f"{d['high']:+.1%}] | {_verdict(d)} |")
    md += ["", "| condition | ECE | 95 % of ECE if calibrated | p-value | calibrated |",
           "|---|---|---|---|---|"]
    for c, e in rows:
        t = e["calibration_test"]
        md.append(f"| {c} | {t['ece']:.3f} | {t['ece_if_calibrated_p95']:.3f} | "
                  f"{t['p_value']:.2f} | {'yes' if t['p_value'] >= 0.05 else 'no'} |")
    return md


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
