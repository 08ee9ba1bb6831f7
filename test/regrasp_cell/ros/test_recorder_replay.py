"""bag_recorder and bag_replay through ROS: record trials, read them back, replay and compare."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from regrasp_cell_interfaces.msg import TrialEvent
from regrasp_cell_interfaces.srv import GetCampaignIndex
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from regrasp_cell.bagio import read_campaign
from regrasp_cell.bagio.reader import BagInfo, bag_info
from regrasp_cell.bagio.writer import TimeBase
from regrasp_cell.nodes.bag_recorder import BagRecorder
from regrasp_cell.nodes.bag_replay import BagReplay
from regrasp_cell.ros.conversions import (
    cloud_from_points,
    points_from_cloud,
    pose_stamped,
    stamp_from_ns,
)
from regrasp_cell.ros.qos import EVENT_QOS, SENSOR_QOS

N_PER_TRIAL = 4
TRIALS = 2


def recorder_node(ros, bag_root: Path, *, use_sim_time: bool = False) -> BagRecorder:
    return ros.add(
        BagRecorder(
            context=ros.context,
            parameter_overrides=[
                Parameter("use_sim_time", value=use_sim_time),
                Parameter("bag_root", value=str(bag_root)),
                Parameter(
                    "topics",
                    value=["/cam/cloud:sensor_msgs/msg/PointCloud2", "/cube/pose"],
                ),
                Parameter("close_delay_s", value=0.2),
            ],
        )
    )


def publish_campaign(ros, recorder: BagRecorder) -> list[tuple[PointCloud2, PoseStamped]]:
    """Publish TRIALS trials of N_PER_TRIAL clouds and poses each; return what was sent."""
    node = ros.node("runner")
    events = node.create_publisher(TrialEvent, "/trial_events", EVENT_QOS)
    clouds = node.create_publisher(PointCloud2, "/cam/cloud", EVENT_QOS)
    poses = node.create_publisher(PoseStamped, "/cube/pose", EVENT_QOS)
    assert ros.spin_until(
        lambda: recorder.recording("/cam/cloud") is not None
        and recorder.recording("/cube/pose") is not None
        and all(p.get_subscription_count() > 0 for p in (events, clouds, poses))
    )
    rng = np.random.default_rng(3)
    sent = []
    t_ns = 5_000_000_000
    for trial in range(TRIALS):
        events.publish(
            TrialEvent(stamp=stamp_from_ns(t_ns), campaign="rt", trial_id=trial, seed=trial,
                       kind=TrialEvent.TRIAL_STARTED, cell="test")
        )
        for _ in range(N_PER_TRIAL):
            t_ns += 1_000_000
            T = np.eye(4)
            T[:3, 3] = rng.normal(size=3)
            cloud = cloud_from_points(rng.normal(size=(64, 3)), "world", stamp_from_ns(t_ns))
            pose = pose_stamped(T, "world", stamp_from_ns(t_ns))
            clouds.publish(cloud)
            poses.publish(pose)
            sent.append((cloud, pose))
            ros.executor.spin_once(timeout_sec=0)
        t_ns += 1_000_000
        events.publish(
            TrialEvent(stamp=stamp_from_ns(t_ns), campaign="rt", trial_id=trial,
                       kind=TrialEvent.TRIAL_ENDED, outcome="grasped", cell="test")
        )
        t_ns += 1_000_000
    assert ros.spin_until(lambda: len(recorder.router.finished) == TRIALS, timeout_s=10)
    return sent


def test_record_then_read_back_and_replay(ros, tmp_path: Path) -> None:
    recorder = recorder_node(ros, tmp_path)
    sent = publish_campaign(ros, recorder)

    read = read_campaign(tmp_path / "rt")
    assert [t.trial_id for t in read.trials] == list(range(TRIALS))
    assert bag_info(read.trials[0].bag) == BagInfo("jazzy", TimeBase.WALL)
    for trial in read.trials:
        assert len(trial.messages["/cam/cloud"]) == N_PER_TRIAL
        assert len(trial.messages["/cube/pose"]) == N_PER_TRIAL
        kinds = [m.msg.kind for m in trial.messages["/trial_events"]]
        assert kinds == [TrialEvent.TRIAL_STARTED, TrialEvent.TRIAL_ENDED]
    recorded_clouds = [m for t in read.trials for m in t.messages["/cam/cloud"]]
    for message, (cloud, _) in zip(recorded_clouds, sent, strict=True):
        assert bytes(message.msg.data) == bytes(cloud.data)

    # The recorder answers index queries, and names a bad campaign field.
    client = ros.node("asker").create_client(GetCampaignIndex, "/bag_recorder/get_index")
    answer = ros.call(client, GetCampaignIndex.Request(campaign="rt"))
    assert answer.success and answer.next_trial_id == TRIALS
    assert [e.trial_id for e in answer.trials] == list(range(TRIALS))
    bad = ros.call(client, GetCampaignIndex.Request(campaign="../etc"))
    assert not bad.success and "campaign" in bad.message

    # Replay as fast as possible onto the same topics; a subscriber sees every message again.
    received: dict[str, list] = {"/cam/cloud": [], "/cube/pose": []}
    listener = ros.node("listener")
    listener.create_subscription(
        PointCloud2, "/cam/cloud", lambda m: received["/cam/cloud"].append(m), EVENT_QOS
    )
    listener.create_subscription(
        PoseStamped, "/cube/pose", lambda m: received["/cube/pose"].append(m), EVENT_QOS
    )
    replay = ros.add(
        BagReplay(
            context=ros.context,
            parameter_overrides=[
                Parameter("bag", value=str(tmp_path / "rt")),
                Parameter("rate", value=0.0),
                Parameter("topics", value=["/cam/cloud", "/cube/pose"]),
                Parameter("wait_for_subscribers", value=1),
            ],
        )
    )
    total = TRIALS * N_PER_TRIAL
    assert ros.spin_until(
        lambda: len(received["/cam/cloud"]) == total and len(received["/cube/pose"]) == total
    )
    assert replay.done and replay.published == 2 * total
    for got, (cloud, _) in zip(received["/cam/cloud"], sent, strict=True):
        assert got.header == cloud.header
        np.testing.assert_array_equal(points_from_cloud(got), points_from_cloud(cloud))
    for got, (_, pose) in zip(received["/cube/pose"], sent, strict=True):
        assert got == pose


def test_recorded_cdr_decodes_with_rclpy(ros, tmp_path: Path) -> None:
    recorder = recorder_node(ros, tmp_path)
    sent = publish_campaign(ros, recorder)
    from regrasp_cell.bagio.reader import read_raw

    raw = read_raw(tmp_path / "rt" / "trial_000000", ["/cube/pose"])
    decoded = [deserialize_message(m.cdr, PoseStamped) for m in raw]
    assert decoded == [pose for _, pose in sent[:N_PER_TRIAL]]


def test_replay_paces_by_recorded_time(ros, tmp_path: Path) -> None:
    """At rate 1 the replay of 3 trials spanning 12 ms is not published all in one tick."""
    recorder = recorder_node(ros, tmp_path)
    publish_campaign(ros, recorder)
    replay = ros.add(
        BagReplay(
            context=ros.context,
            parameter_overrides=[
                Parameter("bag", value=str(tmp_path / "rt" / "trial_000000")),
                Parameter("rate", value=0.001),  # 1000x slower: 6 ms of bag take 6 s
            ],
        )
    )
    ros.spin_until(lambda: replay.published > 0, timeout_s=5)
    assert 0 < replay.published < len(replay.messages)


def test_a_replayed_trial_drives_a_node_on_sim_time(ros, tmp_path: Path, monkeypatch) -> None:
    """Replay with /clock, started paused: a node on sim time stands at the trial's start until
    ~/resume, then its sim-time timer runs through the trial's recorded times and its clock
    ends at the last recorded message."""
    monkeypatch.delenv("ROS_DISTRO", raising=False)
    recorder = recorder_node(ros, tmp_path, use_sim_time=True)
    publish_campaign(ros, recorder)
    trial = tmp_path / "rt" / "trial_000000"
    assert bag_info(trial) == BagInfo("jazzy", TimeBase.SIM)
    entry = read_campaign(tmp_path / "rt").trials[0].messages
    times = sorted(m.log_time_ns for ms in entry.values() for m in ms)

    sim_node = ros.add(Node("on_sim_time", context=ros.context,
                            parameter_overrides=[Parameter("use_sim_time", value=True)]))
    assert sim_node.get_clock().clock_type == ClockType.ROS_TIME
    ticks: list[int] = []
    sim_node.create_timer(0.001, lambda: ticks.append(sim_node.get_clock().now().nanoseconds))
    poses: list[PoseStamped] = []
    sim_node.create_subscription(PoseStamped, "/cube/pose", poses.append, EVENT_QOS)
    replay = ros.add(BagReplay(context=ros.context, parameter_overrides=[
        Parameter("bag", value=str(trial)), Parameter("rate", value=0.1),
        Parameter("clock", value=True), Parameter("clock_period_s", value=0.005),
        Parameter("start_paused", value=True), Parameter("wait_for_subscribers", value=1)]))

    def sim_now() -> int:
        return sim_node.get_clock().now().nanoseconds

    assert ros.spin_until(lambda: sim_now() == times[0])
    assert replay.published == 0 and not ticks  # paused: the clock stands at the start
    client = ros.node("operator").create_client(Trigger, "/bag_replay/resume")
    assert ros.call(client, Trigger.Request()).success
    assert ros.spin_until(lambda: replay.done)
    assert ros.spin_until(lambda: sim_now() == times[-1] and len(poses) == N_PER_TRIAL)
    assert replay.published == len(times)
    # a 1 ms sim-time timer over the trial's 5 recorded ms: it fired on bag time, not wall time
    assert len(ticks) >= 3
    assert all(times[0] <= t <= times[-1] for t in ticks) and ticks == sorted(ticks)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ([Parameter("bag", value="")], "bag"),
        ([Parameter("bag", value="/nonexistent"), Parameter("rate", value=-1.0)], "rate"),
        ([Parameter("bag", value="/nonexistent")], "bag"),
        ([Parameter("bag", value="/x"), Parameter("clock_period_s", value=0.0)], "clock_period_s"),
        ([Parameter("bag", value="/x"), Parameter("start_offset_s", value=-1.0)],
         "start_offset_s"),
    ],
)
def test_replay_rejects_bad_parameters(ros, overrides, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        BagReplay(context=ros.context, parameter_overrides=overrides)


def test_recorder_follows_a_best_effort_publisher(ros, tmp_path: Path) -> None:
    from regrasp_cell.bagio.values import Reliability

    recorder = recorder_node(ros, tmp_path)
    ros.node("camera").create_publisher(PointCloud2, "/cam/cloud", SENSOR_QOS)
    assert ros.spin_until(lambda: recorder.recording("/cam/cloud") is not None)
    assert recorder.recording("/cam/cloud").qos.reliability == Reliability.BEST_EFFORT
    assert recorder.recording("/cube/pose") is None


def test_the_index_answer_includes_a_trial_the_last_recorder_did_not_index(ros, tmp_path: Path):
    """A kill between closing a trial's bag and appending its index line: the next recorder's
    first index answer already holds that trial (a restarted runner resumes after it)."""
    from regrasp_cell.bagio import CampaignRecorder, TopicSpec
    from regrasp_cell.bagio.campaign import INDEX_FILE

    note = TopicSpec("/note", "std_msgs/msg/String")
    previous = CampaignRecorder(tmp_path, "killed")
    for trial in range(3):
        previous.begin_trial(trial, start_ns=trial * 100)
        previous.write(trial, note, trial * 100 + 1, b"\x00\x01\x00\x00\x02\x00\x00\x00x\x00")
        previous.end_trial(trial, "e_p", end_ns=trial * 100 + 99)
    index = tmp_path / "killed" / INDEX_FILE
    index.write_text("".join(index.read_text().splitlines(keepends=True)[:2]))  # lost line 3

    recorder_node(ros, tmp_path)
    client = ros.node("asker").create_client(GetCampaignIndex, "/bag_recorder/get_index")
    answer = ros.call(client, GetCampaignIndex.Request(campaign="killed"))
    assert answer.success and answer.next_trial_id == 3
    assert [(e.trial_id, e.outcome) for e in answer.trials] == [(i, "e_p") for i in range(3)]
    assert len(index.read_text().splitlines()) == 3  # and it is indexed on disk again
    missing = ros.call(client, GetCampaignIndex.Request(campaign="never_recorded"))
    assert missing.success and missing.next_trial_id == 0 and not missing.trials
    assert not (tmp_path / "never_recorded").exists()  # asking creates no folder


def test_the_recorder_records_the_runner_that_asked_and_checks_its_trials(
        ros, tmp_path: Path) -> None:
    recorder = recorder_node(ros, tmp_path)
    node = ros.node("runners")
    events = node.create_publisher(TrialEvent, "/trial_events", EVENT_QOS)
    client = node.create_client(GetCampaignIndex, "/bag_recorder/get_index")
    assert ros.spin_until(lambda: events.get_subscription_count() > 0)
    assert ros.call(client, GetCampaignIndex.Request(campaign="g", runner_id="mine")).success
    sequence = iter(range(100))

    def publish(runner_id: str, trial_id: int, kind: int, t_ns: int, number: int | None = None
                ) -> None:
        events.publish(TrialEvent(
            stamp=stamp_from_ns(t_ns), campaign="g", trial_id=trial_id, kind=kind,
            outcome="grasped", cell="test", runner_id=runner_id,
            sequence=next(sequence) if number is None else number))

    def check(trial_id: int, number: int, runner_id: str = "mine") -> GetCampaignIndex.Response:
        return ros.call(client, GetCampaignIndex.Request(
            campaign="g", runner_id=runner_id, check=True, trial_id=trial_id, sequence=number))

    assert check(0, 0).behind  # no event of "mine" handled yet
    publish("mine", 0, TrialEvent.TRIAL_STARTED, 1_000)
    publish("intruder", 7, TrialEvent.TRIAL_STARTED, 1_500, number=5)
    publish("", 8, TrialEvent.TRIAL_STARTED, 1_600, number=6)
    publish("mine", 0, TrialEvent.TRIAL_STARTED, 1_700, number=0)  # a replay of #0
    publish("mine", 0, TrialEvent.TRIAL_ENDED, 2_000)
    assert ros.spin_until(lambda: recorder.gate.handled(1))
    answer = check(0, 1)  # ended: its bag closing, or already indexed
    assert answer.success and not answer.behind
    assert [e.trial_id for e in answer.trials] + list(answer.pending_trial_ids) == [0]
    assert ros.spin_until(lambda: 0 in recorder.router.campaign("g").index)
    answer = check(0, 1)
    assert [e.trial_id for e in answer.trials] == [0] and not answer.pending_trial_ids
    lost = check(1, 1)
    assert lost.success and not lost.trials and not lost.pending_trial_ids
    foreign = check(0, 1, runner_id="intruder")
    assert not foreign.success and "runner mine" in foreign.message
    read = read_campaign(tmp_path / "g")
    assert [t.trial_id for t in read.trials] == [0]
    assert [(m.msg.kind, m.msg.runner_id, m.msg.sequence)
            for m in read.trials[0].messages["/trial_events"]] == [
        (TrialEvent.TRIAL_STARTED, "mine", 0), (TrialEvent.TRIAL_ENDED, "mine", 1)]
    # a restarted runner's handshake moves the binding to its new id
    assert ros.call(client, GetCampaignIndex.Request(campaign="g", runner_id="next")).success
    assert recorder.gate.binds("next") and not recorder.gate.binds("mine")


def test_storage_that_refuses_a_write_is_answered_not_raised(
        ros, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Root ignores a read-only folder (tests run as root here): the bag writer's open raises
    the OSError a read-only file system gives."""
    import errno
    import os

    from regrasp_cell.bagio import campaign as campaign_module

    recorder = recorder_node(ros, tmp_path)
    node = ros.node("runner")
    events = node.create_publisher(TrialEvent, "/trial_events", EVENT_QOS)
    client = node.create_client(GetCampaignIndex, "/bag_recorder/get_index")
    assert ros.spin_until(lambda: events.get_subscription_count() > 0)
    assert ros.call(client, GetCampaignIndex.Request(campaign="ro", runner_id="r")).success
    bag = str(tmp_path / "ro" / "trial_000000")

    def read_only(path: object, *_: object) -> None:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), bag)

    monkeypatch.setattr(campaign_module, "BagWriter", read_only)
    events.publish(TrialEvent(stamp=stamp_from_ns(1_000), campaign="ro", trial_id=0,
                              kind=TrialEvent.TRIAL_STARTED, cell="test", runner_id="r"))
    assert ros.spin_until(lambda: "ro" in recorder.router.failed)
    expected = f"cannot write {bag}: {os.strerror(errno.EROFS)}"
    check = ros.call(client, GetCampaignIndex.Request(campaign="ro", runner_id="r", check=True))
    assert not check.success and check.message == expected
    again = ros.call(client, GetCampaignIndex.Request(campaign="ro"))  # a query: no retry
    assert not again.success and again.message == expected
    monkeypatch.undo()
    resumed = ros.call(client, GetCampaignIndex.Request(campaign="ro", runner_id="r2"))
    assert resumed.success and resumed.next_trial_id == 0 and "ro" not in recorder.router.failed
