"""CellExecutor: the simulator ticks only when no callback of the process is ready, and (with
sim_world's tick_on_demand) only while simulated time is awaited, never for wall-clock waits."""

from __future__ import annotations

import time

import pytest
import yaml
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import GetObjectPoses
from rosgraph_msgs.msg import Clock as ClockMsg

from regrasp_cell.nodes.sim_world import CLOCK_QOS, SimWorldNode
from regrasp_cell.ros.conversions import stamp_from_ns

pytestmark = pytest.mark.ros

FAKE_TICK_NS = 100_000_000


class FakeWorld(Node):
    """Idle work like sim_world's with tick_on_demand: a tick advances /clock by FAKE_TICK_NS
    when simulated time is awaited; `tick_wall_s` of sleep stands in for a loaded machine."""

    def __init__(self, context) -> None:
        super().__init__("fake_world", context=context)
        self.tick_wall_s = 0.0
        self.ticks = 0
        self._clock = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS)

    def on_idle(self, awaited: bool) -> float | None:
        if not awaited:
            return None
        self.ticks += 1
        time.sleep(self.tick_wall_s)
        self._clock.publish(ClockMsg(clock=stamp_from_ns(self.ticks * FAKE_TICK_NS)))
        return 0.0


def sim_node(ros, name: str) -> Node:
    return ros.add(Node(name, context=ros.context,
                        parameter_overrides=[Parameter("use_sim_time", value=True)]))


def ticks_of_a_sim_sleep(ros, world: FakeWorld, waiter: Node, sleep_s: float) -> int:
    """Ticks until a one-shot timer of `sleep_s` on the waiter's (simulated) clock fires."""
    start, fired_at = world.ticks, []
    timer = waiter.create_timer(sleep_s, lambda: fired_at.append(world.ticks))
    assert ros.spin_until(lambda: bool(fired_at), 20)
    waiter.destroy_timer(timer)
    return fired_at[0] - start


def test_sim_time_passes_only_while_awaited_and_its_ticks_do_not_depend_on_wall_time(ros):
    world = ros.add(FakeWorld(ros.context))
    waiter = sim_node(ros, "waiter")
    wall_fired: list[float] = []
    # wall-clock timers fire between the ticks, as the cells' status and recorder timers do
    waiter.create_timer(0.005, lambda: wall_fired.append(time.monotonic()),
                        clock=Clock(clock_type=ClockType.STEADY_TIME))
    assert ros.spin_until(lambda: len(wall_fired) >= 20, 10)
    assert world.ticks == 0  # only wall-clock waits: the world held still
    fast = ticks_of_a_sim_sleep(ros, world, waiter, 1.0)
    world.tick_wall_s = 0.02  # a slow machine: 20 ms of wall time per tick
    fired_before = len(wall_fired)
    slow = ticks_of_a_sim_sleep(ros, world, waiter, 1.0)
    assert len(wall_fired) > fired_before + 5  # wall timer passes between the slow ticks
    assert slow == fast >= 1_000_000_000 // FAKE_TICK_NS
    ros.spin_until(lambda: False, 0.2)
    assert world.ticks == 2 * fast  # the sleeps are over: no more ticks


def test_clock_readers_elsewhere_make_sim_time_pass_whenever_idle(ros):
    from regrasp_cell.ros.executor import CellExecutor

    world = ros.add(FakeWorld(ros.context))
    executor: CellExecutor = ros.executor
    assert not executor.sim_time_awaited()
    other = ros.node("other_process")  # own node, but not on this executor: unseen waits
    ros.executor.remove_node(other)
    other.create_subscription(ClockMsg, "/clock", lambda _msg: None, CLOCK_QOS)
    assert ros.spin_until(lambda: world.ticks > 10, 10)


def make_world(ros, **values) -> SimWorldNode:
    values.setdefault("scene", yaml.safe_dump({"cameras": [], "cubes": {"count": 1}}))
    overrides = [Parameter("use_sim_time", value=True)] + [
        Parameter(k, value=v) for k, v in values.items()]
    return ros.add(SimWorldNode(context=ros.context, parameter_overrides=overrides))


def sim_ns_of_calls(ros, world: SimWorldNode, calls: int = 5) -> list[int]:
    """Simulated ns each service round trip to the world took, while the caller has a
    timeout pending on the simulated clock (as the runners' calls do)."""
    helper = sim_node(ros, "helper")
    helper.create_timer(3600.0, lambda: None)  # a pending sim-clock timeout: time is awaited
    client = helper.create_client(GetObjectPoses, "/sim_world/get_object_poses")
    assert ros.spin_until(client.service_is_ready, 10)
    took = []
    for _ in range(calls):
        start = world.physics.time_ns
        future = client.call_async(GetObjectPoses.Request(names=["cube_0"]))
        assert ros.spin_until(future.done, 10) and future.result().success
        took.append(world.physics.time_ns - start)
    return took


def test_a_service_round_trip_in_the_process_takes_no_simulated_time(ros):
    world = make_world(ros, steps_per_tick=24)
    assert sim_ns_of_calls(ros, world) == [0] * 5


def test_on_a_timer_every_round_trip_lets_the_world_run_on(ros):
    world = make_world(ros, steps_per_tick=24, step_when_idle=False)
    assert min(sim_ns_of_calls(ros, world)) >= 100_000_000  # at least one tick of 24 steps


def test_sim_world_holds_still_until_sim_time_is_awaited(ros):
    world = make_world(ros, steps_per_tick=24)
    ros.spin_until(lambda: False, 0.3)
    assert world.physics.time_ns == 0
    fired = []
    sim_node(ros, "waiter").create_timer(0.5, lambda: fired.append(world.physics.time_ns))
    assert ros.spin_until(lambda: bool(fired), 10)
    assert 500_000_000 <= fired[0] < 500_000_000 + 2 * 24 * 1_000_000_000 // 240


def test_without_tick_on_demand_sim_world_ticks_whenever_idle(ros):
    world = make_world(ros, steps_per_tick=24, tick_on_demand=False)
    assert ros.spin_until(lambda: world.physics.time_ns >= 1_000_000_000, 10)


def test_an_always_ready_timer_does_not_stop_the_simulated_clock(ros):
    world = make_world(ros, steps_per_tick=24)
    sim_node(ros, "waiter").create_timer(3600.0, lambda: None)
    busy = ros.node("busy")
    fired = []
    busy.create_timer(0.0, lambda: fired.append(1))
    start = world.physics.time_ns
    assert ros.spin_until(lambda: world.physics.time_ns - start >= 1_000_000_000, 20)
    assert len(fired) > 100


def test_step_when_idle_refuses_a_tick_period(ros):
    with pytest.raises(ValueError, match="tick_period_s"):
        make_world(ros, tick_period_s=0.01)
