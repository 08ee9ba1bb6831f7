"""bag_replay: publishes a bag's (or a whole campaign's) messages on their recorded topics.

Publishes: every recorded topic (or the `topics` subset) with the QoS it was recorded with, at
the recorded pace scaled by `rate`, or as fast as possible with `rate: 0`, from `start_offset_s`
of recorded time after the first message on, again and again with `loop`. With `clock` it
publishes `/clock` (rosgraph_msgs/msg/Clock) from the recorded times, as `ros2 bag play --clock`
does: every `clock_period_s` (wall) and before each batch of messages, so nodes with
use_sim_time run on the bag's time (a recorded /clock is then not replayed). Serves `~/pause`
and `~/resume` (std_srvs/srv/Trigger; the bag time stands still while paused, and /clock goes on
publishing it); `start_paused` starts paused. Subscribes to nothing. With `exit_when_done` the
node ends its process (and its cell) after the last message.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMessage
from std_srvs.srv import Trigger

from regrasp_cell.bagio.errors import BagReadError
from regrasp_cell.bagio.reader import RawMessage, bag_folders, bag_info, read_raw
from regrasp_cell.bagio.replay import NS_PER_S, ReplayCursor
from regrasp_cell.nodes.bag_recorder import message_class, ns_stamp
from regrasp_cell.ros.main import request_shutdown, run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.services import guarded

CLOCK_TOPIC = "/clock"
CLOCK_QOS = QoSProfile(depth=1)
"""Reliable, volatile, depth 1 (sim_world's /clock QoS): readable by rclpy's best-effort
TimeSource subscription and by reliable ones."""
TICK_S = 0.001
"""Period of the replay timer (wall s): the finest pacing of messages and clock."""


@dataclass(frozen=True)
class ReplayConfig:
    bag: str = param("", "bag folder, or campaign folder (its trials are played in order)")
    rate: float = param(1.0, "pace factor: 1 = as recorded, 2 = twice as fast, 0 = no waiting")
    topics: list[str] = param([], "topics to play; empty plays all")
    wait_for_subscribers: int = param(0, "wait until every topic has this many subscribers")
    wait_timeout_s: float = param(10.0, "longest wait for subscribers (wall s)")
    batch_size: int = param(200, "messages published per timer tick when rate is 0")
    exit_when_done: bool = param(False, "end the process after the last message")
    clock: bool = param(False, "publish /clock from the recorded times (ros2 bag play --clock)")
    clock_period_s: float = param(
        0.025, "wall seconds between /clock messages (40 Hz, as ros2 bag play --clock)")
    start_offset_s: float = param(
        0.0, "recorded seconds after the first message to start from (ros2 bag play "
        "--start-offset); earlier messages are not played")
    loop: bool = param(False, "start again after the last message (ros2 bag play --loop)")
    start_paused: bool = param(False, "start paused; ~/resume starts the replay")

    def __post_init__(self) -> None:
        if self.clock_period_s <= 0:
            raise ValueError(f"parameter 'clock_period_s' must be > 0, got {self.clock_period_s}")
        if self.start_offset_s < 0:
            raise ValueError(f"parameter 'start_offset_s' must be >= 0, got "
                             f"{self.start_offset_s}")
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
        time_bases = set()
        try:
            for folder in bag_folders(self.config.bag):
                try:
                    time_bases.add(bag_info(folder).time_base)
                    self.messages.extend(read_raw(folder, topics))
                except BagReadError as error:
                    self.get_logger().warning(f"skipped: {error}")
        except BagReadError as error:
            raise ValueError(f"parameter 'bag': {error}") from error
        if self.config.clock:
            self.messages = [m for m in self.messages if m.topic != CLOCK_TOPIC]
        self.messages.sort(key=lambda m: m.log_time_ns)
        self.cursor = ReplayCursor(
            [m.log_time_ns for m in self.messages], rate=self.config.rate,
            start_offset_ns=round(self.config.start_offset_s * NS_PER_S),
            loop=self.config.loop, paused=self.config.start_paused)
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
        self._clock_publisher = (
            self.create_publisher(ClockMessage, CLOCK_TOPIC, CLOCK_QOS) if self.config.clock
            else None)
        self._clock_sent_s: float | None = None
        self.create_service(Trigger, "~/pause", guarded(self, self._on_pause))
        self.create_service(Trigger, "~/resume", guarded(self, self._on_resume))
        self.published = 0
        self._wait_started = time.monotonic()
        self._timer = self.create_timer(
            TICK_S, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        bases = ", ".join(sorted(b.value if b else "unrecorded" for b in time_bases))
        self.get_logger().info(
            f"replaying {len(self.messages)} messages on {len(self._topic_publishers)} topics"
            f" (time base {bases or 'none'})"
        )

    @property
    def done(self) -> bool:
        return self.cursor.done

    def _on_pause(self, _: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.cursor.pause(time.monotonic())
        response.success = True
        response.message = f"paused at {self.cursor.bag_time_ns(time.monotonic())} ns"
        return response

    def _on_resume(self, _: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.cursor.resume(time.monotonic())
        response.success = True
        response.message = f"playing from {self.cursor.bag_time_ns(time.monotonic())} ns"
        return response

    def _publish_clock(self, now_s: float, force: bool) -> None:
        """/clock at the bag time, every clock period and before a batch of messages."""
        if self._clock_publisher is None or (
            not force and self._clock_sent_s is not None
            and now_s - self._clock_sent_s < self.config.clock_period_s
        ):
            return
        self._clock_publisher.publish(ClockMessage(clock=ns_stamp(self.cursor.bag_time_ns(now_s))))
        self._clock_sent_s = now_s

    def _subscribers_ready(self) -> bool:
        wanted = self.config.wait_for_subscribers
        if wanted <= 0 or time.monotonic() - self._wait_started > self.config.wait_timeout_s:
            return True
        return all(p.get_subscription_count() >= wanted for p in self._topic_publishers.values())

    def _tick(self) -> None:
        now_s = time.monotonic()
        if not self.cursor.started:
            if not self._subscribers_ready():
                return
            self.cursor.start(now_s)
        due = self.cursor.due(now_s, self.config.batch_size)
        self._publish_clock(now_s, force=bool(due))
        for index in due:
            message = self.messages[index]
            self._topic_publishers[message.topic].publish(message.cdr)
        self.published += len(due)
        if self.done:
            self._timer.cancel()
            self.get_logger().info(f"replay finished: {self.published} messages")
            if self.config.exit_when_done:
                request_shutdown(self)


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: BagReplay(), args)
