"""The model bundle: trials read from bags, fitted, saved, loaded, queried."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from regrasp_cell.regrasp.dataset import IN_HAND, PLATFORM, read_campaigns
from regrasp_cell.regrasp.errors import FitError, NotFittedError
from regrasp_cell.regrasp.models import RegraspModels, choose_per_coordinate
from regrasp_cell.regrasp.synthetic import make_regrasp_data

from .regrasp_bags import write_regrasp_campaign


def test_dataset_reads_every_trial_of_the_campaigns(tmp_path: Path) -> None:
    write_regrasp_campaign(tmp_path, "a", 30, seed=1, n_platform=10)
    write_regrasp_campaign(tmp_path, "b", 20, seed=2)
    data, skipped = read_campaigns([tmp_path / "a", tmp_path / "b"])
    assert skipped == []
    assert len(data) == 60
    assert int(data.condition_rows(PLATFORM).sum()) == 10
    expected = make_regrasp_data(30, seed=1)
    hand = data.subset(data.condition_rows(IN_HAND) & (np.array(data.campaign) == "a"))
    np.testing.assert_allclose(hand.s, expected.s)
    np.testing.assert_array_equal(hand.grasped, expected.grasped)


def test_bundle_fits_saves_and_loads_with_identical_answers(tmp_path: Path) -> None:
    write_regrasp_campaign(tmp_path, "c", 200, seed=3, n_platform=60)
    data, _ = read_campaigns([tmp_path / "c"])
    models = RegraspModels(seed=0).fit(data)
    assert models.summary.trials_used == 260 and models.summary.platform_fitted
    assert len(models.summary.conditional_bandwidths_mm) == 3
    probe = make_regrasp_data(20, seed=99)
    p = models.p_grasped(IN_HAND, probe.s, probe.a)
    assert p.shape == (20,) and np.all((p >= 0) & (p <= 1))
    # informative: higher predicted probability where the true probability is higher
    assert np.corrcoef(p, probe.p_true)[0, 1] > 0.5
    mean, mode = models.s_next(probe.s, probe.a)
    assert mean.shape == mode.shape == (20, 3)
    # by default both classifiers: posterior log-loss, one bandwidth per coordinate where
    # both classes have 100 training trials, else where cross-validation prefers it
    assert models.in_hand.criterion == models.platform.criterion == "posterior"
    assert min(models.platform.class_counts_) < 100
    plat = data.subset(data.condition_rows(PLATFORM))
    assert models.platform.per_coordinate == choose_per_coordinate(
        plat.s, plat.a, plat.grasped, min_class_trials=100, seed=0, criterion="posterior",
        state=models.platform.state)
    lower = RegraspModels(per_coordinate_min_class_trials=5).fit(data)
    assert lower.platform.per_coordinate and lower.platform.bandwidth_.shape == (2, 6)
    assert lower.in_hand.per_coordinate and lower.in_hand.bandwidth_.shape == (2, 6)
    loaded = RegraspModels.load(models.save(tmp_path / "model"))
    assert (loaded.hand_criterion, loaded.platform_criterion) == ("posterior", "posterior")
    assert loaded.hand_per_coordinate and loaded.platform_per_coordinate
    assert loaded.platform.criterion == "posterior"
    assert loaded.in_hand.per_coordinate == models.in_hand.per_coordinate
    np.testing.assert_allclose(loaded.p_grasped(IN_HAND, probe.s, probe.a), p)
    np.testing.assert_allclose(loaded.p_grasped(PLATFORM, probe.s, probe.a),
                               models.p_grasped(PLATFORM, probe.s, probe.a))
    np.testing.assert_allclose(loaded.s_next(probe.s, probe.a)[0], mean)
    assert loaded.p_grasped(PLATFORM, probe.s, probe.a).shape == (20,)
    np.testing.assert_allclose(
        loaded.s_next(probe.s, probe.a, PLATFORM)[0], models.s_next(probe.s, probe.a, PLATFORM)[0]
    )


def test_bundle_criteria_are_checked_and_chosen(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="platform_criterion"):
        RegraspModels(platform_criterion="brier")
    with pytest.raises(ValueError, match="per_coordinate_min_class_trials"):
        RegraspModels(per_coordinate_min_class_trials=-1)
    write_regrasp_campaign(tmp_path, "e", 120, seed=5, n_platform=60)
    data, _ = read_campaigns([tmp_path / "e"])
    paper = RegraspModels(platform_criterion="likelihood", platform_per_coordinate=False).fit(
        data)
    ours = RegraspModels(platform_per_coordinate=False).fit(data)
    assert paper.platform.criterion == "likelihood" and paper.platform.bandwidth_.shape == (2, 2)
    assert not np.allclose(paper.platform.bandwidth_, ours.platform.bandwidth_)
    np.testing.assert_allclose(paper.in_hand.bandwidth_, ours.in_hand.bandwidth_)
    iii_b = RegraspModels(hand_criterion="likelihood", hand_per_coordinate=False).fit(data)
    assert iii_b.in_hand.criterion == "likelihood" and not iii_b.in_hand.per_coordinate
    assert iii_b.in_hand.bandwidth_.shape == (2, 2)
    # one condition's classifier alone is the bundle's and leaves the bundle as it was
    plat = data.subset(data.condition_rows(PLATFORM))
    alone = paper.fit_classifier(PLATFORM, plat)
    assert alone is not paper.platform and alone.criterion == "likelihood"
    np.testing.assert_allclose(alone.bandwidth_, paper.platform.bandwidth_)
    hand_rows = data.subset(data.condition_rows(IN_HAND))
    hand = iii_b.fit_classifier(IN_HAND, hand_rows)
    np.testing.assert_allclose(hand.bandwidth_, iii_b.in_hand.bandwidth_)
    np.testing.assert_allclose(iii_b.p_grasped(IN_HAND, hand_rows.s, hand_rows.a),
                               hand.predict_proba(hand_rows.s, hand_rows.a))


def test_fit_refuses_data_without_both_classes(tmp_path: Path) -> None:
    """Without a classifier a bundle answers nothing: FitError naming the counts (a bundle
    with one of the two: test_small_campaigns)."""
    write_regrasp_campaign(tmp_path, "d", 40, seed=4)
    data, _ = read_campaigns([tmp_path / "d"])
    n = int(data.grasped.sum())
    with pytest.raises(FitError, match=f"in-hand classifier not fitted: 0 failures and {n} "
                                       "successes among the training trials, needs at least 2"):
        RegraspModels().fit(data.subset(data.grasped))
    with pytest.raises(FitError, match="no in-hand trials"):
        RegraspModels().fit(data.subset(np.zeros(len(data), dtype=bool)))
    models = RegraspModels().fit(data)
    with pytest.raises(NotFittedError, match="platform classifier not fitted: no platform"):
        models.p_grasped(PLATFORM, data.s[:2], data.a[:2])
