"""regrasp_goal_runner: the trial runner of the closed-loop regrasp_goal cell (issue 24).

Configuration and wiring only: the episodes are `regrasp_cell.regrasp.goal_trials` (the regrasp
cell's trials with planned actions), run by the campaign engine.  Publishes what
regrasp_runner publishes (`/regrasp/trials`: every regrasp; `/trial_events`) and
`/regrasp_goal/episodes` (RegraspGoalEpisode, when an episode ends), `/regrasp_goal/status`;
uses what regrasp_runner uses and `/regrasp_planner/plan` (PlanRegrasp).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from regrasp_cell_interfaces.msg import RegraspGoalEpisode, RegraspTrial
from regrasp_cell_interfaces.srv import PlanRegrasp
from std_msgs.msg import Header

from regrasp_cell.campaign import StepFailed
from regrasp_cell.nodes.regrasp_runner import TRIALS_TOPIC, RegraspRunner
from regrasp_cell.regrasp.goal_trials import (
    GoalConfig,
    GoalEpisodeRecord,
    GoalPorts,
    GoalTrials,
    PlanAnswer,
    PlannerVariant,
    PlanQuery,
)
from regrasp_cell.ros.cell import config_dirs
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.params import declare_config
from regrasp_cell.ros.ports import (
    GRIPPER_TOPIC,
    MOVE_TOPIC,
    RosArm,
    RosCameras,
    RosGripper,
    RosPoseEstimator,
    RosTrialEvents,
    RosWorld,
)
from regrasp_cell.ros.qos import EVENT_QOS
from regrasp_cell.ros.runner_node import RunnerNode
from regrasp_cell.sim.scene import load_scene

EPISODES_TOPIC = "/regrasp_goal/episodes"
PLAN_SERVICE = "/regrasp_planner/plan"
MODEL_OF_VARIANT = {PlannerVariant.DATA_DRIVEN: PlanRegrasp.Request.DATA_DRIVEN,
                    PlannerVariant.GEOMETRIC: PlanRegrasp.Request.GEOMETRIC}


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
            model=MODEL_OF_VARIANT[query.variant])
        answer = await self._node._service_answer(self.client, request, what, self._timeout_s,
                                                  steady=True)
        if not answer.success:
            raise StepFailed(f"{what}: {answer.message}")
        return PlanAnswer(np.reshape(np.asarray(answer.actions, dtype=float), (-1, 3)),
                          float(answer.success_probability), answer.reason)


class RegraspGoalRunner(RegraspRunner):
    """Runs the regrasp_goal campaign (the regrasp runner's records, plus episodes)."""

    config_type = GoalConfig

    def __init__(self, **node_kwargs: Any) -> None:
        RunnerNode.__init__(self, "regrasp_goal_runner", **node_kwargs)
        cfg = self.config = declare_config(self, self.config_type)
        self._records = self.create_publisher(RegraspTrial, TRIALS_TOPIC, EVENT_QOS)
        self._episodes = self.create_publisher(RegraspGoalEpisode, EPISODES_TOPIC, EVENT_QOS)
        arm = RosArm(self, goal_timeout_s=cfg.service_timeout_s,
                     answer_grace_s=cfg.state_timeout_s)
        gripper = RosGripper(self, goal_timeout_s=cfg.service_timeout_s,
                             result_timeout_s=cfg.gripper_timeout_s,
                             state_timeout_s=cfg.state_timeout_s)
        ports = GoalPorts(
            clock=self.clock_port, arm=arm, gripper=gripper,
            cameras=RosCameras(self, timeout_s=cfg.service_timeout_s),
            estimator=RosPoseEstimator(self, timeout_s=cfg.service_timeout_s),
            world=RosWorld(self, timeout_s=cfg.service_timeout_s), records=self,
            events=RosTrialEvents(self),
            planner=RosGoalPlanner(self, timeout_s=cfg.service_timeout_s), episodes=self)
        self.trials = GoalTrials(cfg, load_scene(cfg.scene, config_dirs()), ports)
        publishers = [self._records, self._episodes]
        self.start_campaign(
            self.trials, cfg, status_topic="/regrasp_goal/status",
            record_publishers=publishers if cfg.wait_for_recorder_topics else [],
            leftover_clients={f"robot_driver ({MOVE_TOPIC})": arm.client,
                              f"gripper_driver ({GRIPPER_TOPIC})": gripper.client})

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
