"""The grasp-and-drop cell's own services as campaign ports (paper 001): the grasp density
server, the box planner (demonstration densities) and the recorder's index, over ROS.

The ports are Protocols of `grasp_density.grasp_drop.trials` (DensityServer, DemoPlanner,
RecorderIndex); their answers are records with a success flag, for the trial logic to judge (a
density that is not saved yet is an answer, not a failure).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
from regrasp_cell_interfaces.srv import (
    BoxGraspPlan,
    GetCampaignIndex,
    GraspDensityFit,
    GraspDensitySample,
    GraspDensitySet,
    GraspDensitySetParticles,
)

from grasp_density.grasp_drop.trials import (
    DemoGrasps,
    FitAnswer,
    FitRequest,
    GraspSample,
    ServerAnswer,
)
from regrasp_cell.campaign import StepFailed
from regrasp_cell.ros.conversions import cloud_from_points, matrix_from_pose, pose_stamped

if TYPE_CHECKING:
    from regrasp_cell.ros.runner_node import RunnerNode

INDEX_POLL_S = 0.1  # wall period of the recorder-index poll before a fit


class _Services:
    """Calls of one node's service clients within the cell's service timeout."""

    def __init__(self, node: RunnerNode, timeout_s: float) -> None:
        self._node = node
        self._timeout_s = timeout_s

    async def call(self, client: Any, request: Any, what: str) -> Any:
        return await self._node._service_answer(client, request, what, self._timeout_s)

    def _now(self) -> Any:
        return self._node.get_clock().now().to_msg()

    def cloud(self, points_m: np.ndarray) -> Any:
        return cloud_from_points(points_m.astype(np.float32), "world", self._now())

    def pose(self, T: np.ndarray) -> Any:
        return pose_stamped(T, "world", self._now())


class RosDensityServer(_Services):
    """/grasp_density_server/{set_density, set_particles, fit, sample}."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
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

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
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

    def __init__(self, node: RunnerNode, *, campaign: str, timeout_s: float) -> None:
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
