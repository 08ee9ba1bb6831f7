"""The campaign engine over fakes: a trial the recorder lost runs again, storage that cannot be
written ends the campaign."""

from __future__ import annotations

import asyncio
import enum
from collections.abc import Mapping

from regrasp_cell.campaign import CampaignRunner, Trial
from regrasp_cell.campaign.ports import EventKind
from regrasp_cell.campaign.runner import CampaignSettings, Handler, Roles
from regrasp_cell.fsm.machine import Machine, Transition
from regrasp_cell.testing.fake_ports import FakeCampaignLog, FakeClock

TRIALS = 5
SEED = 40


class State(enum.Enum):
    IDLE = enum.auto()
    BEGIN = enum.auto()
    RECORD = enum.auto()
    FINISHED = enum.auto()


class Trigger(enum.Enum):
    START = enum.auto()
    DONE = enum.auto()
    FAILED = enum.auto()
    NEXT = enum.auto()
    ABORT = enum.auto()
    COMPLETE = enum.auto()


ROLES = Roles(State.IDLE, State.BEGIN, State.RECORD, State.FINISHED, Trigger.START,
              Trigger.FAILED, Trigger.NEXT, Trigger.ABORT)


class OneStepLogic:
    """A cell whose trial is one step that always succeeds; `closed` lists the trials it
    recorded, in order."""

    roles = ROLES
    failure_outcome = "failed"
    unit = "trial"

    def __init__(self) -> None:
        self.trial: Trial | None = None
        self.closed: list[tuple[int, int]] = []  # (trial id, seed)

    def machine(self) -> Machine[State, Trigger]:
        return Machine([Transition(State.IDLE, Trigger.START, State.BEGIN),
                        Transition(State.BEGIN, Trigger.DONE, State.RECORD),
                        Transition(State.BEGIN, Trigger.FAILED, State.RECORD),
                        Transition(State.BEGIN, Trigger.COMPLETE, State.FINISHED),
                        Transition(State.RECORD, Trigger.NEXT, State.BEGIN),
                        Transition(State.RECORD, Trigger.ABORT, State.FINISHED)], State.IDLE)

    def handlers(self) -> Mapping[State, Handler]:
        return {State.BEGIN: self._step}

    async def _step(self) -> tuple[Trigger, str]:
        if self.trial is None:
            return Trigger.COMPLETE, "all trials done"
        self.trial.outcome = "grasped"
        return Trigger.DONE, "done"

    def planned(self) -> int:
        return TRIALS

    def open_trial(self, trial_id: int) -> Trial | None:
        if trial_id >= TRIALS:
            return None
        self.trial = Trial(trial_id=trial_id, seed=SEED + trial_id, started_ns=0)
        return self.trial

    def start_reason(self, trial: Trial) -> str:
        return f"seed {trial.seed}"

    async def close_trial(self, trial: Trial) -> None:
        self.closed.append((trial.trial_id, trial.seed))

    def counts_as_failure(self, trial: Trial) -> bool:
        return False

    def status_message(self) -> str:
        return ""

    def progress_note(self) -> str:
        return ""


def run(log: FakeCampaignLog) -> tuple[OneStepLogic, CampaignRunner]:
    logic = OneStepLogic()
    runner = CampaignRunner(logic, log, FakeClock(),
                            CampaignSettings("test", "c", max_consecutive_failures=3,
                                             show_progress=False, max_consecutive_faults=2))
    asyncio.run(runner.run())
    return logic, runner


def test_a_trial_the_recorder_lost_runs_again_under_its_id() -> None:
    log = FakeCampaignLog(lose=[2])
    logic, runner = run(log)
    assert runner.result.complete and runner.result.trials_done == TRIALS
    assert log.checked == [0, 1, 2, 2, 3, 4]
    assert logic.closed == [(k, SEED + k) for k in (0, 1, 2, 2, 3, 4)]
    started = [e.trial_id for e in log.events if e.kind is EventKind.TRIAL_STARTED]
    assert started == [0, 1, 2, 2, 3, 4]
    assert runner.result.outcomes == {"grasped": TRIALS}
    assert any("trial 2 is not in the recorder's index" in m for _, m in log.lines)


def test_a_recorder_that_keeps_losing_a_trial_ends_the_campaign() -> None:
    log = FakeCampaignLog(lose=[1, 1, 1])
    _, runner = run(log)
    assert not runner.result.complete
    assert runner.result.reason == "2 faults in a row: trial 1 is not in the recorder's index"
    assert log.checked == [0, 1, 1] and runner.result.trials_done == 1


def test_storage_the_recorder_cannot_write_ends_the_campaign_at_the_first_trial() -> None:
    error = "cannot write /bags/c/trial_000000: No space left on device"
    log = FakeCampaignLog(storage_error=error)
    logic, runner = run(log)
    assert not runner.result.complete
    assert runner.result.reason == f"bag recorder: {error}"
    assert log.checked == [0] and runner.result.trials_done == 0 and logic.closed == [(0, SEED)]
    assert log.events[-1].kind is EventKind.CAMPAIGN_ENDED
