"""Reading bags and campaigns back: typed messages and trial records for offline fitting."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from regrasp_cell.bagio.boundary import inside
from regrasp_cell.bagio.campaign import INDEX_FILE, SHARDS_FILE, campaign_index
from regrasp_cell.bagio.errors import BagBoundaryError, BagReadError
from regrasp_cell.bagio.typestore import cell_typestore
from regrasp_cell.bagio.writer import METADATA_FILE, TIME_BASE_KEY, TimeBase

_YamlLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


@dataclass(frozen=True)
class BagMessage:
    """One decoded message; `msg` is a rosbags dataclass with the ROS field names."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any


def read_bag(path: Path | str, topics: Iterable[str] | None = None) -> list[BagMessage]:
    """All messages of one bag in log-time order, decoded; BagReadError if it is unreadable.

    The whole bag is read before returning so that a truncated bag fails here, not halfway
    through the caller's loop. Bags of MCAP files with ros2msg schemas (what BagWriter writes)
    are read directly with the mcap reader (`_read_mcap_bag`); others through rosbags'
    AnyReader.
    """
    path = Path(path)
    wanted = set(topics) if topics is not None else None
    try:
        fast = _read_mcap_bag(path, wanted)
        if fast is not None:
            return fast
        with AnyReader([path], default_typestore=cell_typestore()) as reader:
            connections = [
                c for c in reader.connections if wanted is None or c.topic in wanted
            ]
            return [
                BagMessage(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages(connections=connections)
            ]
    except Exception as error:  # rosbags raises many kinds on damaged files: report them all
        raise BagReadError(f"{path}: {type(error).__name__}: {error}") from error


def _read_mcap_bag(path: Path, wanted: set[str] | None) -> list[BagMessage] | None:
    """The bag's messages read straight from its MCAP files, or None when it has other storage
    or schemas. Written by hand because rosbags' AnyReader spends about 0.3 s per bag parsing
    metadata.yaml and every topic's QoS with a pure-Python YAML parser and rebuilding a type
    store from the bag's definitions: here metadata.yaml is parsed with libyaml, the schemas
    of a campaign's bags (all the same) build one cached type store, and only the wanted
    channels are decoded."""
    with (path / "metadata.yaml").open("rb") as stream:
        info = yaml.load(stream, Loader=_YamlLoader)["rosbag2_bagfile_information"]
    if info.get("storage_identifier") != "mcap" or info.get("compression_mode"):
        return None
    messages: list[BagMessage] = []
    for name in info["relative_file_paths"]:
        with (path / name).open("rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            if summary is None:
                raise BagReadError(f"{path / name}: no MCAP summary (truncated?)")
            schemas = {c.id: summary.schemas[c.schema_id] for c in summary.channels.values()
                       if wanted is None or c.topic in wanted}
            if any(s.encoding != "ros2msg" for s in schemas.values()):
                return None
            store = _bag_typestore(frozenset((s.name, s.data) for s in schemas.values()))
            for schema, channel, message in reader.iter_messages(
                    topics=None if wanted is None else sorted(wanted), log_time_order=True):
                messages.append(BagMessage(
                    channel.topic, schema.name, message.log_time,
                    store.deserialize_cdr(message.data, schema.name)))
    if len(info["relative_file_paths"]) > 1:
        messages.sort(key=lambda m: m.log_time_ns)
    return messages


@lru_cache(maxsize=64)
def _bag_typestore(schemas: frozenset[tuple[str, bytes]]) -> Typestore:
    """A type store of a bag's own message definitions (as AnyReader builds it)."""
    types = {}
    for name, data in schemas:
        types.update(get_types_from_msg(data.decode(), name))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store


@dataclass(frozen=True)
class TrialRecord:
    """A recorded trial: its index entry and its messages grouped by topic."""

    trial_id: int
    outcome: str
    seed: int
    bag: Path
    messages: dict[str, list[BagMessage]]

    def first(self, topic: str) -> Any | None:
        """The first decoded message on `topic`, or None when the trial has none."""
        found = self.messages.get(topic)
        return found[0].msg if found else None


@dataclass
class CampaignRead:
    """The readable trials of a campaign (by trial id) and a note per skipped bag."""

    trials: list[TrialRecord] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


def read_campaign(
    folder: Path | str,
    topics: Iterable[str] | None = None,
    on_skip: Callable[[str], None] | None = None,
) -> CampaignRead:
    """Read every indexed trial of a campaign folder; corrupt or missing bags are skipped.

    Each skipped bag gets a note in `skipped` (and is passed to `on_skip`, e.g. a logger).
    So is an index entry whose bag leads outside the folder (an absolute or `..` path, a
    symlinked trial folder, see `bagio.boundary`): it is not read. The folder itself is taken
    as given; callers holding a bag root get it from `campaign_folder`.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise BagReadError(f"{folder}: no such campaign folder")
    index, problems = campaign_index(folder)
    result = CampaignRead(skipped=list(problems))
    topic_list = list(topics) if topics is not None else None
    for trial_id in sorted(index):
        shard, entry = index[trial_id]
        try:
            bag = inside(shard, entry.bag, f"trial {trial_id}: bag")
            messages = read_bag(bag, topic_list)
        except (BagReadError, BagBoundaryError) as error:
            result.skipped.append(str(error))
            continue
        grouped: dict[str, list[BagMessage]] = {}
        for message in messages:
            grouped.setdefault(message.topic, []).append(message)
        result.trials.append(TrialRecord(trial_id, entry.outcome, entry.seed, bag, grouped))
    if on_skip is not None:
        for note in result.skipped:
            on_skip(note)
    return result


def iter_campaigns(root: Path | str) -> Iterator[Path]:
    """Campaign folders (those holding an index or a shard plan) directly under a bag root; a
    child that resolves outside the root (a symlink) is left out."""
    base = Path(root).resolve()
    for child in sorted(base.iterdir()):
        if child.resolve().parent == base and any(
                (child / name).exists() for name in (INDEX_FILE, SHARDS_FILE)):
            yield child


@dataclass(frozen=True)
class RawMessage:
    """One serialized message with the QoS its topic was recorded with (rosbag2 metadata)."""

    topic: str
    msgtype: str
    log_time_ns: int
    cdr: bytes
    reliability: str
    durability: str


def read_raw(path: Path | str, topics: Iterable[str] | None = None) -> list[RawMessage]:
    """All serialized messages of one bag in log-time order, for replay."""
    path = Path(path)
    wanted = set(topics) if topics is not None else None
    try:
        with AnyReader([path], default_typestore=cell_typestore()) as reader:
            connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
            qos = {}
            for c in connections:
                offered = getattr(c.ext, "offered_qos_profiles", None) or []
                first = offered[0] if offered and not isinstance(offered, str) else None
                qos[c.id] = (
                    first.reliability.name.lower() if first else "reliable",
                    first.durability.name.lower() if first else "volatile",
                )
            return [
                RawMessage(c.topic, c.msgtype, t, bytes(raw), *qos[c.id])
                for c, t, raw in reader.messages(connections=connections)
            ]
    except Exception as error:  # rosbags raises many kinds on damaged files: report them all
        raise BagReadError(f"{path}: {type(error).__name__}: {error}") from error


@dataclass(frozen=True)
class BagInfo:
    """What metadata.yaml says of a bag's origin: the ROS 2 distribution it was recorded under
    and the time base of its log times (None for a bag that does not say)."""

    ros_distro: str
    time_base: TimeBase | None


def bag_info(path: Path | str) -> BagInfo:
    """The origin of one bag, from its metadata.yaml; BagReadError when it is unreadable."""
    metadata = Path(path) / METADATA_FILE
    try:
        with metadata.open("rb") as stream:
            info = yaml.load(stream, Loader=_YamlLoader)["rosbag2_bagfile_information"]
        base = (info.get("custom_data") or {}).get(TIME_BASE_KEY)
        return BagInfo(str(info.get("ros_distro", "")), None if base is None else TimeBase(base))
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as error:
        raise BagReadError(f"{metadata}: {type(error).__name__}: {error}") from error


def bag_folders(path: Path | str) -> list[Path]:
    """The bags at `path`: the bag itself, or a campaign's indexed bags in trial order.

    An index entry leading outside the campaign folder is refused (BagBoundaryError)."""
    path = Path(path)
    if (path / METADATA_FILE).exists():
        return [path]
    index, _ = campaign_index(path)
    if not index:
        raise BagReadError(f"{path}: neither a bag (metadata.yaml) nor a campaign (index.jsonl)")
    return [inside(index[t][0], index[t][1].bag, f"trial {t}: bag") for t in sorted(index)]


MAX_SKIPPED_IN_ANSWER = 5
"""How many skipped bags a service answer names (the log names every one)."""


def skipped_note(skipped: list[str]) -> str:
    """A fit answer's account of the bags it skipped: which and why, the first few of them."""
    if not skipped:
        return ""
    more = len(skipped) - MAX_SKIPPED_IN_ANSWER
    return (f"; skipped {len(skipped)} bags: " + "; ".join(skipped[:MAX_SKIPPED_IN_ANSWER])
            + (f"; and {more} more (in the log)" if more > 0 else ""))
