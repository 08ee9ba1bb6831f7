"""regrasp_goal_runner: the trial runner of the closed-loop regrasp_goal cell (issue 24).

Configuration and wiring only: the episodes are `regrasp_cell.regrasp.goal_trials` (the regrasp
cell's trials with planned actions), run by the campaign engine.  Publishes what
regrasp_runner publishes (`/regrasp/trials`: every regrasp; `/trial_events`) and
`/regrasp_goal/episodes` (RegraspGoalEpisode, when an episode ends), `/regrasp_goal/status`;
uses what regrasp_runner uses and `/regrasp_planner/plan` (PlanRegrasp).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from regrasp_cell_interfaces.msg import RegraspGoalEpisode
from regrasp_cell_interfaces.srv import PlanRegrasp
from std_msgs.msg import Header

from regrasp_cell.campaign import StepFailed
from regrasp_cell.nodes.regrasp_runner import RegraspRunner
from regrasp_cell.regrasp.goal_trials import (
    GoalConfig,
    GoalEpisodeRecord,
    GoalPorts,
    GoalTrials,
    PlanAnswer,
    PlannerVariant,
    PlanQuery,
)
from regrasp_cell.regrasp.trials import RegraspPorts
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.qos import EVENT_QOS
from regrasp_cell.ros.runner_node import RunnerNode
from regrasp_cell.sim.scene import SceneConfig

EPISODES_TOPIC = "/regrasp_goal/episodes"
PLAN_SERVICE = "/regrasp_planner/plan"
MODEL_OF_VARIANT = {PlannerVariant.DATA_DRIVEN: PlanRegrasp.Request.DATA_DRIVEN,
                    PlannerVariant.GEOMETRIC: PlanRegrasp.Request.GEOMETRIC,
                    PlannerVariant.SIMULATOR: PlanRegrasp.Request.SIMULATOR,
                    PlannerVariant.RANDOM: PlanRegrasp.Request.RANDOM}


class RosGoalPlanner:
    """/regrasp_planner/plan; a refusal (success=false) is a StepFailed naming it."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
        self._node = node
        self.client = node.create_client(PlanRegrasp, PLAN_SERVICE)
        self._timeout_s = timeout_s

    async def plan(self, query: PlanQuery, what: str) -> PlanAnswer:
        request = PlanRegrasp.Request(
            states=[float(v) for v in query.s], goal=query.goal.centre.tolist(),
            goal_tolerance=query.goal.tolerance.tolist(), max_regrasps=int(query.max_regrasps),
            success_threshold=float(query.success_threshold),
            model=MODEL_OF_VARIANT[query.variant], candidate_seed=int(query.candidate_seed))
        answer = await self._node._service_answer(self.client, request, what, self._timeout_s,
                                                  steady=True)
        if not answer.success:
            raise StepFailed(f"{what}: {answer.message}")
        return PlanAnswer(np.reshape(np.asarray(answer.actions, dtype=float), (-1, 3)),
                          float(answer.success_probability), answer.reason)


class RegraspGoalRunner(RegraspRunner):
    """Runs the regrasp_goal campaign (the regrasp runner's records, plus episodes)."""

    config_type = GoalConfig

    node_name = "regrasp_goal_runner"
    status_topic = "/regrasp_goal/status"

    def trial_logic(self, config: GoalConfig, scene: SceneConfig,
                    ports: RegraspPorts) -> GoalTrials:
        """The regrasp cell's ports plus the planner and the episode records."""
        self._episodes = self.create_publisher(RegraspGoalEpisode, EPISODES_TOPIC, EVENT_QOS)
        planner = RosGoalPlanner(self, timeout_s=config.service_timeout_s)
        fields = {f.name: getattr(ports, f.name) for f in dataclasses.fields(ports)}
        return GoalTrials(config, scene, GoalPorts(**fields, planner=planner, episodes=self))

    def record_publishers(self) -> list[Any]:
        return [self._records, self._episodes]

    def publish_episode(self, record: GoalEpisodeRecord) -> None:
        """Publish an episode's record as its RegraspGoalEpisode message."""
        self._episodes.publish(RegraspGoalEpisode(
            header=Header(stamp=self.event_stamp(), frame_id="hand"),
            campaign=record.campaign, episode_id=record.episode_id, planner=record.planner,
            goal=record.goal.tolist(), goal_tolerance=record.goal_tolerance.tolist(),
            max_regrasps=record.max_regrasps, s_start=record.s_start.tolist(),
            regrasps=record.regrasps, reached=record.reached, outcome=record.outcome,
            reason=record.reason, predicted_success=record.predicted_success,
            step_predicted=list(record.step_predicted), trial_ids=list(record.trial_ids)))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: RegraspGoalRunner(), args)
