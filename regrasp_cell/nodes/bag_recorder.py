"""bag_recorder: records configured topics into a campaign folder, one bag per trial.

Subscribes: the configured `topics` (raw CDR, any type; each once it has a publisher, with QoS
matching it) and `trial_event_topic` (regrasp_cell_interfaces/msg/TrialEvent), whose
TRIAL_STARTED opens a trial's bag and TRIAL_ENDED closes it (after late messages, see
`regrasp_cell.bagio.trial_router`). Only the events of the runner being recorded count
(`bagio.runner_gate`); others are logged and ignored.
Serves `~/get_index` (regrasp_cell_interfaces/srv/GetCampaignIndex): the recorded trials of a
campaign and the next trial id, so that a restarted trial runner resumes without losing or
duplicating trials (its runner id binds the recorder to it), and a runner's check of each
trial it ended. Publishes nothing.
Each bag's metadata.yaml says the time base of its times (custom_data `time_base`: `sim` under
use_sim_time, else `wall`) and the ROS 2 distribution it was recorded under (`ros_distro`).
`discovery_period_s` and `close_delay_s` can be changed while it runs (`ros2 param set`).
Writes nothing outside `bag_root`: a campaign folder resolving outside it (a symlink) is refused
and logged, trial folders symlinked out of a campaign are left alone (`bagio.boundary`).
Storage that refuses a write (EPERM, ENOSPC, read-only) stops the recording of that campaign,
never the process: it is logged, and `get_index` answers success=false with the path and the
error until a runner with a new id asks for the campaign again.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from regrasp_cell_interfaces.msg import TrialEvent, TrialIndexEntry
from regrasp_cell_interfaces.srv import GetCampaignIndex

from regrasp_cell.bagio import QosSpec, TopicSpec
from regrasp_cell.bagio.boundary import campaign_folder
from regrasp_cell.bagio.campaign import CampaignRecorder, TrialIndexRecord
from regrasp_cell.bagio.errors import BagError, BagStorageError
from regrasp_cell.bagio.runner_gate import Admission, Binding, RunnerGate
from regrasp_cell.bagio.trial_router import TrialRouter
from regrasp_cell.bagio.typestore import leading_stamp_ns
from regrasp_cell.bagio.values import Durability, Reliability
from regrasp_cell.bagio.writer import TimeBase
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import EVENT_QOS
from regrasp_cell.ros.services import guarded

TRIAL_EVENT_TYPE = "regrasp_cell_interfaces/msg/TrialEvent"


def message_class(msgtype: str) -> type:
    """The Python message class of `pkg/msg/Type`; ValueError when it is not installed."""
    package, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"message type {msgtype!r} is not installed") from error


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


@dataclass(frozen=True)
class RecorderConfig:
    bag_root: str = param("bags", "folder holding one sub-folder per campaign")
    topics: list[str] = param(
        [],
        "topics to record, each 'name' or 'name:pkg/msg/Type'; each is subscribed once it has "
        "a publisher, with QoS matching the publishers (a name without a type takes theirs)",
    )
    trial_event_topic: str = param("/trial_events", "TrialEvent topic that delimits trials")
    discovery_period_s: float = param(
        0.2, "how often publishers of recorded topics are looked up (wall s)", runtime=True
    )
    close_delay_s: float = param(
        0.5, "wall seconds an ended trial's bag stays open for late messages (or to the next "
        "start)", runtime=True
    )
    max_buffered_messages: int = param(
        10000, "messages held between trials, waiting for the next trial's start"
    )

    def __post_init__(self) -> None:
        for entry in self.topics:
            name, _, msgtype = entry.partition(":")
            TopicSpec(name, msgtype or "std_msgs/msg/Empty")
        if self.close_delay_s <= 0 or self.discovery_period_s <= 0:
            raise ValueError("close_delay_s and discovery_period_s must be > 0")


class BagRecorder(Node):
    """Records raw CDR messages of configured topics into per-trial bags of a campaign."""

    config_type = RecorderConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("bag_recorder", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.time_base = (TimeBase.SIM if self.get_parameter("use_sim_time").value
                          else TimeBase.WALL)
        self.router = TrialRouter(self.config.bag_root, self.config.max_buffered_messages,
                                  self.time_base)
        self.gate = RunnerGate()
        self._topic_subscriptions: dict[str, tuple[TopicSpec, Any]] = {}
        self._wanted: dict[str, str] = {}
        for entry in self.config.topics:
            name, _, msgtype = entry.partition(":")
            if name != self.config.trial_event_topic:
                self._wanted[name] = msgtype
        self._discover()
        self._event_spec = TopicSpec(self.config.trial_event_topic, TRIAL_EVENT_TYPE)
        self.create_subscription(
            TrialEvent, self.config.trial_event_topic, self._on_event, EVENT_QOS
        )
        self.create_service(GetCampaignIndex, "~/get_index", guarded(self, self._on_get_index))
        self._timers_of_config = self._start_timers()

    def _start_timers(self) -> tuple[Any, Any]:
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        return (self.create_timer(self.config.discovery_period_s, self._discover, clock=steady),
                self.create_timer(self.config.close_delay_s / 2, self._flush_due, clock=steady))

    def apply_runtime_config(self, old: RecorderConfig, new: RecorderConfig) -> None:
        """`ros2 param set` of discovery_period_s or close_delay_s: the timers follow."""
        for timer in self._timers_of_config:
            self.destroy_timer(timer)
        self._timers_of_config = self._start_timers()

    def _subscribe(self, topic: str, msgtype: str, publishers: list[QoSProfile]) -> None:
        """Subscribe raw with the QoS that matches every current publisher (as rosbag2 does)."""
        best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in publishers)
        latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in publishers)
        spec = TopicSpec(
            topic,
            msgtype,
            QosSpec(
                Reliability.BEST_EFFORT if best_effort else Reliability.RELIABLE,
                Durability.TRANSIENT_LOCAL if latched else Durability.VOLATILE,
                EVENT_QOS.depth,
            ),
        )
        current = self._topic_subscriptions.get(topic)
        if current is not None:
            if current[0] == spec:
                return
            self.destroy_subscription(current[1])
        qos = QoSProfile(
            depth=spec.qos.depth,
            reliability=(
                ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE
            ),
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        subscription = self.create_subscription(
            message_class(msgtype), topic, lambda data, s=spec: self._on_raw(s, data), qos, raw=True
        )
        self._topic_subscriptions[topic] = (spec, subscription)
        if current is None:
            self.get_logger().info(f"recording {topic} ({msgtype}, {spec.qos.reliability.value})")

    def _discover(self) -> None:
        """Subscribe to each wanted topic once it has a publisher; follow publishers' QoS."""
        types = dict(self.get_topic_names_and_types())
        for topic in sorted(self._wanted):
            msgtype = self._wanted[topic] or (types.get(topic) or [None])[0]
            publishers = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
            if msgtype is not None and publishers:
                self._subscribe(topic, msgtype, publishers)

    def recording(self, topic: str) -> TopicSpec | None:
        """The spec a topic is being recorded with, or None while it has no publisher."""
        current = self._topic_subscriptions.get(topic)
        return None if current is None else current[0]

    def _on_raw(self, spec: TopicSpec, data: bytes) -> None:
        time_ns = leading_stamp_ns(spec.msgtype, data) or self.get_clock().now().nanoseconds
        try:
            self.router.write(spec, time_ns, data)
        except BagStorageError as error:
            self._stopped(error)
        except BagError as error:
            self.get_logger().error(f"dropped a message on {spec.topic}: {error}")

    def _stopped(self, error: BagStorageError) -> None:
        self.get_logger().error(f"{error.campaign}: not recorded any more: {error}")

    def _campaign(self, name: str) -> CampaignRecorder:
        """The campaign's recorder; the first use opens it, which recovers its folder (what
        the recovery did is logged)."""
        known = name in self.router.campaigns
        recorder = self.router.campaign(name)
        if not known:
            for note in recorder.notes:
                self.get_logger().warning(f"{name}: {note}")
        return recorder

    def _on_event(self, event: TrialEvent) -> None:
        gaps = self.gate.gaps
        admission = self.gate.admit(
            event.runner_id, event.campaign, event.sequence,
            starts_trial=event.kind == TrialEvent.TRIAL_STARTED,
            ends_campaign=event.kind == TrialEvent.CAMPAIGN_ENDED)
        if admission is not Admission.ACCEPTED:
            self.get_logger().warning(
                f"ignored trial event (kind {event.kind}) of {event.campaign}/{event.trial_id} "
                f"from runner {event.runner_id or '(none)'} #{event.sequence}: "
                f"{admission.value}")
            return
        if self.gate.gaps > gaps:
            self.get_logger().warning(
                f"{self.gate.gaps - gaps} trial events of runner {event.runner_id} before "
                f"#{event.sequence} never arrived")
        stamp = stamp_ns(event.stamp)
        data = serialize_message(event)
        try:
            if event.kind == TrialEvent.TRIAL_STARTED:
                self._campaign(event.campaign)
                self.router.start(event.campaign, event.trial_id, stamp, event.seed)
            self.router.write(self._event_spec, stamp, data)
            if event.kind == TrialEvent.TRIAL_ENDED and not self.router.end(
                event.campaign, event.trial_id, event.outcome, stamp, time.monotonic()
            ):
                self.get_logger().warning(
                    f"TRIAL_ENDED for {event.campaign}/{event.trial_id}, which is not open"
                )
            if event.kind == TrialEvent.CAMPAIGN_ENDED:
                self.router.flush()
        except BagStorageError as error:
            self._stopped(error)
        except (BagError, ValueError) as error:
            self.get_logger().error(f"trial event {event.campaign}/{event.trial_id}: {error}")

    def _flush_due(self) -> None:
        try:
            self.router.flush(time.monotonic(), self.config.close_delay_s)
        except BagStorageError as error:
            self._stopped(error)
        except BagError as error:
            self.get_logger().error(f"closing a trial bag failed: {error}")

    def _on_get_index(
        self, request: GetCampaignIndex.Request, response: GetCampaignIndex.Response
    ) -> GetCampaignIndex.Response:
        name = request.campaign
        folder = campaign_folder(self.router.root, name)
        try:
            if request.check:
                return self._check(request, response)
            if request.runner_id and self.gate.binding != Binding(request.runner_id, name):
                self.router.retry(name)  # a new runner: try the storage again
                previous = self.gate.bind(request.runner_id, name)
                self.get_logger().info(
                    f"recording the trial events of runner {request.runner_id} ({name})"
                    + (f", not of {previous.runner_id}" if previous is not None else ""))
            if name in self.router.campaigns or name in self.router.failed or folder.is_dir():
                # opened (so recovered) first: a bag finished but not indexed when the last
                # recorder was killed is in the answer, or a restarted runner would re-run its
                # trial id and miscount its phase
                try:
                    self.router.flush()
                except BagStorageError as error:  # of this campaign: `_campaign` raises it
                    self._stopped(error)
                records = self._campaign(name).index
            else:
                records = {}
        except BagStorageError as error:
            return self._storage_failed(error, response)
        response.trials = [
            self._entry(r) for r in sorted(records.values(), key=lambda r: r.trial_id)
        ]
        response.next_trial_id = max(records, default=-1) + 1
        response.success = True
        response.message = f"{len(records)} trials recorded in {name}"
        return response

    def _check(
        self, request: GetCampaignIndex.Request, response: GetCampaignIndex.Response
    ) -> GetCampaignIndex.Response:
        """A runner's check of a trial it ended, once the event that ended it is handled: indexed,
        or pending (its bag waits for late messages); no bag is closed early."""
        name = request.campaign
        if self.gate.binding is None:  # restarted mid-campaign: the events before are gone
            self.gate.bind(request.runner_id, name)
        elif not self.gate.binds(request.runner_id):
            response.success = False
            response.message = (f"recording the events of runner {self.gate.binding.runner_id}, "
                                f"not of {request.runner_id or '(none)'}")
            return response
        elif not self.gate.handled(request.sequence):
            response.success = True
            response.behind = True
            response.message = f"event #{request.sequence} not handled yet"
            return response
        recorder = self._campaign(name)
        entry = recorder.index.get(request.trial_id)
        response.trials = [] if entry is None else [self._entry(entry)]
        response.pending_trial_ids = self.router.pending(name)
        response.next_trial_id = recorder.next_trial_id
        response.success = True
        response.message = (f"trial {request.trial_id} of {name} is "
                            + ("indexed" if entry is not None else "not indexed"))
        return response

    def _storage_failed(
        self, error: BagStorageError, response: GetCampaignIndex.Response
    ) -> GetCampaignIndex.Response:
        self.get_logger().error(f"{error.campaign}: {error}")
        response.success = False
        response.message = str(error)
        return response

    @staticmethod
    def _entry(record: TrialIndexRecord) -> TrialIndexEntry:
        return TrialIndexEntry(
            trial_id=record.trial_id,
            bag=record.bag,
            outcome=record.outcome,
            message_count=record.message_count,
            start=ns_stamp(record.start_ns),
            end=ns_stamp(record.end_ns),
        )

    def destroy_node(self) -> None:
        """Finish the ending trial; an unfinished one is moved to `_incomplete/`."""
        try:
            self.router.close()
        except BagStorageError as error:
            self.get_logger().error(f"{error.campaign}: closing its bags failed: {error}")
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: BagRecorder(), args)
