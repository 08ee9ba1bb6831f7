"""expert_grasp_runner: the evaluation cell of paper 002, Sec. IV (21 objects x 5 placements).

Configuration and wiring only: the trials are `box_grasping.trials` (state machine, handlers,
config; the records in `box_grasping.records`), run by the campaign engine
(`regrasp_cell.campaign`) through the ROS adapter (`regrasp_cell.ros.runner_node`,
`regrasp_cell.ros.ports`). Here: the box planner's port over BoxGraspPlan and the records and
clouds as messages.

Publishes: `/trial_events` (TrialEvent), `/expert/trials` (ExpertGraspTrial, just before
TRIAL_ENDED), `/expert/object_cloud` and `/expert/environment_cloud` (PointCloud2, each trial's
split), `/expert/status` (CellStatus, latched, every `status_period_s`).
Uses: `/sim_world/reset` (ResetWorld), `/sim_world/spawn` (SpawnObject),
`/sim_world/get_object_poses` (GetObjectPoses), `/depth_camera/capture` (CaptureClouds),
`<planner_service>`, `<centered_planner_service>` and `<geometric_planner_service>` for the
methods that plan on their own node (BoxGraspPlan), `/robot_driver/check_reachability`
(CheckReachability), `/robot_driver/move` (MoveArm), `/gripper_driver/command`
(GripperCommand), `/gripper/state`, `/bag_recorder/get_index` (GetCampaignIndex).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from regrasp_cell_interfaces.msg import ExpertGraspTrial
from regrasp_cell_interfaces.srv import BoxGraspPlan
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from box_grasping.records import ExpertTrialRecord, Method
from box_grasping.trials import BoxPlan, ExpertConfig, ExpertPorts, ExpertTrials, PlannedGrasp
from regrasp_cell.ros.conversions import cloud_from_points, matrix_from_pose, pose_from_matrix
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.params import declare_config
from regrasp_cell.ros.ports import (
    GRIPPER_TOPIC,
    MOVE_TOPIC,
    RosArm,
    RosCameras,
    RosGripper,
    RosReachability,
    RosTrialEvents,
    RosWorldSetup,
)
from regrasp_cell.ros.qos import EVENT_QOS, SNAPSHOT_QOS
from regrasp_cell.ros.runner_node import RunnerNode

TRIALS_TOPIC = "/expert/trials"
FRAME_ID = "world"


def box_plan(answer: BoxGraspPlan.Response) -> BoxPlan:
    """The planner's answer as a record: its chosen grasp (when its index is valid) and the
    decomposition's top-ranked box."""
    i = int(answer.chosen_index)
    grasp = None
    if answer.success and 0 <= i < min(len(answer.grasp_box_rank), len(answer.grasp_face),
                                       len(answer.grasp_side)):
        grasp = PlannedGrasp(matrix_from_pose(answer.grasp.pose), int(answer.grasp_box_rank[i]),
                             answer.grasp_face[i], answer.grasp_side[i])
    boxes = answer.boxes.poses
    has_top = bool(boxes) and len(answer.box_extents_m) >= 3
    return BoxPlan(
        success=bool(answer.success), message=answer.message, plan_ms=float(answer.plan_ms),
        n_boxes=len(boxes), grasp=grasp,
        T_world_top_box=matrix_from_pose(boxes[0]) if has_top else None,
        top_box_extent_m=(np.asarray(answer.box_extents_m[:3], dtype=float) if has_top
                          else None))


class RosBoxPlanner:
    """The box planner's BoxGraspPlan service (`planner_service`)."""

    def __init__(self, node: RunnerNode, service: str, *, timeout_s: float) -> None:
        self._node = node
        self.client = node.create_client(BoxGraspPlan, service)
        self._timeout_s = timeout_s

    async def plan(self, object_points: np.ndarray, environment_points: np.ndarray,
                   what: str) -> BoxPlan:
        stamp = self._node.get_clock().now().to_msg()
        request = BoxGraspPlan.Request(
            object_cloud=cloud_from_points(object_points, FRAME_ID, stamp),
            environment_cloud=cloud_from_points(environment_points, FRAME_ID, stamp))
        return box_plan(await self._node._service_answer(self.client, request, what,
                                                         self._timeout_s))


class ExpertGraspRunner(RunnerNode):
    """Runs the Sec. IV campaign; stops its cell when the campaign has ended."""

    config_type = ExpertConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("expert_grasp_runner", **node_kwargs)
        cfg = self.config = declare_config(self, self.config_type)
        self._records = self.create_publisher(ExpertGraspTrial, TRIALS_TOPIC, EVENT_QOS)
        self._object_pub = self.create_publisher(PointCloud2, "/expert/object_cloud",
                                                 SNAPSHOT_QOS)
        self._env_pub = self.create_publisher(PointCloud2, "/expert/environment_cloud",
                                              SNAPSHOT_QOS)
        arm = RosArm(self, goal_timeout_s=cfg.service_timeout_s,
                     answer_grace_s=cfg.state_timeout_s)
        gripper = RosGripper(self, goal_timeout_s=cfg.service_timeout_s,
                             result_timeout_s=cfg.gripper_timeout_s,
                             state_timeout_s=cfg.state_timeout_s)
        world = RosWorldSetup(self, timeout_s=cfg.service_timeout_s)
        own_planners = {Method.CENTERED: cfg.centered_planner_service,
                        Method.GEOMETRIC_CHECKED: cfg.geometric_planner_service}
        method_planners = {
            method: RosBoxPlanner(self, service, timeout_s=cfg.service_timeout_s)
            for method, service in own_planners.items() if str(method) in cfg.methods}
        ports = ExpertPorts(
            clock=self.clock_port, arm=arm, gripper=gripper,
            cameras=RosCameras(self, timeout_s=cfg.service_timeout_s),
            planner=RosBoxPlanner(self, cfg.planner_service, timeout_s=cfg.service_timeout_s),
            reachability=RosReachability(self, timeout_s=cfg.service_timeout_s),
            world=world, setup=world, outputs=self, log=self.get_logger(),
            events=RosTrialEvents(self), method_planners=method_planners)
        self.trials = ExpertTrials(cfg, ports)
        self.start_campaign(
            self.trials, cfg, status_topic="/expert/status", record_publishers=[self._records],
            leftover_clients={f"robot_driver ({MOVE_TOPIC})": arm.client,
                              f"gripper_driver ({GRIPPER_TOPIC})": gripper.client})

    def clouds(self, object_points: np.ndarray, environment_points: np.ndarray) -> None:
        """Publish a trial's object and environment clouds."""
        stamp = self.get_clock().now().to_msg()
        self._object_pub.publish(cloud_from_points(object_points, FRAME_ID, stamp))
        self._env_pub.publish(cloud_from_points(environment_points, FRAME_ID, stamp))

    def publish(self, record: ExpertTrialRecord) -> None:
        """Publish a trial's record as its ExpertGraspTrial message."""
        msg = ExpertGraspTrial(
            header=Header(stamp=self.event_stamp(), frame_id=FRAME_ID),
            campaign=record.campaign, trial_id=record.trial_id, seed=record.seed,
            method=str(record.method), object_name=record.object_name,
            placement=record.placement, placement_xy_yaw=list(record.placement_xy_yaw),
            outcome=str(record.outcome), reason=record.reason, success=record.success,
            gap_after_lift_m=record.gap_after_lift_m,
            effort_after_lift=record.effort_after_lift_N, object_points=record.object_points,
            environment_points=record.environment_points, n_boxes=record.n_boxes,
            box_rank=record.box_rank, face=record.face, side=record.side,
            plan_ms=record.plan_ms, true_rise_m=record.true_rise_m,
            hidden_params_json=record.hidden_params_json, duration_s=record.duration_s,
            wall_duration_s=record.wall_duration_s)
        for name, T in (("grasp", record.T_world_grasp),
                        ("object_pose_before", record.T_world_object_before),
                        ("object_pose_after", record.T_world_object_after)):
            if T is not None:
                setattr(msg, name, pose_from_matrix(T))
        self._records.publish(msg)


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: ExpertGraspRunner(), args)
