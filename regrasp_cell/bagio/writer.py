"""One rosbag2 bag (metadata.yaml version 9, MCAP storage) written from serialized CDR messages."""

from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError

from regrasp_cell.bagio.errors import BagWriteError
from regrasp_cell.bagio.typestore import cell_typestore
from regrasp_cell.bagio.values import Durability, QosSpec, Reliability, TopicSpec

_RELIABILITY = {
    Reliability.RELIABLE: QosReliability.RELIABLE,
    Reliability.BEST_EFFORT: QosReliability.BEST_EFFORT,
}
_DURABILITY = {
    Durability.VOLATILE: QosDurability.VOLATILE,
    Durability.TRANSIENT_LOCAL: QosDurability.TRANSIENT_LOCAL,
}
_ZERO = QosTime(0, 0)
_INFINITE = QosTime(0x7FFFFFFF, 0xFFFFFFFF)


def rosbag_qos(spec: QosSpec) -> Qos:
    """The rosbags QoS record of an offered QoS; deadline and lifespan infinite, as in rclpy."""
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=spec.depth,
        reliability=_RELIABILITY[spec.reliability],
        durability=_DURABILITY[spec.durability],
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


def fsync_folder(path: Path) -> None:
    """Sync every file directly in `path` and the folder itself (so a rename of it is durable)."""
    for file in path.iterdir():
        with file.open("rb") as handle:
            os.fsync(handle.fileno())
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class BagWriter:
    """Writes serialized messages into a new rosbag2 directory with MCAP storage.

    The directory must not exist. Topics are declared once with `add_topic`; `write` takes the
    CDR bytes (as rclpy serializes them) and a log time in int nanoseconds. `close` writes
    metadata.yaml and syncs the files to disk; `custom_data` goes into metadata.yaml too.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections: dict[str, object] = {}
        self._specs: dict[str, TopicSpec] = {}
        self.message_count = 0
        try:
            self._writer.open()
        except WriterError as error:
            raise BagWriteError(str(error)) from error

    @property
    def topics(self) -> dict[str, TopicSpec]:
        return dict(self._specs)

    def add_topic(self, spec: TopicSpec) -> None:
        """Declare a topic; declaring the same spec again is a no-op, a different type an error."""
        known = self._specs.get(spec.topic)
        if known is not None:
            if known.msgtype != spec.msgtype:
                raise BagWriteError(
                    f"topic {spec.topic} already recorded as {known.msgtype}, not {spec.msgtype}"
                )
            return
        try:
            connection = self._writer.add_connection(
                spec.topic,
                spec.msgtype,
                typestore=cell_typestore(),
                offered_qos_profiles=[rosbag_qos(spec.qos)],
            )
        except (WriterError, KeyError) as error:
            raise BagWriteError(f"cannot record {spec.topic} as {spec.msgtype}: {error}") from error
        self._connections[spec.topic] = connection
        self._specs[spec.topic] = spec

    def write(self, topic: str, log_time_ns: int, cdr: bytes | memoryview) -> None:
        """Append one serialized message of a declared topic."""
        connection = self._connections.get(topic)
        if connection is None:
            raise BagWriteError(f"topic {topic} was not declared with add_topic")
        self._writer.write(connection, int(log_time_ns), cdr)
        self.message_count += 1

    def close(self, custom_data: dict[str, str] | None = None) -> None:
        """Finish the MCAP file, write metadata.yaml and sync both to disk."""
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, str(value))
        self._writer.close()
        fsync_folder(self.path)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
