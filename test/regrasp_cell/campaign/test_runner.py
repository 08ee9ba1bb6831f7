"""The campaign engine over fakes: a trial the recorder lost runs again, storage that cannot be
written ends the campaign, a shard runs its own trial ids and resumes at its next one, a lab
pauses, resumes and stops a campaign between trials."""

from __future__ import annotations

import asyncio
import enum
from collections.abc import Callable, Mapping

import pytest

from regrasp_cell.campaign import CampaignRunner, Trial
from regrasp_cell.campaign.ports import EventKind
from regrasp_cell.campaign.runner import (
    PAUSE_POLL_S,
    PAUSED_STATE,
    CampaignSettings,
    Control,
    ControlAnswer,
    Handler,
    Roles,
    ShardSlice,
)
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


def run(log: FakeCampaignLog, shard: ShardSlice | None = None
        ) -> tuple[OneStepLogic, CampaignRunner]:
    logic = OneStepLogic()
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


@pytest.mark.parametrize(("offset", "count"), [(2, 2), (-1, 2), (0, 0)])
def test_a_shard_outside_its_count_is_refused(offset: int, count: int) -> None:
    with pytest.raises(ValueError, match=r"'shard'.*'shards'"):
        ShardSlice(offset, count)


class ControlledLogic(OneStepLogic):
    """OneStepLogic whose step of trial `at` calls `request` (a control of the runner)."""

    def __init__(self, at: int, request: Callable[[], ControlAnswer]) -> None:
        super().__init__()
        self.at = at
        self.request = request
        self.answers: list[ControlAnswer] = []

    async def _step(self) -> tuple[Trigger, str]:
        if self.trial is not None and self.trial.trial_id == self.at:
            self.answers.append(self.request())
        return await super()._step()


def controlled(at: int, request: str, next_trial_id: int = 0
               ) -> tuple[ControlledLogic, CampaignRunner, FakeCampaignLog, FakeClock]:
    log, clock = FakeCampaignLog(next_trial_id=next_trial_id), FakeClock()
    logic = ControlledLogic(at, lambda: getattr(runner, request)())
    runner = CampaignRunner(logic, log, clock,
                            CampaignSettings("test", "c", max_consecutive_failures=3,
                                             show_progress=False))
    return logic, runner, log, clock


async def until(condition: Callable[[], bool], passes: int = 1000) -> None:
    """Let the campaign task run until `condition` holds (at most `passes` loop passes)."""
    for _ in range(passes):
        if condition():
            return
        await asyncio.sleep(0)
    raise AssertionError("the condition never held")


def started(log: FakeCampaignLog) -> list[int]:
    return [e.trial_id for e in log.events if e.kind is EventKind.TRIAL_STARTED]


def test_a_pause_lets_the_trial_finish_and_holds_until_resumed() -> None:
    logic, runner, log, clock = controlled(1, "pause")

    async def scenario() -> None:
        task = asyncio.create_task(runner.run())
        await until(lambda: runner.control is Control.PAUSED)
        assert logic.answers == [ControlAnswer(True, "pausing after trial 1")]
        assert logic.closed == [(0, SEED), (1, SEED + 1)] and started(log) == [0, 1]
        assert (log.statuses[-1].state, log.statuses[-1].message) == (
            PAUSED_STATE, "paused before trial 2")
        held_from_ns = clock.ns
        for _ in range(50):
            await asyncio.sleep(0)
        assert started(log) == [0, 1]  # still held, waiting through `idle`
        assert clock.ns - held_from_ns >= 10 * PAUSE_POLL_S * 1e9
        assert runner.resume() == ControlAnswer(True, "running")
        await task

    asyncio.run(scenario())
    assert runner.result.complete and not runner.result.stopped
    assert started(log) == list(range(TRIALS)) and runner.result.trials_done == TRIALS


def test_a_stop_finishes_the_trial_in_flight_and_the_campaign_resumes_after_it() -> None:
    logic, runner, log, _ = controlled(2, "stop")
    asyncio.run(runner.run())
    assert logic.answers == [ControlAnswer(True, "stopping after trial 2")]
    assert runner.result.complete and runner.result.stopped
    assert runner.result.reason == "stopped on request before trial 3"
    assert [t for t, _ in logic.closed] == [0, 1, 2] and log.checked == [0, 1, 2]
    assert any(s.message == "stopping after trial 2" for s in log.statuses)
    ended = [e for e in log.events if e.kind is EventKind.CAMPAIGN_ENDED]
    assert [e.reason for e in ended] == ["stopped on request before trial 3"]
    assert log.statuses[-1].state == State.FINISHED.name
    # the index holds trials 0-2: a new runner goes on at 3
    again, rerun, _, _ = controlled(-1, "stop", next_trial_id=3)
    asyncio.run(rerun.run())
    assert [t for t, _ in again.closed] == [3, 4] and rerun.result.complete


def test_a_paused_campaign_stops_at_once() -> None:
    _, runner, log, _ = controlled(0, "pause")

    async def scenario() -> None:
        task = asyncio.create_task(runner.run())
        await until(lambda: runner.control is Control.PAUSED)
        assert runner.resume().accepted and runner.pause().accepted  # pausing again
        await until(lambda: runner.control is Control.PAUSED)
        assert runner.stop() == ControlAnswer(True, "stopping")
        assert not runner.resume().accepted and not runner.pause().accepted
        await task

    asyncio.run(scenario())
    assert runner.result.stopped and runner.result.complete
    assert started(log) == [0, 1] and runner.result.trials_done == 2


def test_a_stop_before_the_first_trial_runs_none() -> None:
    _, runner, log, _ = controlled(-1, "stop")
    assert runner.stop().accepted
    asyncio.run(runner.run())
    assert runner.result.stopped and started(log) == [] and runner.result.trials_done == 0


def test_control_of_an_ended_campaign_is_refused() -> None:
    _, runner, _, _ = controlled(-1, "stop")
    asyncio.run(runner.run())
    for request in (runner.pause, runner.resume, runner.stop):
        answer = request()
        assert not answer.accepted and answer.message == "the campaign has ended (done)"


def test_a_pause_while_a_trial_is_being_recorded_names_that_trial() -> None:
    _, runner, log, _ = controlled(-1, "stop")

    async def scenario() -> None:
        task = asyncio.create_task(runner.run())
        await until(lambda: log.checked == [0])  # the engine awaits the recorder's check
        assert runner.logic.trial is None
        assert runner.pause() == ControlAnswer(True, "pausing after trial 0")
        await until(lambda: runner.control is Control.PAUSED)
        assert runner.stop().accepted
        await task

    asyncio.run(scenario())
    assert runner.result.trials_done == 1
