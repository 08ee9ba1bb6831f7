"""box_grasp_planner: box-decomposition grasps of the parallel-jaw gripper (paper 002, Alg. 1, 3).

Serves `~/plan` (regrasp_cell_interfaces/srv/BoxGraspPlan): an object cloud and an environment
cloud (sensor_msgs/PointCloud2, frame `frame_id`, m) -> success, the reason when no grasp is
feasible, the chosen TCP pose, the ranked collision-free grasps of the box the search ended on
(PoseArray with per-grasp box rank, face, side, collision counts and reachability), the boxes of
the decomposition and the planner's timings.
Publishes the last plan's boxes on `~/boxes` (visualization_msgs/MarkerArray, CUBE markers in
`frame_id`, latched QoS).
Calls `reachability_service` (regrasp_cell_interfaces/srv/CheckReachability, the robot driver's
batch IK check) for the kinematic feasibility of each box's grasps, unless
`check_reachability` is false (every collision-free grasp is then feasible).

The planner is `box_grasping.planner.plan_grasp_steps`; its grasp poses come from the expert
tree saved at `expert_tree_path` (`box_grasping.expert_tree.ExpertTree` npz) or, when the path is
empty, from the geometric `box_grasping.candidates.CenteredPredictor`. `split_t_mode: auto`
chooses the MVBB parameter t per cloud (`box_grasping.split_t`); the answer's `split_t` is the
chosen t and its message says among which candidates. The planner yields
once per box the poses whose feasibility it needs; the service callback sends them to the
reachability service and awaits the answer, so the executor keeps spinning meanwhile. The
planning itself runs in the executor's thread: a worker thread was starved of the GIL by a
simulator stepping in the same process (a 0.1 s plan took over a minute).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import Pose, PoseArray
from rclpy.callback_groups import ReentrantCallbackGroup
from regrasp_cell_interfaces.srv import BoxGraspPlan, CheckReachability
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from box_grasping.candidates import CenteredPredictor, PosePredictor
from box_grasping.expert_tree import ExpertTree
from box_grasping.mvbb import MIN_EXTENT_M, Box, SplitRule
from box_grasping.planner import (
    CandidateRule,
    PlannerConfig,
    PlanResult,
    plan_grasp_steps,
    pose7_from_matrix,
    t_choice_note,
)
from box_grasping.split_t import SplitTMode
from regrasp_cell.geometry import HandModel
from regrasp_cell.ros.conversions import points_from_cloud
from regrasp_cell.ros.futures import wait_for, wait_until
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import LATCHED_QOS
from regrasp_cell.ros.services import guarded_async

_PLANNER = PlannerConfig()
_RULE = SplitRule()
_T_MEANINGS = ("min_child_volume_m3", "abs_gain_m3", "rel_gain")


@dataclass(frozen=True)
class BoxGraspPlannerConfig:
    frame_id: str = param("world", "frame of the clouds, the grasps and the box markers")
    expert_tree_path: str = param(
        "", "ExpertTree npz (box_grasping.expert_tree); empty = geometric CenteredPredictor"
    )
    candidate_rule: str = param(
        str(CandidateRule.PREDICTED), "grasps of a box: 'predicted' (footnote 1's 48 from the "
        "tree or CenteredPredictor) or 'box_center' (the geometric baseline's 8, Alg. 3-checked)"
    )
    centered_depth_mm: float = param(
        20.0, "CenteredPredictor: TCP depth into the box behind the face (mm, capped at half)"
    )
    check_reachability: bool = param(
        True, "ask reachability_service for kinematic feasibility; false = all feasible"
    )
    reachability_service: str = param(
        "/robot_driver/check_reachability", "CheckReachability service of the arm driver"
    )
    reachability_timeout_s: float = param(
        5.0, "longest wait for the reachability service to appear and to answer (wall s)"
    )
    position_tolerance_m: float = param(0.0, "reachability position tolerance (m); 0 = driver's")
    orientation_tolerance_rad: float = param(
        0.0, "reachability orientation tolerance (rad); 0 = driver's"
    )
    split_t: float = param(_RULE.t, "the paper's t of the MVBB split rule (see split_t_meaning)")
    split_t_mode: str = param(
        str(_PLANNER.t_mode), "'fixed': split_t, then t_recovery (the paper); 'auto': t chosen "
        "per cloud among auto_t_candidates by description length (box_grasping.split_t)"
    )
    auto_t_candidates: list[float] = param(
        list(_PLANNER.t_candidates), "split_t_mode auto: the values of t (split_t_meaning's "
        "unit) tried, in increasing description length; ties keep this order"
    )
    auto_t_noise_m: float = param(
        _PLANNER.t_noise_m, "split_t_mode auto: the depth noise (m) below which a closer fit "
        "of the boxes' faces to the points counts for nothing"
    )
    split_t_meaning: str = param(
        _RULE.t_meaning, "min_child_volume_m3 (t in m^3), abs_gain_m3 (m^3) or rel_gain (1)"
    )
    split_min_rel_gain: float = param(_RULE.min_rel_gain, "split kept only above this rel. gain")
    split_min_points: int = param(_RULE.min_points, "split kept only if each half has this many")
    t_recovery: list[float] = param(
        list(_PLANNER.t_recovery), "values of t tried in turn when no box has a feasible grasp"
    )
    max_object_hits: int = param(
        _PLANNER.max_object_hits, "most object-cloud points inside the hand for a free grasp"
    )
    max_env_hits: int = param(
        _PLANNER.max_env_hits, "most environment-cloud points inside the hand for a free grasp"
    )
    max_object_points: int = param(_PLANNER.max_object_points, "object cloud subsampled above")
    max_env_points: int = param(_PLANNER.max_env_points, "environment cloud subsampled above")
    min_object_points: int = param(
        _PLANNER.min_object_points, "fewest finite object points to plan on"
    )
    max_boxes: int = param(_PLANNER.max_boxes, "most boxes of a decomposition")
    gripper_opening_m: float = param(0.08, "largest jaw opening of the parallel gripper (m)")
    finger_length_m: float = param(0.045, "finger length from the palm to the TCP (m)")
    tip_beyond_tcp_m: float = param(0.01, "fingertip length beyond the TCP (m)")
    palm_extent_m: list[float] = param([0.065, 0.205, 0.06], "palm box size x, y, z (m)")
    finger_extent_m: list[float] = param([0.022, 0.018], "finger box size x, y (m)")
    up: list[float] = param([0.0, 0.0, 1.0], "vertical of frame_id (approach-from-above tie-break)")
    seed: int = param(0, "seed of the cloud subsampling")

    def __post_init__(self) -> None:
        if self.reachability_timeout_s <= 0:
            raise ValueError("reachability_timeout_s must be > 0")
        if self.centered_depth_mm < 0:
            raise ValueError("centered_depth_mm must be >= 0")
        if self.position_tolerance_m < 0 or self.orientation_tolerance_rad < 0:
            raise ValueError("position_tolerance_m and orientation_tolerance_rad must be >= 0")
        rules = tuple(str(r) for r in CandidateRule)
        if self.candidate_rule not in rules:
            raise ValueError(f"candidate_rule must be one of {rules}, got {self.candidate_rule!r}")
        if self.split_t_meaning not in _T_MEANINGS:
            raise ValueError(f"split_t_meaning must be one of {_T_MEANINGS}, "
                             f"got {self.split_t_meaning!r}")
        modes = tuple(str(m) for m in SplitTMode)
        if self.split_t_mode not in modes:
            raise ValueError(f"split_t_mode must be one of {modes}, got {self.split_t_mode!r}")
        if self.split_t_mode == SplitTMode.AUTO and not self.auto_t_candidates:
            raise ValueError("auto_t_candidates must not be empty with split_t_mode 'auto'")
        if len(set(self.auto_t_candidates)) != len(self.auto_t_candidates):
            raise ValueError(f"auto_t_candidates must be distinct, got {self.auto_t_candidates}")
        if not (np.isfinite(self.auto_t_noise_m) and self.auto_t_noise_m > 0):
            raise ValueError(f"auto_t_noise_m must be finite and > 0, got {self.auto_t_noise_m}")
        values = {"split_t": self.split_t}
        values.update({f"t_recovery[{i}]": t for i, t in enumerate(self.t_recovery)})
        values.update({f"auto_t_candidates[{i}]": t
                       for i, t in enumerate(self.auto_t_candidates)})
        for name, value in values.items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not 0.0 <= self.split_min_rel_gain < 1.0:
            raise ValueError("split_min_rel_gain must be in [0, 1)")
        for name in ("max_object_hits", "max_env_hits"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("split_min_points", "max_object_points", "max_env_points",
                     "min_object_points", "max_boxes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        for name in ("gripper_opening_m", "finger_length_m", "tip_beyond_tcp_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if len(self.palm_extent_m) != 3 or min(self.palm_extent_m) <= 0:
            raise ValueError("palm_extent_m must hold 3 sizes > 0")
        if len(self.finger_extent_m) != 2 or min(self.finger_extent_m) <= 0:
            raise ValueError("finger_extent_m must hold 2 sizes > 0")
        if len(self.up) != 3 or not np.isfinite(self.up).all() or np.linalg.norm(self.up) == 0:
            raise ValueError("up must be a finite non-zero x, y, z vector")
        self.planner_config().validate()

    def planner_config(self) -> PlannerConfig:
        return PlannerConfig(
            rule=SplitRule(t=self.split_t, t_meaning=self.split_t_meaning,
                           min_rel_gain=self.split_min_rel_gain,
                           min_points=self.split_min_points),
            t_recovery=tuple(self.t_recovery),
            hand=HandModel.panda(
                opening_m=self.gripper_opening_m, finger_length_m=self.finger_length_m,
                palm_extent_m=tuple(self.palm_extent_m),
                finger_extent_m=tuple(self.finger_extent_m),
                tip_beyond_tcp_m=self.tip_beyond_tcp_m,
            ),
            max_object_hits=self.max_object_hits,
            max_env_hits=self.max_env_hits,
            max_object_points=self.max_object_points,
            max_env_points=self.max_env_points,
            min_object_points=self.min_object_points,
            max_boxes=self.max_boxes,
            up=tuple(self.up),
            seed=self.seed,
            candidates=CandidateRule(self.candidate_rule),
            t_mode=SplitTMode(self.split_t_mode),
            t_candidates=tuple(self.auto_t_candidates),
            t_noise_m=self.auto_t_noise_m,
        )


def _pose(row: np.ndarray) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in row[:3])
    o = pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in row[3:])
    return pose


def _poses(T: np.ndarray) -> list[Pose]:
    return [_pose(row) for row in pose7_from_matrix(np.asarray(T).reshape(-1, 4, 4))]


def _box_poses(boxes: list[Box]) -> list[Pose]:
    return [_pose(np.concatenate([b.center, b.quaternion_xyzw])) for b in boxes]


class BoxGraspPlanner(CellNode):
    """Answers BoxGraspPlan requests with `box_grasping.planner.plan_grasp_steps`."""

    config_type = BoxGraspPlannerConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("box_grasp_planner", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.planner_config = self.config.planner_config()
        self.predictor: PosePredictor = self._load_predictor()
        # own callback group: the plan callback waits for this client's answers
        self._reach = self.create_client(
            CheckReachability, self.config.reachability_service,
            callback_group=ReentrantCallbackGroup(),
        )
        self._boxes = self.create_publisher(MarkerArray, "~/boxes", LATCHED_QOS)
        self.create_service(BoxGraspPlan, "~/plan", guarded_async(self, self._on_plan))

    def _load_predictor(self) -> PosePredictor:
        path = self.config.expert_tree_path
        if not path:
            self.get_logger().info("no expert_tree_path: grasp poses from CenteredPredictor")
            return CenteredPredictor(depth_mm=self.config.centered_depth_mm)
        try:
            tree = ExpertTree.load(path)
        except (OSError, KeyError, ValueError) as error:
            raise ValueError(f"expert_tree_path: cannot load {path!r}: {error}") from error
        self.get_logger().info(f"expert tree from {path} ({tree.n_train_} demonstrations)")
        return tree

    def _points(self, cloud: PointCloud2, field: str) -> np.ndarray:
        if cloud.width * cloud.height == 0:
            return np.zeros((0, 3))
        if cloud.header.frame_id not in ("", self.config.frame_id):
            raise ValueError(f"{field}.header.frame_id: expected {self.config.frame_id!r} (or "
                             f"empty), got {cloud.header.frame_id!r}")
        try:
            return points_from_cloud(cloud).astype(float)
        except ValueError as error:
            raise ValueError(f"{field}: {error}") from error

    async def _reachable(self, poses: np.ndarray) -> np.ndarray:
        """Kinematic feasibility of `poses` (n, 4, 4) from the reachability service."""
        cfg = self.config
        request = CheckReachability.Request(
            position_tolerance_m=cfg.position_tolerance_m,
            orientation_tolerance_rad=cfg.orientation_tolerance_rad,
        )
        request.poses.header = Header(frame_id=cfg.frame_id, stamp=self.get_clock().now().to_msg())
        request.poses.poses = _poses(poses)
        future = self._reach.call_async(request)
        answer = await wait_for(self, future, cfg.reachability_timeout_s, steady=True)
        if answer is None:
            self._reach.remove_pending_request(future)
            raise RuntimeError(f"{cfg.reachability_service} did not answer within "
                               f"{cfg.reachability_timeout_s} s")
        if not answer.success:
            raise RuntimeError(f"{cfg.reachability_service} failed: {answer.message}")
        if len(answer.reachable) != len(poses):
            raise RuntimeError(f"{cfg.reachability_service} answered {len(answer.reachable)}"
                               f" flags for {len(poses)} poses")
        return np.asarray(answer.reachable, dtype=bool)

    async def _reachability_ready(self) -> bool:
        deadline = time.monotonic() + self.config.reachability_timeout_s
        await wait_until(lambda: self._reach.service_is_ready() or time.monotonic() > deadline)
        return self._reach.service_is_ready()

    async def _on_plan(
        self, request: BoxGraspPlan.Request, response: BoxGraspPlan.Response
    ) -> BoxGraspPlan.Response:
        t0 = time.perf_counter()
        response.chosen_index = -1
        obj = self._points(request.object_cloud, "object_cloud")
        env = self._points(request.environment_cloud, "environment_cloud")
        check = self.config.check_reachability
        if check and not await self._reachability_ready():
            response.success = False
            response.message = (f"reachability service {self.config.reachability_service} "
                                "is not available")
            return response
        steps = plan_grasp_steps(obj, env, check_feasibility=check, predictor=self.predictor,
                                 config=self.planner_config)
        n_calls = 0
        try:
            poses = next(steps)
            while True:
                n_calls += 1
                try:
                    flags = await self._reachable(poses)
                except RuntimeError as error:
                    poses = steps.throw(error)
                else:
                    poses = steps.send(flags)
        except StopIteration as done:
            result: PlanResult = done.value
        self._fill(response, result, n_calls)
        self._publish_boxes(result)
        response.total_ms = 1e3 * (time.perf_counter() - t0)
        return response

    def _fill(self, response: BoxGraspPlan.Response, result: PlanResult, n_calls: int) -> None:
        stamp = self.get_clock().now().to_msg()
        header = Header(frame_id=self.config.frame_id, stamp=stamp)
        ranked = result.ranked
        poses = _poses(np.array([g.T_world_hand for g in ranked])) if ranked else []
        response.ranked_grasps = PoseArray(header=header, poses=poses)
        response.grasp_box_rank = [g.box_rank for g in ranked]
        response.grasp_face = [g.face for g in ranked]
        response.grasp_side = [g.side for g in ranked]
        response.grasp_object_hits = [g.object_hits for g in ranked]
        response.grasp_environment_hits = [g.env_hits for g in ranked]
        response.grasp_kin_feasible = [bool(g.kin_feasible) for g in ranked]
        response.grasp_thumb_alignment = [g.thumb_alignment for g in ranked]
        response.boxes = PoseArray(header=header, poses=_box_poses(result.boxes))
        response.box_extents_m = [float(v) for b in result.boxes for v in b.extent]
        response.box_scores = [float(v) for v in result.box_scores]
        response.split_t = float(result.t_used) if result.t_used is not None else 0.0
        response.boxes_tried = len(result.attempts)
        response.candidates_evaluated = sum(a["n_candidates"] for a in result.attempts)
        response.reachability_calls = n_calls
        response.dropped_nonfinite = result.n_dropped_nonfinite
        timings = result.timings_ms
        response.decompose_ms = float(timings.get("decompose_ms", 0.0))
        response.select_ms = float(timings.get("select_ms", 0.0))
        response.feasibility_ms = float(timings.get("feasibility_ms", 0.0))
        response.plan_ms = float(timings.get("plan_ms", 0.0))
        notes = []
        if result.n_dropped_nonfinite:
            notes.append(f"dropped {result.n_dropped_nonfinite} non-finite cloud rows")
        if any(b.extent.min() <= MIN_EXTENT_M * (1 + 1e-9) for b in result.boxes):
            notes.append(f"the object cloud is planar (box thickness clamped to "
                         f"{1e3 * MIN_EXTENT_M:g} mm)")
        response.success = bool(result.ok)
        if result.ok and result.chosen is not None:
            chosen = result.chosen
            response.chosen_index = next(i for i, g in enumerate(ranked) if g is chosen)
            response.grasp.header = header
            response.grasp.pose = _poses(chosen.T_world_hand)[0]
            how_t = t_choice_note(result) or f"t = {result.t_used:g}"
            summary = (f"grasp {response.chosen_index} of {len(ranked)} on box "
                       f"{chosen.box_rank} of {len(result.boxes)} (face {chosen.face}, "
                       f"{how_t})")
        else:
            summary = result.reason
        response.message = "; ".join([summary, *notes])

    def _publish_boxes(self, result: PlanResult) -> None:
        header = Header(frame_id=self.config.frame_id, stamp=self.get_clock().now().to_msg())
        markers = [Marker(header=header, ns="boxes", action=Marker.DELETEALL)]
        chosen_rank = result.chosen.box_rank if result.ok and result.chosen else -1
        for rank, (box, pose) in enumerate(zip(result.boxes, _box_poses(result.boxes),
                                               strict=True)):
            marker = Marker(header=header, ns="boxes", id=rank, type=Marker.CUBE,
                            action=Marker.ADD, pose=pose)
            marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in box.extent)
            marker.color = (ColorRGBA(r=0.1, g=0.8, b=0.2, a=0.6) if rank == chosen_rank
                            else ColorRGBA(r=0.6, g=0.6, b=0.6, a=0.4))
            markers.append(marker)
        self._boxes.publish(MarkerArray(markers=markers))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: BoxGraspPlanner(), args)

