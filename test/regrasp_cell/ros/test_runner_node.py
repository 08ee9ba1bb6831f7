"""The runner node base's event stamps on a simulated clock that restarts."""

from __future__ import annotations

import pytest
from builtin_interfaces.msg import Time
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as RosClock

from regrasp_cell.ros.conversions import ns_from_stamp
from regrasp_cell.ros.runner_node import RunnerNode

pytestmark = pytest.mark.ros

S = 10**9


def test_trial_stamps_follow_a_clock_that_went_back_at_the_next_trial_start(ros) -> None:
    runner = ros.add(RunnerNode("stamp_runner", context=ros.context,
                                parameter_overrides=[Parameter("use_sim_time", value=True)]))
    clock = ros.node("sim_clock").create_publisher(RosClock, "/clock", 10)

    def tick(sec: int) -> None:
        clock.publish(RosClock(clock=Time(sec=sec)))
        assert ros.spin_until(lambda: runner.get_clock().now().nanoseconds == sec * S, 5.0)

    tick(50)
    assert [ns_from_stamp(runner.event_stamp()) for _ in range(2)] == [50 * S, 50 * S + 1]
    tick(2)  # the simulator restarted
    # within a trial the stamps stay ordered; the next trial starts on the new clock
    assert ns_from_stamp(runner.event_stamp()) == 50 * S + 2
    assert ns_from_stamp(runner.event_stamp(opens_trial=True)) == 2 * S
    assert ns_from_stamp(runner.event_stamp()) == 2 * S + 1
    tick(3)
    assert ns_from_stamp(runner.event_stamp(opens_trial=True)) == 3 * S
    # a clock that only stood still between a trial's end and the next start is not taken
    # back: the next start stays after the end
    assert ns_from_stamp(runner.event_stamp()) == 3 * S + 1
    assert ns_from_stamp(runner.event_stamp(opens_trial=True)) == 3 * S + 2
