"""Campaigns too small for some model: the fit, the report and save/load degrade, naming the
counts and the minimum (regrasp.sufficiency), instead of failing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from regrasp_cell.regrasp.classifier import KDEBayesClassifier
from regrasp_cell.regrasp.conditional import ConditionalKDE
from regrasp_cell.regrasp.dataset import IN_HAND, PLATFORM
from regrasp_cell.regrasp.errors import FitError, NotFittedError
from regrasp_cell.regrasp.models import BUNDLE_FILE, RegraspModels, choose_per_coordinate
from regrasp_cell.regrasp.report import write_report
from regrasp_cell.regrasp.report_cli import main
from regrasp_cell.regrasp.sealed import sealed_split
from regrasp_cell.regrasp.sufficiency import (
    CONDITIONAL_MIN_TRIALS,
    MIN_TRIALS_PER_CLASS,
    assess,
    classifier_sufficiency,
)
from regrasp_cell.regrasp.synthetic import make_regrasp_data
from regrasp_cell.regrasp.validation import (
    DATA_DRIVEN_MEAN,
    PAPER_DATA_DRIVEN,
    ValidationConfig,
    validate,
)

from .regrasp_bags import small_campaign, write_dataset_campaign

FAST = {"hand_per_coordinate": False, "platform_per_coordinate": False}
"""h1, h2 classifiers: the same rule, quicker fits."""

ONE_PLATFORM_FAILURE = [False] + [True] * 12
"""The issue's campaign in small: one platform failure (and 12 successes)."""


def test_the_rule_is_the_estimators_own_minimum() -> None:
    assert MIN_TRIALS_PER_CLASS == KDEBayesClassifier.MIN_CLASS_TRIALS
    d = make_regrasp_data(40, seed=1)
    fail, ok = np.flatnonzero(~d.grasped), np.flatnonzero(d.grasped)
    for n, fittable in ((MIN_TRIALS_PER_CLASS - 1, False), (MIN_TRIALS_PER_CLASS, True)):
        rows = np.r_[fail[:n], ok[:10]]
        assert classifier_sufficiency(IN_HAND, d.grasped[rows]).fittable == fittable
        if fittable:
            KDEBayesClassifier().fit(d.s[rows], d.a[rows], d.grasped[rows])
        else:
            with pytest.raises(FitError, match="each class"):
                KDEBayesClassifier().fit(d.s[rows], d.a[rows], d.grasped[rows])
    # the estimators refuse exactly what the rule calls too few
    n = CONDITIONAL_MIN_TRIALS
    ConditionalKDE().fit(d.s[ok[:n]], d.a[ok[:n]], d.s_next[ok[:n]])
    with pytest.raises(FitError, match=f"at least {n}"):
        ConditionalKDE().fit(d.s[ok[:n - 1]], d.a[ok[:n - 1]], d.s_next[ok[:n - 1]])


def test_messages_name_the_counts_and_the_minimum() -> None:
    checks = assess(small_campaign(20, [False] + [True] * 12))
    assert checks["platform"].message() == (
        "platform classifier not fitted: 1 failure and 12 successes among the training "
        "trials, needs at least 2 of each")
    assert checks["platform"].to_dict()["counts"] == {"failures": 1, "successes": 12}
    assert checks["platform_conditional"].fittable and checks["in_hand"].fittable
    none = assess(small_campaign(20))
    assert none["platform"].message() == (
        "platform classifier not fitted: no platform trials among the training trials, needs "
        "at least 2 failures and 2 successes")
    assert none["platform_conditional"].message() == (
        "platform s' model not fitted: 0 grasped trials with a measured s' among the training "
        "trials, needs at least 3")
    unmeasured = assess(small_campaign(6, hand_grasped=[True] * 4 + [False] * 2,
                                       hand_s_next_valid=[True, True, False, False, True, True]))
    assert unmeasured["conditional"].message() == (
        "in-hand s' model not fitted: 2 grasped trials with a measured s' (of 4 grasped) among "
        "the training trials, needs at least 3")


def test_choose_per_coordinate_on_fewer_trials_than_folds() -> None:
    d = make_regrasp_data(60, seed=2)
    fail, ok = np.flatnonzero(~d.grasped), np.flatnonzero(d.grasped)
    for n in (2, 3):  # 2 + 2: a fold leaves one of a class; 3 + 3: two folds are empty
        rows = np.r_[fail[:n], ok[:n]]
        chosen = choose_per_coordinate(d.s[rows], d.a[rows], d.grasped[rows],
                                       min_class_trials=100, seed=0, criterion="posterior")
        assert isinstance(chosen, bool)
        if n == 2:
            assert not chosen


def test_one_platform_failure_fits_the_rest_and_round_trips(tmp_path: Path) -> None:
    data = small_campaign(30, ONE_PLATFORM_FAILURE, seed=3)
    models = RegraspModels().fit(data)
    assert models.fitted() == ["in_hand", "conditional", "platform_conditional"]
    assert models.platform is None and not models.summary.platform_fitted
    reason = models.not_fitted["platform"]
    assert "1 failure and 12 successes" in reason and "needs at least 2 of each" in reason
    assert models.summary.models["platform"]["fitted"] is False
    assert models.summary.models["platform"]["minimum"] == 2
    with pytest.raises(NotFittedError, match="condition: platform classifier not fitted: 1 fail"):
        models.p_grasped(PLATFORM, data.s[:2], data.a[:2])
    probe = make_regrasp_data(5, seed=9)
    p = models.p_grasped(IN_HAND, probe.s, probe.a)

    # a full bundle saved first in the same folder leaves no platform files behind
    full = RegraspModels(**FAST).fit(small_campaign(30, [False, False] + [True] * 6, seed=3))
    assert full.platform is not None
    folder = full.save(tmp_path / "model")
    assert (folder / "platform.json").exists()
    models.save(folder)
    assert not (folder / "platform.json").exists() and not (folder / "platform.npz").exists()
    meta = json.loads((folder / BUNDLE_FILE).read_text())
    assert meta["fitted"] == {"in_hand": True, "conditional": True, "platform": False,
                              "platform_conditional": True}
    assert meta["not_fitted"] == {"platform": reason}
    loaded = RegraspModels.load(folder)
    assert loaded.fitted() == models.fitted() and loaded.not_fitted == models.not_fitted
    assert loaded.summary.models == models.summary.models
    np.testing.assert_allclose(loaded.p_grasped(IN_HAND, probe.s, probe.a), p)
    with pytest.raises(NotFittedError, match="1 failure and 12 successes"):
        loaded.p_grasped(PLATFORM, probe.s, probe.a)


def test_no_platform_failure_or_one_platform_trial_or_none() -> None:
    cases = {
        "no failure": ([True] * 13, "0 failures and 13 successes", True),
        "one trial": ([True], "0 failures and 1 success among", False),
        "no trial": ([], "no platform trials among the training trials", False),
    }
    for name, (platform, text, s_next_fitted) in cases.items():
        models = RegraspModels(**FAST).fit(small_campaign(30, platform, seed=4))
        assert models.in_hand is not None and models.conditional is not None, name
        assert models.platform is None and text in models.not_fitted["platform"], name
        assert "needs at least 2" in models.not_fitted["platform"], name
        assert (models.platform_conditional is not None) == s_next_fitted, name
        if not s_next_fitted:
            assert "needs at least 3" in models.not_fitted["platform_conditional"], name


def test_too_small_in_hand_sets(tmp_path: Path) -> None:
    hand = [False] + [True] * 19  # one in-hand failure; the platform has enough
    models = RegraspModels(**FAST).fit(
        small_campaign(20, [False] * 4 + [True] * 8, hand_grasped=hand, seed=5))
    assert models.in_hand is None and models.platform is not None
    assert models.conditional is not None  # 19 grasped trials with s'
    assert models.not_fitted["in_hand"] == (
        "in-hand classifier not fitted: 1 failure and 19 successes among the training trials, "
        "needs at least 2 of each")
    assert models.summary.classifier_bandwidths_mm == []
    assert models.summary.extra["cv_score_names"] == ["conditional"]
    loaded = RegraspModels.load(models.save(tmp_path / "hand"))
    assert loaded.in_hand is None and loaded.platform is not None
    with pytest.raises(NotFittedError, match="in-hand classifier not fitted: 1 failure"):
        loaded.p_grasped(IN_HAND, np.zeros((1, 3)), np.array([[20.0, 20.0, 0.5]]))
    # a classifier but too few grasped trials with s' for the model of s'
    models = RegraspModels(**FAST).fit(small_campaign(7, hand_grasped=[True] * 2 + [False] * 5))
    assert models.in_hand is not None and models.conditional is None
    assert "2 grasped trials with a measured s'" in models.not_fitted["conditional"]
    with pytest.raises(NotFittedError, match="needs at least 3"):
        models.s_next(np.zeros((1, 3)), np.array([[20.0, 20.0, 0.5]]))
    # no classifier at all: nothing a query could be answered with, before any fitting
    with pytest.raises(FitError, match=r"nothing to predict with: in-hand classifier not fitted: "
                                       r"1 failure and 19 successes.*no platform trials"):
        RegraspModels().fit(small_campaign(20, hand_grasped=hand))
    bare = RegraspModels().fit(small_campaign(20, hand_grasped=hand), require_classifier=False)
    assert bare.fitted() == ["conditional"]
    with pytest.raises(NotFittedError, match="nothing fitted to save; in-hand classifier"):
        bare.save(tmp_path / "bare")


def test_an_old_bundle_still_loads(tmp_path: Path) -> None:
    """Bundles saved before partial fits: no fitted/not_fitted records, no summary.models."""
    models = RegraspModels(**FAST).fit(small_campaign(30, seed=6))
    folder = models.save(tmp_path / "old")
    meta = json.loads((folder / BUNDLE_FILE).read_text())
    del meta["fitted"], meta["not_fitted"], meta["summary"]["models"]
    del meta["summary"]["extra"]["cv_score_names"]
    (folder / BUNDLE_FILE).write_text(json.dumps(meta))
    for name in ("platform_conditional.json", "platform_conditional.npz"):
        assert not (folder / name).exists()
    loaded = RegraspModels.load(folder)
    assert loaded.fitted() == ["in_hand", "conditional"]
    assert loaded.summary.models == {}
    with pytest.raises(NotFittedError, match=r"platform classifier not fitted .*its reason"):
        loaded.p_grasped(PLATFORM, np.zeros((1, 3)), np.array([[20.0, 20.0, 0.5]]))


def _not_fitted_text(report: Path) -> str:
    text = report.read_text()
    assert "## Not fitted" in text
    return text


def test_report_marks_the_platform_condition_not_fitted(tmp_path: Path) -> None:
    data = small_campaign(40, ONE_PLATFORM_FAILURE, seed=7)
    # the sealed split of seeds 0..52 keeps the failure (seed 40) and 7 successes for
    # training and holds out 5 successes
    config = ValidationConfig(c_mm=20.0, g_mm=14.0, seed=3)
    sealed = sealed_split(data, config.test_fraction)
    train_platform = sealed.train[data.condition[sealed.train] == PLATFORM]
    assert np.sum(data.condition[sealed.test] == PLATFORM) == 5
    assert (~data.grasped[train_platform]).sum() == 1
    result = validate(data, config)
    counts = {"failures": 1, "successes": 7}
    (note,) = result.not_fitted["platform"]
    assert note["name"] == "platform classifier" and note["counts"] == counts
    assert note["minimum"] == 2 and note["columns"] == ["data-driven", PAPER_DATA_DRIVEN]
    assert "in hand" not in result.not_fitted
    assert [c.name for c in result.conditions] == ["in hand", "platform"]
    # the platform's held-out trials are scored by the baselines alone
    assert set(result.conditions[1].p_grasped) == {"geometric"}
    md = write_report(result.conditions, tmp_path, density=result.density,
                      not_fitted=result.not_fitted, title="small")
    text = _not_fitted_text(md)
    assert text.startswith("# small\n")
    assert ("- platform: platform classifier not fitted: 1 failure and 7 successes among the "
            "training trials, needs at least 2 of each (left out: data-driven, "
            "data-driven (III.B))") in text
    assert "| platform | not fitted | not fitted | " in text
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["not_fitted"]["platform"][0]["counts"] == counts
    assert summary["not_fitted"]["platform"][0]["reason"].startswith(
        "platform classifier not fitted: 1 failure")
    assert {"data-driven", PAPER_DATA_DRIVEN} <= set(summary["table_i_accuracy"]["in hand"])
    assert set(summary["table_i_accuracy"]["platform"]) == {"geometric", "majority class"}
    assert summary["evidence"]["in hand"] and summary["evidence"]["platform"] == {}
    for name in ("fig5_calibration.png", "fig6_precision_recall.png"):
        assert (tmp_path / name).stat().st_size > 0
    # none of the 4 sealed in-hand test trials was grasped: no s' to draw Fig. 9 for
    assert result.density is None and not (tmp_path / "fig9_density.png").exists()


def test_report_of_an_in_hand_set_too_small(tmp_path: Path) -> None:
    hand = [False] + [True] * 29
    data = small_campaign(30, [False] * 5 + [True] * 10, hand_grasped=hand, seed=8)
    result = validate(data, ValidationConfig(**FAST, c_mm=20.0, g_mm=14.0))
    assert result.models.in_hand is None and result.models.platform is not None
    assert [n["name"] for n in result.not_fitted["in hand"]] == ["in-hand classifier"]
    hand_result = result.conditions[0]
    assert hand_result.name == "in hand" and set(hand_result.p_grasped) == {"geometric"}
    # the model of s' was fitted: Table II and Fig. 9 as usual
    assert DATA_DRIVEN_MEAN in hand_result.s_pred and result.density is not None
    md = write_report(result.conditions, tmp_path, density=result.density,
                      not_fitted=result.not_fitted)
    text = _not_fitted_text(md)
    assert "- in hand: in-hand classifier not fitted: 1 failure and " in text
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "data-driven" in summary["table_ii_mean_pose_error_mm"]["in hand"]
    assert summary["table_i_accuracy"]["platform"]["data-driven"] >= 0


def test_report_command_on_a_tiny_campaign(tmp_path: Path, capsys) -> None:
    write_dataset_campaign(tmp_path, "tiny", small_campaign(30, ONE_PLATFORM_FAILURE, seed=3))
    model = tmp_path / "model"
    assert main(["tiny", "--bag-root", str(tmp_path), "--save-model", str(model)]) == 0
    out = capsys.readouterr().out
    assert "Not fitted platform" in out and "needs at least 2 of each" in out
    assert f"report: {tmp_path / 'tiny' / 'report' / 'report.md'}" in out
    assert f"regrasp_model_server --ros-args -p model_path:={model}" in out
    assert "ros2 service call /regrasp_model_server/predict" in out
    # the model of all trials has the one failure too: saved without the platform classifier
    assert "platform classifier not fitted: 1 failure and 12 successes" in out
    loaded = RegraspModels.load(model)
    assert loaded.platform is None and loaded.in_hand is not None
    summary = json.loads((tmp_path / "tiny" / "report" / "summary.json").read_text())
    assert summary["not_fitted"]["platform"][0]["minimum"] == 2

    # nothing fittable: the report is still written, the model is not (exit status 1)
    write_dataset_campaign(tmp_path, "one_class", small_campaign(
        12, hand_grasped=[True] * 12))
    assert main(["one_class", "--bag-root", str(tmp_path), "--save-model",
                 str(tmp_path / "none")]) == 1
    printed = capsys.readouterr()
    assert "model not saved: nothing to predict with" in printed.err
    assert "0 failures and 12 successes" in printed.err
    assert (tmp_path / "one_class" / "report" / "report.md").exists()
    assert not (tmp_path / "none").exists()
