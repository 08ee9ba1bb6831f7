"""The worked example of docs/architecture.md: a minimal cell tested with the fake ports."""

from __future__ import annotations

import asyncio
import inspect
from collections.abc import Callable

from regrasp_cell.campaign import CampaignRunner, MoveCode
from regrasp_cell.examples.pick_survey import Outcome, PickSurvey, PickSurveyConfig, PickSurveyPorts
from regrasp_cell.sim.scene import SceneConfig
from regrasp_cell.testing.fake_ports import (
    FakeArm,
    FakeCameras,
    FakeCampaignLog,
    FakeClock,
    FakeEstimator,
    FakeGripper,
    FakeRecords,
)
from regrasp_cell.testing.fake_world import FakeWorld


def survey(trials: int, world: FakeWorld | None = None,
           script: Callable[[FakeArm], None] = lambda arm: None,
           **config: object) -> tuple[PickSurvey, FakeCampaignLog, list]:
    """Run a pick survey on the fakes; (logic, event log, published trials)."""
    world, clock = world or FakeWorld(seed=1), FakeClock()
    arm, records, log = FakeArm(world, clock), FakeRecords(), FakeCampaignLog()
    script(arm)
    cfg = PickSurveyConfig(trials=trials, seed=10, show_progress=False, **config)
    logic = PickSurvey(cfg, SceneConfig(), PickSurveyPorts(
        clock, arm, FakeGripper(world, clock), FakeCameras(), FakeEstimator(world), records))
    asyncio.run(CampaignRunner(logic, log, clock, cfg.campaign_settings()).run())
    return logic, log, records.records


def test_small_yaw_offsets_hold_and_the_cube_goes_back() -> None:
    logic, log, trials = survey(5, yaw_offset_rad=0.2)
    assert [t.outcome for t in trials] == [Outcome.HELD] * 5 and logic.held == 5
    assert log.states(0) == ["BEGIN", "LOCATE", "PICK", "CHECK", "PUT_BACK", "RECORD"]
    offsets = [t.yaw_offset_rad for t in trials]
    assert len(set(offsets)) == 5 and all(abs(o) <= 0.2 for o in offsets)


def test_a_failed_move_is_recovered_and_recorded() -> None:
    def collide_once_low(arm: FakeArm) -> None:
        arm.failures.append(MoveCode.COLLISION)
        arm.fail_when = lambda world, target: target[2, 3] < 0.05

    _, log, (first, second) = survey(2, script=collide_once_low)
    assert first.outcome == Outcome.FAILED and "COLLISION" in first.reason
    assert "RECOVER" in log.states(0) and second.outcome == Outcome.HELD


def test_no_cube_in_view_is_its_own_outcome() -> None:
    _, _, trials = survey(1, world=FakeWorld(seed=1, initial_cubes=0))
    assert [t.outcome for t in trials] == [Outcome.NO_CUBE]


def test_the_example_trial_logic_is_under_150_lines() -> None:
    assert len(inspect.getsource(PickSurvey).splitlines()) < 150
