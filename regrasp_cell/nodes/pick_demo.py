"""pick_demo: pick up the first cube of the queue through the drivers' ROS interfaces, once.

A small scripted trial for the simulated cell (config/pick_demo.cell.yaml): moves above the
first queue cube, opens, descends, closes, lifts, checks `object_held`, captures the clouds,
and publishes TRIAL_STARTED / TRIAL_ENDED around it so the bag recorder writes one trial bag;
then it waits until the recorder has indexed the trial and ends the cell.

Where is the cube? This demo reads the cube queue position from the scene config it shares with
sim_world (sim_world's `scene` parameter, fetched through its parameter service), not from
ground truth; a real trial runner estimates the pose from the clouds (pose_estimator).

Publishes: `trial_event_topic` (regrasp_cell_interfaces/msg/TrialEvent).
Subscribes: `/sim/world_info` (WorldInfo, the trial's seed), `/gripper/state` (GripperState).
Calls: `<sim_world_node>/get_parameters` (rcl_interfaces/srv/GetParameters), the move action,
the gripper action, the capture service, and `<recorder>/get_index` (GetCampaignIndex).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from rcl_interfaces.srv import GetParameters
from rclpy.action import ActionClient
from rclpy.clock import Clock, ClockType
from rclpy.task import Future
from regrasp_cell_interfaces.action import GripperCommand, MoveArm
from regrasp_cell_interfaces.msg import GripperState, TrialEvent, WorldInfo
from regrasp_cell_interfaces.srv import CaptureClouds, GetCampaignIndex
from scipy.spatial.transform import Rotation

from regrasp_cell.ros.cell import config_dirs
from regrasp_cell.ros.main import request_shutdown, run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import EVENT_QOS, LATCHED_QOS, SENSOR_QOS
from regrasp_cell.sim.scene import load_scene


@dataclass(frozen=True)
class PickDemoConfig:
    campaign: str = param("pick_demo", "campaign name: folder under the recorder's bag root")
    cell: str = param("sim", "cell name written into the trial events")
    trial_event_topic: str = param("/trial_events", "where TrialEvents go (the recorder's topic)")
    sim_world_node: str = param("/sim_world", "node whose 'scene' parameter holds the cube queue")
    move_action: str = param("/robot_driver/move", "MoveArm action of the arm driver")
    gripper_action: str = param("/gripper_driver/command", "GripperCommand action")
    capture_service: str = param("/depth_camera/capture", "CaptureClouds service")
    recorder_index: str = param(
        "/bag_recorder/get_index", "the recorder's index service; empty = do not wait for it"
    )
    wait_topics: list[str] = param(
        ["/joint_states", "/robot/tool_pose", "/gripper/state", "/cameras/fused/points"],
        "topics that must have a subscriber (the recorder) before the trial starts",
    )
    approach_height_m: float = param(0.10, "height above the cube centre before the descent")
    grasp_offset_m: float = param(0.004, "tool height above the cube centre when closing")
    lift_height_m: float = param(0.15, "tool height above the cube centre after the lift")
    speed_m_s: float = param(0.3, "Cartesian speed of the approach and lift (m/s)")
    descent_speed_m_s: float = param(0.15, "Cartesian speed of the descent (m/s)")
    grasp_force_N: float = param(20.0, "gripper force limit of the grasp (N)")
    timeout_s: float = param(120.0, "wall seconds before the demo gives up and ends the cell")

    def __post_init__(self) -> None:
        for name in ("approach_height_m", "lift_height_m", "speed_m_s", "descent_speed_m_s",
                     "grasp_force_N", "timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"parameter {name!r} must be > 0, got {v!r}")


class PickDemo(CellNode):
    """One scripted pick of the first queue cube, recorded as trial of campaign `campaign`."""

    config_type = PickDemoConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("pick_demo", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        cfg = self.config
        self._events = self.create_publisher(TrialEvent, cfg.trial_event_topic, EVENT_QOS)
        self._move = ActionClient(self, MoveArm, cfg.move_action)
        self._grip = ActionClient(self, GripperCommand, cfg.gripper_action)
        self._capture = self.create_client(CaptureClouds, cfg.capture_service)
        self._params = self.create_client(GetParameters, f"{cfg.sim_world_node}/get_parameters")
        self._index = (
            self.create_client(GetCampaignIndex, cfg.recorder_index) if cfg.recorder_index
            else None
        )
        self._world_info: WorldInfo | None = None
        self._gripper_state: GripperState | None = None
        self.create_subscription(WorldInfo, "/sim/world_info", self._on_info, LATCHED_QOS)
        self.create_subscription(GripperState, "/gripper/state", self._on_gripper, SENSOR_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._started = time.monotonic()
        self._task: Any = None
        self.outcome: str | None = None
        self._timer = self.create_timer(0.1, self._poll, clock=self._steady)

    def _on_info(self, msg: WorldInfo) -> None:
        self._world_info = msg

    def _on_gripper(self, msg: GripperState) -> None:
        self._gripper_state = msg

    # ------------------------------------------------------------------------- plumbing
    def _ready(self) -> bool:
        services = [self._capture, self._params] + ([self._index] if self._index else [])
        return (
            self._move.server_is_ready()
            and self._grip.server_is_ready()
            and all(c.service_is_ready() for c in services)
            and self._world_info is not None
            and self._events.get_subscription_count() > 0
            and all(self.count_subscribers(t) > 0 for t in self.config.wait_topics)
        )

    def _poll(self) -> None:
        if self._task is not None and self._task.done():
            request_shutdown(self)
            return
        if time.monotonic() - self._started > self.config.timeout_s:
            self.get_logger().error(f"pick_demo: gave up after {self.config.timeout_s:g} s "
                                    f"({'running' if self._task else 'drivers not ready'})")
            request_shutdown(self)
            return
        if self._task is None and self._ready():
            self._task = self.executor.create_task(self._run())

    def _sleep(self, seconds: float) -> Future:
        """A Future done after ``seconds`` of wall time (awaitable from the coroutine)."""
        future = Future()

        def fire() -> None:
            timer.cancel()
            self.destroy_timer(timer)
            if not future.done():
                future.set_result(None)

        timer = self.create_timer(seconds, fire, clock=self._steady)
        return future

    async def _action(self, client: ActionClient, goal: Any) -> Any:
        handle = await client.send_goal_async(goal)
        if not handle.accepted:
            raise RuntimeError(f"{type(goal).__name__} goal rejected")
        return (await handle.get_result_async()).result

    def _event(self, trial: int, kind: int, state: str, outcome: str = "",
               reason: str = "") -> None:
        seed = self._world_info.seed if self._world_info is not None else 0
        self._events.publish(TrialEvent(
            stamp=self.get_clock().now().to_msg(), cell=self.config.cell,
            campaign=self.config.campaign, trial_id=trial, kind=kind, state=state,
            outcome=outcome, reason=reason, seed=seed,
        ))

    def _move_goal(self, position: np.ndarray, q: np.ndarray, speed: float) -> MoveArm.Goal:
        goal = MoveArm.Goal(mode=MoveArm.Goal.CARTESIAN, speed=speed, linear=True)
        goal.target_pose.header.frame_id = "world"
        goal.target_pose.header.stamp = self.get_clock().now().to_msg()
        pose = goal.target_pose.pose
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
            float(v) for v in q
        )
        return goal

    # ------------------------------------------------------------------------- the trial
    async def _cube_location(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre and a top-down grasp orientation of the first queue cube (scene config)."""
        answer = await self._params.call_async(GetParameters.Request(names=["scene"]))
        scene = load_scene(answer.values[0].string_value if answer.values else "", config_dirs())
        cubes = scene.cubes
        if cubes.count < 1:
            raise ValueError("the scene has no cube queue")
        x, y = cubes.positions()[0]
        centre = np.array([x, y, 0.5 * cubes.size_m])
        yaw = (cubes.yaw_rad + math.pi / 4) % (math.pi / 2) - math.pi / 4  # 90 deg symmetric
        q = (Rotation.from_euler("z", yaw) * Rotation.from_euler("x", math.pi)).as_quat()
        return centre, q

    async def _next_trial_id(self) -> int:
        if self._index is None:
            return 0
        answer = await self._index.call_async(
            GetCampaignIndex.Request(campaign=self.config.campaign))
        return int(answer.next_trial_id) if answer.success else 0

    async def _pick(self) -> tuple[str, str]:
        """The scripted pick; returns (outcome, reason)."""
        cfg = self.config
        centre, q = await self._cube_location()
        up = np.array([0.0, 0.0, 1.0])
        r = await self._action(self._grip, GripperCommand.Goal(command=GripperCommand.Goal.OPEN))
        if r.code != GripperCommand.Result.SUCCEEDED:
            return "failed", f"open: {r.message}"
        steps = (
            ("approach", centre + cfg.approach_height_m * up, cfg.speed_m_s),
            ("descend", centre + cfg.grasp_offset_m * up, cfg.descent_speed_m_s),
        )
        for name, target, speed in steps:
            r = await self._action(self._move, self._move_goal(target, q, speed))
            if r.code != MoveArm.Result.SUCCEEDED:
                return "failed", f"{name}: code {r.code}: {r.message}"
        grasp = await self._action(self._grip, GripperCommand.Goal(
            command=GripperCommand.Goal.CLOSE, force=cfg.grasp_force_N))
        if grasp.code != GripperCommand.Result.SUCCEEDED:
            return "failed", f"close: {grasp.message}"
        r = await self._action(
            self._move, self._move_goal(centre + cfg.lift_height_m * up, q, cfg.speed_m_s))
        if r.code != MoveArm.Result.SUCCEEDED:
            return "failed", f"lift: code {r.code}: {r.message}"
        clouds = await self._capture.call_async(CaptureClouds.Request())
        views = f"{len(clouds.clouds)} views, {clouds.fused.width} points" if clouds.success \
            else f"capture failed: {clouds.message}"
        held = grasp.object_held and (
            self._gripper_state is not None and self._gripper_state.object_held)
        return ("grasped", views) if held else ("missed", f"object_held false; {views}")

    async def _run(self) -> None:
        trial = await self._next_trial_id()
        self._event(trial, TrialEvent.TRIAL_STARTED, "pick")
        try:
            outcome, reason = await self._pick()
        except Exception as error:  # a failed step ends the trial, it does not crash the cell
            outcome, reason = "failed", f"{type(error).__name__}: {error}"
        await self._sleep(0.2)  # the gripper state after the lift reaches the bag first
        self._event(trial, TrialEvent.TRIAL_ENDED, "done", outcome, reason)
        self.outcome = outcome
        self.get_logger().info(f"pick_demo trial {trial}: {outcome} ({reason})")
        print(f"pick_demo: campaign {self.config.campaign} trial {trial}: {outcome} ({reason})",
              flush=True)
        while self._index is not None and time.monotonic() - self._started < self.config.timeout_s:
            if await self._next_trial_id() > trial:
                break
            await self._sleep(0.2)


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: PickDemo(), args)
