"""grasp_drop_runner: the grasp-and-drop trial runner node of paper 001 (sections 5.1-5.2).

Configuration and wiring only: the trials are `grasp_density.grasp_drop.trials` (state machine,
handlers, config), run by the campaign engine (`regrasp_cell.campaign`) through the ROS adapter
(`regrasp_cell.ros.runner_node`, `regrasp_cell.ros.ports`); the cell's own services (the grasp
density server, the box planner, the recorder's index) are ports in
`regrasp_cell.ros.grasp_drop_ports`; the record's message is made here. Every service of this
cell is awaited in wall seconds (`service_timeout_s`): the estimator and the density server
compute while the simulator may run on.

Publishes: `/trial_events` (TrialEvent), `/grasp_drop/trials` (GraspDropTrial, just before
TRIAL_ENDED), `/grasp_drop/status` (CellStatus, latched, every `status_period_s`).
Uses: `/robot_driver/move` (MoveArm), `/robot_driver/check_reachability` (CheckReachability),
`/gripper_driver/command` (GripperCommand), `/gripper/state` (GripperState),
`/depth_camera/capture` (CaptureClouds), `/pose_estimator/estimate` (EstimatePose),
`/sim_world/{spawn,remove,get_object_poses,randomize}`, `/grasp_density_server/{set_density,
set_particles,fit,sample}`, `/box_grasp_planner/plan` (BoxGraspPlan, demonstration densities),
`/bag_recorder/get_index` (GetCampaignIndex: the recorded outcomes at resume, the closed
trials before a fit).
"""

from __future__ import annotations

from typing import Any

from regrasp_cell_interfaces.msg import GraspDropTrial
from std_msgs.msg import Header

from grasp_density.grasp_drop.records import GraspDropTrialRecord, Outcome
from grasp_density.grasp_drop.trials import GraspDropConfig, GraspDropPorts, GraspDropTrials
from regrasp_cell.ros.conversions import pose_from_matrix
from regrasp_cell.ros.grasp_drop_ports import RosBoxPlanner, RosDensityServer, RosRecorderIndex
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.params import declare_config
from regrasp_cell.ros.ports import (
    GRIPPER_TOPIC,
    MOVE_TOPIC,
    RosArm,
    RosCameras,
    RosGripper,
    RosPoseEstimator,
    RosReachability,
    RosTrialEvents,
    RosWorld,
)
from regrasp_cell.ros.qos import EVENT_QOS
from regrasp_cell.ros.runner_node import RunnerNode

TRIALS_TOPIC = "/grasp_drop/trials"
class GraspDropRunner(RunnerNode):
    """Runs a grasp-and-drop campaign over objects and densities; stops its cell at the end."""

    config_type = GraspDropConfig

    timeout_outcome = Outcome.FAILED  # a step that timed out is a failed trial, not counted

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("grasp_drop_runner", **node_kwargs)
        cfg = self.config = declare_config(self, self.config_type)
        self._records = self.create_publisher(GraspDropTrial, TRIALS_TOPIC, EVENT_QOS)
        timeout_s = cfg.service_timeout_s
        arm = RosArm(self, goal_timeout_s=timeout_s, answer_grace_s=cfg.move_answer_grace_s)
        gripper = RosGripper(self, goal_timeout_s=timeout_s,
                             result_timeout_s=cfg.gripper_timeout_s,
                             state_timeout_s=cfg.gripper_timeout_s)
        ports = GraspDropPorts(
            clock=self.clock_port, arm=arm, gripper=gripper,
            reachability=RosReachability(self, timeout_s=timeout_s),
            cameras=RosCameras(self, timeout_s=timeout_s),
            estimator=RosPoseEstimator(self, timeout_s=timeout_s),
            world=RosWorld(self, timeout_s=timeout_s),
            density=RosDensityServer(self, timeout_s=timeout_s),
            demo_planner=RosBoxPlanner(self, timeout_s=timeout_s),
            recorder=RosRecorderIndex(self, campaign=cfg.campaign, timeout_s=timeout_s),
            records=self, events=RosTrialEvents(self))
        self.trials = GraspDropTrials(cfg, ports)
        self.start_campaign(
            self.trials, cfg, status_topic="/grasp_drop/status",
            record_publishers=[self._records],
            leftover_clients={f"robot_driver ({MOVE_TOPIC})": arm.client,
                              f"gripper_driver ({GRIPPER_TOPIC})": gripper.client})

    async def _service_answer(self, client: Any, request: Any, what: str, timeout_s: float, *,
                              steady: bool = False) -> Any:
        return await super()._service_answer(client, request, what, timeout_s, steady=True)

    async def _action_result(self, client: Any, goal: Any, what: str, timeout_s: float, *,
                             goal_timeout_s: float, goal_steady: bool = False,
                             rejected_outcome: str | None = None) -> Any:
        """Goals are sent within wall seconds too; results come in the node clock (motion)."""
        return await super()._action_result(client, goal, what, timeout_s,
                                            goal_timeout_s=goal_timeout_s, goal_steady=True,
                                            rejected_outcome=rejected_outcome)

    def publish(self, record: GraspDropTrialRecord) -> None:
        """Publish a trial's record as its GraspDropTrial message."""
        msg = GraspDropTrial(
            header=Header(stamp=self.event_stamp(), frame_id="world"),
            campaign=record.campaign, trial_id=record.trial_id, seed=record.seed,
            object=record.object, mode=str(record.mode), phase=record.phase,
            outcome=str(record.outcome), error_class=str(record.error_class),
            reason=record.reason, density=record.density, rejected=record.rejected,
            fitness=record.fitness, finger_gap_m=record.finger_gap_m,
            hidden_params_json=record.hidden_params_json, duration_s=record.duration_s,
            wall_duration_s=record.wall_duration_s)
        if record.T_world_grasp is not None and record.T_object_grasp is not None:
            msg.grasp_valid = True
            msg.grasp_world = pose_from_matrix(record.T_world_grasp)
            msg.grasp_object = pose_from_matrix(record.T_object_grasp)
        if record.T_world_object is not None:
            msg.pose_valid = True
            msg.object_perceived = pose_from_matrix(record.T_world_object)
        if record.T_world_true is not None:
            msg.object_true_valid = True
            msg.object_true = pose_from_matrix(record.T_world_true)
        self._records.publish(msg)


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: GraspDropRunner(), args)
