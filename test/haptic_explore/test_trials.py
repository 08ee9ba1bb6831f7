"""The haptic cell's trial logic on the campaign engine over fake ports: no ROS, no physics.

Each recovery path is one scripted campaign run by `asyncio.run` (the real detection and
explorers on fake points and fingertips); the ROS end-to-end campaign is in
test/regrasp_cell/nodes/test_haptic_runner.py."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from haptic_explore.protocol import disturbance_rng, draw_placement
from haptic_explore.records import REPORTED_OUTCOMES, Outcome
from haptic_explore.stability import LiftOutcome
from haptic_explore.trials import (
    HAPTIC_TRANSITIONS,
    HapticConfig,
    HapticPorts,
    HapticTrials,
    State,
    haptic_machine,
)
from regrasp_cell.campaign import (
    CampaignResult,
    CampaignRunner,
    EventKind,
    TactileHandAction,
    TactileHandCode,
    TactileHandRequest,
)
from regrasp_cell.testing.fake_haptic import (
    FakeDepthCameras,
    FakeExplorer,
    FakeHapticRecords,
    FakeHapticWorld,
    FakeTactileHand,
)
from regrasp_cell.testing.fake_ports import FakeCampaignLog, FakeClock

DOC = Path(__file__).parents[2] / "docs" / "haptic_protocol.md"
N_PROBES, N_LIFTS = 3, 2
RUN_STATES = ["BEGIN_RUN", "PLACE_OBJECT", "DETECT", "APPROACH", "START_EXPLORATION",
              *["PROBE"] * (N_PROBES + 1), "BEST", *["LIFT"] * (N_LIFTS + 1), "RECORD"]


@dataclass
class Cell:
    world: FakeHapticWorld
    clock: FakeClock
    hand: FakeTactileHand
    cameras: FakeDepthCameras
    explorer: FakeExplorer
    records: FakeHapticRecords
    log: FakeCampaignLog
    logic: HapticTrials | None = None

    def run(self, *, next_trial_id: int = 0, **config: object) -> CampaignResult:
        settings = {"campaign": "c", "objects": ["bottle"], "methods": ["grid"], "runs": 1,
                    "n_probes": N_PROBES, "n_lifts": N_LIFTS, "hold_s": 2.0, "seed": 4,
                    "show_progress": False, **config}
        cfg = HapticConfig(**settings)  # type: ignore[arg-type]
        self.log.next_trial_id = next_trial_id
        ports = HapticPorts(clock=self.clock, hand=self.hand, cameras=self.cameras,
                            explorer=self.explorer, world=self.world, records=self.records,
                            events=self.log)
        self.logic = HapticTrials(cfg, ports)
        runner = CampaignRunner(self.logic, self.log, self.clock, cfg.campaign_settings())
        return asyncio.run(runner.run())


def fake_cell(seed: int = 0) -> Cell:
    world = FakeHapticWorld(seed=seed)
    clock = FakeClock()
    return Cell(world, clock, FakeTactileHand(world, clock), FakeDepthCameras(world),
                FakeExplorer(), FakeHapticRecords(), FakeCampaignLog())


def test_a_run_probes_lifts_and_records_on_the_fakes() -> None:
    cell = fake_cell()
    cell.world.lift_script.extend(["stable", "partial"])
    result = cell.run(methods=["grid", "ubo"])
    assert result.complete and result.outcomes == {"completed": 2}
    assert [cell.log.states(k) for k in (0, 1)] == [RUN_STATES, RUN_STATES]
    assert cell.world.randomized_seeds == [4000, 4001]
    assert [r.run_id for r in cell.explorer.created] == ["c-0000-0", "c-0001-0"]
    assert [r.seed for r in cell.explorer.created] == [4000, 4001]
    np.testing.assert_allclose(cell.explorer.created[1].input_noise_cov, 0.007 ** 2 * np.eye(2))

    grid, ubo = cell.records.runs
    assert (grid.method, grid.outcome, grid.n_probes) == ("grid", Outcome.COMPLETED, N_PROBES)
    assert grid.outcome in REPORTED_OUTCOMES and ubo.run_id == "c-0001-0"
    # the fake bottle (58 x 95 x 190 mm), long side across the grip axis at (0.45, 0)
    np.testing.assert_allclose(np.sort(grid.box_extent[:2]), [0.058, 0.095], atol=0.008)
    assert grid.box_extent[2] == pytest.approx(0.19, abs=0.008)
    np.testing.assert_allclose(grid.box_midpoint[:2], [0.45, 0.0], atol=0.01)
    assert (grid.stability.stable, grid.stability.partial) == (1, 1)
    assert grid.stability.stability_score == pytest.approx(75.0)

    probes = [p for p in cell.records.probes if p.trial_id == 0]
    assert [p.probe for p in probes] == list(range(N_PROBES))
    (lo0, hi0), (lo1, hi1) = grid.probe_bounds
    for p in probes:
        assert lo0 <= p.x[0] <= hi0 and lo1 <= p.x[1] <= hi1
        assert p.metric.n_contacts == 4 and p.metric.q_v > 0
        assert p.object_pose_true is not None and p.tactile.fingers[0] == "thumb"
    # grid recommends its best observation, and the lifts are made there
    best = max(probes, key=lambda p: p.metric.q_v)
    np.testing.assert_array_equal(grid.best_x, best.x)
    assert grid.best_observed == best.metric.q_v
    lifts = [lift for lift in cell.records.lifts if lift.trial_id == 0]
    assert [lift.outcome for lift in lifts] == [LiftOutcome.STABLE, LiftOutcome.PARTIAL]
    assert all(lift.object_rise_true_m == pytest.approx(0.10) for lift in lifts)
    # the lifts' perturbations are the run's seeded lift stream, shared by the methods
    rng = disturbance_rng(4, 0, 0, 1)
    for lift in lifts:
        drawn = draw_placement(rng, object_sigma_m=0.005, yaw_sigma_rad=0.05,
                               hand_sigma_m=0.005)
        np.testing.assert_array_equal(lift.placement.hand_m, drawn.hand_m)
        np.testing.assert_array_equal(lift.x, grid.best_x + drawn.hand_m)
    assert [lift.placement.object_dyaw_rad for lift in cell.records.lifts[N_LIFTS:]] == [
        lift.placement.object_dyaw_rad for lift in lifts]
    assert cell.log.events[-1].kind is EventKind.CAMPAIGN_ENDED
    assert cell.logic.probes_done == 2 * N_PROBES and cell.logic.lifts_done == 2 * N_LIFTS


def test_the_commands_of_a_run_start_and_a_probe_in_order() -> None:
    cell = fake_cell()
    cell.run(n_probes=1, n_lifts=1)
    actions = [r.action for r in cell.hand.requests]
    A = TactileHandAction
    # run start: open, park; approach: above, close to, back above; probe: above, down,
    # close, open, up; lift: above, down, close, lift, put down, open, up
    assert actions == [A.OPEN, A.MOVE, A.MOVE, A.MOVE, A.MOVE, A.MOVE, A.MOVE, A.CLOSE, A.OPEN,
                       A.MOVE, A.MOVE, A.MOVE, A.CLOSE, A.LIFT, A.LIFT, A.OPEN, A.MOVE]
    park = cell.hand.requests[1].target
    np.testing.assert_array_equal(park.position_m, [0.30, 0.45, 0.35])
    np.testing.assert_array_equal(park.orientation_xyzw, [1.0, 0.0, 0.0, 0.0])
    close = cell.hand.requests[7]
    assert (close.contact_threshold_n, close.grasp_force_n) == (0.3, 5.0)
    assert cell.hand.requests[0].timeout_s == 1.5 and close.timeout_s == 15.0
    assert [r.lift_height_m for r in cell.hand.requests if r.action is A.LIFT] == [0.1, -0.1]
    # the object is placed at its nominal pose, then re-placed before each grasp
    assert len(cell.world.placements) == 3


def test_a_failed_hand_command_is_recovered_and_recorded_as_hand_failed() -> None:
    cell = fake_cell()
    cell.hand.failures.append(TactileHandCode.BUSY)
    cell.hand.fail_when = lambda request: request.action is TactileHandAction.CLOSE
    result = cell.run()
    (run,) = cell.records.runs
    assert run.outcome == Outcome.HAND_FAILED and "close at the probe 0: code 3" in run.reason
    assert run.outcome not in REPORTED_OUTCOMES and result.complete  # one failure: go on
    assert cell.log.states(0)[-3:] == ["PROBE", "RECOVER", "RECORD"]
    # recovery: open, then park
    assert [r.action for r in cell.hand.requests[-2:]] == [TactileHandAction.OPEN,
                                                           TactileHandAction.MOVE]


def test_an_open_that_times_out_is_not_a_failure() -> None:
    cell = fake_cell()
    cell.hand.open_timeouts = 3
    assert cell.run().outcomes == {"completed": 1}


def test_a_failed_recovery_still_records_the_first_failure() -> None:
    cell = fake_cell()
    cell.hand.failures.extend([TactileHandCode.INVALID, TactileHandCode.TIMEOUT])
    cell.hand.fail_when = lambda request: request.action is TactileHandAction.LIFT or (
        request.action is TactileHandAction.OPEN and len(cell.hand.failures) == 1)
    cell.run()
    (run,) = cell.records.runs
    assert run.outcome == Outcome.HAND_FAILED and "lift 0: code 1" in run.reason
    ended = cell.log.ended()[0]
    assert ended.outcome == "hand_failed"
    assert cell.log.states(0)[-2:] == ["RECOVER", "RECORD"]


def test_a_failed_capture_and_an_empty_table_are_failed_runs() -> None:
    cell = fake_cell()
    cell.cameras.failures = 1
    cell.run()
    assert cell.records.runs[0].outcome == Outcome.FAILED
    assert "capture clouds: scripted" in cell.records.runs[0].reason

    cell = fake_cell()
    cell.cameras.hide_objects = True
    cell.run()
    (run,) = cell.records.runs
    assert run.outcome == Outcome.DETECTION_FAILED and run.reason.startswith("detection:")
    assert run.box_midpoint is None and run.probe_bounds is None and run.n_probes == 0
    assert np.isnan(run.best_x).all() and np.isnan(run.best_world).all()


def test_an_object_too_wide_fails_the_approach_with_the_papers_message() -> None:
    cell = fake_cell()
    cell.run(grip_size_m=0.03)
    (run,) = cell.records.runs
    assert run.outcome == Outcome.APPROACH_FAILED and "Object too wide to grasp" in run.reason
    assert run.box_extent is not None and run.probe_bounds is None


def test_refused_services_fail_the_run_and_failures_in_a_row_abort() -> None:
    cell = fake_cell()
    cell.explorer.refuse["create_run"] = "bounds: low >= high"
    result = cell.run(runs=3, max_consecutive_failures=2)
    assert not result.complete and result.reason == "2 failed runs in a row"
    assert [r.outcome for r in cell.records.runs] == [Outcome.FAILED, Outcome.FAILED]
    assert "create the exploration run: bounds" in cell.records.runs[0].reason
    assert [e.trial_id for e in cell.log.ended()] == [0, 1]


def test_the_first_remove_may_be_refused_a_refused_spawn_may_not() -> None:
    cell = fake_cell()
    assert cell.run().complete  # no object before the first placement: refused, ignored
    cell = fake_cell()
    cell.world.refuse["spawn"] = "spawning is switched off"
    cell.run()
    (run,) = cell.records.runs
    assert run.outcome == Outcome.FAILED and "spawning is switched off" in run.reason


def test_a_dropped_and_a_missed_lift_are_failures_with_the_ground_truth() -> None:
    cell = fake_cell()
    cell.world.lift_script.extend(["drop", "miss"])
    cell.run()
    drop, miss = cell.records.lifts
    assert (drop.outcome, miss.outcome) == (LiftOutcome.FAILURE, LiftOutcome.FAILURE)
    assert drop.reason.startswith("dropped") and miss.reason.startswith("not lifted")
    assert drop.object_rise_true_m == pytest.approx(0.0, abs=1e-9)
    assert miss.object_rise_true_m == pytest.approx(0.0, abs=1e-9)
    assert cell.records.runs[0].stability.stability_score == 0.0


def test_a_resumed_campaign_starts_at_the_index_under_a_new_run_id() -> None:
    cell = fake_cell()
    cell.run(methods=["grid", "ubo"], next_trial_id=1)
    first = cell.explorer.created[0]
    cell.records.runs.clear()
    cell.explorer.created.clear()
    # the run was cut short: the explorer holds its run, the redone run gets the next id
    result = cell.run(methods=["grid", "ubo"], next_trial_id=1)
    assert [r.trial_id for r in cell.records.runs] == [1]
    assert result.trials_done == 1 and cell.log.settled == 2
    (redo,) = cell.explorer.created
    assert (first.run_id, redo.run_id) == ("c-0001-0", "c-0001-1")
    assert redo.method == "ubo" and redo.seed == first.seed


def test_a_complete_campaign_resumed_has_nothing_to_do() -> None:
    cell = fake_cell()
    result = cell.run(next_trial_id=1)
    assert result.complete and result.trials_done == 0 and cell.hand.requests == []


def test_state_machine_and_bad_parameters() -> None:
    sources = {t.source for t in HAPTIC_TRANSITIONS}
    assert State.FINISHED not in sources
    assert all(s in sources for s in State if s is not State.FINISHED)
    with pytest.raises(ValueError, match="objects"):
        HapticConfig(objects=["teapot"])
    with pytest.raises(ValueError, match="methods"):
        HapticConfig(methods=["random"])
    with pytest.raises(ValueError, match="hold_s"):
        HapticConfig(hold_s=0.0)
    with pytest.raises(ValueError, match="workspace_max_m"):
        HapticConfig(workspace_max_m=[0.0, 0.0, 0.0])


def test_the_documented_machine_is_the_machine() -> None:
    block = DOC.read_text().split("```mermaid\n", 1)[1].split("```", 1)[0]
    assert block == haptic_machine().to_mermaid()


def _close(request: TactileHandRequest) -> bool:
    return request.action is TactileHandAction.CLOSE


def _move(request: TactileHandRequest) -> bool:
    return request.action is TactileHandAction.MOVE


@pytest.mark.parametrize("action", [TactileHandAction.CLOSE, TactileHandAction.MOVE])
def test_an_ignored_hand_command_is_sent_again_and_the_run_is_the_same(
        action: TactileHandAction) -> None:
    clean = fake_cell()
    clean.run()
    cell = fake_cell()

    def elsewhere(request: TactileHandRequest) -> bool:
        """`action`, and a move only when it goes somewhere (one to here is done already)."""
        return request.action is action and (request.target is None or not np.allclose(
            request.target.position_m, cell.world.palm))

    cell.hand.ignored, cell.hand.ignore_when = 1, elsewhere
    result = cell.run()
    assert result.outcomes == {"completed": 1}
    assert [p.metric.q_v for p in cell.records.probes] == [
        p.metric.q_v for p in clean.records.probes]
    assert len(cell.hand.requests) == len(clean.hand.requests) + 1
    [(_, resend)] = cell.log.resends()
    assert resend.driver == "tactile_hand_driver" and resend.took_effect
    assert resend.command.startswith(action.name.lower()) and clean.log.resends() == []


def test_a_close_that_never_takes_effect_is_a_fault_never_a_probe() -> None:
    cell = fake_cell()
    cell.hand.ignored, cell.hand.ignore_when = 1000, _close
    result = cell.run(runs=2)
    assert [r.outcome for r in cell.records.runs] == [Outcome.FAULT, Outcome.FAULT]
    assert not result.complete and result.reason.startswith("2 faults in a row")
    assert cell.records.runs[0].reason.startswith(
        "tactile_hand_driver: close at the probe 0 had no effect (hand open)")
    assert cell.records.probes == [] and Outcome.FAULT not in REPORTED_OUTCOMES


def test_a_move_that_never_reaches_is_a_fault() -> None:
    cell = fake_cell()
    cell.hand.ignored, cell.hand.ignore_when = 1000, _move
    cell.run()
    (run,) = cell.records.runs
    assert run.outcome == Outcome.FAULT
    assert run.reason.startswith("tactile_hand_driver: move to ") and "had no effect (palm " in (
        run.reason)
