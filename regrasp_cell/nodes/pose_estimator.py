"""pose_estimator: model-based pose estimates of known objects from the fused camera cloud.

Serves `~/estimate` (regrasp_cell_interfaces/srv/EstimatePose): with an empty `cloud` it calls
the camera driver's capture service for the fused cloud first; `in_hand` removes the gripper's
finger and palm points (from `hand_pose` and `finger_gap_m`) and reports the symmetric
equivalent closest to the hand's orientation. Failures answer success=false with a `failure`
code (NO_POINTS, NO_CLUSTER, TOO_FEW_POINTS, POOR_FITNESS, BAD_INPUT) and a message; a cloud,
given or captured, of more than `max_cloud_points` points is BAD_INPUT (its cost is bounded).
Publishes every answer on `~/estimates` (regrasp_cell_interfaces/msg/PoseEstimate, frame
`frame_id`). Calls `capture_service` (regrasp_cell_interfaces/srv/CaptureClouds).
The algorithms are in `regrasp_cell.perception`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from rclpy.callback_groups import ReentrantCallbackGroup
from regrasp_cell_interfaces.msg import PoseEstimate
from regrasp_cell_interfaces.srv import CaptureClouds, EstimatePose

from regrasp_cell.perception.cloud import Box
from regrasp_cell.perception.estimator import PoseEstimator, PoseEstimatorConfig
from regrasp_cell.perception.hand import (
    PANDA_FINGER_CENTER_Z_M,
    PANDA_FINGER_EXTENT_M,
    PANDA_PALM_CENTER_Z_M,
    PANDA_PALM_EXTENT_M,
    hand_boxes,
)
from regrasp_cell.perception.model import ObjectModel
from regrasp_cell.ros.conversions import (
    crop_bounds,
    matrix_from_pose,
    points_from_cloud,
    pose_from_matrix,
)
from regrasp_cell.ros.futures import wait_for
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import EVENT_QOS
from regrasp_cell.ros.services import guarded_async

FAILURE_CODES = {
    "NO_POINTS": EstimatePose.Response.NO_POINTS,
    "NO_CLUSTER": EstimatePose.Response.NO_CLUSTER,
    "TOO_FEW_POINTS": EstimatePose.Response.TOO_FEW_POINTS,
    "POOR_FITNESS": EstimatePose.Response.POOR_FITNESS,
}
_DEFAULTS = PoseEstimatorConfig()


@dataclass(frozen=True)
class PoseEstimatorNodeConfig:
    frame_id: str = param("world", "frame of the clouds and of the reported poses")
    cube_size_m: float = param(0.05, "edge of the cube model (m)")
    objects: list[str] = param(
        ["cube"], "objects with a model: 'cube' or catalog names of regrasp_cell.sim.objects"
    )
    capture_service: str = param("/depth_camera/capture", "CaptureClouds service of the cameras")
    capture_timeout_s: float = param(10.0, "longest wait for the cameras (wall s)")
    max_cloud_points: int = param(
        400_000, "most points of a cloud, given or captured, an estimate takes (bounds its cost; "
        "four 320 x 240 views fuse to at most 307 200)", runtime=True)
    camera_positions_m: list[float] = param(
        [], "camera centres x, y, z, ... in frame_id: enables visibility-aware in-hand refinement"
    )
    finger_extent_m: list[float] = param(
        list(PANDA_FINGER_EXTENT_M), "finger box size x, y, z in the hand frame (m)"
    )
    finger_center_z_m: float = param(PANDA_FINGER_CENTER_Z_M, "finger box centre along hand z")
    palm_extent_m: list[float] = param(list(PANDA_PALM_EXTENT_M), "palm box size (m)")
    palm_center_z_m: float = param(PANDA_PALM_CENTER_Z_M, "palm box centre along hand z (m)")
    voxel_size_m: float = param(_DEFAULTS.voxel_size_m, "voxel size of the scene cloud (m)")
    plane_distance_m: float = param(_DEFAULTS.plane_distance_m, "RANSAC plane threshold (m)")
    dbscan_eps_m: float = param(_DEFAULTS.dbscan_eps_m, "DBSCAN neighbourhood radius (m)")
    min_points: int = param(_DEFAULTS.min_points, "fewest cluster points for an estimate")
    icp_max_correspondence_m: float = param(
        _DEFAULTS.icp_max_correspondence_m, "ICP correspondence distance (m)"
    )
    fitness_threshold: float = param(
        _DEFAULTS.fitness_threshold, "fraction of cluster points near the model to accept"
    )
    model_points: int = param(4000, "surface samples of each object model")
    model_max_points: int = param(
        _DEFAULTS.model_max_points,
        "model points ICP refines and scores fitness against (at most model_points): large "
        "thin-walled objects need more than the default for the 4 mm inlier distance")
    seed: int = param(0, "seed of model sampling and RANSAC")

    def __post_init__(self) -> None:
        if len(self.camera_positions_m) % 3:
            raise ValueError("camera_positions_m must hold x, y, z triples")
        if self.capture_timeout_s <= 0:
            raise ValueError("capture_timeout_s must be > 0")
        if self.max_cloud_points < 1:
            raise ValueError(f"max_cloud_points must be >= 1, got {self.max_cloud_points}")
        if not self.objects:
            raise ValueError("objects must name at least one object")
        if len(self.finger_extent_m) != 3 or len(self.palm_extent_m) != 3:
            raise ValueError("finger_extent_m and palm_extent_m must hold 3 sizes")

    def estimator_config(self) -> PoseEstimatorConfig:
        names = {f.name for f in fields(PoseEstimatorConfig)}
        values = {k: getattr(self, k) for k in names if hasattr(self, k)}
        return PoseEstimatorConfig(**{**values, "seed": self.seed})


def object_model(name: str, config: PoseEstimatorNodeConfig) -> ObjectModel:
    """The model cloud of a known object (the cube with its 24 symmetries, or a catalog mesh)."""
    if name == "cube":
        return ObjectModel.cube(config.cube_size_m, n_points=config.model_points, seed=config.seed)
    from regrasp_cell.sim.objects import model_points

    points, normals = model_points(name, config.model_points, np.random.default_rng(config.seed))
    return ObjectModel(points, normals, name=name)


class PoseEstimatorNode(CellNode):
    """Answers EstimatePose requests with `regrasp_cell.perception.PoseEstimator`."""

    config_type = PoseEstimatorNodeConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("pose_estimator", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        estimator_config = self.config.estimator_config()
        estimator_config.validate()
        self.estimators = {
            name: PoseEstimator(config=estimator_config).fit(object_model(name, self.config))
            for name in self.config.objects
        }
        positions = np.asarray(self.config.camera_positions_m, dtype=float).reshape(-1, 3)
        self._viewpoints = positions if len(positions) else None
        # own callback group: the service callback awaits this client's answer
        self._capture = self.create_client(
            CaptureClouds, self.config.capture_service, callback_group=ReentrantCallbackGroup()
        )
        self._estimates = self.create_publisher(PoseEstimate, "~/estimates", EVENT_QOS)
        self.create_service(EstimatePose, "~/estimate", guarded_async(self, self._on_estimate))

    async def _fused_cloud(self, request: EstimatePose.Request) -> np.ndarray:
        """The fused cloud of a capture limited to the request's crop box."""
        if not self._capture.service_is_ready():
            raise RuntimeError(f"camera service {self.config.capture_service} is not available")
        capture = CaptureClouds.Request(fused_only=True, roi_min=request.roi_min,
                                        roi_max=request.roi_max)
        answer = await wait_for(
            self,
            self._capture.call_async(capture),
            self.config.capture_timeout_s,
            steady=True,
        )
        if answer is None:
            raise RuntimeError(f"camera service {self.config.capture_service} did not answer")
        if not answer.success:
            raise RuntimeError(f"capture failed: {answer.message}")
        self._check_size(answer.fused.width * answer.fused.height, "captured cloud")
        return points_from_cloud(answer.fused)

    def apply_runtime_config(self, old: PoseEstimatorNodeConfig,
                             new: PoseEstimatorNodeConfig) -> None:
        """`ros2 param set max_cloud_points`: the next estimate is checked against it (the
        check reads `config`, which is the new one already)."""

    def _check_size(self, count: int, what: str) -> None:
        """ValueError (BAD_INPUT) naming the limit when a cloud has more points than it."""
        if count > self.config.max_cloud_points:
            raise ValueError(
                f"{what}: {count} points exceed max_cloud_points {self.config.max_cloud_points}")

    async def _on_estimate(
        self, request: EstimatePose.Request, response: EstimatePose.Response
    ) -> EstimatePose.Response:
        response.failure = EstimatePose.Response.BAD_INPUT  # until the request is checked
        estimator = self.estimators.get(request.object)
        if estimator is None:
            known = sorted(self.estimators)
            raise ValueError(f"object: no model for {request.object!r}; known: {known}")
        prior = matrix_from_pose(request.prior.pose) if request.use_prior else None
        bounds = crop_bounds(request.roi_min, request.roi_max)
        crop = None if bounds is None else Box.from_bounds(*bounds)
        remove: list[Box] = []
        reference = None
        viewpoints = None
        if request.in_hand:
            T_world_hand = matrix_from_pose(request.hand_pose.pose)
            remove = hand_boxes(
                T_world_hand,
                request.finger_gap_m,
                finger_extent_m=self.config.finger_extent_m,
                finger_center_z_m=self.config.finger_center_z_m,
                palm_extent_m=self.config.palm_extent_m,
                palm_center_z_m=self.config.palm_center_z_m,
            )
            reference = T_world_hand
            viewpoints = self._viewpoints
        if request.cloud.width * request.cloud.height > 0:
            self._check_size(request.cloud.width * request.cloud.height, "cloud")
            cloud = points_from_cloud(request.cloud)
        else:
            try:
                cloud = await self._fused_cloud(request)
            except RuntimeError as error:
                response.success = False
                response.failure = EstimatePose.Response.NO_POINTS
                response.message = str(error)
                return self._publish(request, response)
        estimate = estimator.estimate(
            cloud, prior=prior, crop_box=crop, remove=remove, reference=reference,
            viewpoints=viewpoints,
        )
        response.success = bool(estimate.ok)
        response.failure = (
            EstimatePose.Response.NONE if estimate.ok else FAILURE_CODES[estimate.reason.name]
        )
        response.message = estimate.message
        response.fitness = float(estimate.fitness)
        response.inlier_rmse_m = float(estimate.inlier_rmse_m)
        response.num_points = int(estimate.n_points)
        response.pose.header.frame_id = self.config.frame_id
        response.pose.header.stamp = self.get_clock().now().to_msg()
        if estimate.T_world_object is not None:
            response.pose.pose = pose_from_matrix(estimate.T_world_object)
        return self._publish(request, response)

    def _publish(
        self, request: EstimatePose.Request, response: EstimatePose.Response
    ) -> EstimatePose.Response:
        message = PoseEstimate(
            object=request.object,
            success=response.success,
            failure=response.failure,
            message=response.message,
            pose=response.pose.pose,
            fitness=response.fitness,
            inlier_rmse_m=response.inlier_rmse_m,
            num_points=response.num_points,
        )
        message.header.frame_id = self.config.frame_id
        message.header.stamp = self.get_clock().now().to_msg()
        self._estimates.publish(message)
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: PoseEstimatorNode(), args)
