"""Reading recorded trial bags back (offline refits and reports) against rosbags' AnyReader.

Writes a campaign-shaped set of trial bags with the project's BagWriter (per bag: a trial
record, FSM events, 100 joint states and tool poses, 20 gripper states, 2 clouds of 2000
points: about the mix of a regrasp trial), then reads every bag fully and, as the reports do,
only its trial-record topic. Ours: `regrasp_cell.bagio.read_bag` (MCAP read directly, one
cached type store per schema set); anchor: rosbags' AnyReader opening each bag with the cell's
type store and deserializing the same messages. Process CPU time per bag, best of 3 runs.

Figures: `bag_read_ms_per_bag` (all topics), `bag_read_trials_topic_ms_per_bag` (one topic).
Run: .venv/bin/python bench/bag_read.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosbags.highlevel import AnyReader

from regrasp_cell.bagio import BagWriter, QosSpec, TopicSpec, read_bag
from regrasp_cell.bagio.typestore import cell_typestore
from regrasp_cell.bagio.values import Reliability

TOPICS = {
    "event": TopicSpec("/trial_events", "regrasp_cell_interfaces/msg/TrialEvent"),
    "joints": TopicSpec("/joint_states", "sensor_msgs/msg/JointState",
                        QosSpec(Reliability.BEST_EFFORT)),
    "tool": TopicSpec("/robot/tool_pose", "geometry_msgs/msg/PoseStamped",
                      QosSpec(Reliability.BEST_EFFORT)),
    "gripper": TopicSpec("/gripper/state", "regrasp_cell_interfaces/msg/GripperState"),
    "cloud": TopicSpec("/camera/cloud", "sensor_msgs/msg/PointCloud2",
                       QosSpec(Reliability.BEST_EFFORT)),
}
RECORD_TOPIC = TOPICS["event"].topic


def write_trial_bag(path: Path, rng: np.random.Generator, trial: int) -> None:
    store = cell_typestore()
    T = store.types
    writer = BagWriter(path)
    for spec in TOPICS.values():
        writer.add_topic(spec)

    def put(key: str, t: int, msg: object) -> None:
        writer.write(TOPICS[key].topic, t, store.serialize_cdr(msg, TOPICS[key].msgtype))

    def header(t: int) -> object:
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9),
            frame_id="world")

    t0 = 10**9 * (10 + 20 * trial)
    for k in range(100):
        t = t0 + k * 10**8
        put("joints", t, T["sensor_msgs/msg/JointState"](
            header=header(t), name=[f"panda_joint{j}" for j in range(1, 8)],
            position=rng.normal(size=7), velocity=rng.normal(size=7), effort=rng.normal(size=7)))
        put("tool", t + 1, T["geometry_msgs/msg/PoseStamped"](
            header=header(t), pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.5, y=0.0, z=0.2),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=1.0, z=0.0, w=0.0))))
        if k % 5 == 0:
            put("gripper", t + 2, T["regrasp_cell_interfaces/msg/GripperState"](
                header=header(t), gap_m=0.05, effort=20.0, object_held=True, busy=False))
        if k % 10 == 0:
            put("event", t + 3, T["regrasp_cell_interfaces/msg/TrialEvent"](
                stamp=header(t).stamp, cell="regrasp", campaign="bench", trial_id=trial,
                kind=1, state=f"S{k}", outcome="", reason="entered", seed=trial,
                runner_id="bench", sequence=k))
    fields = [T["sensor_msgs/msg/PointField"](name=a, offset=4 * i, datatype=7, count=1)
              for i, a in enumerate("xyz")]
    for k in range(2):
        points = rng.normal(size=(2000, 3)).astype(np.float32)
        put("cloud", t0 + k * 10**9 + 5, T["sensor_msgs/msg/PointCloud2"](
            header=header(t0), height=1, width=2000, fields=fields, is_bigendian=False,
            point_step=12, row_step=24000, data=np.frombuffer(points.tobytes(), np.uint8),
            is_dense=True))
    writer.close(custom_data={"trial_id": str(trial)})


def anchor_read(path: Path, topics: list[str] | None) -> list:
    with AnyReader([path], default_typestore=cell_typestore()) as reader:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        return [reader.deserialize(raw, c.msgtype)
                for c, _, raw in reader.messages(connections=connections)]


def per_bag_ms(read, bags: list[Path], topics: list[str] | None) -> float:
    best = float("inf")
    for _ in range(3):
        start = time.process_time()
        for bag in bags:
            read(bag, topics)
        best = min(best, time.process_time() - start)
    return 1000.0 * best / len(bags)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--bags", type=int, default=None)
    args = parser.parse_args()
    n = args.bags or (30 if args.quick else 200)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as root:
        bags = [Path(root) / f"trial_{k:06d}" for k in range(n)]
        for k, bag in enumerate(bags):
            write_trial_bag(bag, rng, k)
        counts = {len(read_bag(bag)) for bag in bags}
        assert counts == {len(anchor_read(bags[0], None))}, counts
        figures = []
        for name, topics in (("bag_read_ms_per_bag", None),
                             ("bag_read_trials_topic_ms_per_bag", [RECORD_TOPIC])):
            ours = per_bag_ms(read_bag, bags, topics)
            anchor = per_bag_ms(anchor_read, bags, topics)
            figures.append({"figure": name, "ours": round(ours, 2), "anchor": round(anchor, 2),
                            "unit": "ms", "ratio": round(anchor / ours, 1),
                            "anchor_name": "rosbags AnyReader"})
    print(f"{n} bags of {counts.pop()} messages", file=sys.stderr)
    for figure in figures:
        print(json.dumps(figure))


if __name__ == "__main__":
    main()
