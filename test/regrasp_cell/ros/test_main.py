"""The nodes of one process on sim time share one /clock subscription (ros.main)."""

from __future__ import annotations

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from regrasp_cell.ros.conversions import stamp_from_ns
from regrasp_cell.ros.main import share_clock_subscription

pytestmark = pytest.mark.ros


def clock_subscriptions(nodes) -> int:
    return sum(1 for n in nodes for s in n.subscriptions if s.topic_name == "/clock")


def test_sim_time_nodes_share_one_clock_subscription_and_all_follow_it(ros) -> None:
    sim = [ros.add(Node(f"sim_{k}", context=ros.context,
                        parameter_overrides=[Parameter("use_sim_time", value=True)]))
           for k in range(3)]
    wall = ros.add(Node("wall", context=ros.context))
    assert clock_subscriptions([*sim, wall]) == 3
    assert share_clock_subscription([*sim, wall]) == 2
    assert clock_subscriptions([*sim, wall]) == 1
    publisher = ros.node("sim").create_publisher(Clock, "/clock", QoSProfile(depth=1))
    fired: list[int] = []
    for t_ns in (5_000_000_000, 7_000_000_000):
        publisher.publish(Clock(clock=stamp_from_ns(t_ns)))
        assert ros.spin_until(
            lambda t=t_ns: all(n.get_clock().now().nanoseconds == t for n in sim), 5)
        if not fired:
            # a sim-time timer of a node whose own subscription is gone runs on the shared clock
            sim[2].create_timer(0.5, lambda: fired.append(sim[2].get_clock().now().nanoseconds))
    assert ros.spin_until(lambda: bool(fired), 5)
    assert fired[0] == 7_000_000_000
    assert wall.get_clock().now().nanoseconds > 1_000_000_000_000_000_000  # still wall time
    assert share_clock_subscription([wall]) == 0
