"""The sealed test set: a pure function of the trial seeds, recorded at campaign start, and the
report's choices made without the test trials."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from regrasp_cell.regrasp.dataset import IN_HAND, PLATFORM, concatenate, read_campaigns
from regrasp_cell.regrasp.sealed import (
    FROM_CONFIG,
    RECORDED,
    is_test,
    parse_split_note,
    sealed_split,
    seed_fraction,
    split_note,
)
from regrasp_cell.regrasp.validation import ValidationConfig, chosen_config, validate

from .regrasp_bags import CHEAP_VARIANTS, small_campaign, write_dataset_campaign

FAST = {"n_test": 1000, "seed": 0}
CHEAP = CHEAP_VARIANTS
SEED_0_FRACTION = 0.5579362881320644
"""seed_fraction(0) when the split was introduced: a changed hash would move every trial."""


def _test_seeds(data, fraction: float = 0.3) -> set[int]:
    split = sealed_split(data, fraction)
    return {int(s) for s in data.seed[split.test]}


def test_the_split_is_a_function_of_the_seed_and_the_fraction_only() -> None:
    seeds = np.arange(5000)
    test = np.array([is_test(s, 0.3) for s in seeds])
    # the hash spreads seeds evenly: 30 % +- 3 sigma of a binomial of 5000
    assert abs(test.mean() - 0.3) < 3 * np.sqrt(0.3 * 0.7 / 5000)
    # stable across runs and versions: the documented digest, recomputed here by hand
    for s in (0, 1, 1000000):
        digest = hashlib.sha256(b"regrasp-sealed-split:" + str(s).encode()).digest()
        assert seed_fraction(s) == int.from_bytes(digest[:8], "big") / 2.0**64
    assert seed_fraction(0) == pytest.approx(SEED_0_FRACTION, abs=1e-15)
    # a larger fraction only adds test trials
    assert all(is_test(s, 0.5) for s in seeds[test])
    with pytest.raises(ValueError, match="test_fraction"):
        is_test(3, 1.0)
    with pytest.raises(ValueError, match="seed"):
        seed_fraction(-1)


def test_the_split_does_not_depend_on_trial_order_or_sharding() -> None:
    data = small_campaign(300, [True, False] * 40, seed=3)
    whole = _test_seeds(data)
    reversed_rows = data.subset(np.arange(len(data))[::-1])
    assert _test_seeds(reversed_rows) == whole
    # two shards (every other trial id), read as two campaigns and concatenated
    shards = concatenate([data.subset(np.arange(k, len(data), 2)) for k in (1, 0)])
    assert _test_seeds(shards) == whole
    # dropping trials (unusable ones) never moves another trial across the split
    kept = data.subset(np.arange(len(data)) % 7 != 0)
    assert _test_seeds(kept) == whole & {int(s) for s in kept.seed}
    assert 0 < len(whole) < len(data)


def test_the_recorded_split_is_read_back_and_checked() -> None:
    note = split_note(42, 0.25)
    assert parse_split_note(f"seed 42; {note}") == (is_test(42, 0.25), 0.25)
    assert parse_split_note("seed 42") is None
    data = small_campaign(60, seed=1)
    assert sealed_split(data, 0.3).source == FROM_CONFIG
    data.declared_test_fraction = np.full(len(data), 0.25)
    data.recorded_test = np.array([is_test(int(s), 0.25) for s in data.seed])
    split = sealed_split(data, 0.3)  # the recorded fraction wins over the report's config
    assert split.source == RECORDED and split.test_fraction == 0.25
    assert set(split.test) == set(np.flatnonzero(data.recorded_test))
    data.recorded_test[0] = not data.recorded_test[0]
    with pytest.raises(ValueError, match="recorded a side"):
        sealed_split(data, 0.3)
    data.recorded_test[0] = not data.recorded_test[0]
    data.declared_test_fraction[1] = 0.5
    with pytest.raises(ValueError, match="different sealed test fractions"):
        sealed_split(data, 0.3)


def test_trials_without_a_recorded_seed_cannot_be_split() -> None:
    data = small_campaign(20, seed=1)
    data.seed = np.full(len(data), -1)
    with pytest.raises(ValueError, match="seed"):
        sealed_split(data, 0.3)


def test_choices_and_fits_never_read_the_test_trials() -> None:
    data = small_campaign(120, [bool(k % 3) for k in range(60)], seed=4)
    config = ValidationConfig(**FAST, c_mm=20.0, g_mm=14.0)
    split = sealed_split(data, config.test_fraction)
    poisoned = data.subset(np.arange(len(data)))
    # poison the test trials: flip every outcome, scramble their states and s'
    rng = np.random.default_rng(9)
    poisoned.grasped[split.test] = ~poisoned.grasped[split.test]
    poisoned.s_next[split.test] = rng.normal(0, 50, (split.test.size, 3))
    poisoned.s[split.test, :2] += rng.normal(0, 10, (split.test.size, 2))
    clean = validate(data, config, variants=CHEAP)
    dirty = validate(poisoned, config, variants=CHEAP)
    assert clean.choices == dirty.choices and clean.config == dirty.config
    for key in ("in_hand", "platform"):
        np.testing.assert_array_equal(np.ravel(getattr(clean.models, key).bandwidth_),
                                      np.ravel(getattr(dirty.models, key).bandwidth_))
    np.testing.assert_array_equal(clean.models.conditional.bandwidth_,
                                  dirty.models.conditional.bandwidth_)
    assert [c.majority_grasped for c in clean.conditions] == [
        c.majority_grasped for c in dirty.conditions]
    # ... while the test outcomes do reach the scores
    assert not np.array_equal(clean.conditions[0].grasped, dirty.conditions[0].grasped)
    # poisoning the training trials instead does change what is chosen
    flipped = data.subset(np.arange(len(data)))
    flipped.s[split.train, :2] += rng.normal(0, 10, (split.train.size, 2))
    trained = flipped.subset(split.train)
    assert chosen_config(trained, config, CHEAP)[1] != clean.choices


def test_choices_are_made_per_condition_by_cross_validation() -> None:
    data = small_campaign(120, [bool(k % 3) for k in range(60)], seed=4)
    config = ValidationConfig(**FAST)
    result = validate(data, config, variants=CHEAP)
    for name, condition in (("in hand", IN_HAND), ("platform", PLATFORM)):
        choice = result.choices[name]
        assert choice["split"] == "train-CV" and choice["folds"] == 5
        losses = choice["cv_log_loss"]
        assert choice["variant"] == min(losses, key=losses.get)
        prefix = "hand" if condition == IN_HAND else "platform"
        assert getattr(result.config, f"{prefix}_criterion") == choice["options"]["criterion"]
        rows = data.subset(result.split.train)
        assert choice["trials"] == int(rows.condition_rows(condition).sum())
    # too few failures for 5 folds: the configured variant is kept, and the report says so
    few = small_campaign(100, [True] * 30 + [False] * 3, seed=5)
    result = validate(few, ValidationConfig(**FAST), variants=CHEAP)
    assert result.choices["platform"]["variant"] == "configured"
    assert "configured variant is kept" in result.choices["platform"]["reason"]


def test_a_reader_recomputes_the_split_the_campaign_recorded(tmp_path) -> None:
    data = small_campaign(40, [True, False] * 5, seed=2)
    reasons = [f"seed {k}; {split_note(k, 0.4)}" for k in range(len(data))]
    write_dataset_campaign(tmp_path, "recorded", data, start_reasons=reasons)
    read, _ = read_campaigns([tmp_path / "recorded"])
    np.testing.assert_array_equal(read.seed, np.arange(len(data)))
    assert np.all(read.declared_test_fraction == 0.4)
    split = sealed_split(read, 0.3)  # the recorded 0.4, not the report's 0.3
    assert split.source == RECORDED and split.test_fraction == 0.4
    assert set(split.test) == {k for k in range(len(data)) if is_test(k, 0.4)}
    # a bag whose recorded side was tampered with is refused
    reasons[int(split.test[0])] = reasons[int(split.test[0])].replace(": test", ": train")
    write_dataset_campaign(tmp_path, "tampered", data, start_reasons=reasons)
    tampered, _ = read_campaigns([tmp_path / "tampered"])
    with pytest.raises(ValueError, match="recorded a side"):
        sealed_split(tampered, 0.3)
    # an older campaign without start events: the report's fraction, and the report says so
    write_dataset_campaign(tmp_path, "old", data)
    old, _ = read_campaigns([tmp_path / "old"])
    assert sealed_split(old, 0.3).source == FROM_CONFIG
