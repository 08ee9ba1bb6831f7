"""The regrasp cell's trial logic on the campaign engine over fake ports: no ROS, no physics.

Each recovery path is one scripted campaign run by `asyncio.run` in milliseconds; the ROS
end-to-end versions are in test/regrasp_cell/nodes/test_regrasp_runner.py."""

from __future__ import annotations

import asyncio
import itertools
import re
from dataclasses import dataclass

import numpy as np
import pytest

from regrasp_cell.campaign import (
    FAULT_OUTCOME,
    CampaignResult,
    CampaignRunner,
    EventKind,
    GripperAction,
    GripperRequest,
    MoveCode,
)
from regrasp_cell.regrasp.records import USABLE_OUTCOMES, Condition, Outcome
from regrasp_cell.regrasp.sealed import is_test, parse_split_note
from regrasp_cell.regrasp.trials import RegraspConfig, RegraspPorts, RegraspTrials
from regrasp_cell.sim.scene import SceneConfig
from regrasp_cell.testing.fake_ports import (
    FakeArm,
    FakeCameras,
    FakeCampaignLog,
    FakeClock,
    FakeEstimator,
    FakeGripper,
    FakeRecords,
    FakeWorldPorts,
)
from regrasp_cell.testing.fake_world import FakeWorld


def _regrasp_close(world: FakeWorld, request: GripperRequest) -> bool:
    """A close at the platform with the hand empty: the regrasp's close."""
    return (request.action is GripperAction.CLOSE and world.held is None
            and world._near_platform())


@dataclass
class Cell:
    world: FakeWorld
    clock: FakeClock
    arm: FakeArm
    gripper: FakeGripper
    cameras: FakeCameras
    world_ports: FakeWorldPorts
    records: FakeRecords
    log: FakeCampaignLog
    logic: RegraspTrials | None = None
    runner: CampaignRunner | None = None

    def run(self, trials: int, *, next_trial_id: int = 0, **config: object) -> CampaignResult:
        cfg = RegraspConfig(campaign="c", trials=trials, seed=100, show_progress=False,
                            **config)
        self.log.next_trial_id = next_trial_id
        ports = RegraspPorts(clock=self.clock, arm=self.arm, gripper=self.gripper,
                             cameras=self.cameras, estimator=FakeEstimator(self.world),
                             world=self.world_ports, records=self.records, events=self.log)
        self.logic = RegraspTrials(cfg, SceneConfig(), ports)
        self.runner = CampaignRunner(self.logic, self.log, self.clock, cfg.campaign_settings())
        return asyncio.run(self.runner.run())


def fake_cell(seed: int = 1, **world: object) -> Cell:
    w = FakeWorld(seed=seed, **world)
    clock = FakeClock()
    return Cell(w, clock, FakeArm(w, clock), FakeGripper(w, clock), FakeCameras(),
                FakeWorldPorts(w), FakeRecords(), FakeCampaignLog())


def test_in_hand_sequence_on_the_fakes() -> None:
    cell = fake_cell()
    cell.world.regrasp_script.extend(["grasp"] * 4)
    result = cell.run(4, place_d_mm=60.0, action_d_mm=[40.0, 80.0], action_z_mm=[20.0, 40.0])
    assert result.complete and result.outcomes == {"grasped": 4}
    records = cell.records.records
    assert [r.trial_id for r in records] == [0, 1, 2, 3]
    assert all(r.condition is Condition.IN_HAND and r.grasped for r in records)
    space = cell.logic.config.action_space()
    for k, r in enumerate(records):
        np.testing.assert_array_equal(r.a, space.sample(np.random.default_rng(100 + k)))
    for before, after in itertools.pairwise(records):
        # the cube stayed in hand: its s is measured again before the place, the same state
        # up to the estimates' noise
        np.testing.assert_allclose(after.s, before.s_next, atol=3.0)
        assert not np.array_equal(after.s, before.s_next)
    assert cell.log.states(1) == ["BEGIN_TRIAL", "PLACE", "REGRASP", "CHECK_GRASPED",
                                  "MEASURE_AFTER", "RECORD"]
    assert cell.world_ports.randomized_seeds == [100, 101, 102, 103]
    kinds = [e.kind for e in cell.log.events if e.trial_id == 2]
    assert kinds[0] is EventKind.TRIAL_STARTED and kinds[-1] is EventKind.TRIAL_ENDED
    assert cell.log.events[-1].kind is EventKind.CAMPAIGN_ENDED
    # each record's duration is the simulated time its commands took
    assert all(r.duration_s > 0 for r in records)


def test_a_failed_move_is_recovered_and_recorded_as_move_failed() -> None:
    cell = fake_cell(seed=3)
    cell.world.regrasp_script.extend(["grasp"] * 3)
    cell.arm.failures.extend([MoveCode.COLLISION])
    # the first move that goes down to the platform for a regrasp collides
    cell.arm.fail_when = lambda world, target: target[2, 3] < 0.2 and world.held is None
    result = cell.run(3)
    outcomes = [r.outcome for r in cell.records.records]
    assert Outcome.MOVE_FAILED in outcomes and result.complete
    failed = cell.records.records[outcomes.index(Outcome.MOVE_FAILED)]
    assert "COLLISION" in failed.reason and not failed.grasped
    assert "RECOVER" in cell.log.states(failed.trial_id)


def test_perception_failures_end_the_trial_after_the_retries() -> None:
    cell = fake_cell(seed=5)
    cell.world.regrasp_script.extend(["grasp", "grasp"])
    cell.world.estimate_failures["hand"] = 3
    cell.run(2, perception_retries=2)
    first = cell.records.records[0]
    assert first.outcome == Outcome.PERCEPTION_FAILED and "failed 3 times" in first.reason
    assert cell.records.records[1].condition is Condition.PLATFORM


def test_failures_in_a_row_abort_the_campaign_as_incomplete() -> None:
    cell = fake_cell(seed=2)
    cell.arm.failures.extend([MoveCode.UNREACHABLE] * 1000)
    result = cell.run(10, max_consecutive_failures=3)
    assert not result.complete and result.reason == "3 failed trials in a row"
    assert result.trials_done == 3 and [e.trial_id for e in cell.log.ended()] == [0, 1, 2]


def test_a_resumed_campaign_starts_at_the_index_and_settles_the_drivers_first() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp"] * 2)
    result = cell.run(5, next_trial_id=3)
    assert [r.trial_id for r in cell.records.records] == [3, 4]
    assert result.trials_done == 2 and cell.log.settled == 1
    assert cell.log.states(3)[:2] == ["BEGIN_TRIAL", "CHECK_HAND"]


def test_no_recorder_means_no_campaign() -> None:
    cell = fake_cell()
    cell.log.refuse = "no index service"
    result = cell.run(3)
    assert not result.complete and "cannot start the campaign" in result.reason
    assert cell.records.records == [] and cell.arm.requests == []


def test_a_refused_refill_is_a_refill_failure() -> None:
    cell = fake_cell(initial_cubes=0)
    cell.world_ports.refuse["spawn"] = "spawning is switched off"
    cell.run(1)
    (record,) = cell.records.records
    assert record.outcome == Outcome.REFILL_FAILED
    assert "spawning is switched off" in record.reason


def test_a_close_that_times_out_lets_the_held_test_decide() -> None:
    cell = fake_cell(seed=6)
    cell.world.regrasp_script.extend(["grasp"] * 2)
    cell.gripper.close_timeouts = 5
    result = cell.run(2)
    assert result.outcomes.get("gripper_failed", 0) == 0
    assert result.outcomes.get("grasped", 0) >= 1


def test_a_fault_ends_its_trial_as_a_fault_and_the_campaign_goes_on() -> None:
    cell = fake_cell(seed=7)
    cell.world.regrasp_script.extend(["grasp"] * 3)
    cell.arm.gone = 1
    result = cell.run(3)
    first = cell.records.records[0]
    assert first.outcome == FAULT_OUTCOME and "its server is gone" in first.reason
    assert result.complete and result.trials_done == 3
    assert FAULT_OUTCOME not in USABLE_OUTCOMES


def test_faults_in_a_row_end_the_campaign_naming_the_fault() -> None:
    cell = fake_cell(seed=7)
    cell.arm.gone = 1000
    result = cell.run(10, max_consecutive_faults=2)
    assert not result.complete and result.trials_done == 2
    assert result.reason.startswith("2 faults in a row: ") and "gone" in result.reason


def test_an_ignored_close_is_sent_again_and_the_trial_goes_on() -> None:
    cell = fake_cell(seed=8)
    cell.world.regrasp_script.extend(["grasp"] * 2)
    cell.gripper.ignored, cell.gripper.ignore_when = 1, _regrasp_close
    result = cell.run(2)
    assert result.complete and result.outcomes == {"grasped": 2}
    actions = [request.action for request, _ in cell.gripper.requests]
    # the queue pick's close, trial 0's ignored close and its retry, trial 1's close
    assert actions.count(GripperAction.CLOSE) == 4
    first = actions.index(GripperAction.CLOSE, actions.index(GripperAction.CLOSE) + 1)
    assert actions[first + 1] is GripperAction.CLOSE
    [(trial_id, resend)] = cell.log.resends()
    assert trial_id == 0 and resend.took_effect and resend.attempt == 2
    assert (resend.driver, resend.command) == ("gripper_driver", "close at regrasp")
    assert resend.evidence_before == "gap 80.0 mm before and after"


def test_a_close_that_never_takes_effect_is_a_fault_never_an_outcome() -> None:
    cell = fake_cell(seed=8)
    cell.world.regrasp_script.extend(["grasp"] * 3)
    cell.gripper.ignored, cell.gripper.ignore_when = 1000, _regrasp_close
    result = cell.run(3, command_retries=2)
    records = cell.records.records
    assert [r.outcome for r in records] == [FAULT_OUTCOME, FAULT_OUTCOME]
    assert not result.complete and result.reason.startswith("2 faults in a row")
    assert records[0].reason == (
        "gripper_driver: close at regrasp had no effect (gap 80.0 mm before and after)")
    assert not any(r.outcome in (Outcome.ON_PLATFORM, Outcome.LOST) for r in records)
    assert not any(r.grasped for r in records)
    closes = [r for r, _ in cell.gripper.requests if r.action is GripperAction.CLOSE]
    assert len(closes) == 1 + 2 * 3  # the queue pick, then 1 + 2 retries in each trial
    assert [(t, r.attempt, r.took_effect) for t, r in cell.log.resends()] == [
        (0, 2, False), (0, 3, False), (1, 2, False), (1, 3, False)]


def _nudged(cell: Cell, *displacements_m: tuple[float, float, float]) -> None:
    """Nudge the cube in play at the start of trials 1, 2, ... by these (world, m)."""
    cell.world_ports.nudges.append(np.zeros(3))  # trial 0's start
    cell.world_ports.nudges.extend(np.array(d) for d in displacements_m)


def test_a_cube_moved_in_hand_between_trials_is_a_fault_before_the_place() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp"] * 3)
    _nudged(cell, (0.0, 0.0, 0.012))
    result = cell.run(3)
    records = cell.records.records
    assert [r.outcome for r in records] == [Outcome.GRASPED, FAULT_OUTCOME, Outcome.GRASPED]
    assert re.fullmatch(r"cube moved by 1[0-2]\.\d mm and 0\.0\d rad since it was measured "
                        r"\(in hand\)", records[1].reason)
    assert result.complete and "PLACE" in cell.log.states(1)
    assert "REGRASP" not in cell.log.states(1)  # never placed: nothing of it is fitted


def test_a_still_cube_in_hand_is_measured_again_and_its_truth_is_the_one_at_use() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp"] * 3)
    _nudged(cell, (0.0, 0.0, 0.003))  # within moved_tolerance_mm
    cell.run(2)
    records = cell.records.records
    assert [r.outcome for r in records] == [Outcome.GRASPED] * 2
    # s and s_true: the cube as it was placed (measured again), not as trial 0 measured it
    moved_mm = np.hypot(*(records[1].s_true - records[0].s_next_true)[:2])
    assert 2.5 < moved_mm < 3.5
    # moved 3 mm, measured by two estimates with 0.5 mm noise per axis each
    assert 2.0 < np.hypot(*(records[1].s - records[0].s_next)[:2]) < 5.0
    np.testing.assert_allclose(records[1].s[:2], records[1].s_true[:2], atol=2.0)  # noise
    in_hand = [q for q in cell.world.estimate_log if q == "hand"]
    assert len(in_hand) == 6  # s and two looks at s' of trial 0; s again and s' of trial 1


def test_without_the_recheck_a_moved_cube_in_hand_is_placed() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp"] * 3)
    _nudged(cell, (0.0, 0.0, 0.012))
    cell.run(2, recheck_before_use=False)
    assert [r.outcome for r in cell.records.records] == [Outcome.GRASPED] * 2


def test_a_cube_moved_on_the_platform_between_trials_is_a_fault_before_the_grasp() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["drop", "grasp", "grasp"])
    _nudged(cell, (0.01, 0.0, 0.0))
    result = cell.run(3)
    records = cell.records.records
    assert records[0].outcome == Outcome.ON_PLATFORM
    assert records[1].outcome == FAULT_OUTCOME
    assert re.fullmatch(r"cube moved by (9\.\d|10\.\d) mm and 0\.0\d rad since it was measured "
                        r"\(on the platform\)", records[1].reason)
    assert cell.log.states(1)[:2] == ["BEGIN_TRIAL", "LOCATE_PLATFORM"]
    assert "REGRASP" not in cell.log.states(1) and result.complete


def test_a_still_cube_on_the_platform_is_grasped_from_its_first_measurement() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["drop", "grasp", "grasp"])
    cell.run(2)
    records = cell.records.records
    assert [r.outcome for r in records] == [Outcome.ON_PLATFORM, Outcome.GRASPED]
    assert records[1].condition is Condition.PLATFORM
    # trial 0's two looks at the empty platform and two after the drop, trial 1's recheck
    assert cell.world.estimate_log.count("platform") == 5


def _hand_x_m(mm: float) -> np.ndarray:
    """A hand-frame offset of `mm` along the hand's x axis (state x)."""
    return np.array([mm * 1e-3, 0.0, 0.0])


def test_a_wrong_first_look_at_s_next_is_outvoted_by_two_that_agree() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp"])
    # in-hand estimates: s, then s' looks 1 (off by 9 mm along x), 2 and 3
    cell.world.hand_estimate_errors_m.extend([np.zeros(3), _hand_x_m(9.0)])
    cell.run(1)
    (record,) = cell.records.records
    assert record.outcome == Outcome.GRASPED
    assert cell.world.estimate_log.count("hand") == 4
    np.testing.assert_allclose(record.s_next[:2], record.s_next_true[:2], atol=2.0)


def test_with_one_look_a_wrong_s_next_is_recorded() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp"])
    cell.world.hand_estimate_errors_m.extend([np.zeros(3), _hand_x_m(9.0)])
    cell.run(1, s_next_looks=1)
    (record,) = cell.records.records
    assert record.outcome == Outcome.GRASPED and cell.world.estimate_log.count("hand") == 2
    assert abs(abs(record.s_next[0] - record.s_next_true[0]) - 9.0) < 2.0


def test_looks_at_s_next_that_never_agree_end_the_trial_perception_failed() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp", "grasp"])
    cell.world.hand_estimate_errors_m.extend(
        [np.zeros(3), np.zeros(3), _hand_x_m(8.0), _hand_x_m(16.0)])
    result = cell.run(2)
    records = cell.records.records
    assert records[0].outcome == Outcome.PERCEPTION_FAILED and not records[0].grasped
    assert records[0].s_next is None
    assert re.search(r"no 2 of 3 looks agree within 4 mm and 0\.12 rad", records[0].reason)
    assert records[0].outcome not in USABLE_OUTCOMES
    assert result.complete and records[1].outcome == Outcome.GRASPED


def test_a_cube_that_slips_out_while_s_next_is_measured_is_not_grasped() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp"])
    cell.world.slip_after_hand_estimate = 2  # s, then the first look at s'
    cell.run(1)
    (record,) = cell.records.records
    assert not record.grasped and record.s_next is None and record.s_next_true is None
    assert record.outcome == Outcome.ON_PLATFORM  # it fell on the platform under the hand
    assert cell.log.states(0)[-3:] == ["MEASURE_AFTER", "CHECK_PLATFORM", "RECORD"]
    assert any("the cube left the hand while s' was measured" in e.reason
               for e in cell.log.events if e.trial_id == 0)


def test_an_out_of_plane_grasp_records_the_truth_of_its_look() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["tilt"])
    cell.run(1)
    (record,) = cell.records.records
    assert record.outcome == Outcome.OUT_OF_PLANE and record.s_next is None
    assert record.s_next_true is not None and np.all(np.isfinite(record.s_next_true))


def test_a_capture_missing_a_view_is_taken_again_before_the_estimate() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp"])
    cell.cameras.drops.extend([("cam3",), ("cam3", "cam1")])  # the first look at s
    cell.run(1)
    (record,) = cell.records.records
    assert record.outcome == Outcome.GRASPED
    resends = [e.reason for e in cell.log.events if e.kind is EventKind.COMMAND_RESENT]
    assert len(resends) == 2 and all('"driver": "depth_camera"' in r for r in resends)
    assert '"evidence_before": "dropped cam3"' in resends[0]
    assert '"took_effect": true' in resends[1] and '"evidence": "every view"' in resends[1]
    # no estimate from the partial captures
    assert cell.cameras.captures == cell.world.estimates + 2


def test_a_camera_that_keeps_dropping_its_view_is_a_fault() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["grasp", "grasp"])
    cell.cameras.drops.extend([("cam0",)] * 4)
    result = cell.run(2)
    records = cell.records.records
    assert records[0].outcome == FAULT_OUTCOME
    assert records[0].reason.endswith("depth_camera: capture clouds had no effect (dropped cam0)")
    assert result.complete and records[1].outcome == Outcome.GRASPED


def _shifted_platform_looks(cell: Cell, shifts_mm: list[float]) -> None:
    """Shift the estimates of the cube on the platform along the edge, one shift per look."""
    world, estimate = cell.world, cell.world.estimate
    shifts = iter(shifts_mm)

    def shifted(roi):
        T, failure = estimate(roi)
        if T is not None and world.region(roi) == "platform":
            T[:3, 3] += world.edge.T_world_edge[:3, 1] * 1e-3 * next(shifts, 0.0)
        return T, failure

    world.estimate = shifted


def test_platform_looks_that_disagree_are_decided_by_a_third() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["drop"])
    _shifted_platform_looks(cell, [0.0, 9.0, 0.0])  # the looks after the drop
    cell.run(1)
    (record,) = cell.records.records
    assert record.outcome == Outcome.ON_PLATFORM
    # two looks at the empty platform, three after the drop
    assert cell.world.estimate_log.count("platform") == 5


def test_a_moving_cube_on_the_platform_gives_no_outcome() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["drop", "grasp"])
    _shifted_platform_looks(cell, [0.0, 6.0, 12.0])  # sliding along the edge
    cell.run(1)
    (record,) = cell.records.records
    assert record.outcome == Outcome.PERCEPTION_FAILED and not record.grasped
    assert "no 2 of 3 looks agree" in record.reason


def test_each_trial_records_its_sealed_split_when_it_starts() -> None:
    cell = fake_cell()
    cell.world.regrasp_script.extend(["grasp"] * 6)
    cell.run(6, sealed_test_fraction=0.5)
    started = {e.trial_id: e.reason for e in cell.log.events
               if e.kind is EventKind.TRIAL_STARTED}
    assert sorted(started) == list(range(6))
    for trial_id, reason in started.items():
        seed = 100 + trial_id
        assert reason.startswith(f"seed {seed}; ")
        assert parse_split_note(reason) == (is_test(seed, 0.5), 0.5)
    with pytest.raises(ValueError, match="sealed_test_fraction"):
        RegraspConfig(sealed_test_fraction=1.0)


def test_after_a_lost_cube_the_queue_is_refilled_before_the_next_pick() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["fall", "grasp", "grasp"])
    cell.run(3)
    outcomes = [r.outcome for r in cell.records.records]
    assert outcomes[0] == Outcome.LOST
    # the fallen cube was picked up: only the refilled queue's cubes (one now in hand) are left
    assert cell.logic.refills == 1
    assert all(not n.startswith("cube_") or int(n.split("_")[1]) >= 3 for n in cell.world.cubes)
    assert len(cell.world.cubes) == cell.logic.scene.cubes.count
    assert cell.log.states(1)[:4] == ["BEGIN_TRIAL", "LOCATE_QUEUE", "REFILL_QUEUE",
                                      "LOCATE_QUEUE"]


def test_without_refill_after_loss_lost_cubes_stay_until_the_queue_is_empty() -> None:
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["fall", "grasp", "grasp"])
    cell.run(3, refill_after_loss=False)
    assert cell.records.records[0].outcome == Outcome.LOST
    assert cell.logic.refills == 0
    assert len(cell.world.cubes) == cell.logic.scene.cubes.count  # the lost one among them


def _platform_looks_beyond_the_edge(cell: Cell, beyond_mm: float) -> None:
    """Estimates of the cube on the platform put its centre `beyond_mm` outside the edge."""
    world, estimate = cell.world, cell.world.estimate

    def beyond(roi):
        T, failure = estimate(roi)
        if T is not None and world.region(roi) == "platform":
            p = world.edge.to_edge(T[:3, 3])
            p[0] = -beyond_mm * 1e-3
            T[:3, 3] = world.edge.to_world(p)
        return T, failure

    world.estimate = beyond


@pytest.mark.parametrize(("beyond_mm", "outcome"), [(21.5, Outcome.PERCEPTION_FAILED),
                                                     (5.0, Outcome.ON_PLATFORM)])
def test_a_platform_estimate_must_rest_on_the_platform_top(beyond_mm: float,
                                                           outcome: Outcome) -> None:
    """A look whose cube centre lies beyond the edge by more than platform_rest_margin_mm
    (10) is of something else: no outcome; within it, an outcome."""
    cell = fake_cell(seed=4)
    cell.world.regrasp_script.extend(["drop"])
    _platform_looks_beyond_the_edge(cell, beyond_mm)
    cell.run(1)
    (record,) = cell.records.records
    assert record.outcome == outcome and not record.grasped
    if outcome == Outcome.PERCEPTION_FAILED:
        assert "does not rest on the platform top" in record.reason
    with pytest.raises(ValueError, match="platform_rest_margin_mm"):
        RegraspConfig(platform_rest_margin_mm=0.0)
