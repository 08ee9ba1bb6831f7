"""The expert-grasping trial logic on the campaign engine over fake ports: no ROS, no physics.

Each recovery path is one scripted campaign run by `asyncio.run`; the object/table split is the
real one, on the fake cameras' rendered cloud. The ROS end-to-end version is
test/regrasp_cell/nodes/test_expert_grasp_runner.py."""

from __future__ import annotations

import asyncio
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

from box_grasping.evaluation import placements
from box_grasping.records import Method, Outcome
from box_grasping.trials import (
    QUINTIC_TIME_PER_SPEED,
    ExpertConfig,
    ExpertPorts,
    ExpertTrials,
    expert_machine,
)
from regrasp_cell.campaign import (
    CampaignResult,
    CampaignRunner,
    EventKind,
    GripperAction,
    GripperRequest,
    MoveCode,
)
from regrasp_cell.sim.hands import HAND_SPECS, HandKind
from regrasp_cell.testing.fake_expert import (
    FakeBoxPlanner,
    FakeOutputs,
    FakePointCameras,
    FakeReachability,
    FakeTableWorld,
)
from regrasp_cell.testing.fake_ports import FakeArm, FakeCampaignLog, FakeClock, FakeGripper
from regrasp_cell.testing.fake_world import FakeWorld

REPO = Path(__file__).resolve().parents[2]
HAPPY_STATES = ["BEGIN_TRIAL", "PLACE_OBJECT", "PERCEIVE", "PLAN", "GRASP", "LIFT", "RECORD"]


@dataclass
class Cell:
    world: FakeWorld
    clock: FakeClock
    arm: FakeArm
    gripper: FakeGripper
    cameras: FakePointCameras
    planner: FakeBoxPlanner
    reachability: FakeReachability
    table: FakeTableWorld
    outputs: FakeOutputs
    log: FakeCampaignLog
    logic: ExpertTrials | None = None
    own_planners: dict = dataclasses.field(default_factory=dict)

    def run(self, *, next_trial_id: int = 0, **config: object) -> CampaignResult:
        values = dict(campaign="c", objects=["cup", "juice_box"], placements_per_object=2,
                      seed=3, show_progress=False, methods=["expert", "geometric"])
        values.update(config)
        cfg = ExpertConfig(**values)
        self.log.next_trial_id = next_trial_id
        ports = ExpertPorts(clock=self.clock, arm=self.arm, gripper=self.gripper,
                            cameras=self.cameras, planner=self.planner,
                            reachability=self.reachability, world=self.table, setup=self.table,
                            outputs=self.outputs, log=self.outputs, events=self.log,
                            method_planners=self.own_planners)
        self.logic = ExpertTrials(cfg, ports)
        runner = CampaignRunner(self.logic, self.log, self.clock, cfg.campaign_settings())
        return asyncio.run(runner.run())

    def records(self) -> list:
        return self.outputs.records


def fake_cell() -> Cell:
    world = FakeWorld(initial_cubes=0)
    clock = FakeClock()
    return Cell(world, clock, FakeArm(world, clock), FakeGripper(world, clock),
                FakePointCameras(world), FakeBoxPlanner(), FakeReachability(),
                FakeTableWorld(world), FakeOutputs(), FakeCampaignLog())


def test_both_methods_grasp_every_placement_and_the_records_say_what_happened() -> None:
    cell = fake_cell()
    result = cell.run()
    assert result.complete and result.outcomes == {"success": 8}
    records = cell.records()
    assert [r.trial_id for r in records] == list(range(8))
    assert [r.method for r in records] == [Method.EXPERT, Method.GEOMETRIC] * 4
    expected = placements(["cup", "juice_box"], 2, 3, (0.42, 0.58), (-0.12, 0.12))
    for r in records:
        pl = expected[r.trial_id // 2]
        assert (r.object_name, r.placement, r.seed) == (pl.name, pl.index, pl.seed)
        assert r.placement_xy_yaw == (pl.x_m, pl.y_m, pl.yaw_rad)
        assert r.success and r.outcome == Outcome.SUCCESS and r.reason.startswith("gap 50.0 mm")
        assert r.gap_after_lift_m == pytest.approx(0.05)
        # ground truth: the object rose with the hand by the lift
        assert r.true_rise_m == pytest.approx(0.15)
        assert r.T_world_object_before[2, 3] == pytest.approx(0.025)
        assert r.object_points > 100 and r.environment_points > 2000 and r.n_boxes == 1
        assert f'"seed": {pl.seed}' in r.hidden_params_json
        assert r.duration_s > ExpertConfig().settle_s
    expert, baseline = records[0], records[1]
    assert (expert.face, expert.side, expert.plan_ms) == ("+z", "short", 12.5)
    assert (baseline.face, baseline.side, baseline.box_rank) == ("center", "shortest", 0)
    # both methods of a placement on the same rebuilt world
    assert cell.table.resets == [(pl.seed, True) for pl in expected for _ in range(2)]
    assert {kind for kind, *_ in cell.table.placed} == {"cup", "juice_box"}
    assert cell.cameras.requests == [["cam0", "cam1"]] * 8
    assert cell.log.states(5) == HAPPY_STATES
    assert cell.logic.status_message() == "expert: 4/4 success, geometric: 4/4 success"


def test_the_ablation_methods_ask_their_own_planners_and_execute_the_chosen_grasp() -> None:
    cell = fake_cell()
    centered, checked = FakeBoxPlanner(), FakeBoxPlanner()
    checked.grasp_offset_m = np.array([0.0, 0.0, 0.01])
    cell.own_planners = {Method.CENTERED: centered, Method.GEOMETRIC_CHECKED: checked}
    result = cell.run(objects=["cup"], placements_per_object=1, methods=[str(m) for m in Method])
    assert result.complete and result.outcomes == {"success": 4}
    records = cell.records()
    assert [r.method for r in records] == list(Method)
    # the tree's planner serves expert and geometric, each other method its own node
    assert (len(cell.planner.calls), len(centered.calls), len(checked.calls)) == (2, 1, 1)
    by = {r.method: r for r in records}
    # methods whose planner chooses execute its grasp (the offset one of geometric_checked)
    assert by[Method.GEOMETRIC_CHECKED].T_world_grasp[2, 3] == pytest.approx(
        by[Method.CENTERED].T_world_grasp[2, 3] + 0.01)
    assert (by[Method.CENTERED].face, by[Method.GEOMETRIC].face) == ("+z", "center")
    # all four methods ran on the same placement and world seed
    assert len({(r.object_name, r.placement, r.seed) for r in records}) == 1


def test_a_method_without_its_planner_port_is_a_config_error() -> None:
    cell = fake_cell()
    with pytest.raises(ValueError, match="centered needs a planner port"):
        cell.run(methods=["expert", "centered"])


def test_the_commands_of_a_trial_in_order() -> None:
    cell = fake_cell()
    cell.world.gap_m = 0.0  # fingers left closed: the open is sent (open ones are not)
    cell.run(max_trials=1)
    (record,) = cell.records()
    T = record.T_world_grasp
    (pre, _), (grasp, _), (lift, held) = cell.arm.requests
    np.testing.assert_allclose(pre.T_world_hand[:3, 3], T[:3, 3] - 0.08 * T[:3, 2])
    assert not pre.linear and grasp.linear and lift.linear and held
    np.testing.assert_array_equal(grasp.T_world_hand, T)
    assert lift.T_world_hand[2, 3] == pytest.approx(T[2, 3] + 0.15)
    assert lift.speed_m_s == pytest.approx(QUINTIC_TIME_PER_SPEED * 0.15 / 5.5)
    assert pre.speed_m_s == grasp.speed_m_s == 0.25
    assert all(r.timeout_s == 15.0 for r, _ in cell.arm.requests)
    (open_, _), (close, _) = cell.gripper.requests
    assert (open_.action, open_.width_m, open_.force_N) == (GripperAction.OPEN, 0.08, 0.0)
    assert (close.action, close.width_m, close.force_N) == (GripperAction.CLOSE, 0.0, 40.0)


def test_a_grasp_beside_the_object_is_dropped_and_a_method_result() -> None:
    cell = fake_cell()
    cell.planner.grasp_offset_m = np.array([0.1, 0.0, 0.0])
    result = cell.run(methods=["expert"], max_consecutive_failures=2)
    assert result.complete and result.outcomes == {"dropped": 4}
    r = cell.records()[0]
    assert not r.success and "not held" in r.reason and r.gap_after_lift_m == 0.0
    assert r.true_rise_m == pytest.approx(0.0)


def test_a_refused_plan_fails_the_expert_and_never_aborts_the_campaign() -> None:
    cell = fake_cell()
    cell.planner.refuse = "no collision-free grasp on any box"
    result = cell.run(methods=["expert"], max_consecutive_failures=2)
    assert result.complete and result.outcomes == {"plan_failed": 4}
    r = cell.records()[0]
    assert r.reason == "planner: no collision-free grasp on any box" and r.T_world_grasp is None
    assert cell.log.states(0) == ["BEGIN_TRIAL", "PLACE_OBJECT", "PERCEIVE", "PLAN", "RECORD"]
    assert cell.arm.requests == []


def test_the_baseline_takes_the_first_reachable_centre_grasp() -> None:
    cell = fake_cell()
    cell.reachability.unreachable = 3
    cell.run(methods=["geometric"], max_trials=1)
    (r,) = cell.records()
    assert r.success and cell.reachability.calls == [8]
    entered = {e.state: e.reason for e in cell.log.events if e.kind is EventKind.STATE_ENTERED}
    assert entered["GRASP"] == "geometric grasp 3 of 8"


@pytest.mark.parametrize(("script", "reason"), [
    ("no_boxes", "planner gave no boxes: fake plan"),
    ("unreachable", "geometric: no reachable centre grasp on the top box"),
])
def test_a_baseline_without_a_grasp_is_plan_failed(script: str, reason: str) -> None:
    cell = fake_cell()
    cell.planner.no_boxes = script == "no_boxes"
    cell.reachability.unreachable = 8 if script == "unreachable" else 0
    cell.run(methods=["geometric"], max_trials=1)
    (r,) = cell.records()
    assert (r.outcome, r.reason) == (Outcome.PLAN_FAILED, reason)


def test_a_colliding_descent_is_an_execution_failure() -> None:
    cell = fake_cell()
    cell.arm.failures.append(MoveCode.COLLISION)
    cell.arm.fail_when = lambda world, target: target[2, 3] < 0.05
    result = cell.run(max_trials=2, max_consecutive_failures=1)
    assert result.complete and result.outcomes == {"execution_failed": 1, "success": 1}
    r = cell.records()[0]
    assert r.reason == "move to grasp: COLLISION scripted" and not r.success
    assert cell.log.states(0) == ["BEGIN_TRIAL", "PLACE_OBJECT", "PERCEIVE", "PLAN", "GRASP",
                                  "RECORD"]


def test_a_close_that_times_out_lets_the_lift_decide() -> None:
    cell = fake_cell()
    cell.gripper.close_timeouts = 1
    result = cell.run(max_trials=1)
    assert result.outcomes == {"success": 1}


def test_a_failed_capture_and_an_empty_table_are_cell_failures_that_abort() -> None:
    cell = fake_cell()
    cell.cameras.failures = 1
    cell.cameras.hide_objects = True
    result = cell.run(max_consecutive_failures=3)
    assert not result.complete and result.reason == "3 failed trials in a row"
    first, second, _ = cell.records()
    assert (first.outcome, first.reason) == (Outcome.EXECUTION_FAILED,
                                             "capture clouds: scripted: camera frame lost")
    assert second.outcome == Outcome.PERCEPTION_FAILED and second.reason.startswith(
        "perception: no cluster stands on the table")
    # the clouds of a split are published even when it found no object
    assert cell.outputs.clouds_sent[0][0] == 0 and cell.outputs.clouds_sent[0][1] > 2000
    assert cell.log.events[-1].state == "FINISHED"


def test_a_refused_world_rebuild_aborts_after_the_failures_in_a_row() -> None:
    cell = fake_cell()
    cell.table.refuse["reset"] = "the simulator is gone"
    result = cell.run(max_consecutive_failures=2)
    assert not result.complete and result.trials_done == 2
    assert [r.reason for r in cell.records()] == ["reset the world: the simulator is gone"] * 2
    assert all(r.outcome == Outcome.EXECUTION_FAILED for r in cell.records())
    assert cell.log.states(0) == ["BEGIN_TRIAL", "RECORD"]


def test_a_refused_spawn_fails_its_trial_and_a_success_resets_the_count() -> None:
    cell = fake_cell()
    cell.table.refuse["spawn"] = "kind unknown"
    result = cell.run(max_consecutive_failures=2, max_trials=1)
    (r,) = cell.records()
    assert result.complete and r.reason == "spawn cup: kind unknown"
    assert r.T_world_object_before is None and np.isnan(r.true_rise_m)


def test_method_timeouts_count_as_cell_failures() -> None:
    cell = fake_cell()
    cell.planner.timeouts = 100
    result = cell.run(max_consecutive_failures=2)
    assert not result.complete and result.outcomes == {"timeout": 2}


def test_a_bug_in_a_step_ends_its_trial_not_the_campaign() -> None:
    cell = fake_cell()
    cell.planner.bug = ValueError("chosen_index out of range")
    result = cell.run(max_trials=2)
    assert result.complete and result.outcomes == {"execution_failed": 1, "success": 1}
    assert cell.records()[0].reason == "ValueError: chosen_index out of range"
    assert cell.outputs.errors == ["trial step failed: ValueError('chosen_index out of range')"]


def test_a_resumed_campaign_runs_the_schedule_from_the_index() -> None:
    cell = fake_cell()
    result = cell.run(next_trial_id=5)
    assert [r.trial_id for r in cell.records()] == [5, 6, 7]
    assert [r.method for r in cell.records()] == [Method.GEOMETRIC, Method.EXPERT,
                                                  Method.GEOMETRIC]
    assert [(r.object_name, r.placement) for r in cell.records()] == [
        ("juice_box", 0), ("juice_box", 1), ("juice_box", 1)]
    assert result.trials_done == 3 and cell.log.settled == 1
    assert cell.log.events[0].reason == "geometric on juice_box #0"


def test_max_trials_cuts_the_campaign_and_a_complete_one_does_nothing() -> None:
    cell = fake_cell()
    assert cell.run(max_trials=3).trials_done == 3
    cell = fake_cell()
    result = cell.run(next_trial_id=8)
    assert result.complete and result.trials_done == 0 and cell.table.resets == []


def test_bad_config_names_the_field() -> None:
    with pytest.raises(ValueError, match="methods"):
        ExpertConfig(methods=["random"])
    with pytest.raises(ValueError, match="objects: unknown"):
        ExpertConfig(objects=["no_such_thing"])
    with pytest.raises(ValueError, match="'lift_s'"):
        ExpertConfig(lift_s=float("inf"))
    with pytest.raises(ValueError, match="'max_consecutive_failures'"):
        ExpertConfig(max_consecutive_failures=0)


def test_the_docs_show_the_machine_and_the_parameter_file_sets_every_field() -> None:
    doc = (REPO / "docs" / "expert_grasping.md").read_text()
    block = doc.split("```mermaid\n", 1)[1].split("```", 1)[0]
    assert block == expert_machine().to_mermaid()
    config = yaml.safe_load((REPO / "config" / "expert_grasping.yaml").read_text())
    values = config["expert_grasp_runner"]["ros__parameters"]
    assert set(values) == {f.name for f in dataclasses.fields(ExpertConfig)} | {"use_sim_time"}
    values.pop("use_sim_time")
    assert ExpertConfig(**values) == ExpertConfig()


def test_the_ablation_planners_get_their_parameters_from_their_own_sections() -> None:
    # ROS reads a renamed node's own section only: the named planners must carry every value
    # their method needs, and the wide cell's opening, themselves
    def own(file: str, node: str) -> dict:
        data = yaml.safe_load((REPO / "config" / file).read_text())
        return data.get(node, {}).get("ros__parameters", {})

    cell = yaml.safe_load((REPO / "config" / "expert_grasping.cell.yaml").read_text())
    named = {n.get("name") for n in cell["nodes"] if isinstance(n, dict)}
    assert {"box_grasp_planner_centered", "box_grasp_planner_geometric"} <= named
    assert own("expert_grasping.yaml", "box_grasp_planner_centered")["expert_tree_path"] == ""
    assert own("expert_grasping.yaml", "box_grasp_planner_geometric")["candidate_rule"] == (
        "box_center")
    wide = own("expert_grasping_wide.yaml", "box_grasp_planner")["gripper_opening_m"]
    scene = yaml.safe_load(own("expert_grasping_wide.yaml", "sim_world")["scene"])
    assert wide == 0.14 == HAND_SPECS[HandKind(scene["hand"])].max_width_m
    assert own("expert_grasping_wide.yaml", "expert_grasp_runner")["open_width_m"] == wide
    for node in ("box_grasp_planner_centered", "box_grasp_planner_geometric"):
        assert own("expert_grasping_wide.yaml", node)["gripper_opening_m"] == wide


def _empty_hand_close(world: FakeWorld, request: GripperRequest) -> bool:
    return request.action is GripperAction.CLOSE and world.held is None


def test_an_ignored_close_or_move_is_sent_again_and_the_trial_is_a_success() -> None:
    cell = fake_cell()
    cell.gripper.ignored, cell.gripper.ignore_when = 1, _empty_hand_close
    cell.arm.ignored = 1
    result = cell.run(max_trials=2)
    assert result.outcomes == {"success": 2}
    closes = [r for r, _ in cell.gripper.requests if r.action is GripperAction.CLOSE]
    assert len(closes) == 3 and len(cell.arm.requests) == 2 * 3 + 1
    np.testing.assert_array_equal(cell.arm.requests[0][0].T_world_hand,
                                  cell.arm.requests[1][0].T_world_hand)
    resent = sorted((r.driver, r.took_effect) for _, r in cell.log.resends())
    assert resent == [("gripper_driver", True), ("robot_driver", True)]


@pytest.mark.parametrize("port", ["gripper", "arm"])
def test_a_command_that_never_takes_effect_is_a_fault_never_a_drop(port: str) -> None:
    cell = fake_cell()
    if port == "gripper":
        cell.gripper.ignored, cell.gripper.ignore_when = 1000, _empty_hand_close
    else:
        cell.arm.ignored = 1000
    result = cell.run()
    assert [r.outcome for r in cell.records()] == [Outcome.FAULT, Outcome.FAULT]
    assert not any(r.success for r in cell.records())
    assert not result.complete and result.reason.startswith("2 faults in a row")
    reason = cell.records()[0].reason
    if port == "gripper":
        assert reason == ("gripper_driver: close had no effect "
                          "(gap 80.0 mm before and after)")
    else:
        assert reason.startswith("robot_driver: move to pre-grasp had no effect (ended ")


def test_a_capture_without_points_is_sent_again_then_a_fault() -> None:
    cell = fake_cell()
    cell.cameras.empty = 1
    assert cell.run(max_trials=1).outcomes == {"success": 1}
    cell = fake_cell()
    cell.cameras.empty = 1000
    cell.run(max_trials=1)
    (record,) = cell.records()
    assert record.outcome == Outcome.FAULT
    assert record.reason == "depth_camera: capture clouds had no effect (0 points)"
