"""In-process registry of simulated worlds and helpers shared by the simulated driver nodes.

The drivers follow the Gazebo-plugin model: only `sim_world` owns a simulated cell
(:func:`regrasp_cell.sim.cell.build_cell`: physics, world, arm, gripper, cameras, tactile hand);
it registers it here under its `world_name`, and the driver nodes (`robot_driver`,
`gripper_driver`, `depth_camera`, `tactile_hand_driver`) look it up by the same name. They must
therefore run in sim_world's process (same `group` in a cell file). A driver whose world is not
registered fails at start with a ValueError that says so.

Publishes, subscribes and serves nothing (not a node).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import Pose
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.task import Future

from regrasp_cell.ros.params import param
from regrasp_cell.sim.cell import SimCell
from regrasp_cell.sim.physics import Physics

ResetListener = Callable[["SimHardware"], None]


@dataclass
class SimHardware:
    """One registered cell (its world, arm, gripper, cameras and tactile hand) and reset
    listeners.

    ``generation`` counts world resets: a driver that started a command in an older generation
    knows the world was rebuilt under it.
    """

    name: str
    cell: SimCell
    generation: int = 0
    time_offset_ns: int = 0
    _listeners: dict[int, ResetListener] = field(default_factory=dict)
    _next_listener: int = 0

    def time_ns(self) -> int:
        """ROS sim time of the world: its step time plus the time of all earlier epochs.

        A reset restarts the world's own step counter at 0; the published clock goes on from
        where it was (a real cell's clock never runs backwards between trials).
        """
        return self.time_offset_ns + self.cell.physics.time_ns

    def advance_epoch(self) -> None:
        """Call just before a world reset: later times continue after the current one."""
        physics = self.cell.physics
        self.time_offset_ns += physics.time_ns + round(1e9 * physics.dt)

    def add_reset_listener(self, listener: ResetListener) -> int:
        """Call ``listener(hardware)`` after every world reset; returns a handle."""
        handle = self._next_listener
        self._next_listener += 1
        self._listeners[handle] = listener
        return handle

    def remove_reset_listener(self, handle: int) -> None:
        self._listeners.pop(handle, None)

    def notify_reset(self) -> None:
        self.generation += 1
        for listener in list(self._listeners.values()):
            listener(self)


_REGISTRY: dict[str, SimHardware] = {}


def register_world(name: str, cell: SimCell) -> SimHardware:
    """Make ``cell`` findable by drivers under ``name``; ValueError if the name is taken."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"world_name must be a non-empty string, got {name!r}")
    if name in _REGISTRY:
        raise ValueError(f"a simulated world named {name!r} is already registered in this process")
    hw = SimHardware(name, cell)
    _REGISTRY[name] = hw
    return hw


def unregister_world(name: str) -> None:
    _REGISTRY.pop(name, None)


def hardware_for(name: str) -> SimHardware:
    """The registered entry of world ``name``; ValueError naming the parameter when missing."""
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(sorted(_REGISTRY)) or "none"
        raise ValueError(
            f"parameter 'world_name': no simulated world {name!r} is registered in this process "
            f"(registered: {known}); start sim_world first, in the same process (same cell group)"
        ) from None


def registered_worlds() -> list[str]:
    return sorted(_REGISTRY)


# --------------------------------------------------------------------------------- helpers
def check_result_codes(result_type: type, codes: type[enum.IntEnum]) -> None:
    """Raise ImportError unless every sim result code equals the action's constant of its name
    (the driver passes the sim's codes through unchanged)."""
    for code in codes:
        if getattr(result_type, code.name) != int(code):
            raise ImportError(f"{result_type.__name__}.{code.name} differs from {codes.__name__}")


def check_frame(frame_id: str, field_name: str) -> None:
    """Poses come in the world frame; '' is taken as world. ValueError names the field."""
    if frame_id not in ("", "world"):
        raise ValueError(f"{field_name} must be 'world' (or empty), got {frame_id!r}")


def pose_arrays(pose: Pose, field_name: str) -> tuple[np.ndarray, np.ndarray]:
    """(position m, unit quaternion x y z w) of a Pose; ValueError naming the bad field."""
    pos = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=float)
    q = np.array(
        [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w],
        dtype=float,
    )
    if not np.all(np.isfinite(pos)):
        raise ValueError(f"{field_name}.position must be finite, got {pos.tolist()}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{field_name}.orientation must be finite, got {q.tolist()}")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise ValueError(f"{field_name}.orientation must be a non-zero quaternion (x, y, z, w)")
    return pos, q / norm


def pose_msg(position: Any, orientation_xyzw: Any) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    (pose.orientation.x, pose.orientation.y, pose.orientation.z,
     pose.orientation.w) = (float(v) for v in orientation_xyzw)
    return pose


def positive_or_default(value: float, default: float, field_name: str) -> float:
    """A request field where 0 means the driver's default; ValueError on NaN or negative."""
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{field_name} must be a finite number >= 0 (0: default), got {value!r}")
    return default if value == 0 else float(value)


def result_timeout_param() -> Any:
    """The drivers' `result_timeout_s` parameter (their action servers' result_timeout)."""
    return param(
        10.0,
        "sim seconds a finished goal's result is kept for a late request; every goal status "
        "message lists the goals kept (rclpy's default, 900 s, made the regrasp cell's status "
        "messages list the last hundred trials' goals)",
    )


def rate_period_ns(rate_hz: float, parameter: str) -> int:
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"parameter {parameter!r} must be > 0, got {rate_hz!r}")
    return max(1, round(1e9 / rate_hz))


class SimRateHook:
    """Calls ``callback()`` before the first physics step at or after each sim-time period, and
    after a tick that a finished command ended (the state right after the command, so a node
    waiting for it need not wait out the next tick).

    Drivers publish their state streams from a world step hook, so the rate is in sim time and
    exact (a Gazebo plugin publishes from the world-update event the same way). Given the
    stream's `publisher`, the callback is skipped while nobody subscribes (the schedule runs
    on): the regrasp cell reads neither /joint_states nor /sim/ground_truth.
    """

    def __init__(self, physics: Physics, period_ns: int, callback: Callable[[], None],
                 name: str, publisher: Publisher | None = None) -> None:
        self.physics = physics
        self.period_ns = period_ns
        self.callback = callback
        self.publisher = publisher
        self._next_ns = physics.time_ns
        self.handle = physics.add_step_hook(self._on_step, name)
        self.event_handle = physics.add_event_hook(lambda _physics: self._publish(), name)

    def _publish(self) -> None:
        if self.publisher is None or self.publisher.get_subscription_count() > 0:
            self.callback()

    def _on_step(self, physics: Physics) -> None:
        now = physics.time_ns
        if now < self._next_ns - self.period_ns:  # the world was reset: time went back
            self._next_ns = now
        if now >= self._next_ns:
            self._next_ns += self.period_ns * max(1, (now - self._next_ns) // self.period_ns + 1)
            self._publish()

    def remove(self) -> None:
        self.physics.remove_step_hook(self.handle)
        self.physics.remove_event_hook(self.event_handle)


def require_node_world(node: Node, world_name: str) -> SimHardware:
    """The hardware entry for a driver node, logged; ValueError when sim_world is not up."""
    hw = hardware_for(world_name)
    node.get_logger().info(f"attached to simulated world {world_name!r}")
    return hw


class StepWaiter:
    """Futures resolved at the next physics step: what a driver's execute coroutine awaits.

    Awaiting ``next_step()`` suspends an action's coroutine until sim_world has stepped
    the world again, so a single-threaded executor keeps stepping physics (and serving other
    requests) while a motion runs.
    """

    def __init__(self, physics: Physics, name: str) -> None:
        self.physics = physics
        self._waiters: list[Future] = []
        self.handle = physics.add_step_hook(self._wake, name)
        _STEP_WAITERS.append(self)

    def _wake(self, _physics: Physics) -> None:
        if self._waiters:
            waiters, self._waiters = self._waiters, []
            for future in waiters:
                if not future.done():
                    future.set_result(None)

    def next_step(self) -> Future:
        future = Future()
        self._waiters.append(future)
        return future

    @property
    def waiting(self) -> bool:
        """True while a coroutine awaits the next step (a driver's command runs)."""
        return any(not future.done() for future in self._waiters)

    def remove(self) -> None:
        self.physics.remove_step_hook(self.handle)
        for future in self._waiters:
            future.cancel()
        self._waiters = []
        if self in _STEP_WAITERS:
            _STEP_WAITERS.remove(self)


_STEP_WAITERS: list[StepWaiter] = []
"""The StepWaiters of this process, so that sim_world sees which of its drivers' commands run."""


def commands_running(physics: Physics) -> bool:
    """True while a driver's command awaits a step of `physics` (sim_world's `tick_on_demand`
    ticks for it even when no node has a sim-clock timer)."""
    return any(w.physics is physics and w.waiting for w in _STEP_WAITERS)
