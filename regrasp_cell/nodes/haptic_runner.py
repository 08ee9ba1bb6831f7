"""haptic_runner: the trial runner node of paper 003's protocol (sections 4.2 and 5).

Configuration and wiring only: the runs are `haptic_explore.trials` (state machine, handlers,
config), run by the campaign engine (`regrasp_cell.campaign`) through the ROS adapter
(`regrasp_cell.ros.runner_node`, `regrasp_cell.ros.ports`); the explorer's services are the
trials' `Explorer` port in `regrasp_cell.ros.haptic_ports`; the records become their messages
here.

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
from std_msgs.msg import Header

from haptic_explore.records import (
    HapticLiftRecord,
    HapticProbeRecord,
    HapticRunRecord,
    Outcome,
)
from haptic_explore.trials import (
    HapticConfig,
    HapticPorts,
    HapticTrials,
)
from regrasp_cell.ros.haptic_ports import RosExplorer, floats
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.params import declare_config
from regrasp_cell.ros.ports import (
    TACTILE_HAND_TOPIC,
    RosCameras,
    RosTactileHand,
    RosTrialEvents,
    RosWorld,
    pose_from_quat_pose,
    tactile_state,
)
from regrasp_cell.ros.qos import EVENT_QOS
from regrasp_cell.ros.runner_node import RunnerNode

HAND_ANSWER_GRACE_S = 5.0  # node clock s the runner waits for a hand's answer past its limit


def _point(p: np.ndarray) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


class HapticRunner(RunnerNode):
    """Runs the haptic protocol campaign; stops its cell when the campaign has ended."""

    config_type = HapticConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("haptic_runner", **node_kwargs)
        cfg = self.config = declare_config(self, self.config_type)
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
            world=RosWorld(self, timeout_s=cfg.service_timeout_s), records=self,
            events=RosTrialEvents(self))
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
            method=r.method, run=r.run, run_id=r.run_id, probe=r.probe, x=floats(r.x),
            hand_position=_point(r.hand_position_m), q_v=m.q_v, n_contacts=m.n_contacts,
            gws_epsilon=m.gws_epsilon, gws_volume=m.gws_volume, force_closure=m.force_closure,
            reason=m.reason, tactile=tactile_state(r.tactile), best_x=floats(r.best_x),
            best_score=r.best_score, object_pose_true=truth))

    def lift(self, record: HapticLiftRecord) -> None:
        """Publish a lift's record as its HapticLift message."""
        r, p = record, record.placement
        self._lifts.publish(HapticLift(
            header=self._header(), campaign=r.campaign, trial_id=r.trial_id, object=r.object,
            method=r.method, run=r.run, lift=r.lift, x=floats(r.x),
            hand_offset=floats(p.hand_m),
            object_offset=[*floats(p.object_dxy_m), float(p.object_dyaw_rad)],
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
            box_midpoint=floats(r.box_midpoint), box_extent=floats(r.box_extent),
            probe_bounds=floats(r.probe_bounds), n_probes=r.n_probes,
            best_x=floats(r.best_x), best_world=floats(r.best_world),
            best_score=r.best_score, best_observed=r.best_observed,
            best_criterion=r.best_criterion, n_lifts=s.n_lifts, stable=s.stable,
            partial=s.partial, failure=s.failure, success_rate=s.success_rate,
            stability_score=s.stability_score, outcome=str(r.outcome), reason=r.reason))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: HapticRunner(), args)
