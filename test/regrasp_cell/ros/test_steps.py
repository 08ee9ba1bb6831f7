"""The runners' shared step helpers: deadlines, faults (a stopped clock, a vanished server),
failures with outcomes."""

from __future__ import annotations

import re
import time

import pytest
from builtin_interfaces.msg import Time
from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from regrasp_cell_interfaces.action import GripperCommand
from rosgraph_msgs.msg import Clock as RosClock
from std_srvs.srv import Trigger

from regrasp_cell import campaign
from regrasp_cell.ros import steps

pytestmark = pytest.mark.ros


class Failed(campaign.StepFailed):
    """A runner's own StepFailed, whose outcome when none is given is "not_counted"."""

    def __init__(self, reason: str, outcome: str | None = None) -> None:
        super().__init__(reason, outcome or "not_counted")


class Runner(steps.RunnerSteps, Node):
    step_failed = Failed

    def __init__(self, **kwargs) -> None:
        super().__init__("steps_runner", **kwargs)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)


def test_wait_gives_the_result_or_a_timeout_naming_the_step(ros) -> None:
    runner = ros.add(Runner(context=ros.context))
    done = Future()
    done.set_result(7)
    assert ros.run(runner._wait(done, 1.0, "ready")) == 7
    error = ros.run(runner._wait(Future(), 0.2, "gripper close"))
    assert isinstance(error, Failed) and error.outcome == "timeout"
    assert "gripper close: no answer within 0.2 s" in str(error)
    failed = Future()
    failed.set_result(None)
    error = ros.run(runner._wait(failed, 1.0, "move"))
    assert isinstance(error, Failed) and error.outcome == "not_counted"


def test_a_stopped_simulated_clock_is_a_fault_within_clock_stall_s(ros) -> None:
    runner = ros.add(Runner(context=ros.context,
                            parameter_overrides=[Parameter("use_sim_time", value=True)]))
    runner.clock_stall_s = 0.5
    clock = ros.node("sim_clock").create_publisher(RosClock, "/clock", 10)
    clock.publish(RosClock(clock=Time(sec=5)))  # the simulator ran, then died
    assert ros.spin_until(lambda: runner.get_clock().now().nanoseconds > 0, 5.0)
    t0 = time.monotonic()
    error = ros.run(runner._wait(Future(), 30.0, "lift"), timeout_s=10.0)
    waited = time.monotonic() - t0
    assert isinstance(error, campaign.Fault) and error.outcome == campaign.FAULT_OUTCOME
    assert "lift: the clock stopped" in str(error)
    assert waited >= 0.5  # detected in wall seconds (ros.run gives up after 10 s), not at 30 s
    # a sleep on the stopped clock ends the same way
    error = ros.run(runner._sleep(10.0), timeout_s=10.0)
    assert isinstance(error, campaign.Fault) and "the clock stopped" in str(error)


def test_a_clock_that_jumps_back_during_a_wait_is_a_fault_at_once(ros) -> None:
    runner = ros.add(Runner(context=ros.context,
                            parameter_overrides=[Parameter("use_sim_time", value=True)]))
    runner.clock_stall_s = 60.0  # never a stall here
    sim = ros.node("sim_clock")
    clock = sim.create_publisher(RosClock, "/clock", 10)
    clock.publish(RosClock(clock=Time(sec=50)))
    assert ros.spin_until(lambda: runner.get_clock().now().nanoseconds == 50 * 10**9, 5.0)
    # the simulator restarts: its clock starts over, and ticks on
    ticks = iter(range(1, 10**6))
    sim.create_timer(0.05, lambda: clock.publish(RosClock(clock=Time(sec=next(ticks)))))
    t0 = time.monotonic()
    error = ros.run(runner._wait(Future(), 600.0, "lift"), timeout_s=10.0)
    assert isinstance(error, campaign.Fault) and error.outcome == campaign.FAULT_OUTCOME
    assert re.fullmatch(r"lift: the clock jumped back by 4\d\.\d s \(the simulator restarted\)",
                        str(error))
    assert time.monotonic() - t0 < 5.0


def test_a_server_that_goes_away_during_a_call_is_a_fault(ros) -> None:
    runner = ros.add(Runner(context=ros.context))
    runner.clock_stall_s = 0.5
    # a server node that is never spun (it never answers), destroyed during the call
    silent = Node("silent_server", context=ros.context)
    silent.create_service(Trigger, "/steps_test/silent", lambda _req, res: res)
    client = runner.create_client(Trigger, "/steps_test/silent")
    assert ros.spin_until(client.service_is_ready, 5.0)
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    gone = runner.create_timer(0.3, lambda: (gone.cancel(), silent.destroy_node()), clock=steady)
    error = ros.run(runner._service_answer(client, Trigger.Request(), "estimate pose", 30.0),
                    timeout_s=10.0)
    assert isinstance(error, campaign.Fault) and "estimate pose: its server is gone" in str(error)


def test_service_answer_and_a_missing_server(ros) -> None:
    runner = ros.add(Runner(context=ros.context))
    server = ros.node("server")
    server.create_service(Trigger, "/steps_test/ok",
                          lambda _req, res: setattr(res, "success", True) or res)
    client = runner.create_client(Trigger, "/steps_test/ok",
                                  callback_group=ReentrantCallbackGroup())
    answer = ros.run(runner._service_answer(client, Trigger.Request(), "ok", 5.0))
    assert answer.success
    missing = runner.create_client(Trigger, "/steps_test/missing")
    error = ros.run(runner._service_answer(missing, Trigger.Request(), "platform pose", 0.2))
    assert isinstance(error, campaign.Fault) and error.outcome == campaign.FAULT_OUTCOME
    assert "platform pose: not available within 0.2 s" in str(error)


def test_rejected_goal_and_a_result_that_does_not_come_is_canceled(ros) -> None:
    runner = ros.add(Runner(context=ros.context))
    server_node = ros.node("gripper")
    canceled = []

    async def never_finishes(handle):
        while not handle.is_cancel_requested:
            await steps_sleep(server_node, 0.01)
        canceled.append(True)
        handle.canceled()
        return GripperCommand.Result()

    def accept_close_only(goal):
        return GoalResponse.ACCEPT if goal.command == 1 else GoalResponse.REJECT

    ActionServer(server_node, GripperCommand, "/steps_test/gripper", never_finishes,
                 goal_callback=accept_close_only, cancel_callback=lambda _h: CancelResponse.ACCEPT,
                 callback_group=ReentrantCallbackGroup())
    client = ActionClient(runner, GripperCommand, "/steps_test/gripper",
                          callback_group=ReentrantCallbackGroup())
    error = ros.run(runner._action_result(client, GripperCommand.Goal(command=0), "open", 1.0,
                                           goal_timeout_s=5.0, rejected_outcome="hand_failed"))
    assert isinstance(error, Failed) and error.outcome == "hand_failed"
    assert "open: goal rejected" in str(error)
    error = ros.run(runner._action_result(client, GripperCommand.Goal(command=1), "close", 0.3,
                                           goal_timeout_s=5.0))
    assert isinstance(error, Failed) and error.outcome == "timeout"
    assert ros.spin_until(lambda: canceled == [True], 5.0)


async def steps_sleep(node: Node, seconds: float) -> None:
    done = Future()
    timer = node.create_timer(seconds, lambda: done.done() or done.set_result(True))
    try:
        await done
    finally:
        node.destroy_timer(timer)


def test_fresh_waits_for_a_message_stamped_after_the_call(ros) -> None:
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    runner = ros.add(Runner(context=ros.context))

    def state(name: str) -> JointState:
        return JointState(header=Header(stamp=runner.get_clock().now().to_msg()), name=[name])

    latest = [state("old")]
    helper = ros.node("publisher")
    checked = []

    def latest_state() -> JointState:
        checked.append(latest[-1].name[0])
        return latest[-1]

    def arrive(name: str) -> None:
        latest.append(state(name))
        runner._message_arrived()

    # a message stamped now arrives 0.1 s after the wait begins; the older one does not count
    timer = helper.create_timer(0.1, lambda: arrive("new"))
    got = ros.run(runner._fresh(latest_state, "/gripper/state", 5.0))
    helper.destroy_timer(timer)
    assert isinstance(got, JointState) and got.name == ["new"]
    # checked when the wait began and when the message arrived, not on a poll in between
    assert checked == ["old", "new"]
    stale = state("stale")
    error = ros.run(runner._fresh(lambda: stale, "/tactile/state", 0.2))
    assert isinstance(error, Failed) and error.outcome == "timeout"
    assert "no fresh /tactile/state within 0.2 s" in str(error)


class OneAtATime:
    """A fake driver action server: a goal runs until it is canceled (unless `stubborn`), and
    a goal that comes while another runs ends at once, aborted, as the tactile hand's BUSY."""

    def __init__(self, node: Node, name: str, *, stubborn: bool = False) -> None:
        self.node, self.stubborn = node, stubborn
        self.running = 0
        self.ended: list[str] = []
        ActionServer(node, GripperCommand, name, self._execute,
                     cancel_callback=lambda _h: CancelResponse.ACCEPT,
                     callback_group=ReentrantCallbackGroup())

    async def _execute(self, handle) -> GripperCommand.Result:
        if self.running:
            self.ended.append("busy")
            handle.abort()
            return GripperCommand.Result(code=GripperCommand.Result.BUSY)
        self.running += 1
        try:
            while not handle.is_cancel_requested or self.stubborn:
                if handle.request.command == GripperCommand.Goal.OPEN:  # a short command
                    self.ended.append("succeeded")
                    handle.succeed()
                    return GripperCommand.Result(code=GripperCommand.Result.SUCCEEDED)
                await steps_sleep(self.node, 0.01)
            self.ended.append("canceled")
            handle.canceled()
            return GripperCommand.Result(code=GripperCommand.Result.PREEMPTED)
        finally:
            self.running -= 1


def _leave_a_goal_running(ros, name: str) -> Node:
    """A client node (an earlier runner) sends a goal that keeps running, then is destroyed."""
    killed = ros.node("killed_runner")
    client = ActionClient(killed, GripperCommand, name)
    assert ros.spin_until(client.server_is_ready, 5.0)
    sent = client.send_goal_async(GripperCommand.Goal(command=GripperCommand.Goal.CLOSE))
    assert ros.spin_until(sent.done, 5.0) and sent.result().accepted
    ros.executor.remove_node(killed)
    ros.nodes.remove(killed)
    killed.destroy_node()


def test_settle_cancels_a_goal_left_running_so_the_next_goal_is_taken(ros) -> None:
    server = OneAtATime(ros.node("driver"), "/steps_test/hand")
    runner = ros.add(Runner(context=ros.context))
    client = ActionClient(runner, GripperCommand, "/steps_test/hand",
                          callback_group=ReentrantCallbackGroup())
    # nothing running: settles at once, nothing canceled
    assert ros.run(runner._settle_leftover_goals({"hand": client}, 1.0,
                                                  ready_timeout_s=5.0)) is None
    assert server.ended == []
    _leave_a_goal_running(ros, "/steps_test/hand")
    assert ros.spin_until(lambda: server.running == 1, 5.0)
    open_goal = GripperCommand.Goal(command=GripperCommand.Goal.OPEN)
    # unsettled, the next command is BUSY (as the haptic runner's after its kill)
    result = ros.run(runner._action_result(client, open_goal, "open", 2.0, goal_timeout_s=5.0))
    assert result.code == GripperCommand.Result.BUSY
    assert ros.run(runner._settle_leftover_goals({"hand": client}, 2.0,
                                                  ready_timeout_s=5.0)) is None
    assert server.ended == ["busy", "canceled"] and server.running == 0
    result = ros.run(runner._action_result(client, open_goal, "open", 2.0, goal_timeout_s=5.0))
    assert result.code == GripperCommand.Result.SUCCEEDED
    assert server.ended == ["busy", "canceled", "succeeded"]


def test_a_server_that_does_not_settle_fails_the_start_naming_it(ros) -> None:
    server = OneAtATime(ros.node("driver"), "/steps_test/stuck", stubborn=True)
    runner = ros.add(Runner(context=ros.context))
    client = ActionClient(runner, GripperCommand, "/steps_test/stuck",
                          callback_group=ReentrantCallbackGroup())
    _leave_a_goal_running(ros, "/steps_test/stuck")
    assert ros.spin_until(lambda: server.running == 1, 5.0)
    t0 = time.monotonic()
    error = ros.run(runner._settle_leftover_goals({"tactile hand driver": client}, 0.3,
                                                   ready_timeout_s=5.0))
    assert isinstance(error, Failed) and error.outcome == "timeout"
    assert str(error) == ("tactile hand driver: 1 command(s) left running by an earlier runner "
                          "did not end within 0.3 s of their cancel")
    assert 0.3 <= time.monotonic() - t0 < 3.0
    missing = ActionClient(runner, GripperCommand, "/steps_test/missing",
                           callback_group=ReentrantCallbackGroup())
    error = ros.run(runner._settle_leftover_goals({"gripper driver": missing}, 0.3,
                                                   ready_timeout_s=0.2))
    assert isinstance(error, campaign.Fault)
    assert "gripper driver: not available within 0.2 s" in str(error)


def test_settle_waits_for_the_first_clock_before_it_cancels(ros) -> None:
    from rosgraph_msgs.msg import Clock as ClockMsg

    server = OneAtATime(ros.node("driver"), "/steps_test/arm")
    runner = ros.add(Runner(context=ros.context,
                            parameter_overrides=[Parameter("use_sim_time", value=True)]))
    client = ActionClient(runner, GripperCommand, "/steps_test/arm",
                          callback_group=ReentrantCallbackGroup())
    _leave_a_goal_running(ros, "/steps_test/arm")
    assert ros.spin_until(lambda: server.running == 1, 5.0)
    task = ros.executor.create_task(runner._settle_leftover_goals(
        {"arm": client}, 1.0, ready_timeout_s=5.0))
    # sim time reads 0 until /clock: a deadline taken now would expire at the first message
    ros.spin_until(task.done, 0.3)
    assert not task.done() and server.ended == []
    clock = ros.node("sim").create_publisher(ClockMsg, "/clock", 10)
    clock.publish(ClockMsg(clock=Time(sec=100)))
    assert ros.spin_until(task.done, 5.0)
    assert task.result() is None and server.ended == ["canceled"]
    silent = ros.add(Runner(context=ros.context, parameter_overrides=[
        Parameter("use_sim_time", value=True)]))
    error = ros.run(silent._clock_started(0.2))
    assert isinstance(error, Failed) and str(error) == "no /clock within 0.2 s"


def test_a_fault_found_once_is_not_waited_out_again(ros) -> None:
    runner = ros.add(Runner(context=ros.context,
                            parameter_overrides=[Parameter("use_sim_time", value=True)]))
    runner.clock_stall_s = 1.5
    clock = ros.node("sim_clock").create_publisher(RosClock, "/clock", 10)
    clock.publish(RosClock(clock=Time(sec=5)))
    assert ros.spin_until(lambda: runner.get_clock().now().nanoseconds > 0, 5.0)
    t0 = time.monotonic()
    first = ros.run(runner._wait(Future(), 30.0, "lift"), timeout_s=10.0)
    assert isinstance(first, campaign.Fault) and time.monotonic() - t0 >= 1.5
    # the recovery's next wait on the same stopped clock fails at its first check, not after
    # another clock_stall_s (made far longer than the harness's 10 s here)
    runner.clock_stall_s = 60.0
    second = ros.run(runner._sleep(100.0), timeout_s=10.0)
    assert isinstance(second, campaign.Fault) and "the clock stopped" in str(second)
    # a driver server of the stopped simulator, seen before and gone now, is gone at once
    driver = Node("sim_driver", context=ros.context)
    driver.create_service(Trigger, "/sim_driver/poke", lambda _req, res: res)
    client = runner.create_client(Trigger, "/sim_driver/poke")
    assert ros.run(runner._ready(client, "poke", 5.0)) is None
    driver.destroy_node()
    assert ros.spin_until(lambda: not client.service_is_ready(), 5.0)
    t0 = time.monotonic()
    gone = ros.run(runner._ready(client, "poke", 5.0), timeout_s=10.0)
    assert isinstance(gone, campaign.Fault) and "poke: its server is gone" in str(gone)
    assert time.monotonic() - t0 < 1.0  # not clock_stall_s
    # the next trial gives the stopped clock clock_stall_s again to come back: a server of it
    # seen before (and not yet found gone) is waited for that long
    other = runner.create_client(Trigger, "/sim_driver/poke")
    runner._servers_seen.add(id(other))
    runner._new_trial_waits()
    runner.clock_stall_s = 1.0
    t0 = time.monotonic()
    again = ros.run(runner._ready(other, "poke", 5.0), timeout_s=10.0)
    assert isinstance(again, campaign.Fault) and time.monotonic() - t0 >= 1.0
    # once the clock runs again, a wait is a plain wait
    clock.publish(RosClock(clock=Time(sec=6)))
    assert ros.spin_until(lambda: runner.get_clock().now().nanoseconds > 5e9, 5.0)
    fine = Future()
    fine.set_result(3)
    assert ros.run(runner._wait(fine, 1.0, "lift")) == 3
