"""One campaign engine for every cell: start, resume, the state-machine loop, the stop rules.

A cell's trial logic (`TrialLogic`) brings its state machine, one async handler per state and
its records; `CampaignRunner` does the rest, the same way for every cell: asks the recorder
where the campaign stands (resume), settles what a killed runner left running, runs the
machine (each handler returns the trigger to fire; a `StepFailed` ends the trial with its
outcome and sends the machine to the failure trigger), opens a trial whenever the machine
enters the logic's begin state, closes it in the record state (the logic publishes its record,
the engine its TRIAL_ENDED event, checks the recorder holds the trial, counts and progress),
runs a trial the recorder lost again under its id, ends the campaign after
`max_consecutive_failures` failed trials in a row or when the recorder cannot record, and
publishes status and events.

A lab controls a running campaign between trials (`pause`, `resume`, `stop`, see `Control`): a
pause lets the trial in flight finish and holds before the next one opens; a stop lets it
finish and ends the campaign there, complete (so its index resumes at the next trial).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Awaitable, Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from enum import Enum, StrEnum
from typing import Generic, Protocol, TypeVar

from tqdm import tqdm

from regrasp_cell.campaign.errors import FAULT_OUTCOME, StepFailed
from regrasp_cell.campaign.ports import CampaignLog, CampaignStatus, Clock, EventKind, TrialEvent
from regrasp_cell.fsm.machine import Machine, Snapshot, Transition

S = TypeVar("S", bound=Enum)
T = TypeVar("T", bound=Enum)

Handler = Callable[[], Awaitable[tuple[T, str]]]

PAUSE_POLL_S = 0.1
"""How often a paused campaign looks for a resume or a stop (the `idle` wait's default)."""
PAUSED_STATE = "PAUSED"
"""The status state of a campaign held between trials."""


class Control(StrEnum):
    """What a lab asked of a running campaign; pausing and stopping take effect between
    trials."""

    RUNNING = "running"
    PAUSING = "pausing"  # the trial in flight finishes, then the campaign holds
    PAUSED = "paused"  # held between trials until a resume or a stop
    STOPPING = "stopping"  # the trial in flight finishes, then the campaign ends


@dataclass(frozen=True)
class ControlAnswer:
    """A control request's answer: refused (accepted False) once the campaign has ended or
    when it is stopping, with a message saying why or what happens now."""

    accepted: bool
    message: str


@dataclass
class Trial:
    """What every cell's trial carries; a cell's trial type adds its own fields."""

    trial_id: int
    seed: int
    started_ns: int
    started_wall_s: float = field(default_factory=time.monotonic)
    outcome: str = ""
    reason: str = ""
    failed: bool = False  # a step failed: the trial counts towards the failures in a row


@dataclass(frozen=True)
class Roles(Generic[S, T]):
    """Which of a cell's states and triggers the engine drives."""

    idle: S  # the machine's initial state
    begin: S  # entering it opens the next trial (when there is one)
    record: S  # the engine's handler: the trial's record, then next or abort
    finished: S
    start: T  # idle -> begin
    failed: T  # fired when a handler raises StepFailed
    next: T  # record -> begin
    abort: T  # record -> finished: too many failures in a row

    def recovery_transitions(self, failing: Iterable[S], recover: S, recovered: T
                             ) -> tuple[Transition[S, T], ...]:
        """The transitions around the engine's states that a cell with a recovery state has:
        `failed` from each failing state to `recover`, `recover` to `record` (recovered or
        failed again), `record` to `begin` (`next`) or `finished` (`abort`)."""
        return (*(Transition(s, self.failed, recover) for s in failing),
                Transition(recover, recovered, self.record),
                Transition(recover, self.failed, self.record),
                Transition(self.record, self.next, self.begin),
                Transition(self.record, self.abort, self.finished))


class TrialLogic(Protocol[S, T]):
    """A cell's own part of a campaign (see `regrasp_cell.regrasp.trials` for one).

    Optional: `async def resume(self, next_trial_id: int) -> None`, awaited once the recorder
    has answered and the drivers are settled, before the first trial, for a logic whose next
    trials depend on the recorded ones (a StepFailed there: the campaign cannot start). A logic
    whose trials depend on the ones before them refuses `shards` > 1 in its config (as
    `GraspDropConfig` does), so `cell --shards` refuses it before anything starts."""

    roles: Roles[S, T]
    failure_outcome: str  # a StepFailed without an outcome ends its trial with this one
    unit: str  # what the progress bar counts ("trial", "run")
    trial: Trial | None  # the open trial (None between trials; the engine clears it)

    def machine(self) -> Machine[S, T]: ...

    def handlers(self) -> Mapping[S, Handler]:
        """One handler per state except idle, record and finished."""
        ...

    def planned(self) -> int:
        """Trials in the campaign (0: not known in advance); the progress bar's total."""
        ...

    def open_trial(self, trial_id: int) -> Trial | None:
        """Open trial `trial_id` (it becomes `trial`) with the reason of its start event;
        None when the campaign has no such trial (it is complete)."""
        ...

    def start_reason(self, trial: Trial) -> str: ...

    async def close_trial(self, trial: Trial) -> None:
        """Publish the trial's record and note what the next trial needs."""
        ...

    def counts_as_failure(self, trial: Trial) -> bool: ...

    def status_message(self) -> str: ...

    def progress_note(self) -> str: ...


@dataclass(frozen=True)
class ShardSlice:
    """The trials one shard of a campaign runs: the ids `offset`, `offset + count`,
    `offset + 2 count`, ... (one shard: every id). Trial ids, and the seeds drawn from them,
    stay those of the unsharded campaign."""

    offset: int = 0
    count: int = 1

    def __post_init__(self) -> None:
        if self.count < 1 or not 0 <= self.offset < self.count:
            raise ValueError(f"parameters 'shard' ({self.offset}) and 'shards' ({self.count}): "
                             "needs 0 <= shard < shards")

    def first_at_or_after(self, trial_id: int) -> int:
        """The shard's first trial id not below `trial_id`."""
        return trial_id + (self.offset - trial_id) % self.count

    def after(self, trial_id: int) -> int:
        return self.first_at_or_after(trial_id + 1)


@dataclass(frozen=True)
class CampaignSettings:
    cell: str
    campaign: str
    max_consecutive_failures: int
    show_progress: bool = True
    max_consecutive_faults: int = 2
    shard: ShardSlice = field(default_factory=ShardSlice)


@dataclass(frozen=True)
class CampaignResult:
    """How a campaign ended: `complete` False when it could not start or was aborted."""

    complete: bool
    reason: str
    trials_done: int
    outcomes: Mapping[str, int]
    stopped: bool = False  # ended by a stop request, complete up to its last trial


class CampaignRunner(Generic[S, T]):
    """Runs one campaign of `logic` over `log` (recorder and events) and `clock`.

    `idle` is awaited again and again while the campaign is paused (the ROS node gives a wall
    clock sleep, so a paused cell does not wait on a clock that may stand still); by default
    the clock's sleep of PAUSE_POLL_S."""

    def __init__(self, logic: TrialLogic[S, T], log: CampaignLog, clock: Clock,
                 settings: CampaignSettings,
                 idle: Callable[[], Awaitable[None]] | None = None) -> None:
        self.logic = logic
        self.log = log
        self.clock = clock
        self.settings = settings
        self.machine = logic.machine()
        self.machine.on_enter_any(self._on_enter)
        self._handlers: dict[S, Handler] = dict(logic.handlers())
        self._handlers[logic.roles.record] = self._record
        missing = set(self.machine.states()) - set(self._handlers) - {
            logic.roles.idle, logic.roles.finished}
        if missing:
            raise ValueError(f"no handler for {sorted(s.name for s in missing)}")
        self.next_trial_id: int | None = None
        self.trials_done = 0  # this session
        self.outcomes: dict[str, int] = {}
        self.last_outcome = ""
        self.failures_in_row = 0
        self.faults_in_row = 0
        self.finish_reason = ""
        self.result: CampaignResult | None = None
        self._started_wall: float | None = None
        self._progress: tqdm | None = None
        self.control = Control.RUNNING
        self._closing: Trial | None = None  # the trial being recorded (no longer `logic.trial`)
        self._idle = idle or (lambda: self.clock.sleep(PAUSE_POLL_S))

    # ------------------------------------------------------------------ control
    def pause(self) -> ControlAnswer:
        """Hold the campaign before its next trial (the one in flight finishes)."""
        refused = self._refused()
        if refused is not None:
            return refused
        if self.control is Control.RUNNING:
            self.control = Control.PAUSING
            self.publish_status()
        return ControlAnswer(True, self._control_note())

    def resume(self) -> ControlAnswer:
        """Go on with a paused (or pausing) campaign."""
        refused = self._refused()
        if refused is not None:
            return refused
        if self.control in (Control.PAUSING, Control.PAUSED):
            self.control = Control.RUNNING
            self.log.info(f"campaign {self.settings.campaign} resumed")
            self.publish_status()
        return ControlAnswer(True, self._control_note())

    def stop(self) -> ControlAnswer:
        """End the campaign once the trial in flight is recorded (at once when paused)."""
        if self.result is not None:
            return ControlAnswer(False, f"the campaign has ended ({self.result.reason})")
        if self.control is not Control.STOPPING:
            self.control = Control.STOPPING
            self.log.info(f"campaign {self.settings.campaign}: stop requested")
            self.publish_status()
        return ControlAnswer(True, self._control_note())

    def _refused(self) -> ControlAnswer | None:
        if self.result is not None:
            return ControlAnswer(False, f"the campaign has ended ({self.result.reason})")
        if self.control is Control.STOPPING:
            return ControlAnswer(False, self._control_note())
        return None

    def _control_note(self) -> str:
        """Where the campaign stands for a lab: the status message's first part."""
        trial = self.logic.trial or self._closing
        after = f" after {self.logic.unit} {trial.trial_id}" if trial is not None else ""
        return {
            Control.RUNNING: "running",
            Control.PAUSING: f"pausing{after}",
            Control.PAUSED: f"paused before {self.logic.unit} {self.next_trial_id or 0}",
            Control.STOPPING: f"stopping{after}",
        }[self.control]

    async def _hold(self) -> bool:
        """Between trials: hold while paused; False when the campaign is to stop here."""
        self._closing = None
        if self.control is Control.PAUSING:
            self.control = Control.PAUSED
            self.log.info(f"campaign {self.settings.campaign}: {self._control_note()}")
            self.publish_status()
            while self.control is Control.PAUSED:
                await self._idle()
        return self.control is not Control.STOPPING

    def _stop_reason(self) -> str:
        return f"stopped on request before {self.logic.unit} {self.next_trial_id or 0}"

    def show_progress(self, show: bool) -> None:
        """Turn the progress bar on or off while the campaign runs (a runtime parameter)."""
        self.settings = replace(self.settings, show_progress=show)
        if self._progress is not None:
            self._progress.close()
            self._progress = self._progress_bar()

    def _progress_bar(self) -> tqdm:
        planned, done = self.logic.planned(), self.next_trial_id or 0
        return tqdm(
            total=planned or None, initial=min(done, planned or done),
            desc=f"campaign {self.settings.campaign}", unit=self.logic.unit,
            disable=not self.settings.show_progress, file=sys.stderr)

    # ------------------------------------------------------------------ the campaign
    async def run(self) -> CampaignResult:
        """Start (or resume) the campaign, run it to its end; how it ended."""
        shard = self.settings.shard
        try:
            self.next_trial_id = shard.first_at_or_after(await self.log.open())
            await self.log.settle()
            resume = getattr(self.logic, "resume", None)
            if resume is not None:
                await resume(self.next_trial_id)
        except StepFailed as error:
            self.log.error(f"cannot start the campaign: {error}")
            return self._finish(False, f"cannot start the campaign: {error}")
        if self.next_trial_id:
            self.log.info(f"resuming {self.settings.campaign} at {self.logic.unit} "
                          f"{self.next_trial_id}")
        self._started_wall = time.monotonic()
        self._progress = self._progress_bar()
        roles = self.logic.roles
        complete = True
        if not await self._hold():
            self._progress.close()
            return self._finish(True, self._stop_reason(), stopped=True)
        self.machine.fire(roles.start, f"campaign {self.settings.campaign}")
        stopped = False
        while self.machine.state is not roles.finished:
            handler = self._handlers[self.machine.state]
            try:
                trigger, reason = await handler()
            except StepFailed as error:
                self.log.warning(f"{self.machine.state.name} failed: {error}")
                trial = self.logic.trial
                if trial is not None and not trial.failed:
                    trial.failed = True
                    trial.outcome = error.outcome or self.logic.failure_outcome
                    trial.reason = str(error)
                trigger, reason = roles.failed, str(error)
            if trigger is roles.next and not await self._hold():
                stopped = True
                self.finish_reason = self._stop_reason()
                trigger, reason = roles.abort, self.finish_reason
            elif trigger is roles.abort:
                complete = False
            self.machine.fire(trigger, reason)
        self._progress.close()
        return self._finish(complete, self.finish_reason or "done", stopped=stopped)

    def _finish(self, complete: bool, reason: str, *, stopped: bool = False) -> CampaignResult:
        self.finish_reason = reason
        self.log.event(TrialEvent(EventKind.CAMPAIGN_ENDED, self.next_trial_id or 0, 0,
                                  self.logic.roles.finished.name, "", reason))
        self.result = CampaignResult(complete, reason, self.trials_done, dict(self.outcomes),
                                     stopped)
        self.publish_status()
        self.log.info(f"campaign {self.settings.campaign} ended ({reason}): {self.outcomes}"
                      + (f"; {note}" if (note := self.logic.status_message()) else ""))
        return self.result

    async def _record(self) -> tuple[T, str]:
        roles, trial = self.logic.roles, self.logic.trial
        if trial is None:
            raise StepFailed("internal: no trial is open")
        if not trial.outcome:
            trial.outcome = self.logic.failure_outcome
        await self.logic.close_trial(trial)
        self._event(EventKind.TRIAL_ENDED, roles.record.name, trial.outcome,
                    trial.reason or self.machine.snapshot.reason)
        self.logic.trial, self._closing = None, trial
        try:
            recorded = await self.log.indexed(trial.trial_id)
        except StepFailed as error:  # nothing more can be recorded
            self.finish_reason = str(error)
            return roles.abort, self.finish_reason
        if not recorded:
            return self._not_recorded(trial)
        outcome = str(trial.outcome)
        self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
        self.last_outcome = outcome
        self.trials_done += 1
        self.next_trial_id = self.settings.shard.after(trial.trial_id)
        if self._progress is not None:
            self._progress.update(1)
            if note := self.logic.progress_note():
                self._progress.set_postfix_str(note, refresh=False)
        self.faults_in_row = self.faults_in_row + 1 if outcome == FAULT_OUTCOME else 0
        if self.faults_in_row >= self.settings.max_consecutive_faults:
            self.finish_reason = f"{self.faults_in_row} faults in a row: {trial.reason}"
            return roles.abort, self.finish_reason
        if self.logic.counts_as_failure(trial):
            self.failures_in_row += 1
            if self.failures_in_row >= self.settings.max_consecutive_failures:
                self.finish_reason = (f"{self.failures_in_row} failed {self.logic.unit}s in "
                                      "a row")
                return roles.abort, self.finish_reason
        else:
            self.failures_in_row = 0
        return roles.next, f"{self.logic.unit} {trial.trial_id} recorded: {trial.outcome}"

    def _not_recorded(self, trial: Trial) -> tuple[T, str]:
        """A trial the recorder lost (a stray start event aborted it, the recorder restarted):
        it runs again under its id, uncounted; it is a fault of the cell in the row of faults
        (so a recorder that records nothing ends the campaign)."""
        roles, unit = self.logic.roles, self.logic.unit
        reason = f"{unit} {trial.trial_id} is not in the recorder's index"
        self.faults_in_row += 1
        if self.faults_in_row >= self.settings.max_consecutive_faults:
            self.finish_reason = f"{self.faults_in_row} faults in a row: {reason}"
            return roles.abort, self.finish_reason
        self.log.warning(f"{reason}: running it again")
        self.next_trial_id = trial.trial_id
        return roles.next, f"{reason}: again"

    # ------------------------------------------------------------------ events and status
    def _on_enter(self, snap: Snapshot) -> None:
        if snap.state is self.logic.roles.begin and self.next_trial_id is not None:
            trial = self.logic.open_trial(self.next_trial_id)
            if trial is not None:
                self._event(EventKind.TRIAL_STARTED, snap.state.name,
                            reason=self.logic.start_reason(trial))
        if self.logic.trial is not None:
            self._event(EventKind.STATE_ENTERED, snap.state.name, reason=snap.reason)

    def _event(self, kind: EventKind, state: str, outcome: str = "", reason: str = "") -> None:
        trial = self.logic.trial
        self.log.event(TrialEvent(
            kind, trial.trial_id if trial else (self.next_trial_id or 0),
            trial.seed if trial else 0, state, outcome, reason))

    def publish_status(self) -> None:
        """Publish where the campaign stands (the node calls this on its status period)."""
        rate = 0.0
        if self._started_wall is not None and self.trials_done:
            rate = self.trials_done / max(time.monotonic() - self._started_wall, 1e-9)
        state = PAUSED_STATE if self.control is Control.PAUSED else self.machine.state.name
        message = self.logic.status_message()
        if self.control is not Control.RUNNING and self.result is None:
            message = self._control_note() + (f"; {message}" if message else "")
        self.log.status(CampaignStatus(
            state=state, trials_done=self.next_trial_id or 0,
            trials_target=self.logic.planned(), trials_per_s=rate,
            last_outcome=self.last_outcome, message=message))
