"""The closed-loop regrasp_goal cell on the campaign engine over fake ports: episodes end when
the goal is reached, the cube is dropped or K is spent; every episode starts from a queue cube.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from regrasp_cell.campaign import CampaignRunner, MoveCode, StepFailed
from regrasp_cell.regrasp.goal_trials import (
    EpisodeOutcome,
    GoalConfig,
    GoalEpisodeRecord,
    GoalPorts,
    GoalTrials,
    PlanAnswer,
    PlannerVariant,
    PlanQuery,
)
from regrasp_cell.regrasp.records import Condition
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

ACTION = np.array([60.0, 30.0, 0.0])
GOAL = {"goals": [0.0, -5.0, 0.0], "goal_tolerance": [3.0, 2.0, 0.1]}
"""A goal a queue cube (held at its centre, s near 0) is not in and that ACTION reaches in the
fake world (s' near (0, -5 mm, 0))."""


@dataclass
class ScriptedPlanner:
    """Answers every plan with ACTION and probability 0.7; keeps the queries."""

    queries: list[PlanQuery] = field(default_factory=list)
    refuse: bool = False

    async def plan(self, query: PlanQuery, what: str) -> PlanAnswer:
        if self.refuse:
            raise StepFailed(f"{what}: planner refused")
        self.queries.append(query)
        return PlanAnswer(np.array([ACTION, ACTION]), 0.7, "")


@dataclass
class FakeEpisodes:
    records: list[GoalEpisodeRecord] = field(default_factory=list)

    def publish_episode(self, record: GoalEpisodeRecord) -> None:
        self.records.append(record)


def _at_the_regrasp(world: FakeWorld, T_target: np.ndarray) -> bool:
    """A move of the empty hand to ACTION's grasp pose (30 mm above the platform top)."""
    p = world.edge.to_edge(T_target[:3, 3])
    depth, length = world.edge.top_size_m
    return (world.held is None and 0.0 < p[2] < 0.045 and 0.0 <= p[0] <= depth
            and abs(p[1]) <= 0.5 * length)


def run(world: FakeWorld, goal_planner: ScriptedPlanner, arm_failures=(), **config: object):
    clock = FakeClock()
    records, episodes = FakeRecords(), FakeEpisodes()
    world_ports = FakeWorldPorts(world)
    cfg = GoalConfig(campaign="g", seed=100, show_progress=False, place_d_mm=60.0,
                     randomize_world=False, **config)
    arm = FakeArm(world, clock)
    if arm_failures:
        arm.failures.extend(arm_failures)
        arm.fail_when = _at_the_regrasp
    log = FakeCampaignLog()
    ports = GoalPorts(clock=clock, arm=arm, gripper=FakeGripper(world, clock),
                      cameras=FakeCameras(), estimator=FakeEstimator(world), world=world_ports,
                      records=records, events=log, planner=goal_planner, episodes=episodes)
    logic = GoalTrials(cfg, SceneConfig(), ports)
    result = asyncio.run(CampaignRunner(logic, log, clock,
                                        cfg.campaign_settings()).run())
    return result, records.records, episodes.records, world


def test_a_reachable_goal_ends_each_episode_after_one_regrasp() -> None:
    world = FakeWorld(seed=1)
    world.regrasp_script.extend(["grasp"] * 2)
    planner = ScriptedPlanner()
    result, trials, episodes, world = run(world, planner, episodes=2,
                                          **GOAL)
    assert result.complete
    assert [e.outcome for e in episodes] == [EpisodeOutcome.REACHED] * 2
    assert [e.trial_ids for e in episodes] == [(0,), (1,)]
    assert all(e.regrasps == 1 and e.reached and e.predicted_success == 0.7 for e in episodes)
    np.testing.assert_array_equal(trials[0].a, ACTION)
    assert all(t.condition is Condition.IN_HAND and t.grasped for t in trials)
    # the second episode started from a fresh queue cube: the first one was taken out of the
    # world, the second is still held
    assert len(world.cubes) == SceneConfig().cubes.count - 1 and world.held in world.cubes
    np.testing.assert_array_equal(episodes[1].s_start, trials[1].s)
    assert [q.max_regrasps for q in planner.queries] == [3, 3]


def test_an_unreachable_goal_spends_k_and_replans_with_fewer_left() -> None:
    world = FakeWorld(seed=2)
    world.regrasp_script.extend(["grasp"] * 3)
    planner = ScriptedPlanner()
    result, trials, episodes, _ = run(world, planner, episodes=1, max_regrasps=3,
                                      goals=[500.0, 0.0, 0.0], goal_tolerance=[1.0, 1.0, 0.1])
    assert result.complete and len(trials) == 3
    (episode,) = episodes
    assert episode.outcome == EpisodeOutcome.K_SPENT and not episode.reached
    assert episode.trial_ids == (0, 1, 2) and episode.step_predicted == (0.7, 0.7, 0.7)
    assert [q.max_regrasps for q in planner.queries] == [3, 2, 1]
    for before, query in zip(trials, planner.queries, strict=True):
        np.testing.assert_array_equal(query.s, before.s)
    # every replan asks for fresh candidates, from the seed recorded with its trial
    assert [q.candidate_seed for q in planner.queries] == [t.seed for t in trials]
    assert len({q.candidate_seed for q in planner.queries}) == 3


def test_a_drop_ends_the_episode_and_the_next_starts_from_the_queue() -> None:
    world = FakeWorld(seed=3)
    world.regrasp_script.extend(["drop", "grasp"])
    result, trials, episodes, _ = run(world, ScriptedPlanner(), episodes=2,
                                      **GOAL)
    assert result.complete
    assert [e.outcome for e in episodes] == [EpisodeOutcome.DROPPED, EpisodeOutcome.REACHED]
    assert not trials[0].grasped
    assert all(t.condition is Condition.IN_HAND for t in trials)


def test_random_actions_come_from_the_planner_and_predict_nothing() -> None:
    # the random variant asks the planner too (its feasibility guard applies to every variant)
    world = FakeWorld(seed=4)
    world.regrasp_script.extend(["grasp"])
    planner = ScriptedPlanner()
    result, trials, episodes, _ = run(world, planner, episodes=1, planner="random",
                                      max_regrasps=1, goals=[500.0, 0.0, 0.0])
    assert result.complete and episodes[0].regrasps == 1 and not episodes[0].reached
    assert episodes[0].outcome in (EpisodeOutcome.K_SPENT, EpisodeOutcome.DROPPED)
    assert math.isnan(episodes[0].predicted_success) and episodes[0].planner == "random"
    assert [q.variant for q in planner.queries] == [PlannerVariant.RANDOM]
    np.testing.assert_array_equal(trials[0].a, ACTION)


def test_a_planner_failure_ends_the_episode_as_failed() -> None:
    world = FakeWorld(seed=5)
    world.regrasp_script.extend(["grasp"] * 2)
    result, trials, episodes, _ = run(world, ScriptedPlanner(refuse=True), episodes=1,
                                      **GOAL,
                                      max_consecutive_failures=5)
    assert result.complete and episodes[0].outcome == EpisodeOutcome.FAILED
    assert "planner refused" in episodes[0].reason and trials[0].outcome == "failed"


def test_a_planned_regrasp_that_collides_is_infeasible_not_a_cell_failure() -> None:
    world = FakeWorld(seed=6)
    world.regrasp_script.extend(["grasp"] * 2)
    _, trials, episodes, _ = run(world, ScriptedPlanner(), arm_failures=[MoveCode.COLLISION],
                                 episodes=1, **GOAL)
    assert episodes[0].outcome == EpisodeOutcome.INFEASIBLE
    assert trials[0].outcome == "move_failed" and "COLLISION" in episodes[0].reason


@pytest.mark.parametrize(("name", "value"), [
    ("planner", "oracle"), ("episodes", 0), ("goals", [1.0, 2.0]),
    ("goal_tolerance", [1.0, 1.0, 0.1, 2.0, 2.0, 0.2]), ("success_threshold", 2.0)])
def test_bad_config_names_the_parameter(name, value) -> None:
    with pytest.raises(ValueError, match=name if name != "planner" else "oracle"):
        GoalConfig(**{name: value})
