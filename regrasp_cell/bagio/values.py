"""Dependency-free value types shared by the bag writer, reader and the recorder node."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Reliability(Enum):
    RELIABLE = "reliable"
    BEST_EFFORT = "best_effort"


class Durability(Enum):
    VOLATILE = "volatile"
    TRANSIENT_LOCAL = "transient_local"


@dataclass(frozen=True)
class QosSpec:
    """The QoS a topic was offered with, as rosbag2 records it in metadata.yaml."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    depth: int = 10


@dataclass(frozen=True)
class TopicSpec:
    """A recorded topic: name, ROS type name (`pkg/msg/Type`) and offered QoS."""

    topic: str
    msgtype: str
    qos: QosSpec = QosSpec()

    def __post_init__(self) -> None:
        parts = self.msgtype.split("/")
        if len(parts) != 3 or parts[1] != "msg" or not all(parts):
            raise ValueError(f"msgtype must look like 'pkg/msg/Type', got {self.msgtype!r}")
        if not self.topic.startswith("/"):
            raise ValueError(f"topic must be absolute (start with '/'), got {self.topic!r}")
