"""The grasp-and-drop trial logic on the campaign engine over fake ports: no ROS, no physics.

Each recovery path of the machine is one scripted campaign run by `asyncio.run` in
milliseconds; the ROS end-to-end versions are in test/regrasp_cell/nodes/test_grasp_drop_runner.py.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from grasp_density import grasp_drop as gd
from grasp_density.grasp_drop.records import ERROR_CLASS
from grasp_density.grasp_drop.trials import (
    GraspDropConfig,
    GraspDropPorts,
    GraspDropTrials,
    grasp_drop_machine,
)
from regrasp_cell.campaign import (
    FAULT_OUTCOME,
    CampaignResult,
    CampaignRunner,
    EstimateFailure,
    GripperAction,
    GripperRequest,
    MoveCode,
    MoveRequest,
    MoveResult,
    StepFailed,
)
from regrasp_cell.fsm.errors import InvalidTransition
from regrasp_cell.testing.fake_grasp_drop import (
    FakeDemoPlanner,
    FakeDensityServer,
    FakeDropWorld,
    FakePointCameras,
    FakeReachability,
    FakeRecorderIndex,
)
from regrasp_cell.testing.fake_ports import (
    FakeArm,
    FakeCampaignLog,
    FakeClock,
    FakeEstimator,
    FakeGripper,
    FakeRecords,
    FakeWorldPorts,
)

OC = gd.Outcome
FULL_CYCLE = ["BEGIN_TRIAL", "ESTIMATE_POSE", "PRODUCE_GRASP", "PLAN", "APPROACH", "CLOSE",
              "LIFT", "DROP", "RELEASE", "RECORD"]
FREE_PLANNER = {"planner_floor_z_m": -1.0, "planner_max_object_points": 100_000}


@dataclass
class Cell:
    world: FakeDropWorld
    clock: FakeClock
    arm: FakeArm
    gripper: FakeGripper
    reach: FakeReachability
    cameras: FakePointCameras
    world_ports: FakeWorldPorts
    density: FakeDensityServer
    demo: FakeDemoPlanner
    recorder: FakeRecorderIndex
    records: FakeRecords
    log: FakeCampaignLog
    logic: GraspDropTrials | None = None

    def run(self, *, next_trial_id: int = 0, **config: object) -> CampaignResult:
        settings = {"campaign": "c", "objects": ["knife"], "trials_initial": 3,
                    "trials_empirical": 0, "trials_best": 0, "seed": 100,
                    "show_progress": False, **FREE_PLANNER, **config}
        cfg = GraspDropConfig(**settings)
        self.log.next_trial_id = next_trial_id
        ports = GraspDropPorts(
            clock=self.clock, arm=self.arm, gripper=self.gripper, reachability=self.reach,
            cameras=self.cameras, estimator=FakeEstimator(self.world), world=self.world_ports,
            density=self.density, demo_planner=self.demo, recorder=self.recorder,
            records=self.records, events=self.log)
        self.logic = GraspDropTrials(cfg, ports)
        runner = CampaignRunner(self.logic, self.log, self.clock, cfg.campaign_settings())
        return asyncio.run(runner.run())

    def outcomes(self) -> list[str]:
        return [r.outcome for r in self.records.records]


def fake_cell(seed: int = 1) -> Cell:
    world = FakeDropWorld(seed=seed)
    clock = FakeClock()
    return Cell(world, clock, FakeArm(world, clock), FakeGripper(world, clock),
                FakeReachability(), FakePointCameras(world), FakeWorldPorts(world),
                FakeDensityServer(seed=seed), FakeDemoPlanner(), FakeRecorderIndex(),
                FakeRecords(), FakeCampaignLog())


def test_successful_trials_and_what_their_records_hold() -> None:
    cell = fake_cell()
    result = cell.run()
    assert result.complete and result.outcomes == {"success": 3}
    assert cell.log.states(0) == ["BEGIN_TRIAL", "PREPARE_PHASE", *FULL_CYCLE[1:]]
    assert cell.log.states(1) == FULL_CYCLE
    assert cell.density.calls[:2] == [("load", "c_knife_initial"), ("set_initial",
                                                                      "c_knife_initial")]
    assert cell.world_ports.randomized_seeds == [100, 101, 102]
    for k, record in enumerate(cell.records.records):
        assert (record.trial_id, record.seed, record.object, record.mode, record.phase) == (
            k, 100 + k, "knife", gd.Mode.INITIAL, 0)
        assert record.error_class is gd.ErrorClass.S and record.outcome is OC.SUCCESS
        np.testing.assert_allclose(record.T_world_object @ record.T_object_grasp,
                                   record.T_world_grasp, atol=1e-12)
        sample = cell.density.samples[k]
        assert record.density == sample.grasps[0][1] and record.rejected == 0
        assert record.fitness == 0.95 and record.finger_gap_m > 0
        # the estimate is noisy, ground truth exact (the object as it lay before the grasp)
        assert 0 < np.linalg.norm(record.T_world_object[:3, 3] - record.T_world_true[:3, 3]) < 0.01
        assert f'"seed": {100 + k}' in record.hidden_params_json
        assert record.duration_s > 0
    # step vii draws its drop pose from the trial's seed: trial 1 draws nothing before it
    drops = [r for r, _ in cell.arm.requests if not r.linear and r.T_world_hand[2, 3] == 0.5]
    cfg = cell.logic.config
    expected = gd.drop_pose(np.random.default_rng(101), cfg.workspace_centre_xy_m,
                            cfg.drop_spread_m, cfg.drop_height_m)
    np.testing.assert_array_equal(drops[1].T_world_hand, expected)


def test_a_planner_rejection_keeps_the_pose_for_the_next_trial() -> None:
    cell = fake_cell()
    cell.run(trials_initial=2, planner_floor_z_m=1.0)
    assert cell.outcomes() == [OC.PLANNER_COLLISION, OC.PLANNER_COLLISION]
    assert "under the planner's floor" in cell.records.records[0].reason
    assert cell.log.states(1) == ["BEGIN_TRIAL", "PRODUCE_GRASP", "PLAN", "RECORD"]
    assert cell.records.records[1].T_world_object is cell.records.records[0].T_world_object


def test_unreachable_grasps_are_not_counted_and_respawn_after_max_unreachable() -> None:
    cell = fake_cell()
    cell.reach.unreachable = 2
    cell.run(trials_initial=1, max_unreachable=2)
    assert cell.outcomes() == [OC.UNREACHABLE, OC.UNREACHABLE, OC.RESPAWNED, OC.SUCCESS]
    assert cell.records.records[0].rejected == 1
    assert cell.log.states(2) == ["BEGIN_TRIAL", "ESTIMATE_POSE", "RESPAWN", "RECORD"]
    assert cell.records.records[2].reason.startswith("put back: no reachable grasp")
    assert cell.world.spawned == 2 and len(cell.world.objects) == 1


@pytest.mark.parametrize(("script", "outcome", "state"), [
    ("empty", OC.EMPTY, "CLOSE"), ("slip", OC.DROPPED, "LIFT"),
    ("approach", OC.COLLISION, "APPROACH"), ("transit", OC.NO_PATH, "APPROACH"),
    ("lift_ik", OC.NO_PATH, "LIFT")])
def test_each_failure_after_the_plan_is_recovered_and_recorded(script: str, outcome: gd.Outcome,
                                                               state: str) -> None:
    cell = fake_cell()
    if script == "empty":
        cell.world.close_script.append(False)
    elif script == "slip":
        cell.world.slips = 1
    else:
        code = MoveCode.IK_FAILED if script == "lift_ik" else MoveCode.COLLISION
        cell.arm.failures.append(code)
        band = {"approach": (0.0, 0.05), "transit": (0.08, 0.12), "lift_ik": (0.15, 0.2)}[script]
        cell.arm.fail_when = lambda world, target: band[0] < target[2, 3] < band[1]
    cell.run(trials_initial=2)
    first = cell.records.records[0]
    assert first.outcome is outcome and cell.outcomes()[-1] == OC.SUCCESS
    states = cell.log.states(0)
    assert states[states.index(state) + 1:] == ["RECOVER", "RECORD"]
    assert first.error_class == gd.error_class(outcome)
    assert cell.world.held is None  # the recovery opened the hand


def test_pose_failures_are_recorded_then_the_object_is_put_back() -> None:
    cell = fake_cell()
    cell.density.saved["c_knife_initial"] = "saved"
    cell.world.estimate_failures.extend([EstimateFailure.POOR_FITNESS] * 3)
    cell.run(trials_initial=1, max_pose_failures=3)
    assert cell.outcomes() == [OC.POSE_FAILED] * 3 + [OC.RESPAWNED, OC.SUCCESS]
    assert cell.records.records[0].T_world_object is None
    assert cell.records.records[3].reason == "put back: pose failures in a row: put the object back"
    # an empty workspace is put back at once
    cell = fake_cell()
    cell.density.saved["c_knife_initial"] = "saved"
    cell.world.estimate_failures.append(EstimateFailure.NO_CLUSTER)
    cell.run(trials_initial=1)
    assert cell.outcomes() == [OC.RESPAWNED, OC.SUCCESS]


def test_a_failed_initial_density_estimate_is_a_pose_failure() -> None:
    cell = fake_cell()
    cell.world.estimate_failures.append(EstimateFailure.POOR_FITNESS)
    cell.run(trials_initial=1)
    first = cell.records.records[0]
    assert first.outcome is OC.POSE_FAILED
    assert first.reason.startswith("initial density: pose estimate failed: scripted failure")
    assert cell.log.states(0) == ["BEGIN_TRIAL", "PREPARE_PHASE", "RECOVER", "RECORD"]
    assert cell.log.states(1)[:2] == ["BEGIN_TRIAL", "PREPARE_PHASE"]
    assert cell.outcomes()[-1] == OC.SUCCESS


def test_failures_in_a_row_abort_the_campaign_as_incomplete() -> None:
    cell = fake_cell()
    cell.world_ports.refuse["randomize"] = "randomizing is switched off"
    result = cell.run(max_consecutive_failures=3)
    assert not result.complete and result.reason == "3 failed trials in a row"
    assert cell.outcomes() == [OC.FAILED] * 3
    assert "randomizing is switched off" in cell.records.records[0].reason
    assert cell.records.records[0].error_class is gd.ErrorClass.NONE


def test_a_resumed_campaign_replays_the_recorded_outcomes_and_fits_after_the_recorder() -> None:
    cell = fake_cell()
    cell.density.saved["c_knife_initial"] = "saved"
    cell.recorder.recorded = [OC.SUCCESS, OC.PLANNER_COLLISION, OC.SUCCESS]
    result = cell.run(next_trial_id=3, trials_empirical=1)
    assert result.complete and [r.trial_id for r in cell.records.records] == [3]
    (record,) = cell.records.records
    assert (record.mode, record.phase, record.outcome) == (gd.Mode.EMPIRICAL, 1, OC.SUCCESS)
    assert cell.recorder.waited_for == [3] and cell.log.settled == 1
    (fit,) = cell.density.fits
    assert (fit.name, fit.source, fit.campaign, fit.campaign_object, fit.campaign_mode) == (
        "c_knife_empirical", "c_knife_initial", "c", "knife", gd.Mode.INITIAL)
    assert cell.density.calls[-1] == ("sample", "c_knife_empirical")
    # a campaign whose recorded outcomes complete it opens no trial
    cell = fake_cell()
    cell.recorder.recorded = [OC.SUCCESS] * 3
    assert cell.run(next_trial_id=3).complete and cell.records.records == []


def test_the_fit_waits_for_the_recorder_and_fails_without_it() -> None:
    cell = fake_cell()
    cell.density.saved["c_knife_initial"] = "saved"
    cell.recorder.recorded = [OC.SUCCESS]
    cell.recorder.closes = False
    result = cell.run(next_trial_id=1, trials_initial=1, trials_empirical=1,
                      max_consecutive_failures=2)
    assert not result.complete and cell.outcomes() == [OC.FAILED, OC.FAILED]
    assert cell.records.records[0].reason == (
        "empirical density: the recorder did not close the trials")


def test_best_achievable_re_drops_the_object_after_a_rejected_draw() -> None:
    cell = fake_cell()
    cell.density.saved.update({"c_knife_initial": "saved", "c_knife_empirical": "saved"})
    cell.run(trials_initial=0, trials_best=2, best_n=5, planner_floor_z_m=1.0)
    assert cell.outcomes() == [OC.PLANNER_COLLISION, OC.RESPAWNED, OC.PLANNER_COLLISION]
    assert cell.log.states(1) == ["BEGIN_TRIAL", "RESPAWN", "RECORD"]
    assert cell.records.records[1].reason.startswith("re-drop: every best-achievable")
    first = cell.records.records[0]
    densities = [d for _, d in cell.density.samples[0].grasps]
    assert len(densities) == 5 and densities == sorted(densities, reverse=True)
    assert first.density == densities[0] and first.rejected == 0 and first.mode is gd.Mode.BEST


def test_a_demonstration_density_comes_from_the_box_planner_grasps() -> None:
    cell = fake_cell()
    cell.run(trials_initial=1, trials_demo=1)
    assert ("set_particles", "c_knife_demo") in cell.density.calls
    assert [r.mode for r in cell.records.records][-1] is gd.Mode.DEMO
    cell = fake_cell()
    cell.demo.grasps = 0
    cell.run(trials_initial=1, trials_demo=1, max_consecutive_failures=1)
    assert cell.records.records[-1].reason == (
        "demonstration density: no planner grasps: no box")


class _HomeTimesOut(FakeArm):
    """The move home after the release does not answer (once)."""

    async def move(self, request: MoveRequest, what: str) -> MoveResult:
        if what == "move to home" and self.world.held is None and self.world.moves > 3:
            self.fail_home, fail = False, getattr(self, "fail_home", True)
            if fail:
                raise StepFailed("move to home: no answer within 32 s", OC.FAILED)
        return await super().move(request, what)


def test_a_success_stays_a_success_when_the_move_home_fails() -> None:
    cell = fake_cell()
    cell.arm = _HomeTimesOut(cell.world, cell.clock)
    cell.run(trials_initial=1)
    (record,) = cell.records.records
    assert record.outcome is OC.SUCCESS and record.reason == ""
    assert cell.log.states(0)[-3:] == ["RELEASE", "RECOVER", "RECORD"]


def test_fsm_table_runs_a_trial_and_rejects_shortcuts():
    m = grasp_drop_machine()
    T = gd.trials.Trigger
    for trigger in (T.START, T.NEED_POSE, T.FOUND, T.GRASP, T.FEASIBLE, T.REACHED, T.HELD,
                    T.HELD, T.AT_DROP, T.RELEASED, T.NEXT):
        m.fire(trigger)
    assert m.state is gd.trials.State.BEGIN_TRIAL
    m.fire(T.HAVE_POSE)  # after E_p the object did not move: straight to step ii
    m.fire(T.GRASP)
    m.fire(T.PLANNER_COLLISION)
    assert m.state is gd.trials.State.RECORD
    with pytest.raises(InvalidTransition):
        m.fire(T.HELD)
    # every move step can end in each way a move fails (the runner's _move_failure)
    for state in (gd.trials.State.APPROACH, gd.trials.State.LIFT):
        assert {T.COLLIDED, T.NO_PATH, T.FAILED} <= set(m.allowed(state))
    assert "PLAN --> RECORD: PLANNER_COLLISION" in m.to_mermaid()


def test_fsm_re_drops_after_a_rejected_best_achievable_trial():
    m = grasp_drop_machine()
    T = gd.trials.Trigger
    for trigger in (T.START, T.NEED_POSE, T.FOUND, T.GRASP, T.PLANNER_COLLISION, T.NEXT,
                    T.REDROP):
        m.fire(trigger)
    assert m.state is gd.trials.State.RESPAWN
    m.fire(T.RESPAWNED)
    m.fire(T.NEXT)
    m.fire(T.NEED_POSE)  # after the re-drop the pose is estimated again (step i)
    assert m.state is gd.trials.State.ESTIMATE_POSE
    assert "BEGIN_TRIAL --> RESPAWN: REDROP" in m.to_mermaid()


def test_the_docs_show_the_machine() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "grasp_drop.md").read_text()
    block = doc.split("```mermaid\n", 1)[1].split("```", 1)[0]
    assert block == grasp_drop_machine().to_mermaid()


def _empty_hand_close(world: FakeDropWorld, request: GripperRequest) -> bool:
    return request.action is GripperAction.CLOSE and world.held is None


def test_an_ignored_close_is_sent_again_and_the_trial_is_a_success() -> None:
    cell = fake_cell()
    cell.gripper.ignored, cell.gripper.ignore_when = 1, _empty_hand_close
    result = cell.run()
    assert result.complete and result.outcomes == {"success": 3}
    closes = [r for r, _ in cell.gripper.requests if r.action is GripperAction.CLOSE]
    assert len(closes) == 3 + 1
    assert [(r.driver, r.command, r.took_effect) for _, r in cell.log.resends()] == [
        ("gripper_driver", "close", True)]


def test_a_close_that_never_takes_effect_is_a_fault_never_an_empty_grasp() -> None:
    cell = fake_cell()
    cell.gripper.ignored, cell.gripper.ignore_when = 1000, _empty_hand_close
    result = cell.run()
    assert cell.outcomes() == [FAULT_OUTCOME, FAULT_OUTCOME]
    assert not result.complete and result.reason.startswith("2 faults in a row")
    assert cell.records.records[0].reason == (
        "gripper_driver: close had no effect (gap 80.0 mm before and after)")
    assert OC.FAULT not in ERROR_CLASS  # logged, never counted
    closes = [r for r, _ in cell.gripper.requests if r.action is GripperAction.CLOSE]
    assert len(closes) == 2 * 2


def test_a_capture_without_points_is_sent_again_then_a_fault() -> None:
    cell = fake_cell()
    cell.cameras.empty = 1
    assert cell.run().outcomes == {"success": 3}
    cell = fake_cell()
    cell.cameras.empty = 1000
    cell.run()
    assert cell.outcomes()[:2] == [FAULT_OUTCOME, FAULT_OUTCOME]
    assert cell.records.records[0].reason == (
        "depth_camera: capture clouds had no effect (0 points)")


def test_a_trial_the_recorder_lost_is_run_again_and_counted_once() -> None:
    cell = fake_cell()
    cell.log.lose.append(1)
    result = cell.run()
    assert [r.trial_id for r in cell.records.records] == [0, 1, 1, 2]
    # the protocol counted trial 1 once: three counted trials end the phase at trial 2
    assert result.complete and cell.logic.outcomes == [OC.SUCCESS] * 3
