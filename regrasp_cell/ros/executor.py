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

Idle work is told whether simulated time is awaited (`sim_time_awaited`): a timer of these
nodes runs on the simulated clock (a sleep or a timeout in sim seconds), or /clock has readers
outside these nodes, whose waits cannot be seen from here. A simulator that ticks only then
(sim_world's `tick_on_demand`) lets no simulated time pass while every node waits on the wall
clock (start-up, discovery, the recorder): there the number of idle passes depends on the
machine's load, and it made two runs of one campaign start their first trial 2.4 sim s apart.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.clock import ROSClock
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

    A node offers idle work by an attribute `on_idle`: a callable taking whether simulated time
    is awaited (`sim_time_awaited`) and returning the wall seconds until it next has work (0 =
    it did some now; more when throttled), or None when it has none (the executor then waits
    for a callback). Without such nodes this is rclpy's SingleThreadedExecutor.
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
        awaited = self.sim_time_awaited()
        due = [wait for work in idle_work if (wait := work(awaited)) is not None]
        wait_s = min(due) if due else timeout_sec  # no idle work: wait for a callback
        if wait_s is None or wait_s > 0:
            self._run_pass(wait_s if timeout_sec is None else min(wait_s, timeout_sec))

    def sim_time_awaited(self) -> bool:
        """True when a live timer of these nodes runs on simulated time (a sleep or a timeout),
        or /clock has more readers than these nodes' subscriptions (nodes elsewhere, whose
        waits this executor cannot see)."""
        clock_publishers, clock_subscriptions = [], 0
        for node in self.get_nodes():
            for timer in node.timers:
                if (isinstance(timer.clock, ROSClock) and timer.clock.ros_time_is_active
                        and not timer.is_canceled()):
                    return True
            clock_subscriptions += sum(s.topic_name == "/clock" for s in node.subscriptions)
            clock_publishers += [p for p in node.publishers if p.topic_name == "/clock"]
        return any(p.get_subscription_count() > clock_subscriptions for p in clock_publishers)

    def _idle_work(self) -> list[Callable[[bool], float | None]]:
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
