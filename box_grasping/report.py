"""`expert_grasp_report`: Fig. 7 of paper 002 and the method comparison from recorded trials.

Reads the ExpertGraspTrial records of an expert_grasp_runner campaign (one per trial bag), and
with `--add LABEL=CAMPAIGN[:METHOD]` one method of other campaigns on the same placements and
seeds (e.g. the tree trained on other demonstrations) under LABEL, and writes into `--out`:
`fig7_success_per_object.png` (per-object success rate, the methods side by side, the paper's
86.7% as a line), `report.md` (overall rates with Wilson 95% intervals, the rates over the
objects each hand can span, the per-object table with Wilson intervals, paired comparisons of
each method with the first one on the same placements: McNemar's exact test on the discordant
pairs and a paired bootstrap interval of the difference; outcomes, plan-failure reasons, the
ground-truth audit of the gripper's success decision, throughput) and `summary.json`.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy import stats

from regrasp_cell.bagio import campaign_folder, read_campaign
from regrasp_cell.campaign import FAULT_OUTCOME

__all__ = ["BEYOND_STROKE", "TrialRow", "main", "paired_comparison", "rows_from_campaign",
           "summarize", "wilson_interval"]

PAPER_RATE = 0.867
TRIAL_TOPIC = "/expert/trials"
AUDIT_RISE_M = 0.10  # the object rose at least this much with the hand: held in ground truth
BOOTSTRAP_RESAMPLES = 4000
REFERENCE_METHOD = "expert"  # the paired comparisons are of this method against each other
# objects with no part narrower than the hand's stroke (sizes of regrasp_cell.sim.objects'
# catalog): the Panda's 80 mm jaw spans none of bowl 140, container 115, mug body 95, tape roll
# 89, toy-blocks stack 87 mm; the wide hand's 140 mm all but the 140 mm bowl
BEYOND_STROKE: dict[str, tuple[str, ...]] = {
    "panda": ("bowl", "container", "mug", "tape", "toy_blocks"),
    "panda_wide": ("bowl",),
}


@dataclass(frozen=True)
class TrialRow:
    trial_id: int
    method: str
    object_name: str
    placement: int
    outcome: str
    reason: str
    success: bool
    true_rise_m: float
    plan_ms: float
    wall_duration_s: float
    duration_s: float


def rows_from_campaign(folder: Path | str) -> tuple[list[TrialRow], list[str]]:
    read = read_campaign(folder, [TRIAL_TOPIC])
    rows = []
    for trial in read.trials:
        m = trial.first(TRIAL_TOPIC)
        if m is None:
            read.skipped.append(f"trial {trial.trial_id}: no {TRIAL_TOPIC} record")
            continue
        rows.append(TrialRow(int(m.trial_id), m.method, m.object_name, int(m.placement),
                             m.outcome, m.reason, bool(m.success), float(m.true_rise_m),
                             float(m.plan_ms), float(m.wall_duration_s), float(m.duration_s)))
    return rows, read.skipped


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, float(centre - half)), min(1.0, float(centre + half)))  # no -0.0


def paired_comparison(rows: list[TrialRow], a: str, b: str, seed: int = 0) -> dict | None:
    """Method `a` against `b` on the placements both ran ((object, placement) pairs, the same
    world seed): the discordant counts, McNemar's exact two-sided p (a binomial test on them)
    and a paired bootstrap 95% interval of rate(a) - rate(b) (resampled placements, seeded).
    None when they share no placement."""
    won = {(r.object_name, r.placement): r.success for r in rows if r.method == a}
    other = {(r.object_name, r.placement): r.success for r in rows if r.method == b}
    keys = sorted(set(won) & set(other))
    if not keys:
        return None
    x = np.array([won[k] for k in keys], dtype=float)
    y = np.array([other[k] for k in keys], dtype=float)
    only_a, only_b = int(((x == 1) & (y == 0)).sum()), int(((x == 0) & (y == 1)).sum())
    p = 1.0 if only_a + only_b == 0 else float(
        stats.binomtest(only_a, only_a + only_b, 0.5).pvalue)
    d = x - y
    if np.all(d == d[0]):
        lo = hi = float(d[0])
    else:
        ci = stats.bootstrap((d,), np.mean, n_resamples=BOOTSTRAP_RESAMPLES,
                             confidence_level=0.95, method="percentile",
                             random_state=np.random.default_rng(seed)).confidence_interval
        lo, hi = float(ci.low), float(ci.high)
    return {"a": a, "b": b, "n_pairs": len(keys), "a_only": only_a, "b_only": only_b,
            "difference": float(d.mean()), "bootstrap95": (lo, hi), "mcnemar_p": p}


def summarize(rows: list[TrialRow]) -> dict:
    """Rates per method and per (method, object), outcomes, failure reasons, audit. Trials a
    fault of the cell ended (its clock stopped, a driver gone) are no result of a method: they
    are counted apart (`faults`), not in any rate."""
    out: dict = {"methods": {}, "objects": sorted({r.object_name for r in rows}),
                 "faults": sum(r.outcome == FAULT_OUTCOME for r in rows)}
    by_method: dict[str, list[TrialRow]] = defaultdict(list)
    for r in rows:
        if r.outcome == FAULT_OUTCOME:
            continue
        by_method[r.method].append(r)
    for method, rs in sorted(by_method.items()):
        k = sum(r.success for r in rs)
        per_object = defaultdict(lambda: [0, 0])
        for r in rs:
            per_object[r.object_name][0] += r.success
            per_object[r.object_name][1] += 1
        audited = [r for r in rs if np.isfinite(r.true_rise_m)]
        agree = sum(r.success == (r.true_rise_m >= AUDIT_RISE_M) for r in audited)
        out["methods"][method] = {
            "n": len(rs), "successes": k, "rate": k / len(rs),
            "wilson95": wilson_interval(k, len(rs)),
            "per_object": {o: {"successes": s, "n": n, "rate": s / n,
                               "wilson95": wilson_interval(s, n)}
                           for o, (s, n) in sorted(per_object.items())},
            "spannable": {hand: _subset_rate(rs, beyond)
                          for hand, beyond in BEYOND_STROKE.items()},
            "outcomes": dict(Counter(r.outcome for r in rs)),
            "plan_failures": dict(Counter(r.reason.split(" (t = ")[0]
                                          for r in rs if r.outcome == "plan_failed")),
            "audit_agreement": agree / len(audited) if audited else None,
            "n_audited": len(audited),
            "median_plan_ms": float(np.median([r.plan_ms for r in rs])),
        }
    names = list(out["methods"])
    ref = REFERENCE_METHOD if REFERENCE_METHOD in names else (names[0] if names else None)
    out["paired"] = [c for c in (paired_comparison(rows, ref, m) for m in names if m != ref)
                     if c is not None]
    walls = [r.wall_duration_s for r in rows]
    out["n_trials"] = len(rows)
    out["trials_per_wall_s"] = len(rows) / sum(walls) if walls and sum(walls) > 0 else None
    out["sim_s_per_trial"] = float(np.mean([r.duration_s for r in rows])) if rows else None
    return out


def _subset_rate(rows: list[TrialRow], beyond: tuple[str, ...]) -> dict:
    """Success over the objects not in `beyond` (the ones a hand's stroke can span)."""
    kept = [r for r in rows if r.object_name not in beyond]
    k = sum(r.success for r in kept)
    return {"n": len(kept), "successes": k, "rate": k / len(kept) if kept else None,
            "wilson95": wilson_interval(k, len(kept)), "excluded": list(beyond)}


def _figure(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = summary["objects"]
    methods = list(summary["methods"])
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(max(8, 0.55 * len(objects) + 2), 4.2))
    x = np.arange(len(objects))
    for i, method in enumerate(methods):
        per = summary["methods"][method]["per_object"]
        rates = [100 * per.get(o, {"rate": 0.0})["rate"] for o in objects]
        total = 100 * summary["methods"][method]["rate"]
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, rates, width,
               label=f"{method} ({total:.1f}% overall)")
    ax.axhline(100 * PAPER_RATE, color="k", ls="--", lw=1, label="paper 002: 86.7%")
    ax.set_xticks(x, [o.replace("_", " ") for o in objects], rotation=60, ha="right")
    ax.set_ylabel("grasp success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"Success rate per object (Fig. 7), {summary.get('hand', 'panda')} hand "
                 "in simulation")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _markdown(summary: dict, campaign: str, skipped: list[str]) -> str:
    methods = list(summary["methods"])
    lines = [f"# Expert grasping report: campaign `{campaign}`", "",
             f"{summary['n_trials']} trials; paper 002 reports 86.7% over 105 grasps "
             "(Pisa/IIT SoftHand, real objects).", "",
             *([f"{summary['faults']} trials ended by a fault of the cell (its clock stopped, "
                "a driver gone; docs/nodes.md \"Faults\") are in no rate.", ""]
               if summary["faults"] else []),
             "| method | trials | successes | rate | Wilson 95% | median plan (ms) | "
             "gripper vs ground truth |", "|---|---|---|---|---|---|---|"]
    for m in methods:
        s = summary["methods"][m]
        lo, hi = s["wilson95"]
        audit = "n/a" if s["audit_agreement"] is None else f"{100 * s['audit_agreement']:.1f}%"
        lines.append(f"| {m} | {s['n']} | {s['successes']} | {100 * s['rate']:.1f}% | "
                     f"{100 * lo:.1f}-{100 * hi:.1f}% | {s['median_plan_ms']:.0f} | {audit} |")
    lines += ["", "Over the objects each hand's stroke can span (`BEYOND_STROKE` excluded):", "",
              "| method | " + " | ".join(
                  f"{h} ({len(set(summary['objects']) - set(b))} objects)"
                  for h, b in BEYOND_STROKE.items()) + " |",
              "|---|" + "---|" * len(BEYOND_STROKE)]
    for m in methods:
        cells = []
        for h in BEYOND_STROKE:
            e = summary["methods"][m]["spannable"][h]
            lo, hi = e["wilson95"]
            cells.append("-" if e["rate"] is None else
                         f"{e['successes']}/{e['n']} = {100 * e['rate']:.1f}% "
                         f"({100 * lo:.0f}-{100 * hi:.0f}%)")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    if summary.get("paired"):
        ref = summary["paired"][0]["a"]
        lines += ["", f"Paired on the same placements and seeds ({ref} against each):", "",
                  "| a | b | pairs | a only | b only | a - b | bootstrap 95% | McNemar exact p |",
                  "|---|---|---|---|---|---|---|---|"]
        for c in summary["paired"]:
            lo, hi = c["bootstrap95"]
            lines.append(f"| {c['a']} | {c['b']} | {c['n_pairs']} | {c['a_only']} | "
                         f"{c['b_only']} | {100 * c['difference']:+.1f} pts | "
                         f"{100 * lo:+.1f} to {100 * hi:+.1f} | {c['mcnemar_p']:.3g} |")
    lines += ["", "![Fig. 7](fig7_success_per_object.png)", "",
              "Per object: successes/trials (Wilson 95%).", "",
              "| object | " + " | ".join(methods) + " |",
              "|---|" + "---|" * len(methods)]
    for o in summary["objects"]:
        cells = []
        for m in methods:
            e = summary["methods"][m]["per_object"].get(o)
            if e is None:
                cells.append("-")
                continue
            lo, hi = e["wilson95"]
            cells.append(f"{e['successes']}/{e['n']} ({100 * lo:.0f}-{100 * hi:.0f}%)")
        lines.append(f"| {o.replace('_', ' ')} | " + " | ".join(cells) + " |")
    for m in methods:
        s = summary["methods"][m]
        lines += ["", f"## {m}: outcomes", ""]
        lines += [f"- {k}: {v}" for k, v in sorted(s["outcomes"].items())]
        if s["plan_failures"]:
            lines += ["", f"Plan-failure reasons ({m}):", ""]
            lines += [f"- {k}: {v}" for k, v in sorted(s["plan_failures"].items())]
    tps = summary["trials_per_wall_s"]
    lines += ["", f"Throughput: {tps:.3f} trials per wall second of trial time; "
              f"{summary['sim_s_per_trial']:.1f} simulated s per trial." if tps else ""]
    if skipped:
        lines += ["", "Skipped:", ""] + [f"- {s}" for s in skipped]
    return "\n".join(lines) + "\n"


def _folder(name: str, bag_root: Path) -> Path:
    folder = Path(name)
    return folder if folder.is_dir() else campaign_folder(bag_root, name)


def _added(spec: str, bag_root: Path) -> tuple[str, str, Path]:
    """LABEL=CAMPAIGN[:METHOD] -> (label, method, folder); ValueError naming the argument."""
    label, sep, rest = spec.partition("=")
    if not sep or not label or not rest:
        raise ValueError(f"--add {spec!r}: expected LABEL=CAMPAIGN[:METHOD]")
    campaign, _, method = rest.partition(":")
    return label, method or "expert", _folder(campaign, bag_root)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="expert_grasp_report", description=__doc__.splitlines()[0])
    ap.add_argument("campaign", help="campaign name under --bag-root, or a campaign folder")
    ap.add_argument("--bag-root", type=Path, default=Path("bags"))
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default <bag-root>/<campaign>_report)")
    ap.add_argument("--add", action="append", default=[], metavar="LABEL=CAMPAIGN[:METHOD]",
                    help="add METHOD's trials (default expert) of another campaign as LABEL")
    ap.add_argument("--hand", default="panda", choices=list(BEYOND_STROKE),
                    help="the hand the campaign ran with (figure title)")
    args = ap.parse_args(argv)
    try:
        folder = _folder(args.campaign, args.bag_root)
        rows, skipped = rows_from_campaign(folder)
        for spec in args.add:
            label, method, other = _added(spec, args.bag_root)
            if label in {r.method for r in rows}:
                raise ValueError(f"--add {spec!r}: label {label!r} is already a method")
            more, why = rows_from_campaign(other)
            rows += [replace(r, method=label) for r in more if r.method == method]
            skipped += why
    except ValueError as error:
        print(f"error: {error}")
        return 2
    if not rows:
        print(f"error: no trials in {folder}")
        return 1
    out = args.out or folder.parent / f"{folder.name}_report"
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(rows)
    summary["hand"] = args.hand
    summary["added"] = list(args.add)
    _figure(summary, out / "fig7_success_per_object.png")
    (out / "report.md").write_text(_markdown(summary, folder.name, skipped))
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "trials.jsonl").write_text("".join(json.dumps(asdict(r)) + "\n" for r in rows))
    for m, s in summary["methods"].items():
        print(f"{m}: {s['successes']}/{s['n']} = {100 * s['rate']:.1f}%")
    print(f"report in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
