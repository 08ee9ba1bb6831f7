"""An executor that gives its nodes' idle work the time when no callback is ready.

The simulator's physics tick is such idle work (`SimWorldNode.on_idle`): ticking only when no
callback of the process is ready means a request, its answer and the next command between nodes
of one process take no simulated time. On a plain timer the world ran on while a request and
its answer went through the executor: each service call or action goal of the regrasp runner
cost 0.1 sim s (two 12-step ticks), about 2.5 of its 14 simulated seconds per trial.

"Ready" is judged per pass of rclpy's wait: a pass made progress when it ran a callback of a
ready entity or the set of pending tasks changed (a task started or finished). Coroutines that
are only resumed to find their future still pending are no progress: they wait for simulated
time. In-process DDS delivery is synchronous, so a message published in a pass makes its reader
ready in the next pass's wait.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.executors import (
    ConditionReachedException,
    ShutdownException,
    SingleThreadedExecutor,
    TimeoutException,
)

MAX_BUSY_PASSES = 100
"""Passes with progress after which the idle work runs anyway, so that an always-ready entity
cannot stop the simulated clock."""


class CellExecutor(SingleThreadedExecutor):
    """SingleThreadedExecutor whose `spin_once` runs the nodes' `on_idle` hooks when idle.

    A node offers idle work by an attribute `on_idle`: a callable returning the wall seconds
    until it next has work (0 = at once; more when throttled), or None for none. Without such
    nodes this is rclpy's SingleThreadedExecutor.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._busy_passes = 0

    def spin_once(self, timeout_sec: float | None = None) -> None:
        idle_work = self._idle_work()
        if not idle_work:
            super().spin_once(timeout_sec)
            return
        if ((self._run_pass(0.0) and self._busy_passes < MAX_BUSY_PASSES)
                or not self._context.ok()):
            self._busy_passes += 1
            return
        self._busy_passes = 0
        wait_s = min(work() for work in idle_work)
        if wait_s > 0:  # throttled: wait for callbacks meanwhile
            self._run_pass(wait_s if timeout_sec is None else min(wait_s, timeout_sec))

    def _idle_work(self) -> list[Callable[[], float]]:
        return [work for node in self.get_nodes()
                if (work := getattr(node, "on_idle", None)) is not None]

    def _run_pass(self, timeout_sec: float) -> bool:
        """Run every callback ready now (one wait of at most `timeout_sec`); True when the pass
        made progress (see the module docstring)."""
        # rclpy has no public view of its task list; Jazzy keeps (task, entity, node) tuples
        with self._tasks_lock:
            pending = {task for task, _, _ in self._tasks if not task.done()}
        progressed = False
        try:
            for handler, _entity, _node in self._wait_for_ready_callbacks(timeout_sec):
                progressed = progressed or handler not in pending
                handler()
                if handler.exception() is not None:
                    raise handler.exception()
                handler.result()
                if not self._context.ok():  # a callback ended the process's ROS context
                    return True
        except (TimeoutException, ShutdownException, ConditionReachedException):
            pass
        with self._tasks_lock:
            return progressed or pending != {task for task, _, _ in self._tasks
                                             if not task.done()}
