"""The base class of the cells' nodes: an rclpy Node without rclpy's default QoS-event handlers.

rclpy gives every publisher and subscription two default event handlers (incompatible QoS,
incompatible type) that only log a warning. Each is a waitable that every pass of the executor
adds to its wait set and polls: 62 of the regrasp cell's 66 waitables, and without them the
cell ran 1.2-1.3x faster (docs/benchmarks.md, "Idle stepping"). The warning is not lost for a user:
a QoS mismatch is reported at both ends, so the user's own node, which keeps rclpy's defaults,
still logs it. Nodes that subscribe to other programs' topics with QoS they cannot choose (the
bag recorder) stay plain rclpy Nodes and keep the warnings. Handlers a caller passes are kept.
"""

from __future__ import annotations

from typing import Any

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription


class CellNode(Node):
    """rclpy Node whose publishers and subscriptions get no default QoS-event handlers."""

    def create_publisher(self, *args: Any, event_callbacks: PublisherEventCallbacks | None = None,
                         **kwargs: Any) -> Publisher:
        if event_callbacks is None:
            event_callbacks = PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(*args, event_callbacks=event_callbacks, **kwargs)

    def create_subscription(self, *args: Any,
                            event_callbacks: SubscriptionEventCallbacks | None = None,
                            **kwargs: Any) -> Subscription:
        if event_callbacks is None:
            event_callbacks = SubscriptionEventCallbacks(use_default_callbacks=False)
        return super().create_subscription(*args, event_callbacks=event_callbacks, **kwargs)
