"""bag_replay: publishes a bag's (or a whole campaign's) messages on their recorded topics.

Publishes: every recorded topic (or the `topics` subset) with the QoS it was recorded with, at
the recorded pace scaled by `rate`, or as fast as possible with `rate: 0`. Subscribes and serves
nothing. With `exit_when_done` the node ends its process (and its cell) after the last message.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from regrasp_cell.bagio.errors import BagReadError
from regrasp_cell.bagio.reader import RawMessage, bag_folders, read_raw
from regrasp_cell.nodes.bag_recorder import message_class
from regrasp_cell.ros.main import request_shutdown, run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param


@dataclass(frozen=True)
class ReplayConfig:
    bag: str = param("", "bag folder, or campaign folder (its trials are played in order)")
    rate: float = param(1.0, "pace factor: 1 = as recorded, 2 = twice as fast, 0 = no waiting")
    topics: list[str] = param([], "topics to play; empty plays all")
    wait_for_subscribers: int = param(0, "wait until every topic has this many subscribers")
    wait_timeout_s: float = param(10.0, "longest wait for subscribers (wall s)")
    batch_size: int = param(200, "messages published per timer tick when rate is 0")
    exit_when_done: bool = param(False, "end the process after the last message")

    def __post_init__(self) -> None:
        if not self.bag:
            raise ValueError("parameter 'bag' must name a bag or campaign folder")
        if self.rate < 0:
            raise ValueError(f"parameter 'rate' must be >= 0, got {self.rate}")
        if self.batch_size < 1:
            raise ValueError(f"parameter 'batch_size' must be >= 1, got {self.batch_size}")


class BagReplay(CellNode):
    """Plays recorded messages back onto their topics."""

    config_type = ReplayConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("bag_replay", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        topics = self.config.topics or None
        self.messages: list[RawMessage] = []
        try:
            for folder in bag_folders(self.config.bag):
                try:
                    self.messages.extend(read_raw(folder, topics))
                except BagReadError as error:
                    self.get_logger().warning(f"skipped: {error}")
        except BagReadError as error:
            raise ValueError(f"parameter 'bag': {error}") from error
        self.messages.sort(key=lambda m: m.log_time_ns)
        self._topic_publishers: dict[str, Any] = {}
        for message in self.messages:
            if message.topic not in self._topic_publishers:
                qos = QoSProfile(depth=1000)
                if message.reliability == "best_effort":
                    qos.reliability = ReliabilityPolicy.BEST_EFFORT
                if message.durability == "transient_local":
                    qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
                self._topic_publishers[message.topic] = self.create_publisher(
                    message_class(message.msgtype), message.topic, qos
                )
        self.published = 0
        self._next = 0
        self._started_at: float | None = None
        self._wait_started = time.monotonic()
        self._timer = self.create_timer(
            0.001, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.get_logger().info(
            f"replaying {len(self.messages)} messages on {len(self._topic_publishers)} topics"
        )

    @property
    def done(self) -> bool:
        return self._next >= len(self.messages)

    def _subscribers_ready(self) -> bool:
        wanted = self.config.wait_for_subscribers
        if wanted <= 0 or time.monotonic() - self._wait_started > self.config.wait_timeout_s:
            return True
        return all(p.get_subscription_count() >= wanted for p in self._topic_publishers.values())

    def _tick(self) -> None:
        if self._started_at is None:
            if not self._subscribers_ready():
                return
            self._started_at = time.monotonic()
        if not self.done:
            first_ns = self.messages[0].log_time_ns
            if self.config.rate == 0:
                end = min(len(self.messages), self._next + self.config.batch_size)
            else:
                elapsed_ns = (time.monotonic() - self._started_at) * 1e9 * self.config.rate
                end = self._next
                while end < len(self.messages) and (
                    self.messages[end].log_time_ns - first_ns <= elapsed_ns
                ):
                    end += 1
            for message in self.messages[self._next : end]:
                self._topic_publishers[message.topic].publish(message.cdr)
            self.published += end - self._next
            self._next = end
        if self.done:
            self._timer.cancel()
            self.get_logger().info(f"replay finished: {self.published} messages")
            if self.config.exit_when_done:
                request_shutdown(self)


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: BagReplay(), args)
