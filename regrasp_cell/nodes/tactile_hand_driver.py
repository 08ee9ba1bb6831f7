"""tactile_hand_driver: the simulated four-finger tactile hand as a ROS driver (sim_world plugin).

Runs in sim_world's process, for a world whose sim_world was given `tactile_hand_pose`. It
registers a world step hook that runs the hand's controller (`TactileHand.step`) before every
physics step. Fingertip forces are the net contact force on each fingertip sphere, world frame.

Publishes: `/tactile/state` (regrasp_cell_interfaces/msg/TactileState, SENSOR_QOS,
`state_rate_hz` in sim time).
Serves: action `~/command` (regrasp_cell_interfaces/action/TactileHandCommand): OPEN, CLOSE
(each finger until its contact threshold, then the virtual-spring grasp force of paper 003),
MOVE (palm to a world pose), LIFT (palm up by a height); BUSY while a command runs; TIMEOUT
after `timeout_s` sim seconds; feedback with the tactile state. Cancelable (also all goals at
once, as a restarted runner does): the hand stops where it is (`TactileHand.stop`) when the
execute loop next wakes (the next sim tick) and the goal ends CANCELED (result code CANCELED);
the next command is taken at once.
Subscribes: nothing (besides /clock through use_sim_time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import Point, Vector3
from rclpy.action import ActionServer, CancelResponse
from regrasp_cell_interfaces.action import TactileHandCommand
from regrasp_cell_interfaces.msg import TactileState
from std_msgs.msg import Header

from regrasp_cell.nodes.sim_hardware import (
    SimRateHook,
    StepWaiter,
    check_frame,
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
from regrasp_cell.sim.tactile_hand import FINGER_NAMES, TactileHand

Goal = TactileHandCommand.Goal
Result = TactileHandCommand.Result


@dataclass(frozen=True)
class TactileHandDriverConfig:
    world_name: str = param("cell", "name of the simulated world registered by sim_world")
    state_rate_hz: float = param(10.0, "rate of /tactile/state (sim Hz)")
    default_speed_m_s: float = param(0.1, "palm speed of MOVE / LIFT when a goal says 0 (m/s)")
    default_timeout_s: float = param(10.0, "command time limit when a goal says 0 (sim s)")
    default_contact_threshold_N: float = param(
        0.5, "CLOSE: fingertip force that stops a finger, when a goal says 0 (N)"
    )
    default_grasp_force_N: float = param(
        5.0, "CLOSE: mean fingertip grasp force after contact, when a goal says 0 (N)"
    )
    feedback_period_s: float = param(0.1, "sim seconds between feedback messages")
    result_timeout_s: float = result_timeout_param()

    def __post_init__(self) -> None:
        rate_period_ns(self.state_rate_hz, "state_rate_hz")
        for name in ("default_speed_m_s", "default_timeout_s", "default_contact_threshold_N",
                     "default_grasp_force_N", "feedback_period_s", "result_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"parameter {name!r} must be > 0, got {v!r}")


class TactileHandDriver(CellNode):
    """Command action and fingertip-force stream of the simulated tactile hand."""

    config_type = TactileHandDriverConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("tactile_hand_driver", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.hardware = require_node_world(self, self.config.world_name)
        if self.hardware.cell.hand is None:
            raise ValueError(
                f"parameter 'world_name': world {self.config.world_name!r} has no tactile hand "
                "(set sim_world's parameter 'tactile_hand_pose')"
            )
        self.physics = self.hardware.cell.physics
        self._active = False
        self._command_done: Callable[[], bool] | None = None
        self._hand_hook = self.physics.add_step_hook(self._step_hand, "tactile_hand")
        self._state_pub = self.create_publisher(TactileState, "/tactile/state", SENSOR_QOS)
        self._rate = SimRateHook(
            self.physics, rate_period_ns(self.config.state_rate_hz, "state_rate_hz"),
            self._publish_state, "tactile_hand_driver_state", self._state_pub,
        )
        self._steps = StepWaiter(self.physics, "tactile_hand_driver_wake")
        self._server = ActionServer(
            self, TactileHandCommand, "~/command", execute_callback=self._execute,
            cancel_callback=lambda _request: CancelResponse.ACCEPT,
            result_timeout=self.config.result_timeout_s,
        )

    @property
    def hand(self) -> TactileHand:
        hand = self.hardware.cell.hand
        if hand is None:
            raise ValueError("the world has no tactile hand any more")
        return hand

    def _step_hand(self, world: Any) -> None:
        if self.hardware.cell.hand is not None:
            self.hardware.cell.hand.step()
            if self._command_done is not None and self._command_done():
                self._command_done = None
                world.signal_event()  # the tick ends here: the command's answer goes out now

    def state_msg(self) -> TactileState:
        hand = self.hand
        reading = hand.tactile()
        msg = TactileState(
            header=Header(stamp=stamp_from_ns(self.hardware.time_ns()), frame_id="world"),
            fingers=list(FINGER_NAMES),
            forces=[Vector3(x=float(f[0]), y=float(f[1]), z=float(f[2]))
                    for f in reading.forces],
            in_contact=[bool(v) for v in reading.in_contact],
            hand_pose=pose_msg(*hand.pose()),
            state=hand.state,
        )
        for f, (points, normals) in enumerate(
            zip(reading.contact_points, reading.contact_normals, strict=True)
        ):
            for point, normal in zip(points, normals, strict=True):
                msg.contact_finger.append(f)
                msg.contact_points.append(Point(x=float(point[0]), y=float(point[1]),
                                                z=float(point[2])))
                msg.contact_normals.append(Vector3(x=float(normal[0]), y=float(normal[1]),
                                                   z=float(normal[2])))
        return msg

    def _publish_state(self) -> None:
        if self.hardware.cell.hand is not None:
            self._state_pub.publish(self.state_msg())

    def _start(self, goal: Any) -> Any:
        """Validate and issue a command; returns its 'done' predicate (ValueError if bad)."""
        cfg = self.config
        hand = self.hand
        speed = positive_or_default(goal.speed_m_s, cfg.default_speed_m_s, "speed_m_s")
        if goal.command == Goal.OPEN:
            hand.open()
            return lambda: hand.state == "open"
        if goal.command == Goal.CLOSE:
            threshold = positive_or_default(
                goal.contact_threshold, cfg.default_contact_threshold_N, "contact_threshold"
            )
            force = positive_or_default(goal.grasp_force, cfg.default_grasp_force_N,
                                        "grasp_force")
            hand.close(threshold_N=threshold, grasp_force_N=force)
            return lambda: hand.state == "grasping"
        if goal.command == Goal.MOVE:
            check_frame(goal.target_pose.header.frame_id, "target_pose.header.frame_id")
            pos, q = pose_arrays(goal.target_pose.pose, "target_pose.pose")
            hand.move_to(pos, q, speed_m_s=speed)
            return lambda: not hand.is_moving
        if goal.command == Goal.LIFT:
            h = float(goal.lift_height_m)
            if not math.isfinite(h) or abs(h) > 1.0:
                raise ValueError(f"lift_height_m must be finite and within 1 m, got {h!r}")
            hand.lift(h, speed_m_s=speed)
            return lambda: not hand.is_moving
        raise ValueError(f"command must be OPEN, CLOSE, MOVE or LIFT (0-3), got {goal.command}")

    async def _execute(self, goal_handle: Any) -> Any:
        goal = goal_handle.request
        if self._active:
            return self._end(goal_handle, Result.BUSY, "another command is running")
        try:
            timeout_s = positive_or_default(goal.timeout_s, self.config.default_timeout_s,
                                            "timeout_s")
            done = self._start(goal)
        except Exception as error:  # bad input (ValueError) or a sim failure: never crash
            message = str(error) if isinstance(error, ValueError) else (
                f"internal error: {type(error).__name__}: {error}")
            self.get_logger().warning(f"tactile command rejected: {message}")
            return self._end(goal_handle, Result.INVALID, message)
        self._active = True
        self._command_done = done
        try:
            generation = self.hardware.generation
            start = self.physics.time_s
            next_feedback = -math.inf
            while not done():
                if goal_handle.is_cancel_requested:
                    self.hand.stop()
                    return self._end(goal_handle, Result.CANCELED, "canceled")
                if generation != self.hardware.generation:
                    return self._end(goal_handle, Result.INVALID, "world reset during command")
                now = self.physics.time_s
                if now - start > timeout_s:
                    return self._end(goal_handle, Result.TIMEOUT,
                                     f"not done after {timeout_s:g} sim s")
                if now >= next_feedback:
                    next_feedback = now + self.config.feedback_period_s
                    goal_handle.publish_feedback(
                        TactileHandCommand.Feedback(tactile=self.state_msg())
                    )
                await self._steps.next_step()
            return self._end(goal_handle, Result.SUCCEEDED, f"hand {self.hand.state}")
        finally:
            self._active = False
            self._command_done = None

    def _end(self, goal_handle: Any, code: int, message: str) -> Any:
        result = Result(code=code, message=message)
        if self.hardware.cell.hand is not None:
            result.tactile = self.state_msg()
        if code == Result.SUCCEEDED:
            goal_handle.succeed()
        elif goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return result

    def destroy_node(self) -> None:
        self.physics.remove_step_hook(self._hand_hook)
        self._rate.remove()
        self._steps.remove()
        self._server.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: TactileHandDriver(), args)
