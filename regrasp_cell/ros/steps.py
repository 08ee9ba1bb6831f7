"""Awaitable building blocks of the cells' FSM trial runners: sleep, bounded waits for a ROS
future and for a service or action server, each failure a `StepFailed` naming the step.

The runners' state handlers are `async def` callbacks of one executor; these helpers yield to it
while they wait, so the drivers' answers and the simulated clock keep arriving. Deadlines are in
the node's clock (simulated seconds under use_sim_time: a physical motion takes the same budget
however fast the simulator runs) or, with `steady`, in wall seconds.

Faults are detected while waiting, not after a deadline: a wait on the node clock that sees it
stand still for `clock_stall_s` wall seconds (a simulator that died: no /clock), or go back (a
restarted simulator's clock starts over), and a wait for an answer whose server is gone for
`clock_stall_s` (the server's process died), each raise `campaign.Fault` naming what is gone.
Only checks that ran close together count, so an executor held by a long callback of another
node in the process is not taken for a stopped clock.

At start or resume a runner first settles its drivers (`_settle_leftover_goals`): a runner that
was killed in the middle of a command leaves that goal running on the driver, which then answers
the new runner's first command BUSY, or moves under it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from rclpy.action import ActionClient
from rclpy.action.client import ClientGoalHandle
from rclpy.clock import Clock
from rclpy.node import Node
from rclpy.task import Future
from unique_identifier_msgs.msg import UUID

from regrasp_cell import campaign
from regrasp_cell.ros.conversions import ns_from_stamp

POLL_S = 0.02  # wall period of the server-ready check
FAULT_CHECK_S = 0.25  # wall period of the stopped-clock and vanished-server checks
CLOCK_STALL_S = 3.0  # the default of `clock_stall_s` (runner nodes set theirs from the config)


class _FaultWatch:
    """Counts how long (wall s) the node clock has stood still and the server been gone, over
    checks that ran within two periods of each other (an executor held elsewhere resets it).

    A fault already found is not waited out again: a clock still at the value where it was
    found stopped, and a server found gone that is still gone, count as standing still and
    gone for `stall_s` from the start (the recovery after a fault then fails at its first
    check instead of after another `stall_s` per step)."""

    def __init__(self, node: Node, stall_s: float, watch_clock: bool,
                 alive: Callable[[], bool] | None, what: str, *,
                 stopped_at_ns: int | None, server_gone: bool) -> None:
        self._node, self._stall_s, self._watch_clock = node, stall_s, watch_clock
        self._alive, self._what = alive, what
        self._last_ns = node.get_clock().now().nanoseconds
        self._last_wall = time.monotonic()
        self.kind = ""  # "clock" or "server" once check() found a fault
        known = watch_clock and stopped_at_ns is not None and stopped_at_ns == self._last_ns
        self._known_stop_ns = stopped_at_ns if known else None
        self._known_gone = server_gone
        self._still_s = self._gone_s = 0.0

    def check(self) -> str | None:
        """What is wrong once it has lasted `stall_s`, else None."""
        now_wall = time.monotonic()
        step_s, self._last_wall = now_wall - self._last_wall, now_wall
        if step_s > 2 * FAULT_CHECK_S:
            self._still_s = self._gone_s = 0.0
            step_s = 0.0
        now_ns = self._node.get_clock().now().nanoseconds
        if self._watch_clock and now_ns < self._last_ns:
            # a restarted simulator's clock starts over: every deadline of this wait is void
            self.kind = "clock"
            return (f"{self._what}: the clock jumped back by "
                    f"{(self._last_ns - now_ns) * 1e-9:.1f} s (the simulator restarted)")
        if self._watch_clock and now_ns == self._last_ns and now_ns > 0:
            self._still_s += step_s
        else:
            self._still_s = 0.0
        self._last_ns = now_ns
        self._gone_s = self._gone_s + step_s if self._alive and not self._alive() else 0.0
        if self._known_stop_ns is not None:
            if now_ns == self._known_stop_ns:  # found stopped before and not moved since
                self._still_s = max(self._still_s, self._stall_s)
            else:
                self._known_stop_ns = None
        if self._known_gone and self._alive is not None and not self._alive():
            self._gone_s = max(self._gone_s, self._stall_s)
        if self._still_s >= self._stall_s:
            self.kind = "clock"
            return (f"{self._what}: the clock stopped (no /clock for {self._still_s:.1f} wall s: "
                    "the simulator is gone)")
        if self._gone_s >= self._stall_s:
            self.kind = "server"
            return f"{self._what}: its server is gone (for {self._gone_s:.1f} wall s)"
        return None


class RunnerSteps:
    """Mixin for a runner `Node`: sleeps, bounded waits, server-ready checks and service and
    action calls, each failure raising `step_failed`.

    A runner may set `step_failed` to a StepFailed subclass of its own and `timeout_outcome`
    when its accounting has no "timeout"; it sets `_steady` to a steady Clock in its
    constructor, and its subscription callbacks call `_message_arrived` after storing a message
    that `_fresh` may wait for."""

    step_failed: type[campaign.StepFailed] = campaign.StepFailed
    timeout_outcome = "timeout"
    clock_stall_s = CLOCK_STALL_S
    _steady: Clock

    async def _sleep(self: Any, seconds: float, *, steady: bool = False) -> None:
        """Yield to the executor for `seconds` (node clock, or wall when `steady`); a Fault
        when the node clock stops meanwhile."""
        node: Node = self
        if not steady:
            await self._settled(Future(), seconds, what="a wait on the cell clock")
            return
        done = Future()
        timer = node.create_timer(seconds, lambda: done.done() or done.set_result(True),
                                  clock=self._steady)
        try:
            await done
        finally:
            node.destroy_timer(timer)

    async def _settled(self: Any, future: Future, timeout_s: float, *,
                       steady: bool = False, alive: Callable[[], bool] | None = None,
                       what: str = "a wait on the cell clock",
                       wall_limit_s: float | None = None) -> bool:
        """Wait until `future` is done (True) or `timeout_s` passes (False; node clock, or
        wall seconds when `steady`), or `wall_limit_s` wall seconds (False). `campaign.Fault`
        naming `what` when the node clock stands still (not with `steady`; a clock that has not
        started is not standing still) or `alive()` is false for `clock_stall_s` wall s."""
        node: Node = self
        if future.done():
            return True
        finished = Future()
        future.add_done_callback(lambda _: finished.done() or finished.set_result(True))
        server = getattr(alive, "__self__", alive)
        gone = self._servers_gone()
        watch = _FaultWatch(node, self.clock_stall_s, not steady, alive, what,
                            stopped_at_ns=getattr(self, "_clock_stopped_at_ns", None),
                            server_gone=server is not None and id(server) in gone)

        def check() -> None:
            problem = watch.check()
            if problem is not None and not finished.done():
                finished.set_result(problem)

        timers = [
            node.create_timer(timeout_s, lambda: finished.done() or finished.set_result(False),
                              clock=self._steady if steady else node.get_clock()),
            node.create_timer(FAULT_CHECK_S, check, clock=self._steady),
        ]
        if wall_limit_s is not None:
            timers.append(node.create_timer(
                wall_limit_s, lambda: finished.done() or finished.set_result(False),
                clock=self._steady))
        try:
            result = await finished
        finally:
            for timer in timers:
                node.destroy_timer(timer)
        if isinstance(result, str):
            if watch.kind == "clock":
                self._clock_stopped_at_ns = node.get_clock().now().nanoseconds
            elif server is not None:
                gone.add(id(server))
            node.get_logger().error(result)
            raise campaign.Fault(result)
        return result

    def _new_trial_waits(self: Any) -> None:
        """A trial starts: a clock found stopped in the trial before gets `clock_stall_s` again
        to come back (a restarted simulator); within a trial, a stop found once is not waited
        out again (its recovery fails fast)."""
        self._clock_stopped_at_ns = None

    def _servers_gone(self: Any) -> set[int]:
        """The clients whose server a wait found gone (and that have not been seen back)."""
        gone = getattr(self, "_gone_servers", None)
        if gone is None:
            gone = self._gone_servers = set()
        return gone

    async def _wait(self: Any, future: Future, timeout_s: float, what: str, *,
                    steady: bool = False, alive: Callable[[], bool] | None = None) -> Any:
        """The future's result; step_failed naming `what` when `timeout_s` passes first, or
        when the call ended without a result; a Fault as `_settled` says."""
        node: Node = self
        if not await self._settled(future, timeout_s, steady=steady, alive=alive, what=what):
            node.get_logger().warning(f"{what}: no answer within {timeout_s:g} s")
            raise self.step_failed(f"{what}: no answer within {timeout_s:g} s",
                                   self.timeout_outcome)
        result = future.result()
        if result is None:
            raise self.step_failed(f"{what}: the call failed")
        return result

    async def _ready(self: Any, client: Any, what: str, timeout_s: float) -> None:
        """Wait until a service client's or action client's server is available, at most
        `timeout_s` wall seconds: discovery runs on the wall clock, and a simulator that ticks
        only while simulated time is awaited (sim_world's tick_on_demand) holds still meanwhile.
        A server this node has seen before and that is gone now is a Fault after
        `clock_stall_s` (its process died), at once while the node clock stands where a wait
        of this trial found it stopped (the simulator that hosts the drivers is gone: a
        recovery must not wait out each of its servers in turn), one never seen after
        `timeout_s`."""
        is_ready = (client.server_is_ready if isinstance(client, ActionClient)
                    else client.service_is_ready)
        seen = getattr(self, "_servers_seen", set())
        self._servers_seen = seen
        gone = self._servers_gone()
        start_wall = time.monotonic()
        node: Node = self
        while not is_ready():
            waited_s = time.monotonic() - start_wall
            stopped = getattr(self, "_clock_stopped_at_ns", None)
            known_stop = stopped is not None and stopped == node.get_clock().now().nanoseconds
            patience_s = 0.0 if id(client) in gone or known_stop else self.clock_stall_s
            if id(client) in seen and waited_s > patience_s:
                gone.add(id(client))
                raise campaign.Fault(f"{what}: its server is gone (for {waited_s:.1f} wall s)")
            if waited_s > timeout_s:
                raise campaign.Fault(f"{what}: not available within {timeout_s:g} s")
            await self._sleep(POLL_S, steady=True)
        seen.add(id(client))
        gone.discard(id(client))

    async def _clock_started(self: Any, timeout_s: float) -> None:
        """Wait (at most `timeout_s` wall seconds) until the node clock runs: under use_sim_time
        it reads 0 until the first /clock, and a deadline taken then expires at once when that
        message comes. Each poll waits on the node clock (at most POLL_S wall s), which also
        asks a simulator that ticks only while simulated time is awaited for time."""
        node: Node = self
        start_wall = time.monotonic()
        while node.get_clock().now().nanoseconds == 0:
            if time.monotonic() - start_wall > timeout_s:
                raise self.step_failed(f"no /clock within {timeout_s:g} s", self.timeout_outcome)
            await self._settled(Future(), POLL_S, wall_limit_s=POLL_S)

    def _message_arrived(self: Any) -> None:
        """Wake the `_fresh` waits: a subscription callback stored a new message."""
        waiters, self._arrival_waiters = getattr(self, "_arrival_waiters", []), []
        for arrival in waiters:
            if not arrival.done():
                arrival.set_result(True)

    async def _fresh(self: Any, latest: Callable[[], Any], what: str, timeout_s: float) -> Any:
        """The message `latest()` returns once it is stamped at or after now (a driver's state
        after the last command); step_failed after `timeout_s` (node clock; a Fault when it
        stops).

        Checked again at each `_message_arrived`, not on a wall-clock poll: under idle stepping
        the simulator ticks while a poll timer runs, so a poll saw a state published right after
        the command only a whole tick (0.4 sim s in the regrasp cell) later."""
        node: Node = self
        since_ns = node.get_clock().now().nanoseconds
        while True:
            msg = latest()
            if msg is not None and ns_from_stamp(msg.header.stamp) >= since_ns:
                return msg
            left_s = timeout_s - (node.get_clock().now().nanoseconds - since_ns) * 1e-9
            if left_s <= 0.0:
                raise self.step_failed(f"no fresh {what} within {timeout_s:g} s",
                                       self.timeout_outcome)
            arrival = Future()
            self._arrival_waiters = [*getattr(self, "_arrival_waiters", []), arrival]
            await self._settled(arrival, left_s, what=f"fresh {what}")

    async def _service_answer(self: Any, client: Any, request: Any, what: str,
                              timeout_s: float, *, steady: bool = False) -> Any:
        """Wait for the server (`_ready`), call it, wait for the answer (each within
        `timeout_s`; the answer in wall seconds with `steady`, for a service that computes while
        the simulator runs on)."""
        await self._ready(client, what, timeout_s)
        return await self._wait(client.call_async(request), timeout_s, what, steady=steady,
                                alive=client.service_is_ready)

    async def _action_result(self: Any, client: ActionClient, goal: Any, what: str,
                             timeout_s: float, *, goal_timeout_s: float,
                             goal_steady: bool = False,
                             rejected_outcome: str | None = None) -> Any:
        """Send the goal (server within `goal_timeout_s` wall seconds, acceptance within
        `goal_timeout_s`, wall seconds with `goal_steady`) and wait `timeout_s` (node clock: a
        physical motion) for its result; a goal whose result does not come is canceled."""
        await self._ready(client, what, goal_timeout_s)
        handle = await self._wait(client.send_goal_async(goal), goal_timeout_s, f"{what} (goal)",
                                  steady=goal_steady)
        if not handle.accepted:
            raise self.step_failed(f"{what}: goal rejected", rejected_outcome)
        try:
            wrapped = await self._wait(handle.get_result_async(), timeout_s, what,
                                       alive=client.server_is_ready)
        except campaign.StepFailed:
            handle.cancel_goal_async()
            raise
        return wrapped.result

    async def _settle_leftover_goals(self: Any, clients: Mapping[str, ActionClient],
                                     timeout_s: float, *, ready_timeout_s: float) -> None:
        """Cancel every goal each action server still has and wait for their results: the
        commands a killed runner left running, which must end before this runner commands.

        For each client (keyed by what names it in a failure): its server within
        `ready_timeout_s` wall seconds, then a cancel of all goals (a zero
        goal id and stamp) and the results of the goals it reports canceling, all within
        `timeout_s` (node clock; a Fault when it stops). A server that does not settle is a
        `step_failed` naming it. First the node clock must run (`_clock_started`, within
        `ready_timeout_s` wall seconds). Goals whose cancel their own client already requested
        are not in the cancel answer, so they are not waited for."""
        node: Node = self
        clock = node.get_clock()
        await self._clock_started(ready_timeout_s)
        for what, client in clients.items():
            await self._ready(client, what, ready_timeout_s)
            start_ns = clock.now().nanoseconds
            every_goal = ClientGoalHandle(client, UUID(), None)
            answer = await self._wait(every_goal.cancel_goal_async(), timeout_s,
                                      f"{what}: cancel of the goals left running")
            ends = [ClientGoalHandle(client, info.goal_id, None).get_result_async()
                    for info in answer.goals_canceling]
            for ended in ends:
                left_s = timeout_s - (clock.now().nanoseconds - start_ns) * 1e-9
                if not ended.done() and (left_s <= 0 or not await self._settled(ended, left_s)):
                    raise self.step_failed(
                        f"{what}: {len(ends)} command(s) left running by an earlier runner did "
                        f"not end within {timeout_s:g} s of their cancel", self.timeout_outcome)
            if answer.goals_canceling:
                node.get_logger().info(
                    f"{what}: canceled {len(answer.goals_canceling)} command(s) left running")
