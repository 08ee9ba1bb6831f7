"""`regrasp_goal_report`: success within K of the regrasp_goal cell's planner variants (issue 24).

    regrasp_goal_report CAMPAIGN [CAMPAIGN ...] [--bag-root bags] [--out FILE] [--png DIR]

Reads the campaigns' RegraspGoalEpisode records (corrupt bags are reported and skipped) and
prints, per planner variant: the episodes counted (those a failure of the cell ended are not
a result of the planner), the success rate within K with its 95 % Wilson interval, the
regrasps the successful episodes used, and the calibration of the plans: the mean predicted
probability of the first plan against the achieved rate, and their Brier score. Then the same
success rates per goal, how the episodes ended, and the calibration in bins of the predicted
probability. `--png DIR` also draws them: DIR/regrasp_goal_success.png (success within K per
variant, overall and per goal, with the 95 % Wilson intervals) and
DIR/regrasp_goal_calibration.png (achieved against predicted first-plan probability, per
variant, in the table's bins).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from statsmodels.stats.proportion import proportion_confint

from regrasp_cell.bagio import campaign_folder, read_campaign
from regrasp_cell.bagio.errors import BagReadError

from .goal_trials import REGRASP_MOVE, EpisodeOutcome
from .planner import FeasibilityGuard, HandOutline
from .records import USABLE_OUTCOMES, Condition, Outcome
from .task import platform_edge

EPISODES_TOPIC = "/regrasp_goal/episodes"
TRIALS_TOPIC = "/regrasp/trials"
PLANNER_CONFIG = Path("config/regrasp_planner.yaml")
"""Where --guard-trials reads the guard's settings (the planner node's parameter file)."""
CONFIDENCE = 0.95
CALIBRATION_EDGES = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
"""Bins of the first plan's predicted probability (the last bin includes 1)."""
SUCCESS_PNG = "regrasp_goal_success.png"
CALIBRATION_PNG = "regrasp_goal_calibration.png"
NO_GOAL = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class EpisodeRow:
    """What the report uses of one RegraspGoalEpisode."""

    campaign: str
    planner: str
    outcome: str
    reached: bool
    regrasps: int
    predicted_success: float
    goal: tuple[float, float, float] = NO_GOAL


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


@dataclass(frozen=True)
class CalibrationBin:
    """Counted episodes of one variant whose first plan's predicted probability is in [low,
    high) (the last bin: [low, high])."""

    planner: str
    low: float
    high: float
    episodes: int
    reached: int
    mean_predicted: float
    interval: tuple[float, float]

    @property
    def rate(self) -> float:
        return self.reached / self.episodes if self.episodes else math.nan


def rows_from_messages(messages: Iterable[object]) -> list[EpisodeRow]:
    return [EpisodeRow(str(m.campaign), str(m.planner), str(m.outcome), bool(m.reached),
                       int(m.regrasps), float(m.predicted_success),
                       tuple(float(v) for v in m.goal)) for m in messages]


def _wilson(k: int, n: int) -> tuple[float, float]:
    if not n:
        return (math.nan, math.nan)
    lo, hi = proportion_confint(k, n, alpha=1 - CONFIDENCE, method="wilson")
    return (float(lo), float(hi))


def _counted(rows: Iterable[EpisodeRow]) -> list[EpisodeRow]:
    return [r for r in rows if r.outcome != EpisodeOutcome.FAILED]


def goals_of(rows: Sequence[EpisodeRow]) -> list[tuple[float, float, float]]:
    """The goals of the episodes, in the order they first appear."""
    return list(dict.fromkeys(r.goal for r in rows))


def summarize(rows: Sequence[EpisodeRow]) -> list[VariantSummary]:
    """One summary per planner variant, in the order they first appear."""
    out = []
    for planner in dict.fromkeys(r.planner for r in rows):
        mine = [r for r in rows if r.planner == planner]
        counted = _counted(mine)
        k, n = sum(r.reached for r in counted), len(counted)
        lo, hi = _wilson(k, n)
        used = [r.regrasps for r in counted if r.reached]
        predicted = np.array([r.predicted_success for r in counted
                              if math.isfinite(r.predicted_success)])
        achieved = np.array([float(r.reached) for r in counted
                             if math.isfinite(r.predicted_success)])
        out.append(VariantSummary(
            planner=planner, episodes=n, failed=len(mine) - n, reached=k,
            interval=(lo, hi),
            mean_regrasps_reached=float(np.mean(used)) if used else math.nan,
            mean_predicted=float(predicted.mean()) if predicted.size else math.nan,
            brier=float(np.mean((predicted - achieved) ** 2)) if predicted.size else math.nan))
    return out


def summarize_per_goal(rows: Sequence[EpisodeRow]
                       ) -> dict[tuple[float, float, float], list[VariantSummary]]:
    """`summarize` of each goal's episodes (goals in the order they first appear)."""
    return {goal: summarize([r for r in rows if r.goal == goal]) for goal in goals_of(rows)}


def outcome_counts(rows: Sequence[EpisodeRow]) -> dict[str, dict[str, int]]:
    """How each variant's episodes ended: planner -> outcome -> episodes (every outcome)."""
    return {planner: {o.value: sum(r.planner == planner and r.outcome == o for r in rows)
                      for o in EpisodeOutcome}
            for planner in dict.fromkeys(r.planner for r in rows)}


def calibration_bins(rows: Sequence[EpisodeRow],
                     edges: Sequence[float] = CALIBRATION_EDGES) -> list[CalibrationBin]:
    """Per variant with predictions, the counted episodes in bins of the first plan's
    predicted probability: their mean prediction against the achieved rate (Wilson interval).
    Empty bins are left out; variants without predictions (random) have no bins."""
    out = []
    for planner in dict.fromkeys(r.planner for r in rows):
        mine = [r for r in _counted(rows) if r.planner == planner
                and math.isfinite(r.predicted_success)]
        for i, (low, high) in enumerate(itertools.pairwise(edges)):
            last = i == len(edges) - 2
            inside = [r for r in mine if low <= r.predicted_success
                      and (r.predicted_success < high or (last and r.predicted_success <= high))]
            if not inside:
                continue
            k = sum(r.reached for r in inside)
            out.append(CalibrationBin(
                planner=planner, low=float(low), high=float(high), episodes=len(inside),
                reached=k, mean_predicted=float(np.mean([r.predicted_success for r in inside])),
                interval=_wilson(k, len(inside))))
    return out


def _goal_label(goal: tuple[float, float, float]) -> str:
    return "(" + ", ".join(format(v, "g") for v in goal) + ")"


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


def markdown_per_goal(per_goal: dict[tuple[float, float, float], list[VariantSummary]]
                      ) -> str:
    """Reached / counted episodes per goal and variant, with the rate and its interval."""
    planners = list(dict.fromkeys(s.planner for summaries in per_goal.values()
                                  for s in summaries))
    lines = ["| goal (x_mm, y_mm, theta_rad) | " + " | ".join(planners) + " |",
             "|---|" + "---:|" * len(planners)]
    for goal, summaries in per_goal.items():
        by_planner = {s.planner: s for s in summaries}
        cells = []
        for planner in planners:
            s = by_planner.get(planner)
            cells.append("-" if s is None else
                         f"{s.reached} / {s.episodes} ({_cell(100 * s.rate, '.1f', ' %')}; "
                         f"[{_cell(100 * s.interval[0], '.1f')}, "
                         f"{_cell(100 * s.interval[1], '.1f')}])")
        lines.append(f"| {_goal_label(goal)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown_outcomes(counts: dict[str, dict[str, int]]) -> str:
    outcomes = [o.value for o in EpisodeOutcome]
    lines = ["| planner | " + " | ".join(outcomes) + " |", "|---|" + "---:|" * len(outcomes)]
    for planner, by_outcome in counts.items():
        lines.append(f"| {planner} | " + " | ".join(str(by_outcome[o]) for o in outcomes)
                     + " |")
    return "\n".join(lines) + "\n"


def markdown_calibration(bins: Sequence[CalibrationBin]) -> str:
    lines = ["| planner | predicted in | episodes | mean predicted | achieved | 95 % interval |",
             "|---|---|---:|---:|---:|---|"]
    for b in bins:
        close = "]" if b.high >= CALIBRATION_EDGES[-1] else ")"
        lines.append(f"| {b.planner} | [{b.low:.1f}, {b.high:.1f}{close} | {b.episodes} | "
                     f"{100 * b.mean_predicted:.1f} % | {_cell(100 * b.rate, '.1f', ' %')} "
                     f"({b.reached}) | [{_cell(100 * b.interval[0], '.1f')}, "
                     f"{_cell(100 * b.interval[1], '.1f')}] |")
    return "\n".join(lines) + "\n"


def report_markdown(rows: Sequence[EpisodeRow]) -> str:
    """Every table of the report: overall, per goal, outcomes and calibration bins."""
    return "\n".join([
        markdown(summarize(rows)),
        "Per goal (reached / episodes counted, rate and 95 % Wilson interval):\n",
        markdown_per_goal(summarize_per_goal(rows)),
        "How the episodes ended (all episodes, `failed` ones are not counted above):\n",
        markdown_outcomes(outcome_counts(rows)),
        "Calibration of the first plans (counted episodes in bins of the predicted "
        "probability):\n",
        markdown_calibration(calibration_bins(rows))])


def _yerr(rates: Sequence[float], intervals: Sequence[tuple[float, float]]) -> np.ndarray:
    """Error bar extents (percent) below and above each rate."""
    rates = 100 * np.asarray(rates, float)
    lo = 100 * np.array([i[0] for i in intervals], float)
    hi = 100 * np.array([i[1] for i in intervals], float)
    return np.vstack([rates - lo, hi - rates])


def _planner_label(summary: VariantSummary) -> str:
    """A planner's tick label: a line per word of its name (side by side they ran together),
    then its episode count."""
    return "\n".join([*summary.planner.split("_"), f"(n = {summary.episodes})"])


def success_figure(summaries: Sequence[VariantSummary],
                   per_goal: dict[tuple[float, float, float], list[VariantSummary]]):
    """Two panels: success within K per variant overall, and per goal, as bars (percent) with
    the 95 % Wilson intervals as error bars. Every bar's label is its variant."""
    fig, (overall, goals) = plt.subplots(1, 2, figsize=(11, 4.2),
                                         gridspec_kw={"width_ratios": [1, 2]})
    planners = [s.planner for s in summaries]
    colors = {p: f"C{i}" for i, p in enumerate(planners)}
    x = np.arange(len(summaries))
    overall.bar(x, [100 * s.rate for s in summaries],
                yerr=_yerr([s.rate for s in summaries], [s.interval for s in summaries]),
                capsize=4, color=[colors[p] for p in planners], label="_overall")
    overall.set_xticks(x, [_planner_label(s) for s in summaries])
    overall.set_title("all goals")
    overall.set_ylabel("reached the goal within K (%)")
    width = 0.8 / max(len(planners), 1)
    for j, planner in enumerate(planners):
        mine = [(i, s) for i, (_, ss) in enumerate(per_goal.items()) for s in ss
                if s.planner == planner]
        if not mine:
            continue
        goals.bar([i - 0.4 + width * (j + 0.5) for i, _ in mine],
                  [100 * s.rate for _, s in mine],
                  yerr=_yerr([s.rate for _, s in mine], [s.interval for _, s in mine]),
                  width=width, capsize=3, color=colors[planner], label=planner)
    goals.set_xticks(np.arange(len(per_goal)), [_goal_label(g) for g in per_goal])
    goals.set_xlabel("goal (x_mm, y_mm, theta_rad)")
    goals.set_title("per goal")
    goals.legend(loc="upper right", fontsize=8)
    for ax in (overall, goals):
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Success within K with 95 % Wilson intervals")
    return fig


def calibration_figure(summaries: Sequence[VariantSummary], bins: Sequence[CalibrationBin]):
    """Achieved against predicted first-plan probability (percent): per variant one point per
    bin of the table (95 % Wilson interval as error bar, labelled by the variant) and one
    hollow marker for the variant's mean prediction against its rate (labelled
    "<variant> overall")."""
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot([0, 100], [0, 100], color="0.6", linestyle="--", label="_calibrated")
    for i, s in enumerate(summaries):
        mine = [b for b in bins if b.planner == s.planner]
        if not mine:
            continue
        ax.errorbar([100 * b.mean_predicted for b in mine], [100 * b.rate for b in mine],
                    yerr=_yerr([b.rate for b in mine], [b.interval for b in mine]),
                    fmt="o", capsize=3, color=f"C{i}", label=s.planner)
        for b in mine:
            ax.annotate(str(b.episodes), (100 * b.mean_predicted, 100 * b.rate),
                        textcoords="offset points", xytext=(5, 3), fontsize=7,
                        color=f"C{i}")
        ax.plot([100 * s.mean_predicted], [100 * s.rate], marker="D", markersize=10,
                markerfacecolor="none", color=f"C{i}", linestyle="none",
                label=f"{s.planner} overall")
    ax.set_xlim(-2, 102)
    ax.set_ylim(-2, 102)
    ax.set_xlabel("predicted by the first plan (%)")
    ax.set_ylabel("reached within K (%)")
    ax.set_title("Calibration of the plans (bins; numbers: episodes)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def write_figures(rows: Sequence[EpisodeRow], out: Path) -> list[Path]:
    """Draw the success and calibration figures of `rows` into the folder `out`."""
    out.mkdir(parents=True, exist_ok=True)
    summaries = summarize(rows)
    paths = []
    for fig, name in ((success_figure(summaries, summarize_per_goal(rows)), SUCCESS_PNG),
                      (calibration_figure(summaries, calibration_bins(rows)),
                       CALIBRATION_PNG)):
        fig.tight_layout()
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        paths.append(out / name)
    return paths


def guard_from_parameters(params: dict) -> FeasibilityGuard:
    """The planner node's feasibility guard from its parameters (config/regrasp_planner.yaml's
    regrasp_planner section), on the scene's platform."""
    from regrasp_cell.sim.scene import load_scene  # the scene's YAML reader, only for this

    hand = HandOutline(float(params["finger_half_width_mm"]), tuple(params["finger_z_mm"]),
                       float(params["palm_half_width_mm"]), tuple(params["palm_z_mm"]))
    return FeasibilityGuard.for_edge(
        platform_edge(load_scene(str(params.get("scene", "")))), hand,
        clearance_mm=float(params["clearance_mm"]), approach_mm=float(params["approach_mm"]),
        lift_mm=float(params["lift_mm"]))


@dataclass(frozen=True)
class GuardCheck:
    """The guard against the regrasp moves of recorded in-hand trials: how many moves failed
    (approach, grasp or lift stopped by a collision) and how many of each kind it refuses."""

    moves: int
    failed: int
    refused_failed: int
    refused_ok: int


def guard_check(actions: np.ndarray, failed: np.ndarray,
                guard: FeasibilityGuard) -> GuardCheck:
    """Refusals of the guard for executed regrasp actions (n, 3) whose move failed or not."""
    failed = np.asarray(failed, dtype=bool)
    refused = ~guard.feasible(actions) if len(failed) else np.zeros(0, dtype=bool)
    return GuardCheck(len(failed), int(failed.sum()), int((refused & failed).sum()),
                      int((refused & ~failed).sum()))


def regrasp_moves(messages: Iterable[object]) -> tuple[np.ndarray, np.ndarray]:
    """The in-hand trials whose regrasp move was executed: their actions and whether the move
    failed (a usable outcome: it did not)."""
    actions, failed = [], []
    for m in messages:
        if int(m.condition) != int(Condition.IN_HAND):
            continue
        move_failed = m.outcome == Outcome.MOVE_FAILED and m.reason.startswith(REGRASP_MOVE)
        if move_failed or m.outcome in USABLE_OUTCOMES:
            actions.append(np.asarray(m.a, dtype=float))
            failed.append(move_failed)
    return np.reshape(actions, (-1, 3)), np.asarray(failed, dtype=bool)


def _percent(part: int, whole: int) -> str:
    return f"{part} ({_cell(100 * part / whole if whole else math.nan, '.1f', ' %')})"


def guard_markdown(check: GuardCheck) -> str:
    """The guard check as a Markdown table."""
    return ("| regrasp moves | failed (collision) | refused of the failed | refused of the "
            "others |\n|---:|---:|---:|---:|\n"
            f"| {check.moves} | {check.failed} | {_percent(check.refused_failed, check.failed)} "
            f"| {_percent(check.refused_ok, check.moves - check.failed)} |\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="regrasp_goal_report",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("campaigns", nargs="+", help="campaign folder names under the bag root")
    parser.add_argument("--bag-root", type=Path, default=Path("bags"))
    parser.add_argument("--out", type=Path, default=None, help="also write the tables here")
    parser.add_argument("--png", type=Path, default=None, metavar="DIR",
                        help=f"also draw {SUCCESS_PNG} and {CALIBRATION_PNG} into DIR")
    parser.add_argument("--guard-trials", action="store_true",
                        help="instead: the planner's feasibility guard (its settings from "
                        f"{PLANNER_CONFIG}) against the regrasp moves the campaigns' in-hand "
                        "trials recorded")
    args = parser.parse_args(argv)
    if args.guard_trials:
        return _guard_main(args)
    messages = _campaign_messages(args, EPISODES_TOPIC)
    if messages is None:
        return 2
    rows = rows_from_messages(messages)
    table = report_markdown(rows)
    print(table, end="")
    if args.out is not None:
        args.out.write_text(table)
    if args.png is not None:
        for path in write_figures(rows, args.png):
            print(f"wrote {path}")
    return 0


def _campaign_messages(args: argparse.Namespace, topic: str) -> list | None:
    """The messages on `topic` of every trial of the named campaigns (skipped bags named on
    stderr); None after printing the error when a campaign cannot be read."""
    messages = []
    for name in args.campaigns:
        try:
            read = read_campaign(campaign_folder(args.bag_root, name), topics=[topic])
        except (BagReadError, ValueError) as error:
            print(f"error: campaigns: {error}", file=sys.stderr)
            return None
        for note in read.skipped:
            print(f"skipped {note}", file=sys.stderr)
        for trial in read.trials:
            messages.extend(m.msg for m in trial.messages.get(topic, []))
    return messages


def _guard_main(args: argparse.Namespace) -> int:
    import yaml  # the parameter file's reader, only for this

    guard = guard_from_parameters(yaml.safe_load(PLANNER_CONFIG.read_text())[
        "regrasp_planner"]["ros__parameters"])
    messages = _campaign_messages(args, TRIALS_TOPIC)
    if messages is None:
        return 2
    table = guard_markdown(guard_check(*regrasp_moves(messages), guard))
    print(table, end="")
    if args.out is not None:
        args.out.write_text(table)
    return 0
