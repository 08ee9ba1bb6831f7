"""regrasp_runner: the trial runner node of the regrasp cell (paper 000, section IV).

Configuration and wiring only: the trials are `regrasp_cell.regrasp.trials` (state machine,
handlers, config), run by the campaign engine (`regrasp_cell.campaign`) through the ROS
adapter (`regrasp_cell.ros.runner_node`, `regrasp_cell.ros.ports`).

Publishes: `/trial_events` (TrialEvent), `/regrasp/trials` (RegraspTrial, just before
TRIAL_ENDED), `/regrasp/status` (CellStatus, latched, every `status_period_s`).
Uses: `/robot_driver/move` (MoveArm), `/gripper_driver/command` (GripperCommand),
`/gripper/state` (GripperState), `/robot/tool_pose` (PoseStamped), `/depth_camera/capture`
(CaptureClouds), `/pose_estimator/estimate` (EstimatePose), `/sim_world/spawn` (SpawnObject),
`/sim_world/remove` (RemoveObject, lost cubes at a refill),
`/sim_world/get_object_poses` (GetObjectPoses), `/sim_world/randomize` (RandomizeWorld, the
trial's hidden parameters from its seed), `/sim/world_info` (WorldInfo),
`/bag_recorder/get_index` (GetCampaignIndex).
"""

from __future__ import annotations

import math
from typing import Any

from regrasp_cell_interfaces.msg import RegraspTrial
from std_msgs.msg import Header

from regrasp_cell.regrasp.records import RegraspTrialRecord
from regrasp_cell.regrasp.trials import RegraspConfig, RegraspPorts, RegraspTrials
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
from regrasp_cell.sim.scene import SceneConfig, load_scene

TRIALS_TOPIC = "/regrasp/trials"


def _triple(values: Any | None) -> list[float]:
    return [math.nan] * 3 if values is None else [float(v) for v in values]


class RegraspRunner(RunnerNode):
    """Runs the regrasp campaign; stops its cell when the campaign has ended."""

    config_type = RegraspConfig
    node_name = "regrasp_runner"
    status_topic = "/regrasp/status"

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(self.node_name, **node_kwargs)
        cfg = self.config = declare_config(self, self.config_type)
        self._records = self.create_publisher(RegraspTrial, TRIALS_TOPIC, EVENT_QOS)
        arm = RosArm(self, goal_timeout_s=cfg.service_timeout_s,
                     answer_grace_s=cfg.state_timeout_s)
        gripper = RosGripper(self, goal_timeout_s=cfg.service_timeout_s,
                             result_timeout_s=cfg.gripper_timeout_s,
                             state_timeout_s=cfg.state_timeout_s)
        ports = RegraspPorts(
            clock=self.clock_port, arm=arm, gripper=gripper,
            cameras=RosCameras(self, timeout_s=cfg.service_timeout_s),
            estimator=RosPoseEstimator(self, timeout_s=cfg.service_timeout_s),
            world=RosWorld(self, timeout_s=cfg.service_timeout_s), records=self,
            events=RosTrialEvents(self))
        self.trials = self.trial_logic(cfg, load_scene(cfg.scene, config_dirs()), ports)
        self.start_campaign(
            self.trials, cfg, status_topic=self.status_topic,
            record_publishers=self.record_publishers() if cfg.wait_for_recorder_topics else [],
            leftover_clients={f"robot_driver ({MOVE_TOPIC})": arm.client,
                              f"gripper_driver ({GRIPPER_TOPIC})": gripper.client})

    def trial_logic(self, config: RegraspConfig, scene: SceneConfig,
                    ports: RegraspPorts) -> RegraspTrials:
        """The cell's trial logic over its ports (a cell built on this runner adds its own)."""
        return RegraspTrials(config, scene, ports)

    def record_publishers(self) -> list[Any]:
        """The record topics the recorder must subscribe to before the campaign starts."""
        return [self._records]

    def publish(self, record: RegraspTrialRecord) -> None:
        """Publish a trial's record as its RegraspTrial message."""
        s_next_true = record.s_next_true
        self._records.publish(RegraspTrial(
            header=Header(stamp=self.event_stamp(), frame_id="platform_edge"),
            campaign=record.campaign, trial_id=record.trial_id, seed=record.seed,
            condition=int(record.condition), s=_triple(record.s), a=_triple(record.a),
            grasped=record.grasped, s_next_valid=record.s_next is not None,
            s_next=_triple(record.s_next), outcome=str(record.outcome), reason=record.reason,
            fitness_before=record.fitness_before, fitness_after=record.fitness_after,
            s_true=_triple(record.s_true), s_next_true=_triple(s_next_true),
            s_next_true_valid=s_next_true is not None and all(
                math.isfinite(v) for v in s_next_true),
            hidden_params_json=record.hidden_params_json, duration_s=record.duration_s,
            wall_duration_s=record.wall_duration_s))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: RegraspRunner(), args)
