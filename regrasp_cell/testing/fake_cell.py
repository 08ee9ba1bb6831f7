"""A scripted, physics-free stand-in for the regrasp cell's drivers, for FSM and runner tests.

`FakeCell` is one rclpy node that offers the interfaces the trial runner uses, under the real
drivers' names: MoveArm (/robot_driver/move), GripperCommand (/gripper_driver/command),
GripperState (/gripper/state), PoseStamped (/robot/tool_pose), CaptureClouds
(/depth_camera/capture), EstimatePose (/pose_estimator/estimate), SpawnObject (/sim_world/spawn),
GetObjectPoses (/sim_world/get_object_poses), RandomizeWorld (/sim_world/randomize) and
WorldInfo (/sim/world_info, latched); with `publish_clock` also /clock (simulated time at
real-time pace), so nodes can use_sim_time.

Behind them is `regrasp_cell.testing.fake_world.FakeWorld` (kinematic cubes and a hand,
scripted outcomes).
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from regrasp_cell_interfaces.action import GripperCommand, MoveArm
from regrasp_cell_interfaces.msg import GripperState, WorldInfo
from regrasp_cell_interfaces.srv import (
    CaptureClouds,
    EstimatePose,
    GetObjectPoses,
    RandomizeWorld,
    RemoveObject,
    SpawnObject,
)
from rosgraph_msgs.msg import Clock as RosClock
from std_msgs.msg import Header

from regrasp_cell.ros.conversions import (
    cloud_from_points,
    matrix_from_pose,
    ns_from_stamp,
    pose_from_matrix,
    pose_stamped,
    stamp_from_ns,
)
from regrasp_cell.ros.futures import wait_until
from regrasp_cell.ros.qos import LATCHED_QOS, SENSOR_QOS
from regrasp_cell.testing.fake_world import FakeWorld

STALL_ANSWER_LAG_S = 0.01  # a blocked move is answered this long after its time limit (sim s)


class FakeCell(Node):
    """The fake drivers as one node; `world` is the scripted world behind them."""

    def __init__(self, world: FakeWorld | None = None, *, publish_clock: bool = False,
                 sim_start_s: float = 1000.0, **node_kwargs: Any) -> None:
        super().__init__("fake_cell", **node_kwargs)
        self.world = world or FakeWorld()
        self.move_failures: deque[int] = deque()
        # the next this many moves that `stall_when` picks (default: any) are blocked:
        # answered TIMEOUT just after the goal's own time limit, as the sim driver answers a
        # move it could not finish
        self.move_stalls = 0
        self.stall_when: Callable[[FakeWorld, np.ndarray], bool] = lambda world, target: True
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._publish_clock = publish_clock
        self._sim_start_ns = int(sim_start_s * 1e9)
        self._wall_start_ns = time.monotonic_ns()
        if publish_clock:
            # a simulated clock at real-time pace, offset so sim and wall stamps differ
            self._clock_pub = self.create_publisher(RosClock, "/clock", 10)
            self.create_timer(0.005, self._tick_clock, clock=self._steady)
        self._state_pub = self.create_publisher(GripperState, "/gripper/state", SENSOR_QOS)
        self._tool_pub = self.create_publisher(PoseStamped, "/robot/tool_pose", SENSOR_QOS)
        info = self.create_publisher(WorldInfo, "/sim/world_info", LATCHED_QOS)
        info.publish(
            WorldInfo(
                header=Header(stamp=self._stamp(), frame_id="world"),
                seed=self.world.seed,
                randomized=False,
                hidden_params_json=json.dumps({"fake": True, "seed": self.world.seed}),
            )
        )
        self._info = info
        ActionServer(
            self, MoveArm, "/robot_driver/move", self._on_move,
            goal_callback=lambda _: GoalResponse.ACCEPT,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
        )
        ActionServer(self, GripperCommand, "/gripper_driver/command", self._on_grip)
        self.create_service(CaptureClouds, "/depth_camera/capture", self._on_capture)
        self.create_service(EstimatePose, "/pose_estimator/estimate", self._on_estimate)
        self.create_service(SpawnObject, "/sim_world/spawn", self._on_spawn)
        self.create_service(RemoveObject, "/sim_world/remove", self._on_remove)
        self.create_service(GetObjectPoses, "/sim_world/get_object_poses", self._on_poses)
        self.create_service(RandomizeWorld, "/sim_world/randomize", self._on_randomize)
        self.randomized_seeds: list[int] = []
        # (speed, angular_speed, cube held) of every move goal, (command, speed_m_s, held) of
        # every gripper goal: what the runner asked for and in what state
        self.move_goals: list[tuple[float, float, bool]] = []
        self.gripper_goals: list[tuple[int, float, bool]] = []
        # (stamp ns, region) of every estimate request
        self.estimate_stamps: list[tuple[int, str]] = []
        self.create_timer(0.05, self._publish_state, clock=self._steady)

    def sim_now_ns(self) -> int:
        return self._sim_start_ns + time.monotonic_ns() - self._wall_start_ns

    def _stamp(self) -> Time:
        if self._publish_clock:
            return stamp_from_ns(self.sim_now_ns())
        return self.get_clock().now().to_msg()

    def _tick_clock(self) -> None:
        self._clock_pub.publish(RosClock(clock=stamp_from_ns(self.sim_now_ns())))

    def _publish_state(self) -> None:
        stamp = self._stamp()
        w = self.world
        self._state_pub.publish(
            GripperState(
                header=Header(stamp=stamp, frame_id="hand"),
                gap_m=w.gap_m,
                effort=20.0 if w.held else 0.0,
                object_held=w.held is not None,
                busy=False,
            )
        )
        self._tool_pub.publish(pose_stamped(w.T_world_hand, "world", stamp))

    async def _on_move(self, goal_handle: Any) -> MoveArm.Result:
        request = goal_handle.request
        self.move_goals.append((request.speed, request.angular_speed, self.world.held is not None))
        result = MoveArm.Result()
        if self.move_stalls > 0 and request.mode == MoveArm.Goal.CARTESIAN and self.stall_when(
                self.world, matrix_from_pose(request.target_pose.pose)):
            self.move_stalls -= 1
            limit_ns = self.sim_now_ns() + int((request.timeout_s + STALL_ANSWER_LAG_S) * 1e9)
            await wait_until(lambda: self.sim_now_ns() >= limit_ns)
            goal_handle.abort()
            result.code = MoveArm.Result.TIMEOUT
            result.message = "scripted: blocked until the move's time limit"
            return result
        if self.move_failures and self.move_failures[0] <= 0:
            self.move_failures.popleft()
            goal_handle.abort()
            result.code = MoveArm.Result.UNREACHABLE
            result.message = "scripted: unreachable"
            return result
        if self.move_failures:
            self.move_failures[0] -= 1
        if request.mode != MoveArm.Goal.CARTESIAN:
            goal_handle.abort()
            result.code = MoveArm.Result.INVALID
            result.message = "the fake arm takes Cartesian targets only"
            return result
        self.world.move(matrix_from_pose(request.target_pose.pose))
        goal_handle.succeed()
        result.code = MoveArm.Result.SUCCEEDED
        result.final_pose = pose_stamped(
            self.world.T_world_hand, "world", self._stamp()
        )
        self._publish_state()
        return result

    def _on_grip(self, goal_handle: Any) -> GripperCommand.Result:
        command = goal_handle.request.command
        self.gripper_goals.append((command, goal_handle.request.speed_m_s,
                                   self.world.held is not None))
        result = GripperCommand.Result()
        if command == GripperCommand.Goal.OPEN:
            self.world.open()
        elif command == GripperCommand.Goal.CLOSE:
            self.world.close()
        else:
            goal_handle.abort()
            result.code = GripperCommand.Result.INVALID
            return result
        goal_handle.succeed()
        result.code = GripperCommand.Result.SUCCEEDED
        if command == GripperCommand.Goal.CLOSE and self.world.close_timeouts > 0:
            self.world.close_timeouts -= 1
            result.code = GripperCommand.Result.TIMEOUT
            result.message = "fingers still moving"
        result.gap_m = self.world.gap_m
        result.object_held = self.world.held is not None
        self._publish_state()
        return result

    def _on_capture(
        self, request: CaptureClouds.Request, response: CaptureClouds.Response
    ) -> CaptureClouds.Response:
        points = [T[:3, 3] for T in self.world.poses().values()] or [np.zeros(3)]
        stamp = self._stamp()
        response.fused = cloud_from_points(np.array(points), "world", stamp)
        response.success = True
        return response

    def _on_estimate(
        self, request: EstimatePose.Request, response: EstimatePose.Response
    ) -> EstimatePose.Response:
        lo = np.array([request.roi_min.x, request.roi_min.y, request.roi_min.z])
        hi = np.array([request.roi_max.x, request.roi_max.y, request.roi_max.z])
        roi = None if not (np.any(lo != 0) or np.any(hi != 0)) else (lo, hi)
        self.estimate_stamps.append((ns_from_stamp(self._stamp()), self.world.region(roi)))
        T, failure = self.world.estimate(roi)
        response.failure = failure
        response.success = T is not None
        response.pose.header.frame_id = "world"
        response.pose.header.stamp = self._stamp()
        if T is None:
            response.message = (
                "scripted failure" if failure == EstimatePose.Response.POOR_FITNESS
                else "no cube in the crop box"
            )
            response.fitness = 0.2
            return response
        response.pose.pose = pose_from_matrix(T)
        response.fitness = 0.95
        response.inlier_rmse_m = 0.001
        response.num_points = 500
        return response

    def _on_spawn(
        self, request: SpawnObject.Request, response: SpawnObject.Response
    ) -> SpawnObject.Response:
        try:
            response.name = self.world.spawn(
                request.kind, matrix_from_pose(request.pose), request.name
            )
            response.success = True
        except ValueError as error:
            response.success = False
            response.message = str(error)
        return response

    def _on_remove(
        self, request: RemoveObject.Request, response: RemoveObject.Response
    ) -> RemoveObject.Response:
        try:
            self.world.remove(request.name)
            response.success = True
        except ValueError as error:
            response.success, response.message = False, str(error)
        return response

    def _on_randomize(
        self, request: RandomizeWorld.Request, response: RandomizeWorld.Response
    ) -> RandomizeWorld.Response:
        """The fake has no hidden parameters; it notes the seed and answers it back."""
        self.randomized_seeds.append(int(request.seed))
        response.success = True
        response.hidden_params_json = json.dumps({"fake": True, "seed": int(request.seed)})
        return response

    def _on_poses(
        self, request: GetObjectPoses.Request, response: GetObjectPoses.Response
    ) -> GetObjectPoses.Response:
        poses = self.world.poses()
        names = list(request.names) or sorted(poses)
        response.names = [n for n in names if n in poses]
        response.poses = [pose_from_matrix(poses[n]) for n in response.names]
        response.header = Header(stamp=self._stamp(), frame_id="world")
        response.success = True
        return response




class FakeCellNode(FakeCell):
    """The fake cell as a cell node (`regrasp_fake_cell`): default world, publishes /clock."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(FakeWorld(), publish_clock=True, **node_kwargs)


def main(args: list[str] | None = None) -> int:
    from regrasp_cell.ros.main import run_node

    return run_node(lambda: FakeCellNode(), args)
