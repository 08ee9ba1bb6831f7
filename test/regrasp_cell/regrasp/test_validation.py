"""Paper 000's validation from recorded campaigns: hold-out, baselines, report files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from regrasp_cell.regrasp.dataset import IN_HAND, PLATFORM, read_campaigns
from regrasp_cell.regrasp.evaluation import pose_errors
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.report_cli import main
from regrasp_cell.regrasp.sealed import sealed_split
from regrasp_cell.regrasp.validation import ValidationConfig, split, validate

from .regrasp_bags import CHEAP_VARIANTS, write_regrasp_campaign


def test_holdout_uses_1000_trials_when_there_are_enough() -> None:
    from regrasp_cell.regrasp.dataset import RegraspDataset

    big = RegraspDataset(condition=np.zeros(2500, dtype=int))
    train, test = split(big, ValidationConfig())
    assert len(test) == 1000 and len(train) == 1500 and not set(train) & set(test)
    small = RegraspDataset(condition=np.zeros(100, dtype=int))
    assert len(split(small, ValidationConfig(test_fraction=0.25))[1]) == 25


def test_validation_compares_models_on_held_out_trials(tmp_path: Path) -> None:
    write_regrasp_campaign(tmp_path, "v", 300, seed=2, n_platform=80)
    data, _ = read_campaigns([tmp_path / "v"])
    result = validate(data, ValidationConfig(c_mm=20.0, g_mm=14.0), variants=CHEAP_VARIANTS)
    names = [c.name for c in result.conditions]
    assert names == ["in hand", "platform"]
    hand = result.conditions[0]
    # the paper's own classifier is a column whenever the chosen one is not III.B's
    paper = result.config.is_paper_classifier(IN_HAND)
    assert set(hand.p_grasped) == {"data-driven", "geometric"} | (
        set() if paper else {"data-driven (III.B)"})
    accuracy = float(np.mean((hand.p_grasped["data-driven"] > 0.5) == hand.grasped))
    prior_only = max(hand.grasped.mean(), 1 - hand.grasped.mean())
    assert accuracy > prior_only  # the model learned something beyond the class prior
    # the synthetic data follows the geometric model with c = 20, g = 14: it must do well too
    geometric = float(np.mean((hand.p_grasped["geometric"] > 0.5) == hand.grasped))
    assert geometric > prior_only
    assert len(hand.s_true) == len(hand.s_pred["data-driven"]) == len(hand.s_pred["geometric"])
    # Table II: the density's mode (data-driven) and its mean; the mean has the smaller
    # expected squared error, so over the held-out trials its D_s is the smaller on average
    mode, mean = hand.s_pred["data-driven"], hand.s_pred["data-driven (mean)"]
    assert mean.shape == mode.shape and not np.allclose(mean, mode)
    squared = [np.mean(pose_errors(p, hand.s_true) ** 2) for p in (mean, mode)]
    assert squared[0] < squared[1]
    assert result.density is not None and result.density.density.min() >= 0
    # the test trials are the sealed ones (the campaign recorded none: the config's fraction)
    sealed = sealed_split(data, ValidationConfig().test_fraction)
    assert (result.n_train, result.n_test) == (sealed.train.size, sealed.test.size)
    assert hand.grasped.size == int(np.isin(sealed.test, np.flatnonzero(
        data.condition_rows(IN_HAND))).sum())
    # Table I's trivial row: the larger class of each condition's training trials
    train = sealed.train
    for condition, result_row in zip((IN_HAND, PLATFORM), result.conditions, strict=True):
        trained = data.subset(train)
        grasped = trained.grasped[trained.condition_rows(condition)]
        assert result_row.majority_grasped == (grasped.mean() >= 0.5)


def test_the_configured_classifier_is_the_fallback_when_cv_cannot_choose(
        tmp_path: Path) -> None:
    write_regrasp_campaign(tmp_path, "p", 200, seed=4, n_platform=60)
    data, _ = read_campaigns([tmp_path / "p"])
    config = ValidationConfig(c_mm=20.0, g_mm=14.0, hand_criterion="likelihood",
                              hand_per_coordinate=False)
    assert config.is_paper_classifier(IN_HAND) and not config.is_paper_classifier(PLATFORM)
    # three platform failures among the training trials: too few for 5 folds; the in-hand
    # variant is chosen by CV
    train = sealed_split(data, config.test_fraction).train
    platform_train = train[data.condition[train] == PLATFORM]
    failures = platform_train[~data.grasped[platform_train]]
    keep = np.ones(len(data), dtype=bool)
    keep[failures[3:]] = False
    result = validate(data.subset(keep), config, variants=CHEAP_VARIANTS)
    assert result.choices["platform"]["variant"] == "configured"
    assert result.config.platform_criterion == "posterior"  # the configured one, kept
    assert result.config.per_coordinate_min_class_trials == config.per_coordinate_min_class_trials
    platform = result.conditions[1]
    assert set(platform.p_grasped) == {"data-driven", "data-driven (III.B)", "geometric"}
    chosen = result.choices["in hand"]["options"]
    assert (result.config.hand_criterion, result.config.hand_per_coordinate) == (
        chosen["criterion"], chosen["per_coordinate"])


def test_report_command_writes_tables_and_figures(tmp_path: Path, capsys) -> None:
    write_regrasp_campaign(tmp_path, "r", 200, seed=3, n_platform=50)
    (mcap,) = (tmp_path / "r" / "trial_000007").glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:30])
    assert main(["r", "--bag-root", str(tmp_path), "--save-model", str(tmp_path / "m")]) == 0
    assert RegraspModels.load(tmp_path / "m").summary.trials_used == 249
    out = tmp_path / "r" / "report"
    for name in ("report.md", "summary.json", "fig5_calibration.png", "fig6_precision_recall.png",
                 "fig7_error_histogram.png", "fig8_error_cumulative.png", "fig9_density.png"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["table_i_accuracy"]) == {"in hand", "platform"}
    printed = capsys.readouterr()
    assert "trials: 249" in printed.out and "trial_000007" in printed.err
    # every number printed says its split
    lines = [line for line in printed.out.splitlines()
             if line.startswith(("[train-CV]", "[sealed test]"))]
    assert any(line.startswith("[train-CV] choice in hand") for line in lines)
    assert any(line.startswith("[sealed test] Table I  in hand") for line in lines)
    assert any("majority class" in line for line in lines)
    assert summary["splits"]["table_i_accuracy"] == "sealed test"
    assert summary["splits"]["choices"] == "train-CV"
    report = (out / "report.md").read_text()
    assert "## Table I: classification accuracy [sealed test]" in report
    assert "## Choices [train-CV]" in report


def test_report_command_fails_clearly_without_data(tmp_path: Path, capsys) -> None:
    assert main(["../x", "--bag-root", str(tmp_path)]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["empty", "--bag-root", str(tmp_path)]) == 1
    assert "cannot validate" in capsys.readouterr().err
    assert main(["absent", "--bag-root", str(tmp_path)]) == 1
    assert "no such campaign" in capsys.readouterr().err


def test_a_simulator_that_drops_cubes_is_scored_on_the_trials_it_predicts(tmp_path: Path) -> None:
    from regrasp_cell.regrasp.report import summarize

    write_regrasp_campaign(tmp_path, "sim", 150, seed=6)
    data, _ = read_campaigns([tmp_path / "sim"])

    def simulator(condition, s, a):
        grasped = (np.arange(len(s)) % 2).astype(float)
        s_next = np.where(grasped[:, None] > 0, s, np.nan)  # no s' where it dropped the cube
        return grasped, s_next

    result = validate(data, ValidationConfig(c_mm=20.0, g_mm=14.0), simulator,
                      variants=CHEAP_VARIANTS)
    hand = result.conditions[0]
    assert "simulation" in hand.p_grasped and "simulation" in hand.s_pred
    table = summarize(result.conditions)["table_ii_mean_pose_error_mm"]["in hand"]
    assert np.isfinite(table["simulation"]) and table["simulation"] > 0


def test_geometric_baseline_places_where_the_runner_places() -> None:
    import yaml

    from regrasp_cell.regrasp.report_cli import DEFAULT_CONFIG, load_config

    runner = yaml.safe_load((DEFAULT_CONFIG.parent / "regrasp.yaml").read_text())
    place_d_mm = runner["regrasp_runner"]["ros__parameters"]["place_d_mm"]
    assert load_config(None).c_mm == place_d_mm
