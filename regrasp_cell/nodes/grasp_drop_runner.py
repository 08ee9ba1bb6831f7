"""grasp_drop_runner: the grasp-and-drop trial runner node of paper 001 (sections 5.1-5.2).

Configuration and wiring only: the trials are `grasp_density.grasp_drop.trials` (state machine,
handlers, config), run by the campaign engine (`regrasp_cell.campaign`) through the ROS adapter
(`regrasp_cell.ros.runner_node`, `regrasp_cell.ros.ports`); the cell's own services (the grasp
density server, the box planner, the recorder's index) are adapted here, with the record's
message. Every service of this cell is awaited in wall seconds (`service_timeout_s`): the
estimator and the density server compute while the simulator may run on.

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

import time
from typing import Any

import numpy as np
from regrasp_cell_interfaces.msg import GraspDropTrial
from regrasp_cell_interfaces.srv import (
    BoxGraspPlan,
    GetCampaignIndex,
    GraspDensityFit,
    GraspDensitySample,
    GraspDensitySet,
    GraspDensitySetParticles,
)
from std_msgs.msg import Header

from grasp_density.grasp_drop.records import GraspDropTrialRecord, Outcome
from grasp_density.grasp_drop.trials import (
    DemoGrasps,
    FitAnswer,
    FitRequest,
    GraspDropConfig,
    GraspDropPorts,
    GraspDropTrials,
    GraspSample,
    ServerAnswer,
)
from regrasp_cell.campaign import StepFailed
from regrasp_cell.ros.conversions import (
    cloud_from_points,
    matrix_from_pose,
    pose_from_matrix,
    pose_stamped,
)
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
    RosWorld,
)
from regrasp_cell.ros.qos import EVENT_QOS
from regrasp_cell.ros.runner_node import RunnerNode

TRIALS_TOPIC = "/grasp_drop/trials"
INDEX_POLL_S = 0.1  # wall period of the recorder-index poll before a fit


class _Services:
    """Calls of one node's service clients within the cell's service timeout."""

    def __init__(self, node: GraspDropRunner, timeout_s: float) -> None:
        self._node = node
        self._timeout_s = timeout_s

    async def call(self, client: Any, request: Any, what: str) -> Any:
        return await self._node._service_answer(client, request, what, self._timeout_s)

    def cloud(self, points_m: np.ndarray) -> Any:
        return cloud_from_points(points_m.astype(np.float32), "world", self._node.now_msg())

    def pose(self, T: np.ndarray) -> Any:
        return pose_stamped(T, "world", self._node.now_msg())


class RosDensityServer(_Services):
    """/grasp_density_server/{set_density, set_particles, fit, sample}."""

    def __init__(self, node: GraspDropRunner, *, timeout_s: float) -> None:
        super().__init__(node, timeout_s)
        client, prefix = node.create_client, "/grasp_density_server"
        self._set = client(GraspDensitySet, f"{prefix}/set_density")
        self._particles = client(GraspDensitySetParticles, f"{prefix}/set_particles")
        self._fit = client(GraspDensityFit, f"{prefix}/fit")
        self._sample = client(GraspDensitySample, f"{prefix}/sample")

    async def load(self, name: str, path: str, what: str) -> ServerAnswer:
        answer = await self.call(self._set, GraspDensitySet.Request(object=name, path=path), what)
        return ServerAnswer(bool(answer.success), answer.message)

    async def set_initial(self, name: str, object_points_m: np.ndarray,
                          T_world_object: np.ndarray, n_particles: int,
                          what: str) -> ServerAnswer:
        answer = await self.call(self._set, GraspDensitySet.Request(
            object=name, cloud=self.cloud(object_points_m), object_pose=self.pose(
                T_world_object), n_particles=n_particles, save=True), what)
        return ServerAnswer(bool(answer.success), answer.message)

    async def set_particles(self, name: str, grasps: Any, T_world_object: np.ndarray,
                            what: str) -> ServerAnswer:
        answer = await self.call(self._particles, GraspDensitySetParticles.Request(
            object=name, grasps=grasps, object_pose=self.pose(T_world_object), save=True), what)
        return ServerAnswer(bool(answer.success), answer.message)

    async def fit(self, request: FitRequest, what: str) -> FitAnswer:
        answer = await self.call(self._fit, GraspDensityFit.Request(
            object=request.name, source=request.source, weighting=request.weighting,
            importance_constant=request.importance_constant, campaign=request.campaign,
            campaign_object=request.campaign_object,
            campaign_mode=str(request.campaign_mode)), what)
        return FitAnswer(bool(answer.success), answer.message, float(answer.importance_constant))

    async def sample(self, name: str, n: int, T_world_object: np.ndarray,
                     sort_by_density: bool, what: str) -> GraspSample:
        answer = await self.call(self._sample, GraspDensitySample.Request(
            object=name, n=n, object_pose=self.pose(T_world_object),
            sort_by_density=sort_by_density), what)
        grasps = tuple((matrix_from_pose(p), float(d)) for p, d in zip(
            answer.grasps.poses, answer.densities, strict=True)) if answer.success else ()
        return GraspSample(bool(answer.success), answer.message, grasps)


class RosBoxPlanner(_Services):
    """/box_grasp_planner/plan; its ranked grasps stay a PoseArray for the density server."""

    def __init__(self, node: GraspDropRunner, *, timeout_s: float) -> None:
        super().__init__(node, timeout_s)
        self._plan = node.create_client(BoxGraspPlan, "/box_grasp_planner/plan")

    async def plan(self, object_points_m: np.ndarray, environment_points_m: np.ndarray,
                   what: str) -> DemoGrasps:
        answer = await self.call(self._plan, BoxGraspPlan.Request(
            object_cloud=self.cloud(object_points_m),
            environment_cloud=self.cloud(environment_points_m)), what)
        return DemoGrasps(answer.message, len(answer.ranked_grasps.poses), answer.ranked_grasps)


class RosRecorderIndex(_Services):
    """The campaign's entries in /bag_recorder/get_index."""

    def __init__(self, node: GraspDropRunner, *, campaign: str, timeout_s: float) -> None:
        super().__init__(node, timeout_s)
        self._campaign = campaign
        self._index = node.create_client(GetCampaignIndex, "/bag_recorder/get_index")

    async def _ask(self, what: str) -> Any:
        return await self.call(self._index, GetCampaignIndex.Request(campaign=self._campaign),
                               what)

    async def outcomes(self, what: str) -> list[str]:
        answer = await self._ask(what)
        if not answer.success:
            raise StepFailed(f"bag recorder: {answer.message}")
        return [e.outcome for e in sorted(answer.trials, key=lambda e: e.trial_id)]

    async def wait_closed(self, next_trial_id: int, timeout_s: float) -> bool:
        start = time.monotonic()
        while True:
            index = await self._ask("recorder index")
            if index.success and index.next_trial_id >= next_trial_id:
                return True
            if time.monotonic() - start > timeout_s:
                return False
            await self._node._sleep(INDEX_POLL_S, steady=True)


class GraspDropRunner(RunnerNode):
    """Runs a grasp-and-drop campaign over objects and densities; stops its cell at the end."""

    timeout_outcome = Outcome.FAILED  # a step that timed out is a failed trial, not counted

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("grasp_drop_runner", **node_kwargs)
        cfg = self.config = declare_config(self, GraspDropConfig)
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
            records=self)
        self.trials = GraspDropTrials(cfg, ports)
        self.start_campaign(
            self.trials, cfg, status_topic="/grasp_drop/status",
            record_publishers=[self._records],
            leftover_clients={f"robot_driver ({MOVE_TOPIC})": arm.client,
                              f"gripper_driver ({GRIPPER_TOPIC})": gripper.client})

    def now_msg(self) -> Any:
        return self.get_clock().now().to_msg()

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
