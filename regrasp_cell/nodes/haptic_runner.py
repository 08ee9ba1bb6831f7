"""haptic_runner: the trial runner node of paper 003's protocol (sections 4.2 and 5).

Configuration and wiring only: the runs are `haptic_explore.trials` (state machine, handlers,
config), run by the campaign engine (`regrasp_cell.campaign`) through the ROS adapter
(`regrasp_cell.ros.runner_node`, `regrasp_cell.ros.ports`); here are the explorer's services
as the trials' `Explorer` port and the records as their messages.

Publishes: `/trial_events` (TrialEvent), `/haptic/probes` (HapticProbe), `/haptic/lifts`
(HapticLift), `/haptic/runs` (HapticRunResult, just before TRIAL_ENDED), `/haptic/status`
(CellStatus, latched, every `status_period_s`).
Uses: `/tactile_hand_driver/command` (TactileHandCommand), `/tactile/state` (TactileState),
`/depth_camera/capture` (CaptureClouds), `/haptic_explorer/{create_run,ask,tell,best,metric,
list_runs}`, `/sim_world/{spawn,remove,randomize,get_object_poses}`, `/bag_recorder/get_index`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from geometry_msgs.msg import Point, Pose
from regrasp_cell_interfaces.msg import HapticLift, HapticProbe, HapticRunResult
from regrasp_cell_interfaces.srv import (
    HapticAsk,
    HapticBest,
    HapticCreateRun,
    HapticListRuns,
    HapticMetric,
    HapticTell,
)
from std_msgs.msg import Header

from haptic_explore.records import (
    GraspMetric,
    HapticLiftRecord,
    HapticProbeRecord,
    HapticRunRecord,
    Outcome,
)
from haptic_explore.trials import (
    ExplorationRun,
    HapticConfig,
    HapticPorts,
    HapticTrials,
    Recommendation,
    Suggestion,
)
from regrasp_cell.campaign import StepFailed, TactileReading
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.params import declare_config
from regrasp_cell.ros.ports import (
    TACTILE_HAND_TOPIC,
    RosCameras,
    RosTactileHand,
    RosWorld,
    pose_from_quat_pose,
    tactile_state,
)
from regrasp_cell.ros.qos import EVENT_QOS
from regrasp_cell.ros.runner_node import RunnerNode

EXPLORER = "/haptic_explorer"
HAND_ANSWER_GRACE_S = 5.0  # node clock s the runner waits for a hand's answer past its limit


def _floats(values: Any) -> list[float]:
    return [] if values is None else [float(v) for v in np.ravel(values)]


def _point(p: np.ndarray) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


class RosExplorer:
    """The haptic_explorer's services; a refused call is a StepFailed with its message."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
        self._node = node
        self._timeout_s = timeout_s
        services = ((HapticCreateRun, "create_run"), (HapticAsk, "ask"), (HapticTell, "tell"),
                    (HapticBest, "best"), (HapticMetric, "metric"),
                    (HapticListRuns, "list_runs"))
        self._clients = {srv.Request: node.create_client(srv, f"{EXPLORER}/{name}")
                         for srv, name in services}

    async def _call(self, request: Any, what: str) -> Any:
        answer = await self._node._service_answer(self._clients[type(request)], request, what,
                                                  self._timeout_s)
        if not answer.success:
            raise StepFailed(f"{what}: {answer.message}")
        return answer

    async def run_ids(self, what: str) -> list[str]:
        return [r.run_id for r in (await self._call(HapticListRuns.Request(), what)).runs]

    async def create_run(self, run: ExplorationRun, what: str) -> None:
        await self._call(HapticCreateRun.Request(
            method=run.method, run_id=run.run_id, bounds=_floats(run.bounds),
            input_noise_cov=_floats(run.input_noise_cov), n_probes=run.n_probes,
            seed=run.seed), what)

    async def ask(self, run_id: str, what: str) -> Suggestion:
        a = await self._call(HapticAsk.Request(run_id=run_id), what)
        return Suggestion(bool(a.done), np.asarray(a.x, dtype=float), int(a.n_observed))

    async def tell(self, run_id: str, x: np.ndarray, metric: float, what: str
                   ) -> Recommendation:
        t = await self._call(HapticTell.Request(run_id=run_id, x=_floats(x), metric=metric),
                             what)
        return Recommendation(np.asarray(t.best_x, dtype=float), float(t.best_score),
                              float("nan"), t.best_criterion)

    async def best(self, run_id: str, what: str) -> Recommendation:
        b = await self._call(HapticBest.Request(run_id=run_id), what)
        return Recommendation(np.asarray(b.x, dtype=float), float(b.score), float(b.observed),
                              b.criterion)

    async def metric(self, reading: TactileReading, what: str) -> GraspMetric:
        m = await self._call(HapticMetric.Request(state=tactile_state(reading)), what)
        return GraspMetric(float(m.q_v), int(m.n_contacts), float(m.gws_epsilon),
                           float(m.gws_volume), bool(m.force_closure), m.reason)


class HapticRunner(RunnerNode):
    """Runs the haptic protocol campaign; stops its cell when the campaign has ended."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("haptic_runner", **node_kwargs)
        cfg = self.config = declare_config(self, HapticConfig)
        self._probes = self.create_publisher(HapticProbe, "/haptic/probes", EVENT_QOS)
        self._lifts = self.create_publisher(HapticLift, "/haptic/lifts", EVENT_QOS)
        self._runs = self.create_publisher(HapticRunResult, "/haptic/runs", EVENT_QOS)
        hand = RosTactileHand(self, goal_timeout_s=cfg.service_timeout_s,
                              answer_grace_s=HAND_ANSWER_GRACE_S,
                              state_timeout_s=cfg.state_timeout_s,
                              rejected_outcome=Outcome.HAND_FAILED)
        ports = HapticPorts(
            clock=self.clock_port, hand=hand,
            cameras=RosCameras(self, timeout_s=cfg.service_timeout_s),
            explorer=RosExplorer(self, timeout_s=cfg.service_timeout_s),
            world=RosWorld(self, timeout_s=cfg.service_timeout_s), records=self)
        self.trials = HapticTrials(cfg, ports)
        self.start_campaign(
            self.trials, cfg, status_topic="/haptic/status",
            record_publishers=[self._probes, self._lifts, self._runs],
            leftover_clients={f"tactile_hand_driver ({TACTILE_HAND_TOPIC})": hand.client})

    def _header(self) -> Header:
        return Header(stamp=self.event_stamp(), frame_id="world")

    def probe(self, record: HapticProbeRecord) -> None:
        """Publish a probe's record as its HapticProbe message."""
        r, m = record, record.metric
        truth = Pose() if r.object_pose_true is None else pose_from_quat_pose(r.object_pose_true)
        self._probes.publish(HapticProbe(
            header=self._header(), campaign=r.campaign, trial_id=r.trial_id, object=r.object,
            method=r.method, run=r.run, run_id=r.run_id, probe=r.probe, x=_floats(r.x),
            hand_position=_point(r.hand_position_m), q_v=m.q_v, n_contacts=m.n_contacts,
            gws_epsilon=m.gws_epsilon, gws_volume=m.gws_volume, force_closure=m.force_closure,
            reason=m.reason, tactile=tactile_state(r.tactile), best_x=_floats(r.best_x),
            best_score=r.best_score, object_pose_true=truth))

    def lift(self, record: HapticLiftRecord) -> None:
        """Publish a lift's record as its HapticLift message."""
        r, p = record, record.placement
        self._lifts.publish(HapticLift(
            header=self._header(), campaign=r.campaign, trial_id=r.trial_id, object=r.object,
            method=r.method, run=r.run, lift=r.lift, x=_floats(r.x),
            hand_offset=_floats(p.hand_m),
            object_offset=[*_floats(p.object_dxy_m), float(p.object_dyaw_rad)],
            hand_position=_point(r.hand_position_m), outcome=int(r.outcome),
            outcome_name=r.outcome.name.lower(), reason=r.reason,
            contacts_grasp=[bool(v) for v in r.contacts_grasp],
            contacts_hold_start=[bool(v) for v in r.contacts_hold_start],
            contacts_hold_end=[bool(v) for v in r.contacts_hold_end],
            load_hold_start_n=r.load_hold_start_n, load_hold_end_n=r.load_hold_end_n,
            q_v=r.q_v, hold_s=r.hold_s, object_rise_true_m=r.object_rise_true_m))

    def run(self, record: HapticRunRecord) -> None:
        """Publish a run's record as its HapticRunResult message."""
        r, s = record, record.stability
        self._runs.publish(HapticRunResult(
            header=self._header(), campaign=r.campaign, trial_id=r.trial_id, object=r.object,
            method=r.method, run=r.run, run_id=r.run_id, seed=r.seed,
            box_midpoint=_floats(r.box_midpoint), box_extent=_floats(r.box_extent),
            probe_bounds=_floats(r.probe_bounds), n_probes=r.n_probes,
            best_x=_floats(r.best_x), best_world=_floats(r.best_world),
            best_score=r.best_score, best_observed=r.best_observed,
            best_criterion=r.best_criterion, n_lifts=s.n_lifts, stable=s.stable,
            partial=s.partial, failure=s.failure, success_rate=s.success_rate,
            stability_score=s.stability_score, outcome=str(r.outcome), reason=r.reason))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: HapticRunner(), args)
