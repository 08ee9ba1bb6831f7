"""`expert_grasp_report`: Fig. 7 of paper 002 and the method comparison from recorded trials.

Reads the ExpertGraspTrial records of an expert_grasp_runner campaign (one per trial bag) and
writes into `--out`: `fig7_success_per_object.png` (per-object success rate, both methods side
by side, the paper's 86.7% as a line), `report.md` (overall rates with Wilson 95% intervals,
the per-object table, outcomes, plan-failure reasons, the ground-truth audit of the gripper's
success decision, throughput) and `summary.json`.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from regrasp_cell.bagio import campaign_folder, read_campaign
from regrasp_cell.campaign import FAULT_OUTCOME

__all__ = ["TrialRow", "main", "rows_from_campaign", "summarize", "wilson_interval"]

PAPER_RATE = 0.867
TRIAL_TOPIC = "/expert/trials"
AUDIT_RISE_M = 0.10  # the object rose at least this much with the hand: held in ground truth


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
    return (float(centre - half), float(centre + half))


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
            "per_object": {o: {"successes": s, "n": n, "rate": s / n}
                           for o, (s, n) in sorted(per_object.items())},
            "outcomes": dict(Counter(r.outcome for r in rs)),
            "plan_failures": dict(Counter(r.reason.split(" (t = ")[0]
                                          for r in rs if r.outcome == "plan_failed")),
            "audit_agreement": agree / len(audited) if audited else None,
            "n_audited": len(audited),
            "median_plan_ms": float(np.median([r.plan_ms for r in rs])),
        }
    walls = [r.wall_duration_s for r in rows]
    out["n_trials"] = len(rows)
    out["trials_per_wall_s"] = len(rows) / sum(walls) if walls and sum(walls) > 0 else None
    out["sim_s_per_trial"] = float(np.mean([r.duration_s for r in rows])) if rows else None
    return out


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
    ax.set_title("Success rate per object (Fig. 7), Panda parallel jaw in simulation")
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
    lines += ["", "![Fig. 7](fig7_success_per_object.png)", "",
              "| object | " + " | ".join(methods) + " |",
              "|---|" + "---|" * len(methods)]
    for o in summary["objects"]:
        cells = []
        for m in methods:
            e = summary["methods"][m]["per_object"].get(o)
            cells.append("-" if e is None else f"{e['successes']}/{e['n']}")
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="expert_grasp_report", description=__doc__.splitlines()[0])
    ap.add_argument("campaign", help="campaign name under --bag-root, or a campaign folder")
    ap.add_argument("--bag-root", type=Path, default=Path("bags"))
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default <bag-root>/<campaign>_report)")
    args = ap.parse_args(argv)
    folder = Path(args.campaign)
    if not folder.is_dir():
        try:
            folder = campaign_folder(args.bag_root, args.campaign)
        except ValueError as error:
            print(f"error: {error}")
            return 2
    rows, skipped = rows_from_campaign(folder)
    if not rows:
        print(f"error: no trials in {folder}")
        return 1
    out = args.out or folder.parent / f"{folder.name}_report"
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(rows)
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
