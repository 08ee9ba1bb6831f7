"""regrasp_runner through ROS against the scripted fake cell, recorded by the real bag_recorder.

Each test runs a short campaign (a few trials, about a second) and reads the bags back.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.action import GripperCommand
from regrasp_cell_interfaces.msg import CellStatus, RegraspTrial, TrialEvent
from regrasp_cell_interfaces.srv import EstimatePose, GetCampaignIndex
from std_srvs.srv import Trigger

from regrasp_cell.bagio import read_campaign
from regrasp_cell.campaign.runner import PAUSED_STATE
from regrasp_cell.nodes.bag_recorder import BagRecorder
from regrasp_cell.nodes.regrasp_runner import RegraspRunner
from regrasp_cell.regrasp.task import queue_roi
from regrasp_cell.regrasp.trials import RegraspConfig as RunnerConfig
from regrasp_cell.regrasp.trials import State
from regrasp_cell.ros.conversions import ns_from_stamp
from regrasp_cell.ros.qos import LATCHED_QOS
from regrasp_cell.sim.scene import SceneConfig, load_scene
from regrasp_cell.testing.fake_cell import FakeCell
from regrasp_cell.testing.fake_world import FakeWorld

REPO = Path(__file__).resolve().parents[3]
TRIALS_TOPIC = "/regrasp/trials"
EVENTS_TOPIC = "/trial_events"
RECORD_TYPE = "regrasp_cell_interfaces/msg/RegraspTrial"


def start_cell(ros, bag_root: Path, world: FakeWorld, *, publish_clock: bool = False) -> FakeCell:
    cell = ros.add(FakeCell(world, publish_clock=publish_clock, context=ros.context))
    ros.add(
        BagRecorder(
            context=ros.context,
            parameter_overrides=[
                Parameter("bag_root", value=str(bag_root)),
                Parameter("topics", value=[f"{TRIALS_TOPIC}:{RECORD_TYPE}"]),
                Parameter("close_delay_s", value=0.1),
                Parameter("discovery_period_s", value=0.1),
            ],
        )
    )
    return cell


def start_runner(ros, trials: int, campaign: str = "c", **params) -> RegraspRunner:
    overrides = [
        Parameter("campaign", value=campaign),
        Parameter("trials", value=trials),
        Parameter("seed", value=100),
        Parameter("show_progress", value=False),
        Parameter("exit_when_done", value=False),
        *(Parameter(k, value=v) for k, v in params.items()),
    ]
    return ros.add(RegraspRunner(context=ros.context, parameter_overrides=overrides))


def _stack(ros) -> str:
    lines = []
    for task, _, _ in ros.executor._tasks:
        coro = getattr(task, "_handler", None)
        while coro is not None:
            frame = getattr(coro, "cr_frame", None) or getattr(coro, "gi_frame", None)
            if frame is not None:
                lines.append(f"{frame.f_code.co_name}:{frame.f_lineno}")
            coro = getattr(coro, "cr_await", None) or getattr(coro, "gi_yieldfrom", None)
        lines.append("--")
    return " ".join(lines)


def finish(ros, runner: RegraspRunner, timeout_s: float = 60.0) -> None:
    ok = ros.spin_until(lambda: runner.finished, timeout_s)
    assert ok, (runner.campaign.machine.snapshot, _stack(ros))
    # the recorder has indexed every trial the runner ended (their last messages are in flight)
    recorder = next(n for n in ros.nodes if isinstance(n, BagRecorder))
    campaign = recorder.router.campaign(runner.config.campaign)
    ended = set(range(runner.campaign.next_trial_id or 0))
    assert ros.spin_until(lambda: ended <= set(campaign.index), timeout_s), campaign.index


def read_trials(ros, bag_root: Path, campaign: str = "c"):
    ros.close()  # destroys the recorder: every bag closed
    ros.close = lambda: None
    read = read_campaign(bag_root / campaign)
    assert not read.skipped
    trials = sorted(read.trials, key=lambda t: t.trial_id)
    records = []
    for t in trials:
        found = t.messages.get(TRIALS_TOPIC, [])
        assert len(found) == 1, f"trial {t.trial_id}: {len(found)} RegraspTrial messages"
        records.append(found[0].msg)
    return trials, records


def states_of(trial) -> list[str]:
    return [m.msg.state for m in trial.messages[EVENTS_TOPIC]
            if m.msg.kind == TrialEvent.STATE_ENTERED]


def test_in_hand_sequence_is_recorded(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=1)
    world.regrasp_script.extend(["grasp"] * 4)
    cell = start_cell(ros, tmp_path, world, publish_clock=True)  # sim time from 1000 s on
    statuses: list[CellStatus] = []
    probe = ros.node("probe")
    probe.create_subscription(CellStatus, "/regrasp/status", statuses.append, LATCHED_QOS)
    ranges = {"action_d_mm": [40.0, 80.0], "action_z_mm": [20.0, 40.0]}
    # placed 60 mm from the edge, the cube stays on the platform in this short sequence
    runner = start_runner(ros, 4, status_period_s=0.05, place_d_mm=60.0, use_sim_time=True,
                          **ranges)
    finish(ros, runner)
    assert runner.campaign.outcomes == {"grasped": 4}
    # the last status is latched, and may still be on its way when the recorder is done
    assert ros.spin_until(lambda: any(s.state == State.FINISHED.name for s in statuses))
    trials, records = read_trials(ros, tmp_path)
    assert [t.trial_id for t in trials] == [0, 1, 2, 3]
    space = RunnerConfig(action_d_mm=ranges["action_d_mm"],
                         action_z_mm=ranges["action_z_mm"]).action_space()
    for k, (trial, rec) in enumerate(zip(trials, records, strict=True)):
        assert rec.trial_id == k and rec.seed == trial.seed == 100 + k
        assert rec.condition == RegraspTrial.IN_HAND and rec.grasped and rec.s_next_valid
        assert trial.outcome == rec.outcome == "grasped"
        # a comes from the trial's own seed, uniform over the configured ranges
        np.testing.assert_array_equal(rec.a, space.sample(np.random.default_rng(100 + k)))
        assert space.contains(rec.a)
        # measured from the cameras (noisy), not copied from ground truth
        assert np.all(np.abs(rec.s[:2] - rec.s_true[:2]) < 3.0)
        assert np.any(rec.s != rec.s_true)
        assert np.all(np.abs(rec.s_next[:2] - rec.s_next_true[:2]) < 3.0)
        assert abs(rec.s_next[2]) <= math.pi / 4 and rec.s_next_true_valid
        assert 0.0 < rec.fitness_before <= 1.0 and 0.0 < rec.fitness_after <= 1.0
        assert rec.wall_duration_s > 0 and rec.duration_s > 0
        assert json.loads(rec.hidden_params_json) == {"fake": True, "seed": 100 + k}
        events = trial.messages[EVENTS_TOPIC]
        assert events[0].msg.kind == TrialEvent.TRIAL_STARTED and events[0].msg.seed == 100 + k
        assert events[-1].msg.kind == TrialEvent.TRIAL_ENDED
        # stamped in simulated time (the fake clock starts at 1000 s), not wall time
        assert all(1000 <= m.msg.stamp.sec < 10_000 for m in events)
        assert 1000 <= rec.header.stamp.sec < 10_000
        assert all(m.msg.reason for m in events)
    # the next trial's s is the previous s' (the cube stayed in hand), measured again before
    # the place
    for before, after in itertools.pairwise(records):
        np.testing.assert_allclose(after.s, before.s_next, atol=3.0)
        assert not np.array_equal(after.s, before.s_next)
    assert states_of(trials[0])[:4] == ["BEGIN_TRIAL", "CHECK_HAND", "LOCATE_PLATFORM",
                                        "LOCATE_QUEUE"]
    assert states_of(trials[1]) == ["BEGIN_TRIAL", "PLACE", "REGRASP", "CHECK_GRASPED",
                                    "MEASURE_AFTER", "RECORD"]
    assert cell.randomized_seeds == [100, 101, 102, 103]  # each trial's world from its seed
    # without transit speeds every move and gripper goal asks for the drivers' defaults
    assert {(v, w) for v, w, _ in cell.move_goals} == {(0.0, 0.0)}
    assert {speed for _, speed, _ in cell.gripper_goals} == {0.0}
    assert statuses and statuses[-1].campaign == "c" and statuses[-1].trials_target == 4
    assert {s.state for s in statuses} >= {State.FINISHED.name}


def test_cube_dropped_on_the_platform_gives_a_platform_trial(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=2)
    world.regrasp_script.extend(["drop", "grasp", "grasp"])
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 3, platform_pick_d_spread_mm=25.0)
    finish(ros, runner)
    trials, records = read_trials(ros, tmp_path)
    dropped, pick, again = records
    assert dropped.outcome == "on_platform" and not dropped.grasped
    assert not dropped.s_next_valid and np.all(np.isnan(dropped.s_next))
    assert pick.condition == RegraspTrial.PLATFORM and pick.grasped and pick.s_next_valid
    # s of a platform trial: the measured pose on the platform relative to the edge
    assert pick.s_true[0] == pytest.approx(pick.s[0], abs=3.0)
    assert 0.0 < pick.s[0] < 160.0 and abs(pick.s[2]) <= math.pi / 4
    assert abs(pick.a[0] - pick.s[0]) <= 25.0  # sampled around the measured distance
    assert again.condition == RegraspTrial.IN_HAND
    np.testing.assert_allclose(again.s, pick.s_next, atol=3.0)  # measured again
    assert "REGRASP" in states_of(trials[1]) and "PLACE" not in states_of(trials[1])


def test_the_platform_is_looked_at_once_a_let_go_cube_has_settled(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=2)
    world.regrasp_script.extend(["drop", "grasp"])
    cell = start_cell(ros, tmp_path, world, publish_clock=True)
    runner = start_runner(ros, 2, platform_settle_s=0.3, use_sim_time=True)
    finish(ros, runner)
    trials, _ = read_trials(ros, tmp_path)
    events = [m.msg for m in trials[0].messages[EVENTS_TOPIC]]
    let_go_ns = next(ns_from_stamp(e.stamp) for e in events if e.state == "CHECK_PLATFORM")
    looked_ns = [t for t, region in cell.estimate_stamps if region == "platform"]
    # the fake's moves are instant: only the settle time lies between the two
    assert looked_ns and min(t for t in looked_ns if t >= let_go_ns) - let_go_ns >= 0.3e9


def test_only_the_empty_hand_moves_at_the_transit_speeds(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=3)
    world.regrasp_script.extend(["fall", "drop", "grasp"])  # queue picks, a platform view
    cell = start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 3, speed_m_s=0.2, angular_speed_rad_s=1.5, transit_speed_m_s=0.6,
                          transit_angular_speed_rad_s=2.0, pregrasp_open_speed_m_s=0.1,
                          queue_carry_speed_m_s=0.3)
    finish(ros, runner)
    assert runner.campaign.outcomes == {"lost": 1, "on_platform": 1, "grasped": 1}
    moves = cell.move_goals
    transit = [held for v, w, held in moves if (v, w) == (0.6, 2.0)]
    protocol = [held for v, w, held in moves if (v, w) == (0.2, 1.5)]
    carries = [held for v, w, held in moves if (v, w) == (0.3, 1.5)]
    assert len(transit) + len(protocol) + len(carries) == len(moves)
    assert len(carries) == 2 and all(carries)  # the two queue picks' carries hold the cube
    # approaches of 2 queue picks and 3 regrasps, 2 retreats after a release, a platform view
    assert len(transit) >= 8 and not any(transit)
    assert any(protocol)  # place and lift moves hold the cube: at the protocol's speeds
    opens = [(speed, held) for command, speed, held in cell.gripper_goals
             if command == GripperCommand.Goal.OPEN]
    assert {speed for speed, held in opens if held} == {0.0}  # the releases
    assert {speed for speed, held in opens if not held} == {0.1}  # the opens before a grasp
    assert {speed for command, speed, _ in cell.gripper_goals
            if command == GripperCommand.Goal.CLOSE} == {0.0}


def test_a_close_that_times_out_still_lets_the_held_test_decide(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=4)
    world.regrasp_script.extend(["grasp", "grasp"])
    world.close_timeouts = 3  # the queue pick and both regrasps
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 2)
    finish(ros, runner)
    _, records = read_trials(ros, tmp_path)
    assert world.close_timeouts == 0
    assert [r.outcome for r in records] == ["grasped", "grasped"]
    assert all(r.grasped and r.s_next_valid for r in records)


def test_an_in_hand_estimate_away_from_the_fingers_is_rejected(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=7)
    world.regrasp_script.extend(["grasp", "grasp"])
    start_cell(ros, tmp_path, world)
    # the fake's estimates sit within a few mm of the hand centre: a 0.5 mm limit rejects them
    runner = start_runner(ros, 1, max_in_hand_offset_mm=0.5)
    finish(ros, runner)
    _, records = read_trials(ros, tmp_path)
    assert records[0].outcome == "perception_failed"
    assert "max_in_hand_offset_mm" in records[0].reason


def test_a_move_the_driver_ends_at_its_time_limit_is_answered_not_lost(ros, tmp_path) -> None:
    world = FakeWorld(seed=5)
    world.regrasp_script.extend(["grasp", "grasp"])
    cell = start_cell(ros, tmp_path, world)
    cell.move_stalls = 1  # the first move: the driver answers TIMEOUT just after move_timeout_s
    runner = start_runner(ros, 2, move_timeout_s=0.5)
    finish(ros, runner)
    _, records = read_trials(ros, tmp_path)
    # the runner waits past the driver's own limit for its answer, so the failure names the
    # driver's code rather than a missing answer
    assert "TIMEOUT" in records[0].reason and "no answer" not in records[0].reason, records[0]
    assert records[-1].outcome == "grasped"


def test_a_held_cube_that_blocks_the_way_down_is_let_go_by_the_recovery(ros, tmp_path) -> None:
    world = FakeWorld(seed=5)
    world.regrasp_script.extend(["grasp", "grasp", "grasp"])
    cell = start_cell(ros, tmp_path, world)
    # every descent with the cube in hand is blocked (the place move and the release's)
    cell.move_stalls = 2
    cell.stall_when = lambda w, target: (
        w.held is not None and target[2, 3] < w.T_world_hand[2, 3] - 1e-3)
    runner = start_runner(ros, 3, move_timeout_s=0.5)
    finish(ros, runner)
    trials, records = read_trials(ros, tmp_path)
    blocked = next(k for k, r in enumerate(records) if r.outcome == "move_failed")
    events = [m.msg for m in trials[blocked].messages[EVENTS_TOPIC]]
    assert any("let go where the hand was" in e.reason for e in events), events
    # the open came with the cube in hand, away from the place pose; the campaign went on
    assert any(command == GripperCommand.Goal.OPEN and held
               for command, _, held in cell.gripper_goals)
    assert cell.move_stalls == 0 and records[-1].outcome == "grasped"
    assert runner.campaign.outcomes.get("move_failed") == 1


def test_cube_fallen_off_is_lost_and_replaced_from_the_queue(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=3)
    world.regrasp_script.extend(["fall", "grasp"])
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 2)
    finish(ros, runner)
    assert runner.trials.lost == 1
    trials, records = read_trials(ros, tmp_path)
    assert records[0].outcome == "lost" and not records[0].grasped
    assert records[1].condition == RegraspTrial.IN_HAND and records[1].grasped
    # the loss is followed by a refill (refill_after_loss): the fallen cube is picked up
    assert states_of(trials[1])[:6] == ["BEGIN_TRIAL", "LOCATE_QUEUE", "REFILL_QUEUE",
                                        "LOCATE_QUEUE", "PICK_QUEUE", "MEASURE_BEFORE"]
    assert runner.trials.refills == 1 and world.spawned == 6
    held = world.held
    assert held is not None and int(held.split("_")[1]) >= 3  # a cube of the refill
    lo, hi = queue_roi(world.scene.cubes)

    def in_queue(name: str) -> bool:
        p = world.cube_pose(name)[:3, 3]
        return bool(np.all(p >= lo) and np.all(p <= hi))

    # nothing lies about: every cube but the held one is in the queue
    assert all(n == held or in_queue(n) for n in world.cubes) and len(world.cubes) == 3


@pytest.mark.parametrize("empty_box", ["NO_CLUSTER", "NO_POINTS"])
def test_empty_queue_is_refilled(ros, tmp_path: Path, empty_box: str) -> None:
    # an empty box holds a few noise points or none: both mean "no cube", not a failure
    world = FakeWorld(seed=4, initial_cubes=1,
                      empty_box_failure=getattr(EstimatePose.Response, empty_box))
    world.regrasp_script.extend(["fall", "grasp"])
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 2)
    finish(ros, runner)
    assert runner.trials.lost == 1
    assert world.spawned == 1 + SceneConfig().cubes.count
    # the lost cube was removed before the refill: only the new queue (less the one in play)
    assert sorted(world.cubes) == [f"cube_{k}" for k in range(1, world.spawned)]
    trials, records = read_trials(ros, tmp_path)
    assert "REFILL_QUEUE" not in states_of(trials[0])
    states = states_of(trials[1])
    assert states[:5] == ["BEGIN_TRIAL", "LOCATE_QUEUE", "REFILL_QUEUE", "LOCATE_QUEUE",
                          "PICK_QUEUE"]
    assert records[1].grasped


def test_without_clearing_lost_cubes_pile_up(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=4, initial_cubes=1)
    world.regrasp_script.extend(["fall", "grasp"])
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 2, clear_lost_on_refill=False)
    finish(ros, runner)
    assert runner.trials.lost == 1 and "cube_0" in world.cubes
    assert len(world.cubes) == world.spawned


def test_out_of_plane_grasp_counts_as_not_grasped(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=7)
    world.regrasp_script.extend(["tilt", "grasp"])
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 2)
    finish(ros, runner)
    trials, records = read_trials(ros, tmp_path)
    assert records[0].outcome == "out_of_plane" and not records[0].grasped
    assert not records[0].s_next_valid and records[0].fitness_after > 0
    # the tilted cube is put down on the platform and picked up there (a platform trial)
    assert states_of(trials[1])[:5] == ["BEGIN_TRIAL", "MEASURE_BEFORE", "RELEASE",
                                        "LOCATE_PLATFORM", "REGRASP"]
    assert records[1].condition == RegraspTrial.PLATFORM and records[1].grasped


def test_runner_parameters_are_checked() -> None:
    with pytest.raises(ValueError, match="'trials'"):
        RunnerConfig(trials=-1)
    with pytest.raises(ValueError, match="'action_z_mm'"):
        RunnerConfig(action_z_mm=[60.0, 10.0])
    with pytest.raises(ValueError, match="'home_xyz_m'"):
        RunnerConfig(home_xyz_m=[0.0, 0.0])
    scene = load_scene("platform: {center_xy: [0.5, 0.2], edge_side: '+x'}")
    assert scene.platform.edge_side == "+x" and scene.platform.center_xy == (0.5, 0.2)
    with pytest.raises(ValueError, match=r"'scene'.*edge_side"):
        load_scene("platform: {edge_side: 'z'}")


@pytest.mark.parametrize("failures", [2, 3])
def test_perception_failure_is_retried_then_ends_the_trial(ros, tmp_path: Path,
                                                           failures: int) -> None:
    world = FakeWorld(seed=5)
    world.regrasp_script.extend(["grasp", "grasp"])
    world.estimate_failures["hand"] = failures
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 2, perception_retries=2)
    finish(ros, runner)
    trials, records = read_trials(ros, tmp_path)
    hand_estimates = world.estimate_log[: world.estimate_log.index("hand") + 3]
    if failures == 2:  # the third attempt succeeds
        assert records[0].outcome == "grasped"
        assert hand_estimates.count("hand") == 3
        return
    # each retry looked from another side: the hand turned by +-30 deg about the vertical
    first = world.estimate_log.index("hand")
    hands = world.estimate_hands[first:first + 3]
    assert world.estimate_log[first:first + 3] == ["hand"] * 3
    turns = [math.degrees(math.atan2(*(h[:3, :3] @ hands[0][:3, :3].T)[[1, 0], 0]))
             for h in hands]
    assert turns == pytest.approx([0.0, 30.0, -30.0], abs=1e-6)
    np.testing.assert_allclose([h[:3, 3] for h in hands], [hands[0][:3, 3]] * 3, atol=1e-12)
    rec = records[0]
    assert rec.outcome == "perception_failed" and not rec.grasped
    assert "failed 3 times" in rec.reason and "scripted failure" in rec.reason
    ended = trials[0].messages[EVENTS_TOPIC][-1].msg
    assert ended.kind == TrialEvent.TRIAL_ENDED and ended.outcome == "perception_failed"
    assert "failed 3 times" in ended.reason
    # recovery: the cube was put on the platform, the next trial picks it up there
    assert "RECOVER" in states_of(trials[0])
    assert records[1].condition == RegraspTrial.PLATFORM
    assert states_of(trials[1])[:3] == ["BEGIN_TRIAL", "CHECK_HAND", "LOCATE_PLATFORM"]


def test_a_cube_that_cannot_be_measured_on_the_platform_is_given_up(ros, tmp_path: Path) -> None:
    # every capture of the platform fails (the first trial looks there first): without giving
    # that cube up the runner looked at the platform again in every trial (a campaign ended
    # after 20 such trials in a row)
    world = FakeWorld(seed=8)
    world.regrasp_script.extend(["drop", "grasp"])
    world.estimate_failures["platform"] = 3
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 3, perception_retries=2)
    finish(ros, runner)
    assert runner.trials.lost == 1
    trials, records = read_trials(ros, tmp_path)
    assert [r.outcome for r in records] == ["perception_failed", "on_platform", "grasped"]
    assert "failed 3 times" in records[0].reason and "counted lost" in records[0].reason
    assert world.estimate_log[:3] == ["platform"] * 3
    # the next trial does not look again: straight to the queue, refilled since a cube was
    # counted lost (refill_after_loss)
    assert states_of(trials[1])[:7] == ["BEGIN_TRIAL", "CHECK_HAND", "LOCATE_PLATFORM",
                                        "LOCATE_QUEUE", "REFILL_QUEUE", "LOCATE_QUEUE",
                                        "PICK_QUEUE"]
    assert world.estimate_log[3] == "queue"
    # a cube that can be measured there again is picked up as before (a platform trial)
    assert records[2].condition == RegraspTrial.PLATFORM


def test_killed_campaign_resumes_without_losing_or_duplicating(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=6)
    start_cell(ros, tmp_path, world)
    first = start_runner(ros, 6)
    # kill it in the middle of trial 3, after the place, before the record
    assert ros.spin_until(
        lambda: first.trials.trial is not None and first.trials.trial.trial_id == 3
        and first.campaign.machine.state is State.REGRASP, 20.0
    )
    ros.nodes.remove(first)
    ros.executor.remove_node(first)
    first.destroy_node()
    ros.spin_until(lambda: False, 0.3)
    second = start_runner(ros, 6)
    finish(ros, second)
    assert second.campaign.trials_done == 3  # trials 3, 4, 5
    trials, records = read_trials(ros, tmp_path)
    assert [t.trial_id for t in trials] == list(range(6))
    assert [r.trial_id for r in records] == list(range(6))
    assert [r.seed for r in records] == [100 + k for k in range(6)]
    # the trial in flight was set aside, not indexed twice
    incomplete = tmp_path / "c" / "_incomplete"
    assert incomplete.is_dir() and any(incomplete.iterdir())
    # the resumed runner started without knowing where the cube was
    assert states_of(trials[3])[:2] == ["BEGIN_TRIAL", "CHECK_HAND"]


def test_docs_show_the_current_machine_and_every_parameter() -> None:
    import dataclasses

    from regrasp_cell.regrasp.trials import regrasp_machine

    doc = (REPO / "docs" / "regrasp_runner.md").read_text()
    block = doc.split("```mermaid\n", 1)[1].split("```", 1)[0]
    assert block == regrasp_machine().to_mermaid()
    for f in dataclasses.fields(RunnerConfig):
        assert f"| `{f.name}` |" in doc, f.name
    # the cell's parameter file sets every parameter, each to a value the config accepts
    config = yaml.safe_load((REPO / "config" / "regrasp.yaml").read_text())
    values = config["regrasp_runner"]["ros__parameters"]
    assert set(values) == {f.name for f in dataclasses.fields(RunnerConfig)} | {"use_sim_time"}
    values.pop("use_sim_time")
    RunnerConfig(**values)


@pytest.mark.parametrize("campaign", ["c", "../outside"])
def test_a_campaign_that_cannot_start_ends_the_runner_with_exit_code_1(
        ros, tmp_path: Path, campaign: str) -> None:
    world = FakeWorld(seed=1)
    if campaign == "c":  # no recorder at all
        ros.add(FakeCell(world, context=ros.context))
    else:  # a recorder that refuses the campaign's name
        start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 2, campaign=campaign, recorder_timeout_s=0.5)
    assert ros.spin_until(lambda: runner.finished, 20.0)
    assert runner.exit_code == 1
    assert not runner.campaign.result.complete
    assert "cannot start the campaign" in runner.campaign.result.reason


def test_an_aborted_campaign_ends_the_runner_with_exit_code_1(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=2)
    cell = start_cell(ros, tmp_path, world)
    cell.move_failures.extend([0] * 50)  # every move unreachable
    runner = start_runner(ros, 10, max_consecutive_failures=2)
    finish(ros, runner)
    assert runner.exit_code == 1
    assert runner.campaign.result.reason == "2 failed trials in a row"


def test_a_dead_simulator_ends_the_trial_as_a_fault_and_the_campaign_within_seconds(
        ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=1)
    world.regrasp_script.extend(["grasp"] * 10)
    cell = start_cell(ros, tmp_path, world, publish_clock=True)
    runner = start_runner(ros, 10, use_sim_time=True, clock_stall_s=0.5,
                          max_consecutive_faults=2)
    assert ros.spin_until(lambda: runner.campaign.trials_done >= 1, 30.0)
    # the simulator process dies: its /clock and every driver with it
    ros.executor.remove_node(cell)
    ros.nodes.remove(cell)
    cell.destroy_node()
    assert ros.spin_until(lambda: runner.finished, 30.0)
    assert runner.exit_code == 1
    result = runner.campaign.result
    assert result.reason.startswith("2 faults in a row")
    assert "the clock stopped" in result.reason or "is gone" in result.reason
    assert result.outcomes["fault"] == 2  # how fast: bench/soak.py, soak_stall_reaction_s


def test_a_foreign_trial_start_mid_campaign_is_ignored_and_no_trial_is_lost(
        ros, tmp_path: Path) -> None:
    from regrasp_cell.ros.conversions import stamp_from_ns
    from regrasp_cell.ros.qos import EVENT_QOS

    world = FakeWorld(seed=6)
    start_cell(ros, tmp_path, world)
    stranger = ros.node("stranger").create_publisher(TrialEvent, EVENTS_TOPIC, EVENT_QOS)
    runner = start_runner(ros, 6)
    assert ros.spin_until(
        lambda: runner.trials.trial is not None and runner.trials.trial.trial_id == 3
        and runner.campaign.machine.state is State.REGRASP
        and stranger.get_subscription_count() > 0, 20.0)
    now_ns = runner.get_clock().now().nanoseconds
    # one without a runner id (as every publisher sent them), one naming another runner
    for runner_id in ("", "intruder"):
        stranger.publish(TrialEvent(stamp=stamp_from_ns(now_ns), cell="regrasp", campaign="c",
                                    trial_id=3, kind=TrialEvent.TRIAL_STARTED,
                                    runner_id=runner_id, sequence=0))
    assert ros.spin_until(lambda: runner.finished, 60.0)
    assert runner.exit_code == 0 and runner.campaign.result.complete
    assert runner.campaign.trials_done == 6
    trials, records = read_trials(ros, tmp_path)
    assert [t.trial_id for t in trials] == list(range(6))
    assert [r.trial_id for r in records] == list(range(6))
    assert not (tmp_path / "c" / "_incomplete").exists()  # no trial was aborted
    assert states_of(trials[3])[-1] == "RECORD"


def test_storage_that_cannot_be_written_stops_the_campaign_which_resumes_once_it_can(
        ros, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The disk fills up during trial 2. (Tests run as root here, which a read-only folder
    does not stop, so the storage's refusal is an OSError raised by the bag writer.)"""
    import errno
    import os

    from regrasp_cell.bagio.writer import BagWriter

    world = FakeWorld(seed=6)
    start_cell(ros, tmp_path, world)
    full = os.strerror(errno.ENOSPC)
    write = BagWriter.write

    def disk_full_from_trial_2(self: BagWriter, topic: str, log_time_ns: int,
                               cdr: bytes) -> None:
        if self.path.name < "trial_000002":
            write(self, topic, log_time_ns, cdr)
            return
        raise OSError(errno.ENOSPC, full, str(self.path / f"{self.path.name}_0.mcap"))

    with monkeypatch.context() as patch:
        patch.setattr(BagWriter, "write", disk_full_from_trial_2)
        first = start_runner(ros, 5)
        assert ros.spin_until(lambda: first.finished, 30.0)
        assert first.exit_code == 1 and not first.campaign.result.complete
        mcap = tmp_path / "c" / "trial_000002" / "trial_000002_0.mcap"
        assert first.campaign.result.reason == f"bag recorder: cannot write {mcap}: {full}"
        assert first.campaign.trials_done == 2
        # what was indexed before stays readable: trial 0, and trial 1 unless its bag was
        # still closing when the storage failed (then it is not in the index, and redone)
        read = read_campaign(tmp_path / "c")
        kept = [t.trial_id for t in read.trials]
        assert not read.skipped and kept in ([0], [0, 1])
    # writable again: the same command resumes the campaign at the first trial not indexed
    second = start_runner(ros, 5)
    finish(ros, second)
    assert second.exit_code == 0 and second.campaign.trials_done == 5 - len(kept)
    trials, records = read_trials(ros, tmp_path)
    assert [t.trial_id for t in trials] == [r.trial_id for r in records] == list(range(5))
    assert [r.seed for r in records] == [100 + k for k in range(5)]


def test_a_lab_pauses_resumes_and_stops_the_campaign_over_ros(ros, tmp_path: Path) -> None:
    """~/pause holds the campaign between trials (status PAUSED), ~/resume goes on, ~/stop
    ends it once the trial in flight is recorded: complete, exit code 0, and the recorder's
    index resumes at the next trial."""
    world = FakeWorld(seed=4)
    world.regrasp_script.extend(["grasp"] * 10)
    start_cell(ros, tmp_path, world)
    statuses: list[CellStatus] = []
    operator = ros.node("operator")
    operator.create_subscription(CellStatus, "/regrasp/status", statuses.append, LATCHED_QOS)
    runner = start_runner(ros, 10, status_period_s=0.05)
    control = {name: operator.create_client(Trigger, f"/regrasp_runner/{name}")
               for name in ("pause", "resume", "stop")}

    assert ros.spin_until(lambda: runner.campaign.trials_done >= 1, timeout_s=30)
    paused = ros.call(control["pause"], Trigger.Request())
    assert paused.success and paused.message.startswith("pausing after trial ")
    assert ros.spin_until(lambda: statuses and statuses[-1].state == PAUSED_STATE, timeout_s=30)
    held = runner.campaign.trials_done
    assert statuses[-1].message.startswith(f"paused before trial {held}")
    seen = len(statuses)
    assert ros.spin_until(lambda: len(statuses) >= seen + 5)  # held through 5 status periods
    assert runner.campaign.trials_done == held and statuses[-1].state == PAUSED_STATE
    assert ros.call(control["resume"], Trigger.Request()).success
    assert ros.spin_until(lambda: runner.campaign.trials_done > held, timeout_s=30)
    stopping = ros.call(control["stop"], Trigger.Request())
    assert stopping.success and stopping.message.startswith("stopping after trial ")
    in_flight = int(stopping.message.rsplit(" ", 1)[1])
    finish(ros, runner)
    result = runner.campaign.result
    assert result.complete and result.stopped and runner.exit_code == 0
    assert result.trials_done == in_flight + 1 < 10
    assert result.reason == f"stopped on request before trial {in_flight + 1}"
    late = ros.call(control["pause"], Trigger.Request())
    assert not late.success and "has ended" in late.message
    index = operator.create_client(GetCampaignIndex, "/bag_recorder/get_index")
    answer = ros.call(index, GetCampaignIndex.Request(campaign="c"))
    assert answer.success and answer.next_trial_id == in_flight + 1
    assert [e.trial_id for e in answer.trials] == list(range(in_flight + 1))


def test_the_status_period_and_progress_bar_change_at_run_time(ros, tmp_path: Path) -> None:
    """`ros2 param set` on a running runner: the status timer takes the new period, the progress
    bar follows show_progress; a bad period and a read-only parameter are refused."""
    world = FakeWorld(seed=5)
    world.regrasp_script.extend(["grasp"] * 3)
    start_cell(ros, tmp_path, world)
    runner = start_runner(ros, 3, status_period_s=0.5)
    client = ros.node("ros2_param").create_client(SetParameters, "/regrasp_runner/set_parameters")

    def set_one(name: str, value) -> SetParametersResult:
        request = SetParameters.Request(parameters=[Parameter(name, value=value)
                                                    .to_parameter_msg()])
        return ros.call(client, request).results[0]

    assert set_one("status_period_s", 0.05).successful
    assert runner._status_timer.timer_period_ns == 50_000_000
    assert runner.config.status_period_s == 0.05
    assert set_one("show_progress", True).successful
    assert runner.campaign.settings.show_progress
    bad = set_one("status_period_s", 0.0)
    assert not bad.successful and "status_period_s" in bad.reason
    assert runner._status_timer.timer_period_ns == 50_000_000
    trials = set_one("trials", 10)
    assert not trials.successful and "read-only" in trials.reason
    assert set_one("show_progress", False).successful
    finish(ros, runner)
    assert runner.campaign.result.trials_done == 3
