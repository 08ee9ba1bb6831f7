"""robot_driver: the simulated Franka Panda arm as a ROS driver (a plugin of sim_world).

Runs in sim_world's process and drives the world registered under `world_name`
(`regrasp_cell.nodes.sim_hardware`). Streams are published from a world step hook, so their
rates are in sim time; stamps are the sim time of the measured state.

Publishes: `/joint_states` (sensor_msgs/msg/JointState, SENSOR_QOS, `joint_state_rate_hz`),
`/robot/tool_pose` (geometry_msgs/msg/PoseStamped, frame `world`, SENSOR_QOS,
`tool_pose_rate_hz`): the grasp target between the fingertips.
Serves: action `~/move` (regrasp_cell_interfaces/action/MoveArm): Cartesian or joint target,
non-blocking (the execute coroutine awaits the sim move while the executor keeps stepping
physics), BUSY while another move runs, cancelable, feedback with progress; service
`~/check_reachability` (regrasp_cell_interfaces/srv/CheckReachability): batch IK feasibility.
Subscribes: nothing (besides /clock through use_sim_time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionServer, CancelResponse
from regrasp_cell_interfaces.action import MoveArm
from regrasp_cell_interfaces.srv import CheckReachability
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from regrasp_cell.nodes.sim_hardware import (
    SimRateHook,
    StepWaiter,
    check_frame,
    check_result_codes,
    pose_arrays,
    pose_msg,
    positive_or_default,
    rate_period_ns,
    require_node_world,
    result_timeout_param,
)
from regrasp_cell.ros.conversions import stamp_from_ns
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import SENSOR_QOS
from regrasp_cell.ros.services import guarded
from regrasp_cell.sim.robot import MoveHandle, MoveResult

# The sim's codes are the action's codes, one to one; checked at import so a change shows.
check_result_codes(MoveArm.Result, MoveResult)


@dataclass(frozen=True)
class RobotDriverConfig:
    world_name: str = param("cell", "name of the simulated world registered by sim_world")
    joint_state_rate_hz: float = param(10.0, "rate of /joint_states (sim Hz)")
    tool_pose_rate_hz: float = param(10.0, "rate of /robot/tool_pose (sim Hz)")
    include_fingers: bool = param(False, "also list the two finger joints in /joint_states")
    default_speed_m_s: float = param(0.2, "Cartesian peak speed when a goal says 0 (m/s)")
    default_joint_speed_rad_s: float = param(0.5, "joint peak speed when a goal says 0 (rad/s)")
    default_angular_speed_rad_s: float = param(
        1.0, "Cartesian moves: peak tool rotation speed when a goal's angular_speed is 0 (rad/s)"
    )
    feedback_period_s: float = param(0.1, "sim seconds between move feedback messages")
    result_timeout_s: float = result_timeout_param()

    def __post_init__(self) -> None:
        rate_period_ns(self.joint_state_rate_hz, "joint_state_rate_hz")
        rate_period_ns(self.tool_pose_rate_hz, "tool_pose_rate_hz")
        for name in ("default_speed_m_s", "default_joint_speed_rad_s",
                     "default_angular_speed_rad_s", "feedback_period_s", "result_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"parameter {name!r} must be > 0, got {v!r}")


class RobotDriver(CellNode):
    """Joint states, tool pose, the move action and batch reachability of the simulated arm."""

    config_type = RobotDriverConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("robot_driver", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        cfg = self.config
        self.hardware = require_node_world(self, cfg.world_name)
        self.physics = self.hardware.cell.physics
        if self.hardware.cell.arm is None:
            raise ValueError(f"parameter 'world_name': world {cfg.world_name!r} has no robot")
        self.arm = self.hardware.cell.arm
        self._joint_pub = self.create_publisher(JointState, "/joint_states", SENSOR_QOS)
        self._tool_pub = self.create_publisher(PoseStamped, "/robot/tool_pose", SENSOR_QOS)
        self._hooks = [
            SimRateHook(self.physics,
                        rate_period_ns(cfg.joint_state_rate_hz, "joint_state_rate_hz"),
                        self._publish_joint_state, "robot_driver_joint_states", self._joint_pub),
            SimRateHook(self.physics, rate_period_ns(cfg.tool_pose_rate_hz, "tool_pose_rate_hz"),
                        self._publish_tool_pose, "robot_driver_tool_pose", self._tool_pub),
        ]
        self._steps = StepWaiter(self.physics, "robot_driver_wake")
        self._move_server = ActionServer(
            self, MoveArm, "~/move", execute_callback=self._execute,
            cancel_callback=lambda _request: CancelResponse.ACCEPT,
            result_timeout=cfg.result_timeout_s,
        )
        self.create_service(
            CheckReachability, "~/check_reachability", guarded(self, self._on_reachability)
        )

    # ------------------------------------------------------------------------- streams
    def _stamp(self) -> Any:
        return stamp_from_ns(self.hardware.time_ns())

    def _publish_joint_state(self) -> None:
        s = self.arm.joint_state(include_fingers=self.config.include_fingers)
        self._joint_pub.publish(
            JointState(
                header=Header(stamp=self._stamp()),
                name=list(s.names),
                position=s.position.tolist(),
                velocity=s.velocity.tolist(),
                effort=s.effort.tolist(),
            )
        )

    def tool_pose_msg(self) -> PoseStamped:
        pos, q = self.arm.tool_pose()
        return PoseStamped(header=Header(stamp=self._stamp(), frame_id="world"),
                           pose=pose_msg(pos, q))

    def _publish_tool_pose(self) -> None:
        self._tool_pub.publish(self.tool_pose_msg())

    # ------------------------------------------------------------------------- move action
    def _start(self, goal: MoveArm.Goal) -> MoveHandle:
        """Validate a goal (ValueError naming the field) and hand it to the sim arm."""
        cfg = self.config
        timeout = positive_or_default(goal.timeout_s, 0.0, "timeout_s") or None
        if goal.mode == MoveArm.Goal.CARTESIAN:
            check_frame(goal.target_pose.header.frame_id, "target_pose.header.frame_id")
            pos, q = pose_arrays(goal.target_pose.pose, "target_pose.pose")
            speed = positive_or_default(goal.speed, cfg.default_speed_m_s, "speed")
            angular = positive_or_default(goal.angular_speed, cfg.default_angular_speed_rad_s,
                                          "angular_speed")
            return self.arm.move_to_pose(pos, q, speed=speed, angular_speed=angular,
                                         cartesian=bool(goal.linear), timeout_s=timeout)
        if goal.mode == MoveArm.Goal.JOINT:
            q = np.asarray(goal.joint_positions, float)
            if q.shape != (7,):
                raise ValueError(f"joint_positions must have 7 values, got {q.size}")
            if not np.all(np.isfinite(q)):
                raise ValueError(f"joint_positions must be finite, got {q.tolist()}")
            speed = positive_or_default(goal.speed, cfg.default_joint_speed_rad_s, "speed")
            return self.arm.move_to_joints(q, speed=speed, timeout_s=timeout)
        raise ValueError(f"mode must be CARTESIAN (0) or JOINT (1), got {goal.mode}")

    async def _execute(self, goal_handle: Any) -> MoveArm.Result:
        try:
            handle = self._start(goal_handle.request)
        except Exception as error:  # bad input (ValueError) or a sim failure: never crash
            message = str(error) if isinstance(error, ValueError) else (
                f"internal error: {type(error).__name__}: {error}")
            handle = MoveHandle()
            handle._finish(MoveResult.INVALID, message, self.physics.time_ns)
        if handle.code == MoveResult.INVALID:
            self.get_logger().warning(f"move rejected: {handle.message}")
        q0 = self.arm.joint_positions()
        next_feedback = -math.inf
        while not handle.done:
            if goal_handle.is_cancel_requested and self.arm.busy:
                self.arm.cancel()
                break
            now = self.physics.time_s
            if now >= next_feedback:
                next_feedback = now + self.config.feedback_period_s
                goal_handle.publish_feedback(
                    MoveArm.Feedback(progress=self._progress(q0, handle),
                                     current_pose=self.tool_pose_msg())
                )
            await self._steps.next_step()
        return self._result(goal_handle, handle)

    def _progress(self, q0: np.ndarray, handle: MoveHandle) -> float:
        if handle.target_q is None:
            return 0.0
        total = float(np.linalg.norm(handle.target_q - q0))
        if total < 1e-9:
            return 1.0
        left = float(np.linalg.norm(handle.target_q - self.arm.joint_positions()))
        return float(np.clip(1.0 - left / total, 0.0, 1.0))

    def _result(self, goal_handle: Any, handle: MoveHandle) -> MoveArm.Result:
        code = MoveResult.CANCELED if handle.code is None else handle.code
        result = MoveArm.Result(
            code=int(code),
            message=handle.message,
            final_pose=self.tool_pose_msg(),
            position_error_m=float(handle.final_position_error_m),
        )
        if code == MoveResult.SUCCEEDED:
            goal_handle.succeed()
        elif code == MoveResult.CANCELED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return result

    # ------------------------------------------------------------------------- reachability
    def _on_reachability(
        self, request: CheckReachability.Request, response: CheckReachability.Response
    ) -> Any:
        check_frame(request.poses.header.frame_id, "poses.header.frame_id")
        n = len(request.poses.poses)
        positions, quats = np.zeros((n, 3)), np.zeros((n, 4))
        for i, pose in enumerate(request.poses.poses):
            positions[i], quats[i] = pose_arrays(pose, f"poses.poses[{i}]")
        tol_p = positive_or_default(
            request.position_tolerance_m, self.arm.position_tolerance_m, "position_tolerance_m"
        )
        tol_r = positive_or_default(
            request.orientation_tolerance_rad, self.arm.orientation_tolerance_rad,
            "orientation_tolerance_rad",
        )
        out = self.arm.reachability(
            positions, quats, position_tolerance_m=tol_p, orientation_tolerance_rad=tol_r
        )
        response.success = True
        response.message = f"{int(out.reachable.sum())} of {n} poses reachable"
        response.reachable = [bool(v) for v in out.reachable]
        response.position_error_m = out.position_error_m.astype(float).tolist()
        response.orientation_error_rad = out.orientation_error_rad.astype(float).tolist()
        return response

    def destroy_node(self) -> None:
        for hook in self._hooks:
            hook.remove()
        self._steps.remove()
        self._move_server.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: RobotDriver(), args)
