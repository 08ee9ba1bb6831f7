"""regrasp_goal_report's numbers: success within K with Wilson intervals, and calibration."""

import math
from pathlib import Path
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np
import pytest
import yaml
from matplotlib.container import BarContainer, ErrorbarContainer
from statsmodels.stats.proportion import proportion_confint

from regrasp_cell.regrasp import goal_report
from regrasp_cell.regrasp.goal_report import (
    CALIBRATION_PNG,
    EPISODES_TOPIC,
    SUCCESS_PNG,
    EpisodeRow,
    GuardCheck,
    calibration_bins,
    calibration_figure,
    guard_check,
    guard_from_parameters,
    guard_markdown,
    markdown,
    outcome_counts,
    regrasp_moves,
    report_markdown,
    success_figure,
    summarize,
    summarize_per_goal,
    write_figures,
)
from regrasp_cell.regrasp.records import Condition, Outcome

REPO = Path(__file__).resolve().parents[3]


def _rows(planner, outcomes, predicted):
    return [EpisodeRow("c", planner, outcome, outcome == "reached", regrasps, p)
            for (outcome, regrasps), p in zip(outcomes, predicted, strict=True)]


def test_rates_intervals_and_calibration_per_variant():
    rows = (_rows("data_driven", [("reached", 1), ("reached", 3), ("dropped", 2),
                                  ("failed", 1)], [0.9, 0.5, 0.4, 0.8])
            + _rows("random", [("k_spent", 3), ("reached", 2)], [math.nan, math.nan]))
    planned, random = summarize(rows)
    assert planned.planner == "data_driven" and random.planner == "random"
    assert (planned.episodes, planned.reached, planned.failed) == (3, 2, 1)
    assert planned.rate == pytest.approx(2 / 3)
    assert planned.interval == pytest.approx(proportion_confint(2, 3, method="wilson"))
    assert planned.mean_regrasps_reached == 2.0
    assert planned.mean_predicted == pytest.approx(0.6)
    assert planned.brier == pytest.approx((0.1**2 + 0.5**2 + 0.4**2) / 3)
    assert random.rate == 0.5 and math.isnan(random.mean_predicted)
    table = markdown([planned, random])
    assert "| data_driven | 3 | 66.7 % (2) |" in table
    assert "| random | 2 | 50.0 % (1) | [9.5, 90.5] | 2.00 | - | - | 0 |" in table


GOALS = ((0.0, -10.0, 0.0), (15.0, -10.0, 0.3))


def _goal_rows():
    """Two variants over two goals: data_driven with first-plan predictions, random without;
    one cell failure (not counted)."""
    def row(planner, goal, outcome, p, regrasps=1):
        return EpisodeRow("c", planner, outcome, outcome == "reached", regrasps, p, GOALS[goal])
    return [row("data_driven", 0, "reached", 0.9), row("data_driven", 1, "reached", 0.7, 2),
            row("data_driven", 0, "reached", 0.85), row("data_driven", 1, "dropped", 0.3),
            row("data_driven", 0, "k_spent", 0.1, 3), row("data_driven", 1, "failed", 0.6),
            row("data_driven", 0, "infeasible", 0.95),
            row("random", 0, "reached", math.nan), row("random", 1, "dropped", math.nan),
            row("random", 0, "k_spent", math.nan, 3), row("random", 1, "dropped", math.nan)]


def test_per_goal_outcomes_and_calibration_bins():
    rows = _goal_rows()
    per_goal = summarize_per_goal(rows)
    assert list(per_goal) == list(GOALS)
    first = {s.planner: s for s in per_goal[GOALS[0]]}
    assert (first["data_driven"].reached, first["data_driven"].episodes) == (2, 4)
    assert (first["random"].reached, first["random"].episodes) == (1, 2)
    second = {s.planner: s for s in per_goal[GOALS[1]]}
    assert (second["data_driven"].reached, second["data_driven"].episodes) == (1, 2)
    assert second["data_driven"].interval == pytest.approx(
        proportion_confint(1, 2, method="wilson"))
    counts = outcome_counts(rows)
    assert counts["data_driven"] == {"reached": 3, "dropped": 1, "out_of_plane": 0,
                                     "k_spent": 1, "infeasible": 1, "failed": 1}
    assert counts["random"]["dropped"] == 2
    bins = calibration_bins(rows)
    assert [(b.planner, b.low, b.episodes, b.reached) for b in bins] == [
        ("data_driven", 0.0, 1, 0), ("data_driven", 0.2, 1, 0), ("data_driven", 0.6, 1, 1),
        ("data_driven", 0.8, 3, 2)]
    assert bins[-1].mean_predicted == pytest.approx((0.9 + 0.85 + 0.95) / 3)
    assert bins[-1].interval == pytest.approx(proportion_confint(2, 3, method="wilson"))
    text = report_markdown(rows)
    assert "| (0, -10, 0) | 2 / 4 (50.0 %; [15.0, 85.0]) | 1 / 2 (50.0 %; [9.5, 90.5]) |" in text
    assert "| data_driven | 3 | 1 | 0 | 1 | 1 | 1 |" in text
    assert "| data_driven | [0.8, 1.0] | 3 | 90.0 % | 66.7 % (2) | [20.8, 93.9] |" in text


def _bars_and_errors(ax):
    """(label, heights, (low, high) ends of the error bars) of every bar series of ax."""
    bars = [c for c in ax.containers if isinstance(c, BarContainer)]
    errors = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    out = []
    for bar, err in zip(bars, errors, strict=True):
        segments = err.lines[2][0].get_segments()
        out.append((bar.get_label(), [p.get_height() for p in bar.patches],
                    np.array([(s[0][1], s[1][1]) for s in segments])))
    return out


def test_figures_plot_the_tables_numbers(tmp_path):
    rows = _goal_rows()
    summaries = summarize(rows)
    per_goal = summarize_per_goal(rows)
    fig = success_figure(summaries, per_goal)
    overall, goals = fig.axes
    [(_, heights, ends)] = _bars_and_errors(overall)
    assert heights == pytest.approx([100 * s.rate for s in summaries])
    table = report_markdown(rows)
    for s, height, (low, high) in zip(summaries, heights, ends, strict=True):
        assert (f"| {s.planner} | {s.episodes} | {height:.1f} % ({s.reached}) | "
                f"[{low:.1f}, {high:.1f}] |") in table
    assert ends == pytest.approx(np.array([(100 * s.interval[0], 100 * s.interval[1])
                                           for s in summaries]))
    series = {label: (h, e) for label, h, e in _bars_and_errors(goals)}
    assert set(series) == {"data_driven", "random"}
    for planner, (heights, ends) in series.items():
        mine = [s for ss in per_goal.values() for s in ss if s.planner == planner]
        assert heights == pytest.approx([100 * s.rate for s in mine])
        assert ends == pytest.approx(np.array([(100 * s.interval[0], 100 * s.interval[1])
                                               for s in mine]))
    plt.close(fig)

    bins = calibration_bins(rows)
    fig = calibration_figure(summaries, bins)
    [ax] = fig.axes
    [err] = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    assert err.get_label() == "data_driven"
    x, y = err.lines[0].get_data()
    assert list(x) == pytest.approx([100 * b.mean_predicted for b in bins])
    assert list(y) == pytest.approx([100 * b.rate for b in bins])
    ends = np.array([(s[0][1], s[1][1]) for s in err.lines[2][0].get_segments()])
    assert ends == pytest.approx(np.array([(100 * b.interval[0], 100 * b.interval[1])
                                           for b in bins]))
    [overall_marker] = [line for line in ax.get_lines()
                        if line.get_label() == "data_driven overall"]
    planned = summaries[0]
    assert list(overall_marker.get_xdata()) == pytest.approx([100 * planned.mean_predicted])
    assert list(overall_marker.get_ydata()) == pytest.approx([100 * planned.rate])
    plt.close(fig)

    paths = write_figures(rows, tmp_path / "png")
    assert [p.name for p in paths] == [SUCCESS_PNG, CALIBRATION_PNG]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        image = plt.imread(path)
        assert image.shape[0] > 100 and image.shape[1] > 100


def test_main_writes_tables_and_pngs_from_bags(tmp_path, monkeypatch, capsys):
    messages = [SimpleNamespace(campaign="c", planner=r.planner, outcome=r.outcome,
                                reached=r.reached, regrasps=r.regrasps,
                                predicted_success=r.predicted_success, goal=list(r.goal))
                for r in _goal_rows()]
    trial = SimpleNamespace(messages={EPISODES_TOPIC: [SimpleNamespace(msg=m)
                                                       for m in messages]})
    monkeypatch.setattr(goal_report, "read_campaign",
                        lambda folder, topics: SimpleNamespace(trials=[trial], skipped=[]))
    out = tmp_path / "table.md"
    assert goal_report.main(["c", "--bag-root", str(tmp_path), "--out", str(out),
                             "--png", str(tmp_path / "figs")]) == 0
    assert out.read_text() == report_markdown(_goal_rows())
    assert (tmp_path / "figs" / SUCCESS_PNG).is_file()
    assert (tmp_path / "figs" / CALIBRATION_PNG).is_file()
    assert "wrote" in capsys.readouterr().out


def _trial(condition, a, outcome, reason=""):
    return SimpleNamespace(condition=int(condition), a=list(a), outcome=str(outcome),
                           reason=reason)


def test_the_guard_check_counts_refusals_of_failed_and_executed_moves():
    params = yaml.safe_load((REPO / "config" / "regrasp_planner.yaml").read_text())[
        "regrasp_planner"]["ros__parameters"]
    guard = guard_from_parameters(params)
    low_side = [30.0, 15.0, math.pi / 2]  # the hand body's side 16.6 mm below the top
    clear = [30.0, 40.0, 0.3]
    messages = [
        _trial(Condition.IN_HAND, low_side, Outcome.MOVE_FAILED,
               "move to regrasp: COLLISION 80 N contact with platform"),
        _trial(Condition.IN_HAND, clear, Outcome.MOVE_FAILED,
               "move to regrasp lift: COLLISION 60 N contact with platform"),
        _trial(Condition.IN_HAND, low_side, Outcome.GRASPED),
        _trial(Condition.IN_HAND, clear, Outcome.ON_PLATFORM),
        _trial(Condition.IN_HAND, clear, Outcome.PERCEPTION_FAILED, "no cube"),  # no move
        _trial(Condition.IN_HAND, low_side, Outcome.MOVE_FAILED, "move to place pose: ..."),
        _trial(Condition.PLATFORM, low_side, Outcome.GRASPED),  # not a planned regrasp
    ]
    actions, failed = regrasp_moves(messages)
    np.testing.assert_array_equal(failed, [True, True, False, False])
    check = guard_check(actions, failed, guard)
    assert check == GuardCheck(moves=4, failed=2, refused_failed=1, refused_ok=1)
    table = guard_markdown(check)
    assert "| 4 | 2 | 1 (50.0 %) | 1 (50.0 %) |" in table
