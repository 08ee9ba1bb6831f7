"""The one ROS adapter of the campaign engine: a runner node runs a cell's trial logic.

`RunnerNode` is what every cell's runner node is: the bag recorder's index and the event
stream (`RosCampaignLog`: /trial_events with strictly increasing stamps, each event named by
the runner's id and numbered, the check that the recorder holds each ended trial, the cell's
latched status topic), the commands a killed runner left running settled at start, the
campaign as one coroutine in its own callback group of the node's single executor (waits yield
to it, so answers, /clock and subscriptions keep arriving), the status timer, the lab's
control, and the end: the process stops when the campaign has ended (`exit_when_done`), with
exit code 1 when it could not start or was aborted (0 when it was stopped on request).

Control (std_srvs/srv/Trigger, answered at once; the engine acts between trials, see
`regrasp_cell.campaign.runner.Control`): `~/pause` holds the campaign once the trial in flight
is recorded, `~/resume` goes on, `~/stop` ends it once the trial in flight is recorded (its
index then resumes at the next trial). The latched status says PAUSED as the state of a held
campaign, and its message starts with `pausing`/`stopping after trial N` until then.

A cell's node declares its config, builds its ports (`regrasp_cell.ros.ports`) and its trial
logic, and calls `start_campaign`.
"""

from __future__ import annotations

import itertools
import sys
import time
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.action import ActionClient
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.publisher import Publisher
from regrasp_cell_interfaces.msg import CellStatus
from regrasp_cell_interfaces.msg import TrialEvent as TrialEventMsg
from regrasp_cell_interfaces.srv import GetCampaignIndex
from std_srvs.srv import Trigger

from regrasp_cell.campaign import (
    CampaignResult,
    CampaignRunner,
    CampaignStatus,
    EventKind,
    Fault,
    StepFailed,
    TrialEvent,
    TrialLogic,
)
from regrasp_cell.campaign.config import CampaignConfig
from regrasp_cell.campaign.runner import PAUSE_POLL_S, ControlAnswer
from regrasp_cell.ros import steps
from regrasp_cell.ros.conversions import stamp_from_ns
from regrasp_cell.ros.main import request_shutdown
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.ports import RosClock
from regrasp_cell.ros.qos import EVENT_QOS, LATCHED_QOS
from regrasp_cell.ros.services import guarded

EVENTS_TOPIC = "/trial_events"
RECORDER_POLL_S = 0.02  # wall period of the waits for the recorder's subscriptions and for
# its handling of a trial's end
SHUTDOWN_DELAY_S = 0.2  # wall s between the campaign's last event and the process's end


class RunnerNode(steps.RunnerSteps, CellNode):
    """The base of the cells' runner nodes (see the module docstring)."""

    def __init__(self, node_name: str, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_stamp_ns = 0
        self._latest_clock_ns = 0  # the latest node clock reading an event stamp saw
        self._events = self.create_publisher(TrialEventMsg, EVENTS_TOPIC, EVENT_QOS)
        self.clock_port = RosClock(self)
        self.campaign: CampaignRunner | None = None
        self.finished = False
        self.exit_code = 0

    def event_stamp(self, *, opens_trial: bool = False) -> Time:
        """Now on the node clock, strictly after the previous event or record: a simulated
        clock that ticks coarsely must not give a trial's end and the next trial's start one
        stamp (the recorder assigns messages to trials by stamp).

        A trial's start follows the clock back when it went back (a restarted simulator's
        clock starts over): kept after the old clock's last value, every later trial would
        have an interval of a few ns, and the recorder would find none of the new clock's
        messages in it."""
        now_ns = self.get_clock().now().nanoseconds
        if opens_trial and now_ns < self._latest_clock_ns:
            self.get_logger().warning(
                f"the cell clock went back from {self._latest_clock_ns * 1e-9:.3f} s to "
                f"{now_ns * 1e-9:.3f} s (the simulator restarted): trial stamps follow it")
            self._last_stamp_ns = self._latest_clock_ns = now_ns - 1
        self._latest_clock_ns = max(self._latest_clock_ns, now_ns)
        self._last_stamp_ns = max(now_ns, self._last_stamp_ns + 1)
        return stamp_from_ns(self._last_stamp_ns)

    def start_campaign(self, logic: TrialLogic, config: CampaignConfig, *, status_topic: str,
                       record_publishers: Sequence[Publisher],
                       leftover_clients: Mapping[str, ActionClient]) -> None:
        """Run `logic` as the campaign `config` names, once the executor spins.

        The campaign starts when the recorder answers its index and subscribes to the event
        topic and to `record_publishers`; `leftover_clients` (keyed by what names them in a
        failure) are the drivers whose leftover goals are canceled first."""
        log = RosCampaignLog(self, config, status_topic=status_topic,
                             waited=[self._events, *record_publishers],
                             leftover_clients=leftover_clients)
        self.campaign = CampaignRunner(
            logic, log, self.clock_port, config.campaign_settings(),
            idle=lambda: self._sleep(PAUSE_POLL_S, steady=True))
        for name, request in (("~/pause", self.campaign.pause), ("~/resume", self.campaign.resume),
                              ("~/stop", self.campaign.stop)):
            self.create_service(Trigger, name, guarded(
                self, lambda _, response, r=request: _answer(r(), response)))
        self._exit_when_done = config.exit_when_done
        self.clock_stall_s = config.clock_stall_s
        # the campaign coroutine holds its callback group while it runs: give it its own, so
        # the default group (responses, subscriptions, timers it waits on) keeps running
        self._start_timer = self.create_timer(
            0.01, self._run, clock=self._steady, callback_group=MutuallyExclusiveCallbackGroup())
        self._status_timer = self.create_timer(
            config.status_period_s, self.campaign.publish_status, clock=self._steady)

    def apply_runtime_config(self, old: CampaignConfig, new: CampaignConfig) -> None:
        """`ros2 param set` of the status period or the progress bar (`ros.params`)."""
        if self.campaign is None:
            return
        if new.status_period_s != old.status_period_s:
            self.destroy_timer(self._status_timer)
            self._status_timer = self.create_timer(
                new.status_period_s, self.campaign.publish_status, clock=self._steady)
        if new.show_progress != old.show_progress:
            self.campaign.show_progress(new.show_progress)

    async def _run(self) -> None:
        self._start_timer.cancel()
        assert self.campaign is not None
        result: CampaignResult = await self.campaign.run()
        self.finished = True
        self.exit_code = 0 if result.complete else 1
        if not result.complete:  # the one line a user of the command sees
            print(f"error: campaign {self.campaign.settings.campaign}: {result.reason}",
                  file=sys.stderr, flush=True)
        if self._exit_when_done:
            await self._sleep(SHUTDOWN_DELAY_S, steady=True)
            request_shutdown(self)


def _answer(answer: ControlAnswer, response: Trigger.Response) -> Trigger.Response:
    response.success = answer.accepted
    response.message = answer.message
    return response


class RosCampaignLog:
    """The campaign's recorder handshake, events, status and log lines over ROS.

    `runner_id` (random, one per log, so one per runner process) names every event and the
    handshake, which binds the recorder to this runner; events are numbered 0, 1, 2, ..."""

    def __init__(self, node: RunnerNode, config: CampaignConfig, *, status_topic: str,
                 waited: Sequence[Publisher], leftover_clients: Mapping[str, ActionClient]
                 ) -> None:
        self._node = node
        self._config = config
        self._waited = list(waited)
        self._leftover_clients = dict(leftover_clients)
        self._status = node.create_publisher(CellStatus, status_topic, LATCHED_QOS)
        self._index = node.create_client(GetCampaignIndex, "/bag_recorder/get_index")
        self.runner_id = uuid.uuid4().hex
        self._sequence = 0

    async def open(self) -> int:
        node, cfg = self._node, self._config
        await node._ready(self._index, "bag recorder", cfg.recorder_timeout_s)
        answer = await node._wait(
            self._index.call_async(GetCampaignIndex.Request(
                campaign=cfg.campaign, runner_id=self.runner_id)),
            cfg.recorder_timeout_s, "bag recorder index", steady=True)
        if not answer.success:
            raise StepFailed(f"bag recorder: {answer.message}")
        deadline = time.monotonic() + cfg.recorder_timeout_s
        while any(p.get_subscription_count() == 0 for p in self._waited):
            if time.monotonic() > deadline:
                topics = " and ".join(p.topic_name for p in self._waited)
                raise StepFailed(f"nobody subscribes to {topics}")
            await node._sleep(RECORDER_POLL_S, steady=True)
        return int(answer.next_trial_id)

    async def settle(self) -> None:
        await self._node._settle_leftover_goals(
            self._leftover_clients, self._config.leftover_timeout_s,
            ready_timeout_s=self._config.service_timeout_s)

    def event(self, event: TrialEvent) -> None:
        if event.kind is EventKind.TRIAL_STARTED:
            self._node._new_trial_waits()
        self._node._events.publish(TrialEventMsg(
            stamp=self._node.event_stamp(opens_trial=event.kind is EventKind.TRIAL_STARTED),
            cell=self._config.cell,
            campaign=self._config.campaign, trial_id=event.trial_id, kind=int(event.kind),
            state=event.state, outcome=str(event.outcome), reason=event.reason,
            seed=event.seed, runner_id=self.runner_id, sequence=self._sequence))
        self._sequence += 1

    async def indexed(self, trial_id: int) -> bool:
        """Ask until the recorder has handled the event that ended the trial (events and
        requests travel apart: the first answer is mostly `behind`, the second, asked at once,
        mostly not), at most `recorder_timeout_s`."""
        node, cfg = self._node, self._config
        request = GetCampaignIndex.Request(campaign=cfg.campaign, runner_id=self.runner_id,
                                           check=True, trial_id=trial_id,
                                           sequence=self._sequence - 1)  # its TRIAL_ENDED
        deadline = time.monotonic() + cfg.recorder_timeout_s
        try:
            for asked in itertools.count():
                if asked > 1:
                    await node._sleep(RECORDER_POLL_S, steady=True)
                answer = await node._wait(self._index.call_async(request),
                                          cfg.recorder_timeout_s, "bag recorder check",
                                          steady=True)
                if not (answer.success and answer.behind):
                    break
                if time.monotonic() > deadline:
                    raise StepFailed(f"event #{request.sequence} not handled in "
                                     f"{cfg.recorder_timeout_s} s")
        except StepFailed as error:
            raise Fault(f"bag recorder: {error}") from error
        if not answer.success:
            raise Fault(f"bag recorder: {answer.message}")
        return (any(e.trial_id == trial_id for e in answer.trials)
                or trial_id in answer.pending_trial_ids)

    def status(self, status: CampaignStatus) -> None:
        self._status.publish(CellStatus(
            stamp=self._node.get_clock().now().to_msg(), cell=self._config.cell,
            campaign=self._config.campaign, state=status.state,
            trials_done=status.trials_done, trials_target=status.trials_target,
            trials_per_s=status.trials_per_s, last_outcome=str(status.last_outcome),
            message=status.message))

    def info(self, message: str) -> None:
        self._node.get_logger().info(message)

    def warning(self, message: str) -> None:
        self._node.get_logger().warning(message)

    def error(self, message: str) -> None:
        self._node.get_logger().error(message)
