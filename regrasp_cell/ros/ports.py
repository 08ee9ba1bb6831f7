"""The campaign ports (`regrasp_cell.campaign.ports`) over the drivers' ROS interfaces.

Each port takes the runner node (`regrasp_cell.ros.runner_node.RunnerNode`) and does its
waiting with the node's bounded steps (`regrasp_cell.ros.steps`): deadlines on the node clock
(simulated seconds), a Fault when that clock stops or the server is gone, a StepFailed naming
the call when no answer comes.
One call semantics: a missing or late answer is a StepFailed (outcome "timeout" for a late
one); an operator service (the world's) that answers success=false is a StepFailed without an
outcome (the trial logic or the cell's default decides); commands (moves, gripper), captures
and estimates return their result, code and message for the trial logic to judge.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Vector3
from rclpy.action import ActionClient
from regrasp_cell_interfaces.action import GripperCommand, MoveArm, TactileHandCommand
from regrasp_cell_interfaces.msg import GripperState, TactileState, WorldInfo
from regrasp_cell_interfaces.srv import (
    CaptureClouds,
    CheckReachability,
    EstimatePose,
    GetObjectPoses,
    RandomizeWorld,
    RemoveObject,
    ResetWorld,
    SpawnObject,
)
from std_msgs.msg import Header

from regrasp_cell.campaign import (
    Capture,
    EstimateFailure,
    EstimateQuery,
    GripperCode,
    GripperReading,
    GripperRequest,
    GripperResult,
    MoveCode,
    MoveRequest,
    MoveResult,
    PointCapture,
    PoseEstimate,
    QuatPose,
    StepFailed,
    TactileHandAction,
    TactileHandCode,
    TactileHandRequest,
    TactileHandResult,
    TactileReading,
    TrialEvent,
)
from regrasp_cell.ros.conversions import (
    cloud_from_points,
    matrix_from_pose,
    ns_from_stamp,
    point_from_vector,
    points_from_cloud,
    pose_from_matrix,
    pose_stamped,
    stamp_from_ns,
)
from regrasp_cell.ros.qos import LATCHED_QOS, SENSOR_QOS

if TYPE_CHECKING:
    from regrasp_cell.ros.runner_node import RunnerNode

MOVE_TOPIC = "/robot_driver/move"
GRIPPER_TOPIC = "/gripper_driver/command"
TACTILE_HAND_TOPIC = "/tactile_hand_driver/command"


def _code(enum_type: Any, value: int, what: str) -> Any:
    try:
        return enum_type(value)
    except ValueError:
        raise StepFailed(f"{what}: unknown result code {value}") from None


class RosClock:
    """The node clock (simulated under use_sim_time)."""

    def __init__(self, node: RunnerNode) -> None:
        self._node = node

    def now_ns(self) -> int:
        return self._node.get_clock().now().nanoseconds

    async def sleep(self, seconds: float) -> None:
        await self._node._sleep(seconds)


class RosTrialEvents:
    """The trial logic's own events (COMMAND_RESENT) on the node's campaign log, so they are
    numbered in the one stream of /trial_events the recorder accepts; the ports are built
    before `start_campaign` makes that log, hence the lookup at each event."""

    def __init__(self, node: RunnerNode) -> None:
        self._node = node

    def event(self, event: TrialEvent) -> None:
        campaign = self._node.campaign
        if campaign is None:
            raise StepFailed("internal: a trial event before the campaign started")
        campaign.log.event(event)


class RosArm:
    """MoveArm goals on /robot_driver/move; /robot/tool_pose as the latest tool pose.

    A move's result is awaited for the goal's own time limit plus `answer_grace_s` (the driver
    ends the move at its limit and answers just after)."""

    def __init__(self, node: RunnerNode, *, goal_timeout_s: float, answer_grace_s: float) -> None:
        self._node = node
        self.client = ActionClient(node, MoveArm, MOVE_TOPIC)
        self._goal_timeout_s = goal_timeout_s
        self._answer_grace_s = answer_grace_s
        self._tool_pose: PoseStamped | None = None
        node.create_subscription(PoseStamped, "/robot/tool_pose", self._on_tool, SENSOR_QOS)

    def _on_tool(self, msg: PoseStamped) -> None:
        self._tool_pose = msg

    def tool_pose(self) -> np.ndarray | None:
        return None if self._tool_pose is None else matrix_from_pose(self._tool_pose.pose)

    async def move(self, request: MoveRequest, what: str) -> MoveResult:
        node = self._node
        goal = MoveArm.Goal(
            mode=MoveArm.Goal.CARTESIAN,
            target_pose=pose_stamped(request.T_world_hand, "world",
                                     node.get_clock().now().to_msg()),
            linear=request.linear, speed=float(request.speed_m_s),
            angular_speed=float(request.angular_speed_rad_s),
            timeout_s=float(request.timeout_s))
        result = await node._action_result(
            self.client, goal, what, request.timeout_s + self._answer_grace_s,
            goal_timeout_s=self._goal_timeout_s)
        final = result.final_pose.pose
        quat = (final.orientation.x, final.orientation.y, final.orientation.z,
                final.orientation.w)
        return MoveResult(_code(MoveCode, result.code, what), result.message,
                          matrix_from_pose(final) if any(quat) else None)


class RosGripper:
    """GripperCommand goals on /gripper_driver/command; /gripper/state as the readings."""

    def __init__(self, node: RunnerNode, *, goal_timeout_s: float, result_timeout_s: float,
                 state_timeout_s: float) -> None:
        self._node = node
        self.client = ActionClient(node, GripperCommand, GRIPPER_TOPIC)
        self._goal_timeout_s = goal_timeout_s
        self._result_timeout_s = result_timeout_s
        self._state_timeout_s = state_timeout_s
        self._state: GripperState | None = None
        node.create_subscription(GripperState, "/gripper/state", self._on_state, SENSOR_QOS)

    def _on_state(self, msg: GripperState) -> None:
        self._state = msg
        self._node._message_arrived()

    @staticmethod
    def _reading(msg: GripperState) -> GripperReading:
        return GripperReading(ns_from_stamp(msg.header.stamp), float(msg.gap_m),
                              bool(msg.object_held), float(msg.effort))

    def latest_state(self) -> GripperReading | None:
        return None if self._state is None else self._reading(self._state)

    async def fresh_state(self) -> GripperReading:
        msg = await self._node._fresh(lambda: self._state, "/gripper/state",
                                      self._state_timeout_s)
        return self._reading(msg)

    async def command(self, request: GripperRequest, what: str) -> GripperResult:
        goal = GripperCommand.Goal(command=int(request.action), width_m=float(request.width_m),
                                   force=float(request.force_N),
                                   speed_m_s=float(request.speed_m_s))
        result = await self._node._action_result(self.client, goal, what,
                                                 self._result_timeout_s,
                                                 goal_timeout_s=self._goal_timeout_s)
        return GripperResult(_code(GripperCode, result.code, what), result.message,
                             float(result.gap_m), bool(result.object_held))


class RosCameras:
    """The fused cloud of /depth_camera/capture, cropped to a box."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
        self._node = node
        self.client = node.create_client(CaptureClouds, "/depth_camera/capture")
        self._timeout_s = timeout_s

    async def capture(self, roi_min: np.ndarray, roi_max: np.ndarray, what: str) -> Capture:
        answer = await self._node._service_answer(
            self.client, CaptureClouds.Request(fused_only=True,
                                               roi_min=point_from_vector(roi_min),
                                               roi_max=point_from_vector(roi_max)),
            what, self._timeout_s)
        return Capture(bool(answer.success), answer.message, answer.fused,
                       tuple(answer.dropped))

    async def capture_points(self, what: str, cameras: Sequence[str] = ()) -> PointCapture:
        answer = await self._node._service_answer(
            self.client, CaptureClouds.Request(cameras=list(cameras), fused_only=True), what,
            self._timeout_s)
        points = points_from_cloud(answer.fused) if answer.success else np.zeros((0, 3))
        return PointCapture(bool(answer.success), answer.message, points)


class RosPoseEstimator:
    """/pose_estimator/estimate, its answer awaited in wall seconds: an estimate is computation,
    while the simulated clock runs on meanwhile (often several sim s per wall s), so a deadline
    on it expired before a killed estimator could be seen gone (its DDS lease, then
    `clock_stall_s`) and the trial ended `timeout` instead of `fault`."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
        self._node = node
        self.client = node.create_client(EstimatePose, "/pose_estimator/estimate")
        self._timeout_s = timeout_s

    async def estimate(self, query: EstimateQuery, what: str) -> PoseEstimate:
        request = EstimatePose.Request(object=query.object,
                                       roi_min=point_from_vector(query.roi_min),
                                       roi_max=point_from_vector(query.roi_max))
        if query.T_world_hand is not None:
            request.in_hand = True
            request.hand_pose = pose_stamped(query.T_world_hand, "world",
                                             self._node.get_clock().now().to_msg())
            request.finger_gap_m = float(query.finger_gap_m)
        if isinstance(query.cloud, np.ndarray):
            request.cloud = cloud_from_points(query.cloud.astype(np.float32), "world",
                                              self._node.get_clock().now().to_msg())
        elif query.cloud is not None:
            request.cloud = query.cloud
        answer = await self._node._service_answer(self.client, request, what, self._timeout_s,
                                                  steady=True)
        return PoseEstimate(
            bool(answer.success), _code(EstimateFailure, answer.failure, what), answer.message,
            matrix_from_pose(answer.pose.pose) if answer.success else None,
            float(answer.fitness))


class RosWorld:
    """The simulator's operator services under /sim_world, and its latched /sim/world_info."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
        self._node = node
        self._timeout_s = timeout_s
        self._spawn = node.create_client(SpawnObject, "/sim_world/spawn")
        self._remove = node.create_client(RemoveObject, "/sim_world/remove")
        self._truth = node.create_client(GetObjectPoses, "/sim_world/get_object_poses")
        self._randomize = node.create_client(RandomizeWorld, "/sim_world/randomize")
        self._hidden_params = ""
        node.create_subscription(WorldInfo, "/sim/world_info", self._on_world, LATCHED_QOS)

    def _on_world(self, msg: WorldInfo) -> None:
        self._hidden_params = msg.hidden_params_json

    def hidden_params(self) -> str:
        return self._hidden_params

    async def _call(self, client: Any, request: Any, what: str) -> Any:
        answer = await self._node._service_answer(client, request, what, self._timeout_s)
        if not answer.success:
            raise StepFailed(f"{what}: {answer.message}")
        return answer

    async def spawn(self, kind: str, T_world_object: np.ndarray, what: str) -> str:
        answer = await self._call(self._spawn, SpawnObject.Request(
            kind=kind, pose=pose_from_matrix(T_world_object)), what)
        return answer.name

    async def remove(self, name: str, what: str) -> None:
        await self._call(self._remove, RemoveObject.Request(name=name), what)

    async def randomize(self, seed: int, what: str) -> str:
        answer = await self._call(self._randomize, RandomizeWorld.Request(seed=seed), what)
        return answer.hidden_params_json

    async def object_names(self, what: str) -> list[str]:
        return list((await self._call(self._truth, GetObjectPoses.Request(), what)).names)

    async def true_poses(self) -> dict[str, np.ndarray] | None:
        if not self._truth.service_is_ready():
            return None
        try:
            answer = await self._node._wait(self._truth.call_async(GetObjectPoses.Request()),
                                            self._timeout_s, "ground truth")
        except StepFailed:
            return None
        if not answer.success:
            return None
        return {n: matrix_from_pose(p) for n, p in zip(answer.names, answer.poses, strict=False)}

    async def spawn_at(self, kind: str, name: str, pose: QuatPose, what: str) -> str:
        answer = await self._call(self._spawn, SpawnObject.Request(
            kind=kind, name=name, pose=pose_from_quat_pose(pose)), what)
        return answer.name

    async def true_pose(self, name: str) -> QuatPose | None:
        if not self._truth.service_is_ready():
            return None
        try:
            answer = await self._node._wait(self._truth.call_async(
                GetObjectPoses.Request(names=[name])), self._timeout_s, "ground truth")
        except StepFailed:
            return None
        return quat_pose(answer.poses[0]) if answer.success and answer.poses else None


def _xyz(vectors: Any) -> np.ndarray:
    return np.array([[v.x, v.y, v.z] for v in vectors], dtype=float).reshape(-1, 3)


def quat_pose(pose: Pose) -> QuatPose:
    """The exact position and quaternion of a geometry_msgs/Pose."""
    q = pose.orientation
    return QuatPose(_xyz([pose.position])[0], np.array([q.x, q.y, q.z, q.w], dtype=float))


def pose_from_quat_pose(pose: QuatPose) -> Pose:
    x, y, z = (float(v) for v in pose.position_m)
    qx, qy, qz, qw = (float(v) for v in pose.orientation_xyzw)
    return Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def tactile_reading(msg: TactileState) -> TactileReading:
    """A TactileState as a plain reading (`tactile_state` is its exact inverse)."""
    return TactileReading(
        stamp_ns=ns_from_stamp(msg.header.stamp), frame_id=msg.header.frame_id,
        fingers=tuple(msg.fingers), forces_n=_xyz(msg.forces),
        in_contact=np.array(msg.in_contact, dtype=bool),
        contact_finger=np.array(msg.contact_finger, dtype=int),
        contact_points_m=_xyz(msg.contact_points), contact_normals=_xyz(msg.contact_normals),
        hand_pose=quat_pose(msg.hand_pose), state=msg.state)


def tactile_state(reading: TactileReading) -> TactileState:
    """The TactileState message of a reading."""
    return TactileState(
        header=Header(stamp=stamp_from_ns(reading.stamp_ns), frame_id=reading.frame_id),
        fingers=list(reading.fingers),
        forces=[Vector3(x=float(x), y=float(y), z=float(z)) for x, y, z in reading.forces_n],
        in_contact=[bool(v) for v in reading.in_contact],
        contact_finger=[int(v) for v in reading.contact_finger],
        contact_points=[point_from_vector(p) for p in reading.contact_points_m],
        contact_normals=[Vector3(x=float(x), y=float(y), z=float(z))
                         for x, y, z in reading.contact_normals],
        hand_pose=pose_from_quat_pose(reading.hand_pose), state=reading.state)


class RosTactileHand:
    """TactileHandCommand goals on /tactile_hand_driver/command; /tactile/state as readings.

    A command's result is awaited for the goal's own time limit plus `answer_grace_s`; a goal
    the driver rejects is a StepFailed with `rejected_outcome`."""

    def __init__(self, node: RunnerNode, *, goal_timeout_s: float, answer_grace_s: float,
                 state_timeout_s: float, rejected_outcome: str | None = None) -> None:
        self._node = node
        self.client = ActionClient(node, TactileHandCommand, TACTILE_HAND_TOPIC)
        self._goal_timeout_s = goal_timeout_s
        self._answer_grace_s = answer_grace_s
        self._state_timeout_s = state_timeout_s
        self._rejected_outcome = rejected_outcome
        self._state: TactileState | None = None
        node.create_subscription(TactileState, "/tactile/state", self._on_state, SENSOR_QOS)

    def _on_state(self, msg: TactileState) -> None:
        self._state = msg
        self._node._message_arrived()

    async def fresh_state(self) -> TactileReading:
        msg = await self._node._fresh(lambda: self._state, "/tactile/state",
                                      self._state_timeout_s)
        return tactile_reading(msg)

    async def command(self, request: TactileHandRequest, what: str) -> TactileHandResult:
        node = self._node
        goal = TactileHandCommand.Goal(
            command=int(request.action), contact_threshold=float(request.contact_threshold_n),
            grasp_force=float(request.grasp_force_n), lift_height_m=float(request.lift_height_m),
            speed_m_s=float(request.speed_m_s), timeout_s=float(request.timeout_s))
        if request.action is TactileHandAction.MOVE and request.target is not None:
            goal.target_pose = PoseStamped(
                header=Header(stamp=node.get_clock().now().to_msg(), frame_id="world"),
                pose=pose_from_quat_pose(request.target))
        result = await node._action_result(
            self.client, goal, what, request.timeout_s + self._answer_grace_s,
            goal_timeout_s=self._goal_timeout_s, rejected_outcome=self._rejected_outcome)
        return TactileHandResult(_code(TactileHandCode, result.code, what), result.message,
                                 tactile_reading(result.tactile))

class RosWorldSetup(RosWorld):
    """RosWorld and the world's rebuild (/sim_world/reset)."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
        super().__init__(node, timeout_s=timeout_s)
        self._reset = node.create_client(ResetWorld, "/sim_world/reset")

    async def reset(self, seed: int, randomize: bool, what: str) -> str:
        answer = await self._call(self._reset, ResetWorld.Request(seed=seed, randomize=randomize),
                                  what)
        return answer.hidden_params_json


class RosReachability:
    """/robot_driver/check_reachability (CheckReachability) of world-frame tool poses."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
        self._node = node
        self.client = node.create_client(CheckReachability, "/robot_driver/check_reachability")
        self._timeout_s = timeout_s

    async def reachable(self, poses: Sequence[np.ndarray], what: str) -> list[bool]:
        request = CheckReachability.Request()
        request.poses.header = Header(frame_id="world",
                                      stamp=self._node.get_clock().now().to_msg())
        request.poses.poses = [pose_from_matrix(T) for T in poses]
        answer = await self._node._service_answer(self.client, request, what, self._timeout_s)
        if not answer.success:
            raise StepFailed(f"{what}: {answer.message}")
        return [bool(ok) for ok in answer.reachable]
