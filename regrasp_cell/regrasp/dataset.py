"""Regrasp trials as arrays for fitting, read from recorded campaigns (RegraspTrial messages)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from regrasp_cell.bagio import read_campaign

from .records import USABLE_OUTCOMES, Condition
from .sealed import parse_split_note

TRIALS_TOPIC = "/regrasp/trials"
EVENTS_TOPIC = "/trial_events"
"""The runner's TrialEvents; a trial's TRIAL_STARTED reason records its sealed split."""
TRIAL_STARTED = 0
"""TrialEvent.TRIAL_STARTED (regrasp_cell_interfaces/msg/TrialEvent)."""
IN_HAND = int(Condition.IN_HAND)
PLATFORM = int(Condition.PLATFORM)
"""The conditions as the dataset's `condition` array holds them."""


@dataclass
class RegraspDataset:
    """Trials of both conditions; units of paper 000 (mm, rad)."""

    condition: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    grasped: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    s_next: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    s_next_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    s_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    s_next_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    s_next_true_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    trial_id: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    campaign: list[str] = field(default_factory=list)
    outcome: list[str] = field(default_factory=list)
    seed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Each trial's recorded seed (-1: not known), which places it in the sealed split."""
    declared_test_fraction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The sealed test fraction the trial's start event recorded (NaN: none recorded)."""
    recorded_test: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """Whether the start event recorded the trial as a test trial (False where none)."""

    def __post_init__(self) -> None:
        n = len(self.condition)
        if n and not len(self.seed):  # built in memory without seeds or recorded splits
            self.seed = np.full(n, -1, dtype=np.int64)
        if n and not len(self.declared_test_fraction):
            self.declared_test_fraction = np.full(n, np.nan)
        if n and not len(self.recorded_test):
            self.recorded_test = np.zeros(n, dtype=bool)

    def __len__(self) -> int:
        return len(self.condition)

    def subset(self, rows: np.ndarray) -> RegraspDataset:
        """The trials at `rows` (indices or a boolean mask)."""
        idx = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows)
        return RegraspDataset(
            **{
                name: (
                    [getattr(self, name)[i] for i in idx]
                    if isinstance(getattr(self, name), list)
                    else getattr(self, name)[idx]
                )
                for name in self.__dataclass_fields__
            }
        )

    def condition_rows(self, condition: int) -> np.ndarray:
        return self.condition == condition


def dataset_from_records(records: Iterable[object], campaign: str = "",
                         splits: dict[int, tuple[bool, float]] | None = None) -> RegraspDataset:
    """Arrays from RegraspTrial messages (rclpy or rosbags objects with the same fields);
    `splits`: trial id -> (recorded as test, declared test fraction) from the start events."""
    rows = list(records)
    if not rows:
        return RegraspDataset()
    splits = splits or {}
    recorded = [splits.get(int(r.trial_id)) for r in rows]

    def vec(name: str) -> np.ndarray:
        return np.array([np.asarray(getattr(r, name), dtype=float) for r in rows]).reshape(-1, 3)

    return RegraspDataset(
        condition=np.array([int(r.condition) for r in rows]),
        s=vec("s"),
        a=vec("a"),
        grasped=np.array([bool(r.grasped) for r in rows]),
        s_next=vec("s_next"),
        s_next_valid=np.array([bool(r.s_next_valid) for r in rows]),
        s_true=vec("s_true"),
        s_next_true=vec("s_next_true"),
        s_next_true_valid=np.array([bool(r.s_next_true_valid) for r in rows]),
        trial_id=np.array([int(r.trial_id) for r in rows]),
        campaign=[str(getattr(r, "campaign", "") or campaign) for r in rows],
        outcome=[str(r.outcome) for r in rows],
        seed=np.array([int(r.seed) for r in rows], dtype=np.int64),
        declared_test_fraction=np.array([np.nan if s is None else s[1] for s in recorded]),
        recorded_test=np.array([s is not None and s[0] for s in recorded], dtype=bool),
    )


def recorded_splits(trials: Iterable[object]) -> dict[int, tuple[bool, float]]:
    """Trial id -> (test, declared test fraction) from each trial's TRIAL_STARTED event
    (bagio TrialRecord objects); trials recorded before the split existed have none."""
    out = {}
    for trial in trials:
        for m in trial.messages.get(EVENTS_TOPIC, []):
            if int(m.msg.kind) == TRIAL_STARTED:
                note = parse_split_note(str(m.msg.reason))
                if note is not None:
                    out[int(trial.trial_id)] = note
    return out


def concatenate(parts: Iterable[RegraspDataset]) -> RegraspDataset:
    parts = [p for p in parts if len(p)]
    if not parts:
        return RegraspDataset()
    out = {}
    for name in RegraspDataset.__dataclass_fields__:
        values = [getattr(p, name) for p in parts]
        out[name] = (
            [v for part in values for v in part]
            if isinstance(values[0], list)
            else np.concatenate(values)
        )
    return RegraspDataset(**out)


def read_campaigns(folders: Iterable[Path | str]) -> tuple[RegraspDataset, list[str]]:
    """All recorded regrasp trials of the campaign folders, and a note per skipped bag.

    Trials with an outcome outside USABLE_OUTCOMES, or whose measured state is not finite, are
    left out.
    """
    parts, skipped = [], []
    for folder in folders:
        read = read_campaign(folder, topics=[TRIALS_TOPIC, EVENTS_TOPIC])
        skipped += read.skipped
        records = [m.msg for t in read.trials for m in t.messages.get(TRIALS_TOPIC, [])]
        parts.append(dataset_from_records(records, Path(folder).name,
                                          recorded_splits(read.trials)))
    data = concatenate(parts)
    if len(data):
        usable = (
            np.all(np.isfinite(data.s), axis=1)
            & np.all(np.isfinite(data.a), axis=1)
            & np.array([o in USABLE_OUTCOMES for o in data.outcome])
        )
        data = data.subset(usable)
    return data, skipped
