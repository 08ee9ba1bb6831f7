"""live_view: streams a running cell to Foxglove over a WebSocket on localhost.

Subscribes: each entry of `topics` (raw CDR, best effort and volatile, which every publisher's
QoS serves). Publishes nothing on ROS. Serves a Foxglove WebSocket (`host`:`port`, the
foxglove-sdk server) with one channel per topic: schema encoding `ros2msg` (the type's
definition, as the bags carry it), message encoding `cdr`, so Foxglove decodes the messages
with their ROS 2 schemas. A message's log time is its header stamp (the cell's simulated time
under use_sim_time), else the node clock. `cell CELL --foxglove` adds this node to a cell;
open Foxglove, "Open connection", `ws://localhost:8765`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import foxglove
from foxglove.websocket import ChannelView, Client
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from regrasp_cell.bagio.typestore import leading_stamp_ns, message_definition
from regrasp_cell.bagio.values import TopicSpec
from regrasp_cell.nodes.bag_recorder import message_class
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
LIVE_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
"""Matches every publisher (reliable or not, latched or not); a live view may lose a sample."""
DEFAULT_TOPICS = [
    "/cameras/fused/points:sensor_msgs/msg/PointCloud2",
    "/pose_estimator/estimates:regrasp_cell_interfaces/msg/PoseEstimate",
    "/sim/ground_truth:regrasp_cell_interfaces/msg/ObjectPoses",
    "/robot/tool_pose:geometry_msgs/msg/PoseStamped",
    "/trial_events:regrasp_cell_interfaces/msg/TrialEvent",
    "/regrasp/status:regrasp_cell_interfaces/msg/CellStatus",
    "/grasp_drop/status:regrasp_cell_interfaces/msg/CellStatus",
    "/haptic/status:regrasp_cell_interfaces/msg/CellStatus",
    "/expert/status:regrasp_cell_interfaces/msg/CellStatus",
]
"""The fused clouds, estimated and true poses, tool pose, trial events and every runner's
status."""


def topic_specs(entries: list[str]) -> list[TopicSpec]:
    """`name:pkg/msg/Type` entries as topic specs; ValueError naming a malformed one."""
    specs = []
    for entry in entries:
        name, _, msgtype = entry.partition(":")
        try:
            specs.append(TopicSpec(name, msgtype))
        except ValueError as error:
            raise ValueError(f"parameter 'topics': {entry!r}: {error}") from None
    return specs


@dataclass(frozen=True)
class LiveViewConfig:
    topics: list[str] = param(DEFAULT_TOPICS, "topics to stream, each 'name:pkg/msg/Type'")
    host: str = param("127.0.0.1", "address the WebSocket listens on (localhost only by default)")
    port: int = param(8765, "WebSocket port (Foxglove's default; 0 = any free port)")

    def __post_init__(self) -> None:
        topic_specs(self.topics)
        if not 0 <= self.port <= 65535:
            raise ValueError(f"parameter 'port' must be in 0..65535, got {self.port}")


class Subscriptions:
    """The Foxglove server's listener: which topics clients subscribe to (called from the
    server's thread), so a lab sees in the log that its view is connected."""

    def __init__(self, node: CellNode) -> None:
        self._node = node
        self.topics: dict[str, int] = {}  # topic -> clients subscribed

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.topics[channel.topic] = self.topics.get(channel.topic, 0) + 1
        self._node.get_logger().info(f"a Foxglove client subscribed to {channel.topic}")

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.topics[channel.topic] = max(0, self.topics.get(channel.topic, 0) - 1)


class LiveView(CellNode):
    """Forwards the CDR of the configured topics to Foxglove channels."""

    config_type = LiveViewConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("live_view", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.foxglove_context = foxglove.Context()
        self.channels: dict[str, foxglove.Channel] = {}
        for spec in topic_specs(self.config.topics):
            definition, _ = message_definition(spec.msgtype)
            self.channels[spec.topic] = foxglove.Channel(
                spec.topic, message_encoding=MESSAGE_ENCODING, context=self.foxglove_context,
                schema=foxglove.Schema(name=spec.msgtype, encoding=SCHEMA_ENCODING,
                                       data=definition.encode()))
            self.create_subscription(
                message_class(spec.msgtype), spec.topic,
                lambda data, s=spec: self._forward(s, data), LIVE_QOS, raw=True)
        self.viewers = Subscriptions(self)
        self.server = foxglove.start_server(
            name="regrasp_cell", host=self.config.host, port=self.config.port,
            context=self.foxglove_context, server_listener=self.viewers)
        self.get_logger().info(
            f"live view of {len(self.channels)} topics on ws://{self.config.host}:"
            f"{self.server.port}")

    def _forward(self, spec: TopicSpec, data: bytes) -> None:
        log_time_ns = leading_stamp_ns(spec.msgtype, data) or self.get_clock().now().nanoseconds
        self.channels[spec.topic].log(data, log_time=log_time_ns)

    def destroy_node(self) -> None:
        self.server.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: LiveView(), args)
