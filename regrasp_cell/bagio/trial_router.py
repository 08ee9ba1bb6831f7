"""Assigns recorded messages to trials by time, tolerating cross-topic delivery order.

Messages on different topics reach a recorder in no guaranteed order: data published just after
a trial's start event can be handled before it, data published just before its end event after
it, and data of the next trial before this trial's end event. So a message belongs to the trial
whose [start, end] interval holds its time (the header stamp when the type has one, else the
receive time). Messages wait in a bounded buffer until the end event of their trial fixes the
interval; an ended trial's bag then stays open for late messages until the caller flushes it
(the recorder node does so a fixed wall time after the end event).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path

from regrasp_cell.bagio.campaign import CampaignRecorder, TrialIndexRecord
from regrasp_cell.bagio.values import TopicSpec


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

    def __init__(self, root: Path | str, max_buffered: int = 10_000) -> None:
        self.root = Path(root)
        self.campaigns: dict[str, CampaignRecorder] = {}
        self._open: _Trial | None = None
        self._ending: list[_Trial] = []
        self._buffer: deque[tuple[TopicSpec, int, bytes]] = deque(maxlen=max_buffered)
        self.finished: list[TrialIndexRecord] = []
        self.dropped = 0

    def campaign(self, name: str) -> CampaignRecorder:
        if name not in self.campaigns:
            self.campaigns[name] = CampaignRecorder(self.root, name)
        return self.campaigns[name]

    def start(self, campaign: str, trial_id: int, start_ns: int, seed: int) -> None:
        """A trial began at `start_ns`; a trial still open without an end event is moved aside."""
        recorder = self.campaign(campaign)
        if self._open is not None:
            self._open.recorder.abort_trial(self._open.trial_id)
            self._open = None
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
        """Close ended trials (those ended at least `delay_s` before `now_s`; all when None)."""
        due = [
            t for t in self._ending if now_s is None or now_s - t.ended_at_s >= delay_s
        ]
        records = []
        for trial in due:
            self._ending.remove(trial)
            records.append(trial.recorder.end_trial(trial.trial_id, trial.outcome, trial.end_ns))
        self.finished.extend(records)
        return records

    @property
    def open_trial(self) -> tuple[str, int] | None:
        return None if self._open is None else (self._open.recorder.campaign, self._open.trial_id)

    def close(self) -> None:
        """Finish every ended trial; move an unfinished one aside."""
        self.flush()
        for recorder in self.campaigns.values():
            recorder.close()
        self._open = None
