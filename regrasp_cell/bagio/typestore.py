"""The rosbags type store of the cell: ROS 2 Jazzy types plus regrasp_cell_interfaces messages."""

from __future__ import annotations

import os
import struct
import sys
from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from regrasp_cell.bagio.errors import BagError

INTERFACE_PACKAGE = "regrasp_cell_interfaces"
_SOURCE_INTERFACES = Path(__file__).resolve().parents[2] / "interfaces" / INTERFACE_PACKAGE


def _interface_msg_dir() -> Path:
    """Folder of the project's .msg files: an installed share/ folder, else the source tree."""
    prefixes = [sys.prefix, *os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    for prefix in prefixes:
        candidate = Path(prefix) / "share" / INTERFACE_PACKAGE / "msg"
        if prefix and candidate.is_dir():
            return candidate
    if (_SOURCE_INTERFACES / "msg").is_dir():
        return _SOURCE_INTERFACES / "msg"
    raise BagError(f"cannot find the .msg files of {INTERFACE_PACKAGE}")


@cache
def cell_typestore() -> Typestore:
    """Jazzy's standard types and every message of regrasp_cell_interfaces, registered once."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(_interface_msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{INTERFACE_PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store


def message_definition(msgtype: str) -> tuple[str, str]:
    """(concatenated ros2msg definition, RIHS01 type hash) of a registered message type."""
    store = cell_typestore()
    if msgtype not in store.fielddefs:
        raise BagError(f"unknown message type {msgtype!r}")
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
    return msgdef, store.hash_rihs01(msgtype)


_STAMPED_FIRST_FIELDS = {"std_msgs/msg/Header", "builtin_interfaces/msg/Time"}


@cache
def has_leading_stamp(msgtype: str) -> bool:
    """True when the type's first field is a Header or a Time, i.e. its CDR starts with a stamp."""
    fields = cell_typestore().fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    first_type = fields[1][0][1]
    return len(first_type) == 2 and first_type[1] in _STAMPED_FIRST_FIELDS


def leading_stamp_ns(msgtype: str, cdr: bytes | memoryview) -> int | None:
    """The header stamp of a serialized message in int ns, read without deserializing it.

    None when the type has no leading stamp or the stamp is zero (unset).
    """
    if not has_leading_stamp(msgtype) or len(cdr) < 12:
        return None
    order = "<" if cdr[1] == 1 else ">"  # CDR encapsulation: 0x0001 little, 0x0000 big endian
    sec, nanosec = struct.unpack_from(f"{order}iI", cdr, 4)
    stamp = sec * 1_000_000_000 + nanosec
    return stamp if stamp > 0 else None
