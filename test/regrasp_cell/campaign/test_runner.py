"""The campaign engine over fakes: a trial the recorder lost runs again, storage that cannot be
written ends the campaign, a shard runs its own trial ids and resumes at its next one."""

from __future__ import annotations

import asyncio
import enum
from collections.abc import Mapping

import pytest

from regrasp_cell.campaign import CampaignRunner, Trial
from regrasp_cell.campaign.ports import EventKind
from regrasp_cell.campaign.runner import CampaignSettings, Handler, Roles, ShardSlice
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


def run(log: FakeCampaignLog, shard: ShardSlice | None = None,
        logic: OneStepLogic | None = None) -> tuple[OneStepLogic, CampaignRunner]:
    logic = logic or OneStepLogic()
    runner = CampaignRunner(logic, log, FakeClock(),
                            CampaignSettings("test", "c", max_consecutive_failures=3,
                                             show_progress=False, max_consecutive_faults=2,
                                             shard=shard or ShardSlice()))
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


def test_shards_run_every_trial_once_with_the_unsharded_seeds() -> None:
    closed = [run(FakeCampaignLog(), ShardSlice(k, 2))[0].closed for k in (0, 1)]
    assert closed == [[(0, SEED), (2, SEED + 2), (4, SEED + 4)], [(1, SEED + 1), (3, SEED + 3)]]


def test_a_shard_resumes_at_its_next_trial_after_the_last_indexed_one() -> None:
    # shard 1 of 2 had recorded trials 1 and 3: the recorder's next id is 4, the shard's is 5
    logic, runner = run(FakeCampaignLog(next_trial_id=4), ShardSlice(1, 2))
    assert logic.closed == [] and runner.result.complete
    logic, _ = run(FakeCampaignLog(next_trial_id=2), ShardSlice(1, 3))
    assert logic.closed == [(4, SEED + 4)]


def test_a_sequential_logic_refuses_to_run_as_a_shard() -> None:
    logic = OneStepLogic()
    logic.shardable = False  # type: ignore[attr-defined]
    _, runner = run(FakeCampaignLog(), ShardSlice(0, 2), logic)
    assert not runner.result.complete and "cannot run as shards" in runner.result.reason
    assert logic.closed == []
    _, alone = run(FakeCampaignLog(), ShardSlice(), logic)
    assert alone.result.complete and alone.result.trials_done == TRIALS


@pytest.mark.parametrize(("offset", "count"), [(2, 2), (-1, 2), (0, 0)])
def test_a_shard_outside_its_count_is_refused(offset: int, count: int) -> None:
    with pytest.raises(ValueError, match=r"'shard'.*'shards'"):
        ShardSlice(offset, count)
