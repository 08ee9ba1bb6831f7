"""live_view through a WebSocket client, as Foxglove connects: the channels are advertised with
their ROS 2 schemas, and subscribed messages arrive as CDR that decodes with the advertised
schema (and with rclpy) to what the cell published."""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from regrasp_cell_interfaces.msg import TrialEvent
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import PointCloud2

from regrasp_cell.nodes.live_view import LiveView, LiveViewConfig
from regrasp_cell.ros.conversions import cloud_from_points, pose_stamped, stamp_from_ns
from regrasp_cell.ros.qos import EVENT_QOS, SENSOR_QOS
from regrasp_cell.testing.websocket import BINARY, MESSAGE_DATA, TEXT, WebSocketClient

REPO = Path(__file__).resolve().parents[3]
POLL_PASSES = 3000
"""Socket polls (each at most POLL_S) for the demo's events: 30 s at most."""
TOPICS = {"/robot/tool_pose": "geometry_msgs/msg/PoseStamped",
          "/trial_events": "regrasp_cell_interfaces/msg/TrialEvent",
          "/cameras/fused/points": "sensor_msgs/msg/PointCloud2"}


@pytest.fixture
def live(ros):
    node = ros.add(LiveView(context=ros.context, parameter_overrides=[
        Parameter("port", value=0),
        Parameter("topics", value=[f"{t}:{m}" for t, m in TOPICS.items()])]))
    client = WebSocketClient(node.server.port)
    yield node, client
    client.close()


def test_a_client_gets_the_cells_messages_decoded_with_their_ros2_schemas(ros, live) -> None:
    node, client = live
    texts: list[dict] = []
    binaries: list[bytes] = []

    def received(condition) -> bool:
        """Spin the cell and read the socket until `condition()` holds."""
        def check() -> bool:
            for opcode, payload in client.poll():
                if opcode == TEXT:
                    texts.append(json.loads(payload))
                elif opcode == BINARY:
                    binaries.append(payload)
            return condition()
        return ros.spin_until(check)

    def advertised() -> dict[str, dict]:
        return {c["topic"]: c for t in texts if t["op"] == "advertise" for c in t["channels"]}

    assert received(lambda: set(advertised()) == set(TOPICS))
    assert texts[0]["op"] == "serverInfo" and texts[0]["name"] == "regrasp_cell"
    channels = advertised()
    for topic, msgtype in TOPICS.items():
        assert (channels[topic]["schemaName"], channels[topic]["schemaEncoding"],
                channels[topic]["encoding"]) == (msgtype, "ros2msg", "cdr")
    subscription = {topic: k + 1 for k, topic in enumerate(TOPICS)}
    client.send_text(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": subscription[t], "channelId": channels[t]["id"]} for t in TOPICS]}))
    assert ros.spin_until(lambda: all(node.viewers.topics.get(t) == 1 for t in TOPICS))

    cell = ros.node("cell")
    publishers = {"/robot/tool_pose": cell.create_publisher(PoseStamped, "/robot/tool_pose",
                                                            SENSOR_QOS),
                  "/trial_events": cell.create_publisher(TrialEvent, "/trial_events", EVENT_QOS),
                  "/cameras/fused/points": cell.create_publisher(
                      PointCloud2, "/cameras/fused/points", EVENT_QOS)}
    assert ros.spin_until(lambda: all(p.get_subscription_count() == 1
                                      for p in publishers.values()))
    rng = np.random.default_rng(7)
    T = np.eye(4)
    T[:3, 3] = rng.normal(size=3)
    t_ns = 12_000_000_123
    sent = {"/robot/tool_pose": pose_stamped(T, "world", stamp_from_ns(t_ns)),
            "/trial_events": TrialEvent(stamp=stamp_from_ns(t_ns + 1), campaign="c",
                                        trial_id=3, kind=TrialEvent.TRIAL_STARTED, cell="x"),
            "/cameras/fused/points": cloud_from_points(rng.normal(size=(50, 3)), "world",
                                                       stamp_from_ns(t_ns + 2))}
    for topic, message in sent.items():
        publishers[topic].publish(message)
    assert received(lambda: len(binaries) == len(TOPICS))

    by_subscription = {}
    for frame in binaries:
        assert frame[0] == MESSAGE_DATA
        sub_id, log_time_ns = struct.unpack_from("<IQ", frame, 1)
        by_subscription[sub_id] = (log_time_ns, frame[13:])
    for k, (topic, message) in enumerate(sent.items()):
        log_time_ns, cdr = by_subscription[subscription[topic]]
        assert log_time_ns == t_ns + k  # the header stamp, not the wall clock
        assert deserialize_message(cdr, type(message)) == message
        # as Foxglove decodes it: with the advertised schema only
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(channels[topic]["schema"], TOPICS[topic]))
        decoded = store.deserialize_cdr(cdr, TOPICS[topic])
        if topic == "/trial_events":
            assert (decoded.trial_id, decoded.campaign, decoded.kind) == (3, "c", 0)
        elif topic == "/robot/tool_pose":
            position = decoded.pose.position
            np.testing.assert_array_equal([position.x, position.y, position.z], T[:3, 3])
        else:
            assert (decoded.width, decoded.header.frame_id) == (50, "world")
            assert bytes(decoded.data) == bytes(message.data)


def test_bad_topics_and_ports_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="topics"):
        LiveViewConfig(topics=["/x:not_a_type"])
    with pytest.raises(ValueError, match="port"):
        LiveViewConfig(port=70000)


def test_the_default_topics_are_every_cells_view() -> None:
    topics = {e.split(":")[0] for e in LiveViewConfig().topics}
    assert {"/cameras/fused/points", "/pose_estimator/estimates", "/sim/ground_truth",
            "/robot/tool_pose", "/trial_events", "/regrasp/status"} <= topics


@pytest.mark.timeout(90)
def test_cell_with_foxglove_streams_its_trial_events(tmp_path: Path, venv_bin: Path) -> None:
    """`cell demo --foxglove` as a lab starts it: the live view's port is in the log, a client
    subscribes to /trial_events and decodes the demo campaign's events; SIGINT ends it with 0."""
    command = [str(venv_bin / "cell"), "demo", "--foxglove", "--set", "live_view.port=0"]
    for key, value in {"bag_recorder.bag_root": tmp_path, "demo_campaign.bag_root": tmp_path,
                       "demo_campaign.trials": 400, "demo_campaign.trial_period_s": 0.05,
                       "demo_campaign.show_progress": "false"}.items():
        command += ["--set", f"{key}={value}"]
    cell = subprocess.Popen(command, env={**os.environ, "PYTHONPATH": str(REPO)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        port = None
        for line in cell.stderr:  # the log line names the port; the cell stops on its own later
            if found := re.search(r"live view of \d+ topics on ws://127\.0\.0\.1:(\d+)", line):
                port = int(found.group(1))
                break
        assert port is not None, "no live view line in the log"
        client = WebSocketClient(port)
        events: list[TrialEvent] = []
        channel = None
        for _ in range(POLL_PASSES):
            for opcode, payload in client.poll():
                if opcode == TEXT and (message := json.loads(payload))["op"] == "advertise":
                    channel = next((c for c in message["channels"]
                                    if c["topic"] == "/trial_events"), channel)
                    if channel is not None:
                        client.send_text(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": 1, "channelId": channel["id"]}]}))
                elif opcode == BINARY and payload[0] == MESSAGE_DATA:
                    events.append(deserialize_message(payload[13:], TrialEvent))
            if len(events) >= 3:
                break
        client.close()
        assert channel is not None
        assert channel["schemaName"] == "regrasp_cell_interfaces/msg/TrialEvent"
        assert len(events) >= 3 and {e.campaign for e in events} == {"demo"}
        cell.send_signal(signal.SIGINT)
        assert cell.wait(timeout=30) == 0
    finally:
        if cell.poll() is None:
            cell.kill()
            cell.wait()
