"""Assigns recorded messages to trials by time, tolerating cross-topic delivery order.

Messages on different topics reach a recorder in no guaranteed order: data published just after
a trial's start event can be handled before it, data published just before its end event after
it, and data of the next trial before this trial's end event. So a message belongs to the trial
whose [start, end] interval holds its time (the header stamp when the type has one, else the
receive time). Messages wait in a bounded buffer until the end event of their trial fixes the
interval; an ended trial's bag then stays open for late messages until the caller flushes it
(the recorder node does so a fixed wall time after the end event).

A write the storage refuses (an OSError: EPERM, ENOSPC, a read-only folder) stops the
recording of that campaign: its open and ending trials are dropped unwritten (a restarted
recorder moves their unfinished bags aside), a `BagStorageError` names the path, and the
campaign's trials are refused with it until `retry` is called. Finished bags and the index
are not touched again, so they stay readable and the campaign resumable.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from regrasp_cell.bagio.campaign import CampaignRecorder, TrialIndexRecord
from regrasp_cell.bagio.errors import BagStorageError
from regrasp_cell.bagio.values import TopicSpec
from regrasp_cell.bagio.writer import TimeBase


@dataclass
class _Trial:
    recorder: CampaignRecorder
    trial_id: int
    start_ns: int
    end_ns: int | None = None
    outcome: str = ""
    ended_at_s: float = 0.0


class TrialRouter:
    """Routes (topic, time, CDR) messages into the per-trial bags of campaign folders."""

    def __init__(self, root: Path | str, max_buffered: int = 10_000,
                 time_base: TimeBase | None = None) -> None:
        self.root = Path(root)
        self.time_base = time_base
        self.campaigns: dict[str, CampaignRecorder] = {}
        self._open: _Trial | None = None
        self._ending: list[_Trial] = []
        self._buffer: deque[tuple[TopicSpec, int, bytes]] = deque(maxlen=max_buffered)
        self.finished: list[TrialIndexRecord] = []
        self.dropped = 0
        self.failed: dict[str, BagStorageError] = {}  # campaigns whose storage refused a write

    @contextmanager
    def _storage(self, campaign: str) -> Iterator[None]:
        """Turn an OSError of `campaign`'s storage into its failure (see the module docstring)."""
        try:
            yield
        except OSError as error:
            path = error.filename or (self.root / campaign)
            failure = BagStorageError(campaign, os.fspath(path),
                                      error.strerror or type(error).__name__)
            self.failed[campaign] = failure
            self.campaigns.pop(campaign, None)
            if self._open is not None and self._open.recorder.campaign == campaign:
                self._open = None
            self._ending = [t for t in self._ending if t.recorder.campaign != campaign]
            raise failure from error

    def campaign(self, name: str) -> CampaignRecorder:
        """The campaign's recorder (opening it recovers its folder); BagStorageError when its
        storage failed."""
        if name in self.failed:
            raise self.failed[name]
        if name not in self.campaigns:
            with self._storage(name):
                self.campaigns[name] = CampaignRecorder(self.root, name, self.time_base)
        return self.campaigns[name]

    def retry(self, name: str) -> None:
        """Forget a campaign's storage failure: its next use opens (and recovers) it again."""
        self.failed.pop(name, None)

    def pending(self, campaign: str) -> list[int]:
        """The campaign's trials that are open or ended with their bags not closed yet."""
        trials = [*self._ending, *([self._open] if self._open is not None else [])]
        return sorted(t.trial_id for t in trials if t.recorder.campaign == campaign)

    def start(self, campaign: str, trial_id: int, start_ns: int, seed: int) -> None:
        """A trial began at `start_ns`; a trial still open without an end event is moved aside."""
        recorder = self.campaign(campaign)
        if self._open is not None:
            previous, self._open = self._open, None
            with self._storage(previous.recorder.campaign):
                previous.recorder.abort_trial(previous.trial_id)
        with self._storage(campaign):
            recorder.begin_trial(trial_id, start_ns, seed)
        self._open = _Trial(recorder, trial_id, start_ns)

    def end(self, campaign: str, trial_id: int, outcome: str, end_ns: int, now_s: float) -> bool:
        """The open trial ended at `end_ns` (wall time `now_s`); False if it is not the open one.

        Buffered messages inside its interval are written to its bag; older ones that no ended
        trial claims are dropped; newer ones stay buffered for the next trial.
        """
        trial = self._open
        if trial is None or trial.recorder.campaign != campaign or trial.trial_id != trial_id:
            return False
        trial.end_ns, trial.outcome, trial.ended_at_s = end_ns, outcome, now_s
        self._ending.append(trial)
        self._open = None
        kept: deque[tuple[TopicSpec, int, bytes]] = deque(maxlen=self._buffer.maxlen)
        for spec, time_ns, cdr in self._buffer:
            if time_ns > end_ns:
                kept.append((spec, time_ns, cdr))
            elif not self._write_to_ended(spec, time_ns, cdr):
                self.dropped += 1
        self._buffer = kept
        return True

    def _write_to_ended(self, spec: TopicSpec, time_ns: int, cdr: bytes) -> bool:
        for trial in self._ending:
            if trial.start_ns <= time_ns <= trial.end_ns:
                with self._storage(trial.recorder.campaign):
                    trial.recorder.write(trial.trial_id, spec, time_ns, cdr)
                return True
        return False

    def write(self, spec: TopicSpec, time_ns: int, cdr: bytes) -> None:
        """Record a message stamped `time_ns` into its ended trial, or buffer it."""
        if self._write_to_ended(spec, time_ns, cdr):
            return
        if len(self._buffer) == self._buffer.maxlen:
            self.dropped += 1
        self._buffer.append((spec, time_ns, bytes(cdr)))

    def flush(self, now_s: float | None = None, delay_s: float = 0.0) -> list[TrialIndexRecord]:
        """Close ended trials (those ended at least `delay_s` before `now_s`; all when None).

        A campaign whose storage fails here stops (the others' trials are still closed); the
        first such failure is raised once all are done."""
        due = [
            t for t in self._ending if now_s is None or now_s - t.ended_at_s >= delay_s
        ]
        records = []
        failure: BagStorageError | None = None
        for trial in due:
            if trial not in self._ending:  # dropped by an earlier failure of its campaign
                continue
            self._ending.remove(trial)
            try:
                with self._storage(trial.recorder.campaign):
                    records.append(
                        trial.recorder.end_trial(trial.trial_id, trial.outcome, trial.end_ns))
            except BagStorageError as error:
                failure = failure or error
        self.finished.extend(records)
        if failure is not None:
            raise failure
        return records

    @property
    def open_trial(self) -> tuple[str, int] | None:
        return None if self._open is None else (self._open.recorder.campaign, self._open.trial_id)

    def close(self) -> None:
        """Finish every ended trial; move an unfinished one aside. The first storage failure
        is raised once every campaign is done."""
        failure: BagStorageError | None = None
        try:
            self.flush()
        except BagStorageError as error:
            failure = error
        self._open = None
        for recorder in list(self.campaigns.values()):
            try:
                with self._storage(recorder.campaign):
                    recorder.close()
            except BagStorageError as error:
                failure = failure or error
        if failure is not None:
            raise failure
