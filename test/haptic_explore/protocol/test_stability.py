"""Stability classification of lifts on made-up tactile states, and eq. 4."""

import numpy as np
import pytest

from haptic_explore.stability import (
    LiftOutcome,
    LiftSensing,
    carried_load_n,
    classify_lift,
    summarize,
)

ALL = [True, True, True, True]
THREE = [True, True, True, False]  # thumb, index, middle
THUMB_INDEX = [True, True, False, False]
THUMB_RING = [True, False, False, True]
INDEX_MIDDLE = [False, True, True, False]
NONE = [False] * 4


def _s(start, end, load0, load1):
    return LiftSensing(np.array(start), np.array(end), load0, load1)


def test_carried_load_is_the_weight_on_the_fingertips():
    # a 0.25 kg object held by four tips: internal grip forces cancel, the weight pushes down
    grip = np.array([[5.0, 0, 0], [-2.0, 1.0, 0], [-2.0, -1.0, 0], [-1.0, 0, 0]])
    weight = np.array([0.0, 0.0, -0.25 * 9.81 / 4])
    assert carried_load_n(grip + weight) == pytest.approx(0.25 * 9.81)
    assert carried_load_n(grip) == pytest.approx(0.0)
    # a tilted up axis sees the projection
    assert carried_load_n(grip + weight, up=(0.0, 0.6, 0.8)) == pytest.approx(0.8 * 2.4525)


@pytest.mark.parametrize(("start", "end", "load0", "load1", "expected", "words"), [
    (ALL, ALL, 2.4, 2.4, LiftOutcome.STABLE, "4 fingertips"),
    (ALL, THREE, 2.4, 2.3, LiftOutcome.STABLE, "3 fingertips (thumb, index, middle)"),
    (ALL, THUMB_INDEX, 2.4, 2.0, LiftOutcome.PARTIAL, "two fingertips only (thumb, index)"),
    (ALL, THUMB_RING, 2.4, 2.0, LiftOutcome.PARTIAL, "two fingertips only (thumb, ring)"),
    (ALL, INDEX_MIDDLE, 2.4, 2.0, LiftOutcome.FAILURE, "not an opposed grasp"),
    (ALL, ALL, 0.1, 0.1, LiftOutcome.FAILURE, "not lifted"),
    (NONE, NONE, 0.0, 0.0, LiftOutcome.FAILURE, "not lifted"),
    (ALL, NONE, 2.4, 0.0, LiftOutcome.FAILURE, "dropped"),
    (ALL, ALL, 2.4, 1.0, LiftOutcome.FAILURE, "dropped"),  # slipped to below half the load
])
def test_classification(start, end, load0, load1, expected, words):
    c = classify_lift(_s(start, end, load0, load1), min_load_n=0.3, hold_fraction=0.5)
    assert c.outcome is expected
    assert words in c.reason


def test_thresholds_decide_the_border():
    s = _s(ALL, ALL, 0.5, 0.4)
    assert classify_lift(s, min_load_n=0.3).outcome is LiftOutcome.STABLE
    assert classify_lift(s, min_load_n=0.45).outcome is LiftOutcome.FAILURE  # end below min
    assert classify_lift(s, min_load_n=0.3, hold_fraction=0.9).outcome is LiftOutcome.FAILURE


def test_bad_sensing_is_rejected():
    with pytest.raises(ValueError, match="4 flags"):
        classify_lift(_s([True, True], ALL, 1.0, 1.0))
    with pytest.raises(ValueError, match="finite"):
        classify_lift(_s(ALL, ALL, float("nan"), 1.0))
    with pytest.raises(ValueError, match="min_load_n"):
        classify_lift(_s(ALL, ALL, 1.0, 1.0), min_load_n=0.0)


def test_success_rate_and_stability_score_match_the_papers_tables():
    # Table 3, bottle UBO: 92 stable, 8 partial, 0 failure of 100 -> success 100, score 96
    s = summarize([0] * 92 + [1] * 8)
    assert (s.stable, s.partial, s.failure) == (92, 8, 0)
    assert s.success_rate == pytest.approx(100.0)
    assert s.stability_score == pytest.approx(96.0)
    # pipe joint BO: 67 stable, 33 partial -> score 83.5
    assert summarize([0] * 67 + [1] * 33).stability_score == pytest.approx(83.5)
    # blue object UNI: 40 / 26 / 34 -> success 66, score 53
    s = summarize([0] * 40 + [1] * 26 + [2] * 34)
    assert s.success_rate == pytest.approx(66.0)
    assert s.stability_score == pytest.approx(53.0)
    assert summarize([]).stability_score == 0.0
