"""regrasp_goal_runner through ROS: the fake cell, the real planner node and bag recorder; the
episodes and their regrasp trials are read back from the bags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from rclpy.parameter import Parameter

from regrasp_cell.bagio import read_campaign
from regrasp_cell.nodes.bag_recorder import BagRecorder
from regrasp_cell.nodes.regrasp_goal_runner import (
    EPISODES_TOPIC,
    MODEL_OF_VARIANT,
    RegraspGoalRunner,
)
from regrasp_cell.nodes.regrasp_planner import RegraspPlanner
from regrasp_cell.nodes.regrasp_runner import TRIALS_TOPIC
from regrasp_cell.regrasp.goal_trials import GoalConfig, PlannerVariant
from regrasp_cell.testing.fake_cell import FakeCell
from regrasp_cell.testing.fake_world import FakeWorld

REPO = Path(__file__).resolve().parents[3]
TYPES = {TRIALS_TOPIC: "regrasp_cell_interfaces/msg/RegraspTrial",
         EPISODES_TOPIC: "regrasp_cell_interfaces/msg/RegraspGoalEpisode"}


def test_episodes_are_planned_and_recorded(ros, tmp_path: Path) -> None:
    world = FakeWorld(seed=1)
    world.regrasp_script.extend(["grasp"] * 4)
    ros.add(FakeCell(world, context=ros.context))
    ros.add(BagRecorder(context=ros.context, parameter_overrides=[
        Parameter("bag_root", value=str(tmp_path)),
        Parameter("topics", value=[f"{t}:{k}" for t, k in TYPES.items()]),
        Parameter("close_delay_s", value=0.1), Parameter("discovery_period_s", value=0.1)]))
    ros.add(RegraspPlanner(context=ros.context, parameter_overrides=[
        Parameter("model_path", value=str(tmp_path / "none"))]))
    runner = ros.add(RegraspGoalRunner(context=ros.context, parameter_overrides=[
        Parameter("campaign", value="g"), Parameter("episodes", value=2),
        Parameter("planner", value="geometric"), Parameter("max_regrasps", value=2),
        Parameter("goals", value=[500.0, 0.0, 0.0]),  # out of reach: K is spent
        Parameter("seed", value=100), Parameter("show_progress", value=False),
        Parameter("exit_when_done", value=False)]))
    assert ros.spin_until(lambda: runner.finished, 60.0), runner.campaign.machine.snapshot
    recorder = next(n for n in ros.nodes if isinstance(n, BagRecorder))
    ended = set(range(runner.campaign.next_trial_id or 0))
    assert ros.spin_until(lambda: ended <= set(recorder.router.campaign("g").index), 30.0)
    ros.close()
    read = read_campaign(tmp_path / "g")
    assert not read.skipped
    episodes = [m.msg for t in read.trials for m in t.messages.get(EPISODES_TOPIC, [])]
    trials = {m.msg.trial_id: m.msg for t in read.trials for m in t.messages[TRIALS_TOPIC]}
    assert [e.episode_id for e in episodes] == [0, 1]
    for episode in episodes:
        assert episode.planner == "geometric" and episode.max_regrasps == 2
        assert episode.outcome in ("k_spent", "dropped") and not episode.reached
        assert 1 <= episode.regrasps == len(episode.trial_ids) <= 2
        assert 0.0 <= episode.predicted_success <= 1.0
        first = trials[episode.trial_ids[0]]
        np.testing.assert_allclose(first.s, episode.s_start)


def test_the_parameter_file_is_the_runners_config() -> None:
    values = yaml.safe_load((REPO / "config" / "regrasp_goal.yaml").read_text())
    params = values["regrasp_goal_runner"]["ros__parameters"]
    params.pop("use_sim_time")
    config = GoalConfig(**params)
    assert len(config.goal_regions()) == 3 and config.planner == "data_driven"
    assert set(MODEL_OF_VARIANT) == set(PlannerVariant)  # every variant asks the planner
