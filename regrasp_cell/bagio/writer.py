"""One rosbag2 bag (metadata.yaml version 9, MCAP storage) written from serialized CDR messages."""

from __future__ import annotations

import os
from enum import StrEnum
from pathlib import Path
from types import TracebackType

import yaml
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
_INFINITE = QosTime(0x7FFFFFFF, 0xFFFFFFFF)


RECORDED_DISTRO = "jazzy"
"""The ROS 2 distribution a bag says it was recorded under when ROS_DISTRO is not set."""
METADATA_FILE = "metadata.yaml"
_BAG_INFO = "rosbag2_bagfile_information"
TIME_BASE_KEY = "time_base"
"""custom_data key of the time base a bag's times were taken in."""


class TimeBase(StrEnum):
    """The clock a bag's log times come from: the simulator's /clock or the wall clock."""

    SIM = "sim"
    WALL = "wall"


def recorded_distro() -> str:
    """The distribution a bag records: ROS_DISTRO as a ROS 2 install sets it, else Jazzy."""
    return os.environ.get("ROS_DISTRO") or RECORDED_DISTRO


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
    metadata.yaml and syncs the files to disk; `custom_data` goes into metadata.yaml too, with
    the `time_base` the log times were taken in when it is given, and `ros_distro` says the
    distribution recorded under (`recorded_distro`), not the library that wrote the file.
    """

    def __init__(self, path: Path | str, time_base: TimeBase | None = None) -> None:
        self.path = Path(path)
        self.time_base = time_base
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
        custom = dict(custom_data or {})
        if self.time_base is not None:
            custom[TIME_BASE_KEY] = self.time_base.value
        for key, value in custom.items():
            self._writer.set_custom_data(key, str(value))
        self._writer.close()
        _set_distro(self.path / METADATA_FILE, recorded_distro())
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


def _set_distro(metadata: Path, distro: str) -> None:
    """Replace the `ros_distro` rosbags writes (its own name) with the recording distribution;
    the file is replaced whole, as rosbags writes it."""
    document = yaml.safe_load(metadata.read_text())
    document[_BAG_INFO]["ros_distro"] = distro
    staged = metadata.with_suffix(".yaml.tmp")
    staged.write_text(yaml.safe_dump(document, default_flow_style=False, sort_keys=False))
    staged.replace(metadata)
