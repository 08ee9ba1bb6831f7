"""Sealed test sets and train-only model choice for the regrasp evidence (issue 22).

A trial is a test trial when the hash of its seed falls below the campaign's declared test
fraction: the split is fixed before any trial runs (the runner records it in each trial's
start event), it is a pure function of the seed and the fraction (not of trial order,
sharding or which trials ended usable), and a reader can recompute it from the bags.

Every choice the report makes is made on the training trials only (validation.choose_classifier);
the test trials are scored once, after every model is fitted.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the runner imports this module: no dataset (bag reader) import at run time
    from .dataset import RegraspDataset

SPLIT_HASH = "sha256"
"""The hash of a trial's seed that places it (hashlib; the first 8 bytes as a fraction)."""

_SPLIT_PREFIX = b"regrasp-sealed-split:"
_NOTE = re.compile(r"sealed split: (train|test) \(test_fraction ([0-9.eE+-]+), (\w+) of the seed\)")

TRAIN_CV = "train-CV"
SEALED_TEST = "sealed test"
"""The split a reported number comes from: cross-validation inside the training trials, or
the sealed test trials scored once."""


def seed_fraction(seed: int) -> float:
    """The trial seed's position in [0, 1): its SHA-256 (first 8 bytes) over 2**64.

    Hand-written on hashlib because the split must not depend on numpy's generators, trial
    order or the number of shards: only on the seed."""
    if int(seed) < 0:
        raise ValueError(f"seed: expected a recorded trial seed >= 0, got {seed}")
    digest = hashlib.sha256(_SPLIT_PREFIX + str(int(seed)).encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def check_fraction(test_fraction: float) -> float:
    if not 0.0 < float(test_fraction) < 1.0:
        raise ValueError(f"test_fraction: expected in (0, 1), got {test_fraction}")
    return float(test_fraction)


def is_test(seed: int, test_fraction: float) -> bool:
    """Whether the trial of this seed belongs to the sealed test set."""
    return seed_fraction(seed) < check_fraction(test_fraction)


def split_note(seed: int, test_fraction: float) -> str:
    """The text the runner records in a trial's start event (parse_split_note reads it)."""
    side = "test" if is_test(seed, test_fraction) else "train"
    return f"sealed split: {side} (test_fraction {test_fraction:g}, {SPLIT_HASH} of the seed)"


def parse_split_note(text: str) -> tuple[bool, float] | None:
    """(is test, declared test fraction) from a start event's reason; None without a note."""
    found = _NOTE.search(text or "")
    if found is None:
        return None
    if found.group(3) != SPLIT_HASH:
        raise ValueError(f"sealed split: unknown hash {found.group(3)!r} in {text!r}")
    return found.group(1) == "test", float(found.group(2))


@dataclass(frozen=True)
class SealedSplit:
    """Train and test rows of a dataset, and where the test fraction was declared."""

    train: np.ndarray
    test: np.ndarray
    test_fraction: float
    source: str
    """"recorded at campaign start" (every trial's start event) or "report config" (a campaign
    recorded before the split existed: the fraction comes from the report's config)."""

    def to_dict(self) -> dict:
        return {"test_fraction": self.test_fraction, "hash": SPLIT_HASH, "source": self.source,
                "train_trials": int(self.train.size), "test_trials": int(self.test.size)}


RECORDED = "recorded at campaign start"
FROM_CONFIG = "report config (not recorded by this campaign)"


def sealed_split(data: RegraspDataset, config_fraction: float) -> SealedSplit:
    """The sealed split of `data` by its trial seeds.

    The fraction is the one the campaign recorded (data.declared_test_fraction, NaN where a
    trial recorded none); trials of one report must agree on it.  Without any recorded
    fraction the report's `config_fraction` is used and the split says so.  ValueError when
    recorded fractions differ, or a trial's recorded side differs from its seed's hash."""
    recorded = data.declared_test_fraction[np.isfinite(data.declared_test_fraction)]
    if recorded.size:
        fractions = np.unique(recorded)
        if fractions.size > 1 or recorded.size < len(data):
            raise ValueError(
                f"test_fraction: the campaigns record different sealed test fractions "
                f"({', '.join(f'{f:g}' for f in fractions)}"
                f"{', and none for some trials' if recorded.size < len(data) else ''}); "
                f"report them separately")
        fraction, source = float(fractions[0]), RECORDED
    else:
        fraction, source = check_fraction(config_fraction), FROM_CONFIG
    test = np.array([is_test(int(s), fraction) for s in data.seed], dtype=bool)
    known = np.isfinite(data.declared_test_fraction)
    if np.any(test[known] != data.recorded_test[known]):
        bad = np.flatnonzero(known & (test != data.recorded_test))
        raise ValueError(f"sealed split: trials {data.trial_id[bad][:5].tolist()} recorded a "
                         f"side their seed's {SPLIT_HASH} does not give")
    return SealedSplit(np.flatnonzero(~test), np.flatnonzero(test), fraction, source)
