"""CellExecutor: the simulator ticks only when no callback of the process is ready."""

from __future__ import annotations

import pytest
import yaml
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import GetObjectPoses

from regrasp_cell.nodes.sim_world import SimWorldNode

pytestmark = pytest.mark.ros


def make_world(ros, **values) -> SimWorldNode:
    values.setdefault("scene", yaml.safe_dump({"cameras": [], "cubes": {"count": 1}}))
    overrides = [Parameter("use_sim_time", value=True)] + [
        Parameter(k, value=v) for k, v in values.items()]
    return ros.add(SimWorldNode(context=ros.context, parameter_overrides=overrides))


def sim_ns_of_calls(ros, world: SimWorldNode, calls: int = 5) -> list[int]:
    """Simulated ns each service round trip to the world took."""
    helper = ros.node("helper")
    client = helper.create_client(GetObjectPoses, "/sim_world/get_object_poses")
    assert ros.spin_until(client.service_is_ready, 10)
    took = []
    for _ in range(calls):
        start = world.world.time_ns
        future = client.call_async(GetObjectPoses.Request(names=["cube_0"]))
        assert ros.spin_until(future.done, 10) and future.result().success
        took.append(world.world.time_ns - start)
    return took


def test_a_service_round_trip_in_the_process_takes_no_simulated_time(ros):
    world = make_world(ros, steps_per_tick=24)
    assert sim_ns_of_calls(ros, world) == [0] * 5


def test_on_a_timer_every_round_trip_lets_the_world_run_on(ros):
    world = make_world(ros, steps_per_tick=24, step_when_idle=False)
    assert min(sim_ns_of_calls(ros, world)) >= 100_000_000  # at least one tick of 24 steps


def test_an_always_ready_timer_does_not_stop_the_simulated_clock(ros):
    world = make_world(ros, steps_per_tick=24)
    busy = ros.node("busy")
    fired = []
    busy.create_timer(0.0, lambda: fired.append(1))
    start = world.world.time_ns
    assert ros.spin_until(lambda: world.world.time_ns - start >= 1_000_000_000, 20)
    assert len(fired) > 100


def test_step_when_idle_refuses_a_tick_period(ros):
    with pytest.raises(ValueError, match="tick_period_s"):
        make_world(ros, tick_period_s=0.01)
