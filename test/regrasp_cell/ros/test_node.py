"""CellNode: no default QoS-event handlers on its endpoints; a mismatch is still reported by
the other end."""

from __future__ import annotations

import pytest
from rclpy.event_handler import EventHandler, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from regrasp_cell.ros.node import CellNode

pytestmark = pytest.mark.ros


def event_handlers(node: Node) -> int:
    return sum(isinstance(w, EventHandler) for w in node.waitables)


def test_cell_node_endpoints_have_no_default_event_handlers(ros):
    plain = ros.add(Node("plain", context=ros.context))
    cell = ros.add(CellNode("cell", context=ros.context))
    base_plain, base_cell = event_handlers(plain), event_handlers(cell)
    for node in (plain, cell):
        node.create_publisher(String, "/a", 10)
        node.create_subscription(String, "/b", lambda _: None, 10)
    assert event_handlers(plain) - base_plain >= 4  # rclpy's defaults: two per endpoint
    assert event_handlers(cell) == base_cell == 0  # its /parameter_events publisher has none
    seen = []
    cell.create_subscription(String, "/c", lambda _: None, 10,
                             event_callbacks=SubscriptionEventCallbacks(matched=seen.append))
    # a caller's own callbacks are used as given: its `matched` plus rclpy's two defaults
    assert event_handlers(cell) == 3


def test_a_qos_mismatch_with_a_cell_node_is_reported_by_the_other_end(ros):
    cell = ros.add(CellNode("cell", context=ros.context))
    user = ros.add(Node("user", context=ros.context))
    cell.create_publisher(String, "/mismatch",
                          QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    incompatible = []
    user.create_subscription(
        String, "/mismatch", lambda _: None,
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
        event_callbacks=SubscriptionEventCallbacks(incompatible_qos=incompatible.append),
    )
    assert ros.spin_until(lambda: bool(incompatible), 10)
    assert incompatible[-1].total_count >= 1
