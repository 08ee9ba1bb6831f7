"""gripper_driver: the simulated Panda parallel-jaw hand as a ROS driver (a plugin of sim_world).

Runs in sim_world's process and drives the hand of the world registered under `world_name`.
The finger joints are gear-coupled in the sim (symmetric fingers). "Object held" is paper
001's gap test: after a close, the gap stays between closed-empty and open.

Publishes: `/gripper/state` (regrasp_cell_interfaces/msg/GripperState, SENSOR_QOS,
`state_rate_hz` in sim time).
Serves: action `~/command` (regrasp_cell_interfaces/action/GripperCommand): OPEN to a width,
CLOSE to a width with a force limit; a new goal preempts a running one (the running goal ends
PREEMPTED, as a real hand driver's preempted move does); feedback with the gap. Cancelable
(also all goals at once, as a restarted runner does): the fingers hold the gap they have reached
(a command to that gap, of the same kind and force) and the goal ends CANCELED with code
PREEMPTED and message "canceled"; the next command is taken at once.
Subscribes: nothing (besides /clock through use_sim_time).

Fault "gripper command ignored" (sim_world `~/inject_fault` GRIPPER_IGNORE): the hand
acknowledges the command and reports SUCCEEDED once its fingers are still, but they never moved;
the result carries the unchanged gap and object_held=false, as when a real hand's command is
lost after acknowledgement. A caller detects it only from the gap and object_held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rclpy.action import ActionServer, CancelResponse
from regrasp_cell_interfaces.action import GripperCommand
from regrasp_cell_interfaces.msg import GripperState
from std_msgs.msg import Header

from regrasp_cell.nodes.sim_hardware import (
    SimRateHook,
    StepWaiter,
    check_result_codes,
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
from regrasp_cell.sim.gripper import MAX_FORCE_N, GripperHandle, GripperResult

check_result_codes(GripperCommand.Result, GripperResult)


@dataclass(frozen=True)
class GripperDriverConfig:
    world_name: str = param("cell", "name of the simulated world registered by sim_world")
    state_rate_hz: float = param(10.0, "rate of /gripper/state (sim Hz)")
    default_force_N: float = param(20.0, "grip force limit when a CLOSE goal says 0 (N)")
    default_speed_m_s: float = param(0.05, "finger gap speed when a goal says 0 (m/s)")
    frame_id: str = param("panda_hand", "frame_id of /gripper/state")
    result_timeout_s: float = result_timeout_param()

    def __post_init__(self) -> None:
        rate_period_ns(self.state_rate_hz, "state_rate_hz")
        if not (math.isfinite(self.result_timeout_s) and self.result_timeout_s > 0):
            raise ValueError(
                f"parameter 'result_timeout_s' must be > 0, got {self.result_timeout_s!r}"
            )
        if not (math.isfinite(self.default_force_N) and 0 < self.default_force_N <= MAX_FORCE_N):
            raise ValueError(f"parameter 'default_force_N' must be in (0, {MAX_FORCE_N}], "
                             f"got {self.default_force_N!r}")
        if not (math.isfinite(self.default_speed_m_s) and 0 < self.default_speed_m_s <= 1):
            raise ValueError(f"parameter 'default_speed_m_s' must be in (0, 1], "
                             f"got {self.default_speed_m_s!r}")


class GripperDriver(CellNode):
    """The gripper action and state stream of the simulated Panda hand."""

    config_type = GripperDriverConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("gripper_driver", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.hardware = require_node_world(self, self.config.world_name)
        self.physics = self.hardware.cell.physics
        if self.hardware.cell.gripper is None:
            raise ValueError(
                f"parameter 'world_name': world {self.config.world_name!r} has no gripper"
            )
        self.gripper = self.hardware.cell.gripper
        self._state_pub = self.create_publisher(GripperState, "/gripper/state", SENSOR_QOS)
        self._rate = SimRateHook(
            self.physics, rate_period_ns(self.config.state_rate_hz, "state_rate_hz"),
            self._publish_state, "gripper_driver_state", self._state_pub,
        )
        self._steps = StepWaiter(self.physics, "gripper_driver_wake")
        self._server = ActionServer(
            self, GripperCommand, "~/command", execute_callback=self._execute,
            cancel_callback=lambda _request: CancelResponse.ACCEPT,
            result_timeout=self.config.result_timeout_s,
        )

    def state_msg(self) -> GripperState:
        g = self.gripper
        return GripperState(
            header=Header(stamp=stamp_from_ns(self.hardware.time_ns()),
                          frame_id=self.config.frame_id),
            gap_m=g.gap_m(),
            effort=g.effort(),
            object_held=g.object_held(),
            busy=g.busy,
        )

    def _publish_state(self) -> None:
        self._state_pub.publish(self.state_msg())

    def _start(self, goal: GripperCommand.Goal) -> GripperHandle:
        """Validate a goal (ValueError naming the field) and hand it to the sim gripper."""
        cfg = self.config
        width = float(goal.width_m)
        top = self.gripper.max_width_m
        if not math.isfinite(width) or not 0.0 <= width <= top:
            raise ValueError(f"width_m must be in [0, {top}] m, got {goal.width_m!r}")
        speed = positive_or_default(goal.speed_m_s, cfg.default_speed_m_s, "speed_m_s")
        if goal.command == GripperCommand.Goal.OPEN:
            return self.gripper.open(width or None, speed=speed)
        if goal.command == GripperCommand.Goal.CLOSE:
            force = positive_or_default(goal.force, cfg.default_force_N, "force")
            if force > MAX_FORCE_N:
                raise ValueError(f"force must be <= {MAX_FORCE_N} N, got {force!r}")
            return self.gripper.close(width, force_N=force, speed=speed)
        raise ValueError(f"command must be OPEN (0) or CLOSE (1), got {goal.command}")

    async def _execute(self, goal_handle: Any) -> GripperCommand.Result:
        try:
            handle = self._start(goal_handle.request)
        except Exception as error:  # bad input (ValueError) or a sim failure: never crash
            message = str(error) if isinstance(error, ValueError) else (
                f"internal error: {type(error).__name__}: {error}")
            handle = GripperHandle("invalid", math.nan, math.nan)
            handle._finish(GripperResult.INVALID, message, self.physics.time_ns)
        generation = self.hardware.generation
        canceled = False
        while not handle.done and generation == self.hardware.generation:
            if goal_handle.is_cancel_requested:
                self._hold(handle)
                canceled = True
                break
            goal_handle.publish_feedback(GripperCommand.Feedback(gap_m=self.gripper.gap_m()))
            await self._steps.next_step()
        g = self.gripper
        code = handle.code if handle.code is not None else GripperResult.PREEMPTED
        message = "canceled" if canceled else handle.message
        if code == GripperResult.SUCCEEDED:
            # the same words whether or not the hand obeyed (see the module docstring)
            message = f"stopped at gap {g.gap_m() * 1e3:.1f} mm"
        result = GripperCommand.Result(
            code=int(code), message=message, gap_m=g.gap_m(), effort=g.effort(),
            object_held=g.object_held(),
        )
        if code == GripperResult.SUCCEEDED:
            goal_handle.succeed()
        elif goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return result

    def _hold(self, handle: GripperHandle) -> None:
        """Stop the fingers of a canceled command at the gap they have reached: a command of
        the same kind to that gap preempts it (a close keeps its force limit, so a grasp
        stays a grasp)."""
        gap = min(self.gripper.gap_m(), self.gripper.max_width_m)
        speed = self.config.default_speed_m_s
        if handle.command == "close":
            self.gripper.close(gap, force_N=handle.force_N, speed=speed)
        else:
            self.gripper.open(gap, speed=speed)

    def destroy_node(self) -> None:
        self._rate.remove()
        self._steps.remove()
        self._server.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: GripperDriver(), args)
