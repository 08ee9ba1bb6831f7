"""`regrasp_goal_report`: success within K of the regrasp_goal cell's planner variants (issue 24).

    regrasp_goal_report CAMPAIGN [CAMPAIGN ...] [--bag-root bags] [--out FILE]

Reads the campaigns' RegraspGoalEpisode records (corrupt bags are reported and skipped) and
prints, per planner variant: the episodes counted (those a failure of the cell ended are not
a result of the planner), the success rate within K with its 95 % Wilson interval, the
regrasps the successful episodes used, and the calibration of the plans: the mean predicted
probability of the first plan against the achieved rate, and their Brier score.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from statsmodels.stats.proportion import proportion_confint

from regrasp_cell.bagio import campaign_folder, read_campaign
from regrasp_cell.bagio.errors import BagReadError

from .goal_trials import EpisodeOutcome

EPISODES_TOPIC = "/regrasp_goal/episodes"
CONFIDENCE = 0.95


@dataclass(frozen=True)
class EpisodeRow:
    """What the report uses of one RegraspGoalEpisode."""

    campaign: str
    planner: str
    outcome: str
    reached: bool
    regrasps: int
    predicted_success: float


@dataclass(frozen=True)
class VariantSummary:
    planner: str
    episodes: int
    failed: int
    reached: int
    interval: tuple[float, float]
    mean_regrasps_reached: float
    mean_predicted: float
    brier: float

    @property
    def rate(self) -> float:
        return self.reached / self.episodes if self.episodes else math.nan


def rows_from_messages(messages: Iterable[object]) -> list[EpisodeRow]:
    return [EpisodeRow(str(m.campaign), str(m.planner), str(m.outcome), bool(m.reached),
                       int(m.regrasps), float(m.predicted_success)) for m in messages]


def summarize(rows: Sequence[EpisodeRow]) -> list[VariantSummary]:
    """One summary per planner variant, in the order they first appear."""
    out = []
    for planner in dict.fromkeys(r.planner for r in rows):
        mine = [r for r in rows if r.planner == planner]
        counted = [r for r in mine if r.outcome != EpisodeOutcome.FAILED]
        k, n = sum(r.reached for r in counted), len(counted)
        lo, hi = (proportion_confint(k, n, alpha=1 - CONFIDENCE, method="wilson") if n
                  else (math.nan, math.nan))
        used = [r.regrasps for r in counted if r.reached]
        predicted = np.array([r.predicted_success for r in counted
                              if math.isfinite(r.predicted_success)])
        achieved = np.array([float(r.reached) for r in counted
                             if math.isfinite(r.predicted_success)])
        out.append(VariantSummary(
            planner=planner, episodes=n, failed=len(mine) - n, reached=k,
            interval=(float(lo), float(hi)),
            mean_regrasps_reached=float(np.mean(used)) if used else math.nan,
            mean_predicted=float(predicted.mean()) if predicted.size else math.nan,
            brier=float(np.mean((predicted - achieved) ** 2)) if predicted.size else math.nan))
    return out


def _cell(value: float, fmt: str, unit: str = "") -> str:
    return "-" if not math.isfinite(value) else format(value, fmt) + unit


def markdown(summaries: Sequence[VariantSummary]) -> str:
    lines = ["| planner | episodes | reached within K | 95 % interval | regrasps (reached) | "
             "predicted (first plan) | Brier | cell failures |",
             "|---|---:|---:|---|---:|---:|---:|---:|"]
    for s in summaries:
        lines.append(
            f"| {s.planner} | {s.episodes} | {_cell(100 * s.rate, '.1f', ' %')} "
            f"({s.reached}) | [{_cell(100 * s.interval[0], '.1f')}, "
            f"{_cell(100 * s.interval[1], '.1f')}] | {_cell(s.mean_regrasps_reached, '.2f')} | "
            f"{_cell(100 * s.mean_predicted, '.1f', ' %')} | {_cell(s.brier, '.3f')} | "
            f"{s.failed} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="regrasp_goal_report",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("campaigns", nargs="+", help="campaign folder names under the bag root")
    parser.add_argument("--bag-root", type=Path, default=Path("bags"))
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args(argv)
    messages = []
    for name in args.campaigns:
        try:
            read = read_campaign(campaign_folder(args.bag_root, name), topics=[EPISODES_TOPIC])
        except (BagReadError, ValueError) as error:
            print(f"error: campaigns: {error}", file=sys.stderr)
            return 2
        for note in read.skipped:
            print(f"skipped {note}", file=sys.stderr)
        for trial in read.trials:
            messages.extend(m.msg for m in trial.messages.get(EPISODES_TOPIC, []))
    table = markdown(summarize(rows_from_messages(messages)))
    print(table, end="")
    if args.out is not None:
        args.out.write_text(table)
    return 0
