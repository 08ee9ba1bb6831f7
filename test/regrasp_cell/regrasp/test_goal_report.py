"""regrasp_goal_report's numbers: success within K with Wilson intervals, and calibration."""

import math

import pytest
from statsmodels.stats.proportion import proportion_confint

from regrasp_cell.regrasp.goal_report import EpisodeRow, markdown, summarize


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
