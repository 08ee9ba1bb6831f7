"""A scripted, physics-free stand-in for the regrasp cell's drivers, for FSM and runner tests.

`FakeCell` is one rclpy node that offers the interfaces the trial runner uses, under the real
drivers' names: MoveArm (/robot_driver/move), GripperCommand (/gripper_driver/command),
GripperState (/gripper/state), PoseStamped (/robot/tool_pose), CaptureClouds
(/depth_camera/capture), EstimatePose (/pose_estimator/estimate), SpawnObject (/sim_world/spawn),
GetObjectPoses (/sim_world/get_object_poses), RandomizeWorld (/sim_world/randomize) and
WorldInfo (/sim/world_info, latched); with `publish_clock` also /clock (simulated time at
real-time pace), so nodes can use_sim_time.

Behind them is `FakeWorld`, a kinematic world of cubes and one hand: moves are instant, a
closing gripper takes the free cube nearest to the fingers (within `grasp_radius_m`; twice that
for a scripted "grasp"), a cube released over the platform lands flat on it, elsewhere on the
table. What happens at a close near the platform can be scripted (`regrasp_script`: "grasp",
"drop", "fall", "tilt"), and pose estimates can be scripted to fail
(`estimate_failures["hand" | "platform" | "queue"]`: that many next estimates whose crop box
holds the hand / lies over the platform / elsewhere answer POOR_FITNESS). Ground truth is
exact; estimates add seeded noise, so tests can tell measured from true values.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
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
from scipy.spatial.transform import Rotation
from std_msgs.msg import Header

from regrasp_cell.geometry import top_down_hand
from regrasp_cell.regrasp.task import PlatformEdge, on_platform, platform_edge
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
from regrasp_cell.sim.scene import SceneConfig

REGRASP_SCRIPT = ("grasp", "drop", "fall", "tilt")
"""Scripted outcomes of a close near the platform: held in plane, left on the platform,
knocked off the platform, held tilted out of plane."""
STALL_ANSWER_LAG_S = 0.01  # a blocked move is answered this long after its time limit (sim s)


def _yaw_matrix(yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    return T


@dataclass
class FakeWorld:
    """Kinematic cubes, a hand and scripted outcomes (no physics)."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    grasp_radius_m: float = 0.045
    noise_m: float = 0.0005
    seed: int = 0
    initial_cubes: int | None = None
    # what an estimate of a box with no cube answers: NO_CLUSTER (some surface noise in it) or
    # NO_POINTS (none), as the real estimator does by chance
    empty_box_failure: int = EstimatePose.Response.NO_CLUSTER

    def __post_init__(self) -> None:
        self.edge: PlatformEdge = platform_edge(self.scene)
        self.rng = np.random.default_rng(self.seed)
        self.cubes: dict[str, np.ndarray] = {}
        self.held: str | None = None
        self.T_hand_cube = np.eye(4)
        self.T_world_hand = top_down_hand([0.4, 0.0, 0.4])
        self.gap_m = 0.08
        self.regrasp_script: deque[str] = deque()
        self.close_timeouts = 0  # the next n closes report TIMEOUT (fingers still creeping)
        self.estimate_failures: dict[str, int] = {"hand": 0, "platform": 0, "queue": 0}
        self.spawned = 0
        self.estimate_log: list[str] = []
        self.estimate_hands: list[np.ndarray] = []
        self.estimates = 0
        self.moves = 0
        count = self.scene.cubes.count if self.initial_cubes is None else self.initial_cubes
        for xy in self.scene.cubes.positions()[:count]:
            self.spawn("cube", self._queue_pose(xy))

    @property
    def w(self) -> float:
        return self.scene.cubes.size_m

    def _queue_pose(self, xy: tuple[float, float]) -> np.ndarray:
        T = _yaw_matrix(self.scene.cubes.yaw_rad)
        T[:3, 3] = [xy[0], xy[1], 0.5 * self.w]
        return T

    def spawn(self, kind: str, T_world_cube: np.ndarray, name: str = "") -> str:
        if kind != "cube":
            raise ValueError(f"kind: the fake world has only cubes, got {kind!r}")
        name = name or f"cube_{self.spawned}"
        if name in self.cubes:
            raise ValueError(f"name: {name!r} exists already")
        self.spawned += 1
        self.cubes[name] = np.array(T_world_cube, dtype=float)
        return name

    def remove(self, name: str) -> None:
        if name not in self.cubes:
            raise ValueError(f"name: no object {name!r}")
        if name == self.held:
            self.held = None
        del self.cubes[name]

    def cube_pose(self, name: str) -> np.ndarray:
        if name == self.held:
            return self.T_world_hand @ self.T_hand_cube
        return self.cubes[name]

    def poses(self) -> dict[str, np.ndarray]:
        return {name: self.cube_pose(name) for name in self.cubes}

    def move(self, T_world_hand: np.ndarray) -> None:
        self.T_world_hand = np.array(T_world_hand, dtype=float)
        self.moves += 1

    def _near_platform(self) -> bool:
        p = self.edge.to_edge(self.T_world_hand[:3, 3])
        return bool(p[2] < 0.15 and -0.08 < p[0] < self.edge.top_size_m[0])

    def _nearest_free(self) -> tuple[str | None, float]:
        best, dist = None, math.inf
        for name, T in self.cubes.items():
            if name == self.held:
                continue
            d = float(np.linalg.norm(T[:3, 3] - self.T_world_hand[:3, 3]))
            if d < dist:
                best, dist = name, d
        return best, dist

    def _take(self, name: str, tilt_rad: float = 0.0) -> None:
        """Hold `name` where it is, turned so a face normal lies on the closing axis."""
        T_hand_cube = np.linalg.inv(self.T_world_hand) @ self.cubes[name]
        R = T_hand_cube[:3, :3]
        k = int(np.argmax(np.abs(R[1, :])))
        other = R[:, (k + 1) % 3]
        theta = math.atan2(other[0], other[2])
        snapped = Rotation.from_euler("y", theta) * Rotation.from_euler("x", tilt_rad)
        T_hand_cube[:3, :3] = snapped.as_matrix()
        self.T_hand_cube = T_hand_cube
        self.held = name
        self.gap_m = self.w

    def _land(self, name: str, T_world_cube: np.ndarray) -> None:
        """Put a free cube flat on the platform (if above it) or on the table."""
        p = T_world_cube[:3, 3]
        R = T_world_cube[:3, :3]
        k = int(np.argmax(np.abs(R[2, :])))
        other = R[:, (k + 1) % 3]
        T = _yaw_matrix(math.atan2(other[1], other[0]))
        T[:3, 3] = [p[0], p[1], 0.5 * self.w]
        above = self.edge.to_edge(p)
        depth, length = self.edge.top_size_m
        if 0.0 <= above[0] <= depth and abs(above[1]) <= 0.5 * length and above[2] > 0:
            T[2, 3] = self.edge.T_world_edge[2, 3] + 0.5 * self.w
        self.cubes[name] = T

    def _fall_off(self, name: str) -> None:
        """Knock a cube off the platform onto the table, outside the platform (and the queue)."""
        T = _yaw_matrix(0.3)
        T[:3, 3] = self.edge.to_world(np.array([-0.12, 0.0, 0.0]))
        T[2, 3] = 0.5 * self.w
        self.cubes[name] = T

    def open(self) -> None:
        if self.held is not None:
            name, T = self.held, self.cube_pose(self.held)
            self.held = None
            self._land(name, T)
        self.gap_m = 0.08

    def close(self) -> bool:
        """Close the fingers; True when a cube is held afterwards."""
        if self.held is not None:
            return True
        name, dist = self._nearest_free()
        scripted = self.regrasp_script.popleft() if (
            self.regrasp_script and self._near_platform()
        ) else None
        if scripted is not None and scripted not in REGRASP_SCRIPT:
            raise ValueError(f"regrasp_script: expected one of {REGRASP_SCRIPT}, got {scripted!r}")
        if name is None:
            self.gap_m = 0.0
            return False
        if scripted == "fall":
            self._fall_off(name)
        reach = 2.0 * self.grasp_radius_m if scripted else self.grasp_radius_m
        if scripted in ("drop", "fall") or dist > reach:
            self.gap_m = 0.0
            return False
        self._take(name, math.radians(35.0) if scripted == "tilt" else 0.0)
        return True

    def estimate(self, roi: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray | None, int]:
        """(noisy T_world_cube, failure code) of the cube in the crop box nearest its centre."""
        self.estimates += 1
        region = self.region(roi)
        self.estimate_log.append(region)
        self.estimate_hands.append(np.array(self.T_world_hand))
        if self.estimate_failures.get(region, 0) > 0:
            self.estimate_failures[region] -= 1
            return None, EstimatePose.Response.POOR_FITNESS
        found = []
        for T in self.poses().values():
            p = T[:3, 3]
            if roi is None or (np.all(p >= roi[0]) and np.all(p <= roi[1])):
                centre = p if roi is None else 0.5 * (roi[0] + roi[1])
                found.append((float(np.linalg.norm(p - centre)), T))
        if not found:
            return None, self.empty_box_failure
        T = np.array(min(found, key=lambda f: f[0])[1])
        T[:3, 3] += self.rng.normal(0.0, self.noise_m, 3)
        T[:3, :3] = Rotation.from_rotvec(self.rng.normal(0.0, 0.004, 3)).as_matrix() @ T[:3, :3]
        return T, EstimatePose.Response.NONE

    def region(self, roi: tuple[np.ndarray, np.ndarray] | None) -> str:
        """Which part of the cell a crop box looks at: "hand", "platform" or "queue"."""
        if roi is None:
            return "queue"
        hand = self.T_world_hand[:3, 3]
        if np.all(hand >= roi[0]) and np.all(hand <= roi[1]):
            return "hand"
        centre = self.edge.to_edge(0.5 * (roi[0] + roi[1]))
        depth, length = self.edge.top_size_m
        return "platform" if 0 <= centre[0] <= depth and abs(centre[1]) <= length else "queue"

    def cube_on_platform(self, name: str) -> bool:
        return on_platform(self.edge, self.cube_pose(name), cube_size_mm=self.w * 1000.0)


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
