"""Bags written by BagWriter read back message for message with rosbags and with mcap."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from regrasp_cell.bagio import BagReadError, BagWriter, QosSpec, TopicSpec, read_bag
from regrasp_cell.bagio.reader import BagInfo, bag_info
from regrasp_cell.bagio.typestore import cell_typestore, leading_stamp_ns, message_definition
from regrasp_cell.bagio.values import Reliability
from regrasp_cell.bagio.writer import TimeBase

CLOUD = TopicSpec("/camera/cloud", "sensor_msgs/msg/PointCloud2", QosSpec(Reliability.BEST_EFFORT))
POSE = TopicSpec("/cube/pose", "geometry_msgs/msg/PoseStamped")
EVENT = TopicSpec("/trial_events", "regrasp_cell_interfaces/msg/TrialEvent")


def make_messages(rng: np.random.Generator, n: int) -> list[tuple[TopicSpec, int, object]]:
    """n messages of each of the three types, as rosbags dataclasses, with increasing stamps."""
    store = cell_typestore()
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    PointField = store.types["sensor_msgs/msg/PointField"]
    PointCloud2 = store.types["sensor_msgs/msg/PointCloud2"]
    Pose = store.types["geometry_msgs/msg/Pose"]
    Point = store.types["geometry_msgs/msg/Point"]
    Quaternion = store.types["geometry_msgs/msg/Quaternion"]
    PoseStamped = store.types["geometry_msgs/msg/PoseStamped"]
    TrialEvent = store.types["regrasp_cell_interfaces/msg/TrialEvent"]
    fields = [PointField(name=a, offset=4 * i, datatype=7, count=1) for i, a in enumerate("xyz")]
    out = []
    for k in range(n):
        t = 1_000_000_000 + k * 10_000_000
        stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
        header = Header(stamp=stamp, frame_id="world")
        points = rng.normal(size=(50, 3)).astype(np.float32)
        cloud = PointCloud2(
            header=header, height=1, width=50, fields=fields, is_bigendian=False,
            point_step=12, row_step=600, data=np.frombuffer(points.tobytes(), np.uint8),
            is_dense=True,
        )
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pose = PoseStamped(
            header=header,
            pose=Pose(position=Point(x=float(k), y=0.5, z=-1.0),
                      orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
        )
        event = TrialEvent(
            stamp=stamp, cell="regrasp", campaign="c", trial_id=k, kind=1, state="PLACE",
            outcome="", reason="entered", seed=k + 7, runner_id="r", sequence=k,
        )
        out += [(CLOUD, t, cloud), (POSE, t + 1, pose), (EVENT, t + 2, event)]
    return out


def write_bag(path: Path, messages: list[tuple[TopicSpec, int, object]]) -> None:
    store = cell_typestore()
    writer = BagWriter(path)
    for spec, t, msg in messages:
        writer.add_topic(spec)
        writer.write(spec.topic, t, store.serialize_cdr(msg, spec.msgtype))
    writer.close(custom_data={"trial_id": "3"})


def as_plain(msg: object) -> object:
    """Field values of a rosbags or mcap_ros2 message as nested plain Python, for comparison."""
    if isinstance(msg, (bytes, bytearray, np.ndarray)):
        return bytes(np.asarray(msg, dtype=np.uint8))
    if isinstance(msg, (list, tuple)):
        return [as_plain(v) for v in msg]
    slots = getattr(msg, "__slots__", None) or getattr(msg, "__dataclass_fields__", None)
    if slots:
        return {name: as_plain(getattr(msg, name)) for name in slots if not name.startswith("_")}
    return msg


@pytest.fixture
def bag(tmp_path: Path) -> tuple[Path, list]:
    messages = make_messages(np.random.default_rng(0), 5)
    path = tmp_path / "bag"
    write_bag(path, messages)
    return path, messages


def test_rosbags_reads_back_every_message(bag: tuple[Path, list]) -> None:
    path, written = bag
    read = read_bag(path)
    assert [(m.topic, m.log_time_ns) for m in read] == [(s.topic, t) for s, t, _ in written]
    for message, (_, _, original) in zip(read, written, strict=True):
        assert as_plain(message.msg) == as_plain(original)


def test_direct_mcap_path_reads_what_anyreader_reads(bag: tuple[Path, list]) -> None:
    from rosbags.highlevel import AnyReader

    from regrasp_cell.bagio.reader import _read_mcap_bag

    path, _ = bag
    fast = _read_mcap_bag(path, None)
    assert fast is not None  # BagWriter's bags take the direct path
    with AnyReader([path], default_typestore=cell_typestore()) as reader:
        slow = [(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages()]
    assert [(m.topic, m.msgtype, m.log_time_ns) for m in fast] == [s[:3] for s in slow]
    assert [as_plain(m.msg) for m in fast] == [as_plain(s[3]) for s in slow]
    only = read_bag(path, [POSE.topic])
    assert [m.topic for m in only] == [POSE.topic] * 5


def test_bag_of_another_storage_goes_through_anyreader(bag: tuple[Path, list]) -> None:
    from regrasp_cell.bagio.reader import _read_mcap_bag

    path, _ = bag
    meta = path / "metadata.yaml"
    info = yaml.safe_load(meta.read_text())
    info["rosbag2_bagfile_information"]["storage_identifier"] = "sqlite3"
    meta.write_text(yaml.safe_dump(info))
    assert _read_mcap_bag(path, None) is None
    with pytest.raises(BagReadError):  # AnyReader finds no sqlite3 database there
        read_bag(path)


def test_mcap_reader_decodes_the_same_messages(bag: tuple[Path, list]) -> None:
    path, written = bag
    (mcap_file,) = path.glob("*.mcap")
    with mcap_file.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
        profile = reader.get_header().profile
    assert profile == "ros2"
    assert len(decoded) == len(written)
    for (schema, channel, message, msg), (spec, t, original) in zip(decoded, written, strict=True):
        assert channel.topic == spec.topic and schema.name == spec.msgtype
        assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
        assert message.log_time == t
        plain = as_plain(original)
        if spec is CLOUD:
            assert bytes(msg.data) == plain["data"]
            assert msg.header.frame_id == "world" and msg.width == 50
        elif spec is POSE:
            assert msg.pose.orientation.w == plain["pose"]["orientation"]["w"]
            assert msg.pose.position.x == plain["pose"]["position"]["x"]
        else:
            assert (msg.trial_id, msg.seed, msg.state) == (
                plain["trial_id"], plain["seed"], plain["state"]
            )


def test_metadata_is_rosbag2_version_9_with_counts_qos_and_type_hashes(bag: tuple[Path, list]):
    path, written = bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["message_count"] == len(written)
    assert info["custom_data"] == {"trial_id": "3"}
    assert [p for p in info["relative_file_paths"]] == [f.name for f in path.glob("*.mcap")]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {name: t["message_count"] for name, t in topics.items()} == {
        CLOUD.topic: 5, POSE.topic: 5, EVENT.topic: 5
    }
    cloud_qos = topics[CLOUD.topic]["topic_metadata"]["offered_qos_profiles"][0]
    assert cloud_qos["reliability"] == "best_effort"
    # Our custom type's hash must be the one rosidl generated for the installed interface.
    generated = Path(sys.prefix) / "share/regrasp_cell_interfaces/msg/TrialEvent.json"
    expected = json.loads(generated.read_text())["type_hashes"][0]["hash_string"]
    assert topics[EVENT.topic]["topic_metadata"]["type_description_hash"] == expected
    assert message_definition(EVENT.msgtype)[1] == expected


@pytest.mark.parametrize(("environment", "time_base", "distro"), [
    (None, TimeBase.SIM, "jazzy"), ("rolling", TimeBase.WALL, "rolling"), (None, None, "jazzy")])
def test_metadata_names_the_recording_distro_and_time_base(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, environment: str | None,
        time_base: TimeBase | None, distro: str) -> None:
    if environment is None:
        monkeypatch.delenv("ROS_DISTRO", raising=False)
    else:
        monkeypatch.setenv("ROS_DISTRO", environment)
    messages = make_messages(np.random.default_rng(2), 2)
    writer = BagWriter(tmp_path / "b", time_base)
    store = cell_typestore()
    for spec, t, msg in messages:
        writer.add_topic(spec)
        writer.write(spec.topic, t, store.serialize_cdr(msg, spec.msgtype))
    writer.close(custom_data={"trial_id": "1"})

    info = yaml.safe_load((tmp_path / "b/metadata.yaml").read_text())
    info = info["rosbag2_bagfile_information"]
    assert info["ros_distro"] == distro
    expected = {"trial_id": "1"} | ({} if time_base is None else {"time_base": time_base.value})
    assert info["custom_data"] == expected
    assert bag_info(tmp_path / "b") == BagInfo(distro, time_base)
    assert len(read_bag(tmp_path / "b")) == len(messages)


def test_leading_stamp_is_read_from_cdr_without_deserializing() -> None:
    store = cell_typestore()
    _, t, pose = make_messages(np.random.default_rng(1), 1)[1]
    cdr = store.serialize_cdr(pose, POSE.msgtype)
    assert leading_stamp_ns(POSE.msgtype, cdr) == t - 1
    assert leading_stamp_ns("std_msgs/msg/String", store.serialize_cdr(
        store.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String")) is None


@pytest.mark.parametrize("keep_fraction", [0.0, 0.5, 0.9])
def test_truncated_bag_is_reported_not_half_read(bag: tuple[Path, list], keep_fraction: float):
    path, _ = bag
    (mcap_file,) = path.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: int(len(data) * keep_fraction)])
    with pytest.raises(BagReadError, match=str(path)):
        read_bag(path)


def test_corrupt_metadata_is_reported(bag: tuple[Path, list]) -> None:
    path, _ = bag
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, mapping")
    with pytest.raises(BagReadError):
        read_bag(path)


def test_missing_bag_is_reported(tmp_path: Path) -> None:
    with pytest.raises(BagReadError, match="nothing"):
        read_bag(tmp_path / "nothing")


def test_writer_refuses_existing_folder_and_type_change(tmp_path: Path) -> None:
    path = tmp_path / "bag"
    writer = BagWriter(path)
    writer.add_topic(POSE)
    writer.add_topic(POSE)
    with pytest.raises(Exception, match="already recorded"):
        writer.add_topic(TopicSpec(POSE.topic, "std_msgs/msg/String"))
    writer.close()
    with pytest.raises(Exception, match="exists"):
        BagWriter(path)


def test_topic_spec_validates_names() -> None:
    with pytest.raises(ValueError, match="msgtype"):
        TopicSpec("/a", "geometry_msgs/PoseStamped")
    with pytest.raises(ValueError, match="absolute"):
        TopicSpec("a", "geometry_msgs/msg/PoseStamped")


# TrialEvent as bags written before events carried their runner's id and sequence hold it
TRIAL_EVENT_BEFORE_RUNNER_ID = """
uint8 TRIAL_STARTED = 0
uint8 STATE_ENTERED = 1
uint8 TRIAL_ENDED = 2
uint8 CAMPAIGN_ENDED = 3
builtin_interfaces/Time stamp
string cell
string campaign
uint64 trial_id
uint8 kind
string state
string outcome
string reason
uint64 seed
"""


def test_a_campaign_recorded_before_events_had_runner_ids_still_reads(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from regrasp_cell.bagio import CampaignRecorder, read_campaign
    from regrasp_cell.bagio import writer as writer_module

    old = get_typestore(Stores.ROS2_JAZZY)
    old.register(get_types_from_msg(TRIAL_EVENT_BEFORE_RUNNER_ID, EVENT.msgtype))
    assert "runner_id" not in old.types[EVENT.msgtype].__dataclass_fields__
    Time = old.types["builtin_interfaces/msg/Time"]
    with monkeypatch.context() as patch:
        patch.setattr(writer_module, "cell_typestore", lambda: old)
        recorder = CampaignRecorder(tmp_path, "old")
        for trial in range(2):
            recorder.begin_trial(trial, 10 * trial, seed=trial)
            for kind, t in ((0, 10 * trial), (2, 10 * trial + 5)):
                event = old.types[EVENT.msgtype](
                    stamp=Time(sec=t, nanosec=0), cell="regrasp", campaign="old",
                    trial_id=trial, kind=kind, state="BEGIN", outcome="grasped", reason="",
                    seed=trial)
                recorder.write(trial, EVENT, t, old.serialize_cdr(event, EVENT.msgtype))
            recorder.end_trial(trial, "grasped", 10 * trial + 5)
    assert "runner_id" in cell_typestore().types[EVENT.msgtype].__dataclass_fields__
    read = read_campaign(tmp_path / "old")
    assert not read.skipped and [t.trial_id for t in read.trials] == [0, 1]
    for trial in read.trials:
        events = [m.msg for m in trial.messages["/trial_events"]]
        assert [(e.trial_id, e.kind, e.seed) for e in events] == [
            (trial.trial_id, 0, trial.trial_id), (trial.trial_id, 2, trial.trial_id)]
        assert not hasattr(events[0], "runner_id")
