"""haptic_runner: the trial runner of paper 003's protocol (sections 4.2 and 5).

One trial = one run: place the object (the operator's step, through the simulator's spawn
service), detect it with the depth cameras (Algorithm 1: crop, RANSAC plane, cluster, box,
midpoint), approach in two steps, explore it with ``n_probes`` probes of the run's method
through haptic_explorer (ask -> move the hand -> close until contact, grasp force -> metric ->
tell), then the stability test at the run's best point: ``n_lifts`` lifts held ``hold_s``, each
with a seeded perturbation of the object pose and of the hand placement, classified stable /
partial / failure from the hand's tactile state (haptic_explore.stability). The campaign is
``runs`` x ``objects`` x ``methods`` (haptic_explore.protocol). The state machine is data
(`HAPTIC_TRANSITIONS`, run by regrasp_cell.fsm); the state is published; every probe, lift and
run is published for the bag recorder; a restarted runner resumes at the recorder's
``next_trial_id`` (a run cut short is redone from its start under a new explorer run id).

Decisions use only the drivers' and servers' interfaces; ground truth
(/sim_world/get_object_poses) only fills the records' ``*_true`` fields.

Publishes: `/trial_events` (TrialEvent), `/haptic/probes` (HapticProbe), `/haptic/lifts`
(HapticLift), `/haptic/runs` (HapticRunResult), `/haptic/status` (CellStatus, latched).
Uses: `/tactile_hand_driver/command` (TactileHandCommand), `/tactile/state` (TactileState),
`/depth_camera/capture` (CaptureClouds), `/haptic_explorer/{create_run,ask,tell,best,metric,
list_runs}`, `/sim_world/{spawn,remove,randomize,get_object_poses}`, `/bag_recorder/get_index`.
"""

from __future__ import annotations

import enum
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseStamped
from rclpy.action import ActionClient
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from regrasp_cell_interfaces.action import TactileHandCommand
from regrasp_cell_interfaces.msg import (
    CellStatus,
    HapticLift,
    HapticProbe,
    HapticRunResult,
    TactileState,
    TrialEvent,
)
from regrasp_cell_interfaces.srv import (
    CaptureClouds,
    GetCampaignIndex,
    GetObjectPoses,
    HapticAsk,
    HapticBest,
    HapticCreateRun,
    HapticListRuns,
    HapticMetric,
    HapticTell,
    RandomizeWorld,
    RemoveObject,
    SpawnObject,
)
from scipy.spatial.transform import Rotation
from std_msgs.msg import Header
from tqdm import tqdm

from haptic_explore.detection import ObjectDetection, detect_object, plan_approach
from haptic_explore.errors import HapticExploreError
from haptic_explore.protocol import (
    OBJECTS,
    Placement,
    ProbeFrame,
    RunSpec,
    disturbance_rng,
    draw_placement,
    probe_frame,
    protocol_runs,
)
from haptic_explore.stability import (
    LiftSensing,
    carried_load_n,
    classify_lift,
    summarize,
)
from regrasp_cell.fsm.machine import Machine, Snapshot, Transition
from regrasp_cell.ros import steps
from regrasp_cell.ros.conversions import points_from_cloud, stamp_from_ns
from regrasp_cell.ros.main import request_shutdown, run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import EVENT_QOS, LATCHED_QOS, SENSOR_QOS
from regrasp_cell.sim import objects as catalog

Goal = TactileHandCommand.Goal


class State(enum.Enum):
    IDLE = enum.auto()
    BEGIN_RUN = enum.auto()
    PLACE_OBJECT = enum.auto()
    DETECT = enum.auto()
    APPROACH = enum.auto()
    START_EXPLORATION = enum.auto()
    PROBE = enum.auto()
    BEST = enum.auto()
    LIFT = enum.auto()
    RECORD = enum.auto()
    RECOVER = enum.auto()
    FINISHED = enum.auto()


class Trigger(enum.Enum):
    START = enum.auto()
    READY = enum.auto()
    DONE = enum.auto()
    PLACED = enum.auto()
    DETECTED = enum.auto()
    APPROACHED = enum.auto()
    STARTED = enum.auto()
    PROBED = enum.auto()
    EXPLORED = enum.auto()
    CHOSEN = enum.auto()
    LIFTED = enum.auto()
    TESTED = enum.auto()
    FAILED = enum.auto()
    RECOVERED = enum.auto()
    NEXT = enum.auto()
    ABORT = enum.auto()


_S, _T = State, Trigger
_FAILING = (_S.BEGIN_RUN, _S.PLACE_OBJECT, _S.DETECT, _S.APPROACH, _S.START_EXPLORATION,
            _S.PROBE, _S.BEST, _S.LIFT)
HAPTIC_TRANSITIONS: tuple[Transition[State, Trigger], ...] = (
    Transition(_S.IDLE, _T.START, _S.BEGIN_RUN),
    Transition(_S.BEGIN_RUN, _T.DONE, _S.FINISHED),
    Transition(_S.BEGIN_RUN, _T.READY, _S.PLACE_OBJECT),
    Transition(_S.PLACE_OBJECT, _T.PLACED, _S.DETECT),
    Transition(_S.DETECT, _T.DETECTED, _S.APPROACH),
    Transition(_S.APPROACH, _T.APPROACHED, _S.START_EXPLORATION),
    Transition(_S.START_EXPLORATION, _T.STARTED, _S.PROBE),
    Transition(_S.PROBE, _T.PROBED, _S.PROBE),
    Transition(_S.PROBE, _T.EXPLORED, _S.BEST),
    Transition(_S.BEST, _T.CHOSEN, _S.LIFT),
    Transition(_S.LIFT, _T.LIFTED, _S.LIFT),
    Transition(_S.LIFT, _T.TESTED, _S.RECORD),
    *(Transition(s, _T.FAILED, _S.RECOVER) for s in _FAILING),
    Transition(_S.RECOVER, _T.RECOVERED, _S.RECORD),
    Transition(_S.RECOVER, _T.FAILED, _S.RECORD),
    Transition(_S.RECORD, _T.NEXT, _S.BEGIN_RUN),
    Transition(_S.RECORD, _T.ABORT, _S.FINISHED),
)
"""The runner's state machine as data (rendered in docs/haptic_protocol.md)."""


def haptic_machine() -> Machine[State, Trigger]:
    return Machine(HAPTIC_TRANSITIONS, State.IDLE)


class StepFailed(steps.StepFailed):
    """A step of a run could not be done; `outcome` and the message go into the record."""

    default_outcome = "failed"


def _positive(config: Any, names: tuple[str, ...]) -> None:
    for name in names:
        v = getattr(config, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"parameter '{name}' must be > 0, got {v!r}")


def _non_negative(config: Any, names: tuple[str, ...]) -> None:
    for name in names:
        v = getattr(config, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"parameter '{name}' must be >= 0, got {v!r}")


@dataclass(frozen=True)
class HapticRunnerConfig:
    cell: str = param("haptic", "cell name in events and status")
    campaign: str = param("haptic", "campaign name: folder under the recorder's bag root")
    objects: list[str] = param(list(OBJECTS), "catalog objects of the protocol (paper: 3)")
    methods: list[str] = param(["grid", "bo", "ubo"], "exploration methods (grid, bo, ubo)")
    runs: int = param(5, "runs per object and method (paper: 5)")
    n_probes: int = param(50, "probes per run (paper: 50)")
    n_lifts: int = param(20, "lifts of the stability test per run (paper: 20)")
    hold_s: float = param(10.0, "time each lift holds the object in the air (paper: 10 s)")
    seed: int = param(0, "campaign seed (explorers, object placements, hand perturbations)")
    place_objects: bool = param(
        True, "simulated cell: the operator's placement is done through /sim_world/spawn and "
        "/sim_world/remove; false on real hardware")
    randomize_world: bool = param(
        True, "simulated cell: each run's hidden world parameters from its seed")
    object_xy_m: list[float] = param([0.45, 0.0], "nominal object position on the table (m)")
    object_name: str = param("haptic_object", "world name of the placed object")
    hand_orientation_xyzw: list[float] = param(
        [1.0, 0.0, 0.0, 0.0], "fixed palm orientation (top-down, fingers along +x)")
    park_position_m: list[float] = param(
        [0.30, 0.45, 0.35], "palm position out of the cameras' view between runs (m)")
    workspace_min_m: list[float] = param([0.295, -0.20, -0.02], "workspace crop, min (m)")
    workspace_max_m: list[float] = param([0.605, 0.20, 0.40], "workspace crop, max (m)")
    plane_distance_m: float = param(0.004, "RANSAC plane inlier distance (m)")
    cluster_eps_m: float = param(
        0.03, "DBSCAN radius of the object cluster (m): bridges a cap seen apart from its body")
    min_object_points: int = param(100, "smallest cluster accepted as the object (points)")
    grip_size_m: float = param(0.165, "thumb to middle fingertip distance, hand wide open (m)")
    hand_offset_m: list[float] = param(
        [0.0, 0.0, 0.025], "x_h, y_h, z_h of Algorithm 1: palm offset from the box top (m)")
    min_palm_height_m: float = param(
        0.155, "lowest palm height above the table: the open fingertips clear it (m)")
    safe_height_m: float = param(0.06, "height of the approach's first step above the close pose")
    along_fraction: float = param(1.0, "probe range along the object, fraction of its length")
    across_half_m: float = param(0.02, "probe range across (grip axis): +- this (m)")
    ubo_input_sigma_m: float = param(
        0.007, "UBO input noise std (m): the placement uncertainty Sigma_x = sigma^2 I")
    probe_object_sigma_m: float = param(0.002, "object re-placement error before a probe (m)")
    lift_object_sigma_m: float = param(0.005, "object pose perturbation of a lift (m)")
    object_yaw_sigma_rad: float = param(0.05, "object yaw perturbation of a lift (rad)")
    hand_sigma_m: float = param(0.005, "hand placement perturbation of a lift (m)")
    contact_threshold_n: float = param(0.3, "CLOSE: a fingertip stops at this force (N)")
    grasp_force_n: float = param(5.0, "CLOSE: then the virtual springs apply this mean force (N)")
    settle_s: float = param(0.3, "wait after the grasp force before reading the sensors (s)")
    lift_height_m: float = param(0.10, "lift of the stability test (m)")
    lift_settle_s: float = param(0.5, "wait after the lift before the hold starts (s)")
    min_load_n: float = param(0.3, "a lift holds when the fingertips carry at least this (N)")
    hold_fraction: float = param(0.5, "dropped when the load falls below this share of its start")
    speed_m_s: float = param(0.15, "palm speed of the moves (m/s)")
    hand_timeout_s: float = param(15.0, "longest wait for a hand command (node clock s)")
    open_timeout_s: float = param(
        1.5, "OPEN: the hand moves on after this even if a finger has not reached the open "
        "posture (node clock s)")
    service_timeout_s: float = param(20.0, "longest wait for a service answer (node clock s)")
    state_timeout_s: float = param(2.0, "longest wait for a fresh tactile state (node clock s)")
    recorder_timeout_s: float = param(30.0, "longest wait for the bag recorder (wall s)")
    leftover_timeout_s: float = param(
        5.0, "at start and resume: longest wait for a driver to end the commands a killed runner "
        "left running, after canceling them (node clock s)")
    max_consecutive_failures: int = param(5, "failed runs in a row that end the campaign")
    status_period_s: float = param(1.0, "CellStatus period (wall s)")
    show_progress: bool = param(True, "progress bar on stderr")
    exit_when_done: bool = param(True, "end the process when the campaign has ended")

    def __post_init__(self) -> None:
        protocol_runs(self.objects, self.methods, self.runs, self.seed)  # names the bad one
        for name in self.objects:
            if name not in catalog.object_names():
                raise ValueError(f"parameter 'objects': unknown catalog object {name!r}")
        for name in ("n_probes", "n_lifts"):
            if getattr(self, name) < 1:
                raise ValueError(f"parameter '{name}' must be >= 1, got {getattr(self, name)}")
        for name, n in (("object_xy_m", 2), ("hand_orientation_xyzw", 4),
                        ("park_position_m", 3), ("workspace_min_m", 3),
                        ("workspace_max_m", 3), ("hand_offset_m", 3)):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"parameter '{name}' must be {n} finite numbers, got "
                                 f"{getattr(self, name)}")
        if np.linalg.norm(self.hand_orientation_xyzw) < 1e-9:
            raise ValueError("parameter 'hand_orientation_xyzw' must be a non-zero quaternion")
        if np.any(np.asarray(self.workspace_max_m) <= np.asarray(self.workspace_min_m)):
            raise ValueError("parameter 'workspace_max_m' must exceed workspace_min_m")
        _positive(self, ("hold_s", "plane_distance_m", "cluster_eps_m", "grip_size_m",
                         "min_palm_height_m", "along_fraction", "across_half_m",
                         "contact_threshold_n", "grasp_force_n", "lift_height_m",
                         "min_load_n", "hold_fraction", "speed_m_s", "hand_timeout_s",
                         "open_timeout_s", "service_timeout_s", "state_timeout_s",
                         "recorder_timeout_s", "leftover_timeout_s", "status_period_s"))
        _non_negative(self, ("safe_height_m", "ubo_input_sigma_m", "probe_object_sigma_m",
                             "lift_object_sigma_m", "object_yaw_sigma_rad", "hand_sigma_m",
                             "settle_s", "lift_settle_s"))
        if self.min_object_points < 1 or self.max_consecutive_failures < 1:
            raise ValueError("parameters 'min_object_points' and 'max_consecutive_failures' "
                             "must be >= 1")


@dataclass
class RunData:
    """What one run measures and decides (published as HapticProbe / HapticLift /
    HapticRunResult)."""

    spec: RunSpec
    started_ns: int
    run_id: str = ""
    detection: ObjectDetection | None = None
    frame: ProbeFrame | None = None
    probes: int = 0
    best_x: np.ndarray | None = None
    best_score: float = 0.0
    best_observed: float = 0.0
    best_criterion: str = ""
    lift_outcomes: list[int] = field(default_factory=list)
    probe_rng: np.random.Generator | None = None
    lift_rng: np.random.Generator | None = None
    outcome: str = ""
    reason: str = ""
    failed: bool = False


def _vec(msg: Any) -> np.ndarray:
    return np.array([msg.x, msg.y, msg.z], dtype=float)


def _forces(state: TactileState) -> np.ndarray:
    return np.array([[f.x, f.y, f.z] for f in state.forces], dtype=float).reshape(-1, 3)


class HapticRunner(steps.RunnerSteps, CellNode):
    """Runs the haptic protocol campaign; stops its cell when the campaign has ended."""

    step_failed = StepFailed

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("haptic_runner", **node_kwargs)
        self.config = declare_config(self, HapticRunnerConfig)
        cfg = self.config
        self.plan = protocol_runs(cfg.objects, cfg.methods, cfg.runs, cfg.seed)
        self.machine = haptic_machine()
        self.machine.on_enter_any(self._on_enter)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        q = np.asarray(cfg.hand_orientation_xyzw, dtype=float)
        self._hand_q = q / np.linalg.norm(q)

        self._events = self.create_publisher(TrialEvent, "/trial_events", EVENT_QOS)
        self._probe_pub = self.create_publisher(HapticProbe, "/haptic/probes", EVENT_QOS)
        self._lift_pub = self.create_publisher(HapticLift, "/haptic/lifts", EVENT_QOS)
        self._run_pub = self.create_publisher(HapticRunResult, "/haptic/runs", EVENT_QOS)
        self._status = self.create_publisher(CellStatus, "/haptic/status", LATCHED_QOS)
        self._hand = ActionClient(self, TactileHandCommand, "/tactile_hand_driver/command")
        self._capture = self.create_client(CaptureClouds, "/depth_camera/capture")
        self._create = self.create_client(HapticCreateRun, "/haptic_explorer/create_run")
        self._ask = self.create_client(HapticAsk, "/haptic_explorer/ask")
        self._tell = self.create_client(HapticTell, "/haptic_explorer/tell")
        self._best = self.create_client(HapticBest, "/haptic_explorer/best")
        self._metric = self.create_client(HapticMetric, "/haptic_explorer/metric")
        self._list = self.create_client(HapticListRuns, "/haptic_explorer/list_runs")
        self._spawn = self.create_client(SpawnObject, "/sim_world/spawn")
        self._remove = self.create_client(RemoveObject, "/sim_world/remove")
        self._randomize = self.create_client(RandomizeWorld, "/sim_world/randomize")
        self._truth = self.create_client(GetObjectPoses, "/sim_world/get_object_poses")
        self._index = self.create_client(GetCampaignIndex, "/bag_recorder/get_index")
        self._tactile: TactileState | None = None
        self.create_subscription(TactileState, "/tactile/state", self._on_tactile, SENSOR_QOS)

        self.data: RunData | None = None
        self.next_index: int | None = None
        self.runs_done = 0
        self.probes_done = 0
        self.lifts_done = 0
        self.outcomes: dict[str, int] = {}
        self._failures_in_row = 0
        self._last_stamp_ns = 0
        self._last_outcome = ""
        self._finish_reason = "done"
        self._run_started_wall: float | None = None
        self._progress: tqdm | None = None
        self.finished = False
        self._handlers = {
            State.BEGIN_RUN: self._begin_run,
            State.PLACE_OBJECT: self._place_object,
            State.DETECT: self._detect,
            State.APPROACH: self._approach,
            State.START_EXPLORATION: self._start_exploration,
            State.PROBE: self._probe,
            State.BEST: self._choose_best,
            State.LIFT: self._lift,
            State.RECORD: self._record,
            State.RECOVER: self._recover,
        }
        # the campaign coroutine holds its callback group while it runs: its own group keeps
        # the default one (responses, subscriptions, timers it waits on) running
        self._start_timer = self.create_timer(
            0.01, self._run, clock=self._steady, callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(cfg.status_period_s, self._publish_status, clock=self._steady)

    def _on_tactile(self, msg: TactileState) -> None:
        self._tactile = msg
        self._message_arrived()

    # ------------------------------------------------------------------ async helpers
    async def _call(self, client: Any, request: Any, what: str, *, check: bool = True) -> Any:
        """Call a service; with `check`, an answer with success=false is a StepFailed."""
        answer = await self._service_answer(client, request, what,
                                            self.config.service_timeout_s)
        if check and not answer.success:
            raise StepFailed(f"{what}: {answer.message}")
        return answer

    async def _hand_command(self, goal: Any, what: str, *, timeout_s: float = 0.0,
                            tolerate_timeout: bool = False) -> TactileHandCommand.Result:
        cfg = self.config
        goal.speed_m_s = float(cfg.speed_m_s)
        goal.timeout_s = float(timeout_s or cfg.hand_timeout_s)
        result = await self._action_result(self._hand, goal, what, goal.timeout_s + 5.0,
                                           goal_timeout_s=cfg.service_timeout_s,
                                           rejected_outcome="hand_failed")
        if tolerate_timeout and result.code == TactileHandCommand.Result.TIMEOUT:
            return result
        if result.code != TactileHandCommand.Result.SUCCEEDED:
            raise StepFailed(f"{what}: code {result.code} {result.message}".strip(),
                             "hand_failed")
        return result

    async def _move(self, position: np.ndarray, what: str) -> None:
        goal = Goal(command=Goal.MOVE)
        goal.target_pose = PoseStamped()
        goal.target_pose.header.frame_id = "world"
        goal.target_pose.header.stamp = self.get_clock().now().to_msg()
        p = goal.target_pose.pose
        p.position.x, p.position.y, p.position.z = (float(v) for v in position)
        (p.orientation.x, p.orientation.y, p.orientation.z,
         p.orientation.w) = (float(v) for v in self._hand_q)
        await self._hand_command(goal, f"move to {what}")

    async def _open(self, what: str) -> None:
        """Release. A finger wedged against the object may not reach the open posture in
        ``open_timeout_s``: the hand then moves away regardless (the object is placed anew
        before the next grasp), so that is not a failure."""
        await self._hand_command(Goal(command=Goal.OPEN), f"open {what}",
                                 timeout_s=self.config.open_timeout_s, tolerate_timeout=True)

    async def _close(self, what: str) -> None:
        cfg = self.config
        await self._hand_command(Goal(command=Goal.CLOSE,
                                      contact_threshold=float(cfg.contact_threshold_n),
                                      grasp_force=float(cfg.grasp_force_n)), f"close {what}")

    async def _lift_hand(self, height_m: float, what: str) -> None:
        await self._hand_command(Goal(command=Goal.LIFT, lift_height_m=float(height_m)), what)

    async def _fresh_tactile(self) -> TactileState:
        """A TactileState stamped after now (the hand after the last command)."""
        return await self._fresh(lambda: self._tactile, "/tactile/state",
                                 self.config.state_timeout_s)
    async def _true_pose(self) -> Pose | None:
        """Ground truth of the object, for the records only (None when not available)."""
        if not self._truth.service_is_ready():
            return None
        try:
            answer = await self._wait(self._truth.call_async(
                GetObjectPoses.Request(names=[self.config.object_name])),
                self.config.service_timeout_s, "ground truth")
        except StepFailed:
            return None
        return answer.poses[0] if answer.success and answer.poses else None

    async def _place(self, placement: Placement | None) -> None:
        """The operator puts the object at its nominal pose plus ``placement``'s object
        error (simulated cell: remove and spawn through sim_world)."""
        cfg = self.config
        if not cfg.place_objects:
            return
        data = self._need_run()
        name = data.spec.object
        await self._call(self._remove, RemoveObject.Request(name=cfg.object_name),
                         "remove the object", check=False)
        spec = catalog.object_spec(name)
        # long side across the grip axis (world x), so the probes run along the object
        yaw = math.pi / 2 if spec.dimensions_m[0] > spec.dimensions_m[1] else 0.0
        xy = np.asarray(cfg.object_xy_m, dtype=float)
        if placement is not None:
            xy = xy + placement.object_dxy_m
            yaw += placement.object_dyaw_rad
        pose = Pose()
        pose.position.x, pose.position.y = float(xy[0]), float(xy[1])
        pose.position.z = float(spec.rest_height_m)
        (pose.orientation.x, pose.orientation.y, pose.orientation.z,
         pose.orientation.w) = (float(v) for v in Rotation.from_euler("z", yaw).as_quat())
        await self._call(self._spawn, SpawnObject.Request(kind=name, name=cfg.object_name,
                                                          pose=pose), "place the object")

    async def _grasp_at(self, x: np.ndarray, placement: Placement, what: str
                        ) -> tuple[np.ndarray, HapticMetric.Response, TactileState]:
        """Re-place the object, approach x (+ the hand error) in two steps, close, apply the
        grasp force, read the fingertips and compute the metric (through haptic_explorer)."""
        frame = self._need_run().frame
        if frame is None:
            raise StepFailed("internal: no probe frame")
        await self._place(placement)
        target = np.asarray(x, dtype=float) + placement.hand_m
        await self._move(frame.palm_position(target, above=True), f"above the {what}")
        palm = frame.palm_position(target)
        await self._move(palm, what)
        await self._close(f"at the {what}")
        await self._sleep(self.config.settle_s)
        state = await self._fresh_tactile()
        metric = await self._call(self._metric, HapticMetric.Request(state=state),
                                  f"metric of the {what}")
        return palm, metric, state

    async def _release_to_above(self, palm: np.ndarray, what: str) -> None:
        await self._open(f"after the {what}")
        frame = self._need_run().frame
        above = palm.copy()
        above[2] = frame.above_z if frame is not None else palm[2]
        await self._move(above, f"above the {what}")

    def _need_run(self) -> RunData:
        if self.data is None:
            raise StepFailed("internal: no run is open")
        return self.data

    # ------------------------------------------------------------------ state handlers
    async def _begin_run(self) -> tuple[Trigger, str]:
        data = self.data
        if data is None:
            return Trigger.DONE, f"{len(self.plan)} runs recorded"
        cfg = self.config
        if cfg.randomize_world:
            await self._call(self._randomize, RandomizeWorld.Request(seed=data.spec.seed),
                             "randomize the world")
        listed = await self._call(self._list, HapticListRuns.Request(), "list exploration runs")
        base = f"{cfg.campaign}-{data.spec.index:04d}"
        taken = {r.run_id for r in listed.runs}
        attempt = 0
        while f"{base}-{attempt}" in taken:
            attempt += 1
        data.run_id = f"{base}-{attempt}"
        await self._open("at the run start")
        await self._move(np.asarray(cfg.park_position_m, dtype=float), "the park pose")
        s = data.spec
        return Trigger.READY, f"run {s.run} of {s.method} on {s.object} ({data.run_id})"

    async def _place_object(self) -> tuple[Trigger, str]:
        await self._place(None)
        return Trigger.PLACED, "object at its nominal place"

    async def _detect(self) -> tuple[Trigger, str]:
        cfg = self.config
        data = self._need_run()
        capture = await self._call(self._capture, CaptureClouds.Request(fused_only=True),
                                   "capture clouds")
        points = points_from_cloud(capture.fused)
        try:
            det = detect_object(points, workspace_min=np.asarray(cfg.workspace_min_m),
                                workspace_max=np.asarray(cfg.workspace_max_m),
                                plane_distance_m=cfg.plane_distance_m,
                                cluster_eps_m=cfg.cluster_eps_m,
                                min_object_points=cfg.min_object_points, seed=data.spec.seed)
        except HapticExploreError as error:
            raise StepFailed(f"detection: {error}", "detection_failed") from error
        data.detection = det
        m, e = det.midpoint, det.extent
        return Trigger.DETECTED, (f"box {e[0] * 100:.1f} x {e[1] * 100:.1f} x {e[2] * 100:.1f} "
                                  f"cm at ({m[0]:.3f}, {m[1]:.3f}, {m[2]:.3f}) m")

    async def _approach(self) -> tuple[Trigger, str]:
        cfg = self.config
        data = self._need_run()
        det = data.detection
        if det is None:
            raise StepFailed("internal: approach without a detection")
        try:
            plan = plan_approach(det, grip_size_m=cfg.grip_size_m,
                                 hand_offset_m=np.asarray(cfg.hand_offset_m),
                                 safe_height_m=cfg.safe_height_m)
        except HapticExploreError as error:  # ApproachError: the paper's exact messages
            raise StepFailed(str(error), "approach_failed") from error
        table_z = float(det.midpoint[2] - det.midpoint_height)
        close_z = max(float(plan.close[2]), table_z + cfg.min_palm_height_m)
        data.frame = probe_frame(det, close_z=close_z, safe_height_m=cfg.safe_height_m,
                                 along_fraction=cfg.along_fraction,
                                 across_half_m=cfg.across_half_m)
        above = plan.above.copy()
        above[2] = data.frame.above_z
        await self._move(above, "above the object (approach step 1)")
        close = plan.close.copy()
        close[2] = close_z
        await self._move(close, "close to the object (approach step 2)")
        await self._move(above, "the exploration start pose")
        return Trigger.APPROACHED, f"palm down to {close_z:.3f} m"

    async def _start_exploration(self) -> tuple[Trigger, str]:
        cfg = self.config
        data = self._need_run()
        frame = data.frame
        if frame is None:
            raise StepFailed("internal: no probe frame")
        var = float(cfg.ubo_input_sigma_m) ** 2
        request = HapticCreateRun.Request(
            method=data.spec.method, run_id=data.run_id,
            bounds=[float(v) for v in frame.bounds.ravel()],
            input_noise_cov=[var, 0.0, 0.0, var], n_probes=int(cfg.n_probes),
            seed=int(data.spec.seed))
        await self._call(self._create, request, "create the exploration run")
        index = cfg.objects.index(data.spec.object)
        data.probe_rng = disturbance_rng(cfg.seed, index, data.spec.run, 0)
        data.lift_rng = disturbance_rng(cfg.seed, index, data.spec.run, 1)
        b = frame.bounds * 100
        return Trigger.STARTED, (f"{data.spec.method} over along [{b[0, 0]:.1f}, {b[0, 1]:.1f}] "
                                 f"x across [{b[1, 0]:.1f}, {b[1, 1]:.1f}] cm")

    async def _probe(self) -> tuple[Trigger, str]:
        cfg = self.config
        data = self._need_run()
        ask = await self._call(self._ask, HapticAsk.Request(run_id=data.run_id), "ask")
        if ask.done:
            return Trigger.EXPLORED, f"{ask.n_observed} probes observed"
        x = np.asarray(ask.x, dtype=float)
        placement = draw_placement(data.probe_rng, object_sigma_m=cfg.probe_object_sigma_m,
                                   yaw_sigma_rad=0.0, hand_sigma_m=0.0)
        palm, metric, state = await self._grasp_at(x, placement, f"probe {data.probes}")
        truth = await self._true_pose()
        tell = await self._call(self._tell, HapticTell.Request(
            run_id=data.run_id, x=[float(v) for v in x], metric=float(metric.q_v)), "tell")
        s = data.spec
        self._probe_pub.publish(HapticProbe(
            header=Header(stamp=self._event_stamp(), frame_id="world"),
            campaign=cfg.campaign, trial_id=s.index, object=s.object, method=s.method,
            run=s.run, run_id=data.run_id, probe=data.probes, x=[float(v) for v in x],
            hand_position=Point(x=float(palm[0]), y=float(palm[1]), z=float(palm[2])),
            q_v=float(metric.q_v), n_contacts=int(metric.n_contacts),
            gws_epsilon=float(metric.gws_epsilon), gws_volume=float(metric.gws_volume),
            force_closure=bool(metric.force_closure), reason=metric.reason, tactile=state,
            best_x=list(tell.best_x), best_score=float(tell.best_score),
            object_pose_true=truth or Pose()))
        data.probes += 1
        self.probes_done += 1
        await self._release_to_above(palm, f"probe {data.probes - 1}")
        return Trigger.PROBED, (f"probe {data.probes}: x ({x[0] * 100:.1f}, {x[1] * 100:.1f}) "
                                f"cm, Q_v {metric.q_v:.3g} from {metric.n_contacts} contacts")

    async def _choose_best(self) -> tuple[Trigger, str]:
        data = self._need_run()
        best = await self._call(self._best, HapticBest.Request(run_id=data.run_id), "best")
        data.best_x = np.asarray(best.x, dtype=float)
        data.best_score, data.best_observed = float(best.score), float(best.observed)
        data.best_criterion = best.criterion
        x = data.best_x * 100
        return Trigger.CHOSEN, (f"best by {best.criterion}: ({x[0]:.1f}, {x[1]:.1f}) cm, "
                                f"observed Q_v {best.observed:.3g}")

    async def _lift(self) -> tuple[Trigger, str]:
        cfg = self.config
        data = self._need_run()
        k = len(data.lift_outcomes)
        if k >= cfg.n_lifts:
            summary = summarize(data.lift_outcomes)
            data.outcome = "completed"
            return Trigger.TESTED, (f"{summary.stable} stable, {summary.partial} partial, "
                                    f"{summary.failure} failure: score "
                                    f"{summary.stability_score:.1f}")
        if data.best_x is None:
            raise StepFailed("internal: lift without a best point")
        placement = draw_placement(data.lift_rng, object_sigma_m=cfg.lift_object_sigma_m,
                                   yaw_sigma_rad=cfg.object_yaw_sigma_rad,
                                   hand_sigma_m=cfg.hand_sigma_m)
        palm, metric, grasped = await self._grasp_at(data.best_x, placement, f"lift {k}")
        before = await self._true_pose()
        await self._lift_hand(cfg.lift_height_m, f"lift {k}")
        await self._sleep(cfg.lift_settle_s)
        start = await self._fresh_tactile()
        await self._sleep(cfg.hold_s)
        end = await self._fresh_tactile()
        after = await self._true_pose()
        sensing = LiftSensing(np.asarray(start.in_contact, dtype=bool),
                              np.asarray(end.in_contact, dtype=bool),
                              carried_load_n(_forces(start)), carried_load_n(_forces(end)))
        result = classify_lift(sensing, min_load_n=cfg.min_load_n,
                               hold_fraction=cfg.hold_fraction)
        rise = (after.position.z - before.position.z) if (after and before) else math.nan
        s = data.spec
        self._lift_pub.publish(HapticLift(
            header=Header(stamp=self._event_stamp(), frame_id="world"),
            campaign=cfg.campaign, trial_id=s.index, object=s.object, method=s.method,
            run=s.run, lift=k, x=[float(v) for v in data.best_x + placement.hand_m],
            hand_offset=[float(v) for v in placement.hand_m],
            object_offset=[float(placement.object_dxy_m[0]), float(placement.object_dxy_m[1]),
                           placement.object_dyaw_rad],
            hand_position=Point(x=float(palm[0]), y=float(palm[1]), z=float(palm[2])),
            outcome=int(result.outcome), outcome_name=result.outcome.name.lower(),
            reason=result.reason, contacts_grasp=[bool(v) for v in grasped.in_contact],
            contacts_hold_start=[bool(v) for v in start.in_contact],
            contacts_hold_end=[bool(v) for v in end.in_contact],
            load_hold_start_n=sensing.load_hold_start_n, load_hold_end_n=sensing.load_hold_end_n,
            q_v=float(metric.q_v), hold_s=float(cfg.hold_s), object_rise_true_m=float(rise)))
        data.lift_outcomes.append(int(result.outcome))
        self.lifts_done += 1
        await self._lift_hand(-cfg.lift_height_m, f"put down after lift {k}")
        await self._release_to_above(palm, f"lift {k}")
        return Trigger.LIFTED, f"lift {k}: {result.outcome.name.lower()} ({result.reason})"

    async def _record(self) -> tuple[Trigger, str]:
        cfg = self.config
        data = self._need_run()
        failed = data.failed
        summary = summarize(data.lift_outcomes)
        det, frame = data.detection, data.frame
        best = data.best_x if data.best_x is not None else np.full(2, math.nan)
        world = frame.palm_position(best)[:2] if (frame is not None and data.best_x is not None
                                                  ) else np.full(2, math.nan)
        s = data.spec
        self._run_pub.publish(HapticRunResult(
            header=Header(stamp=self._event_stamp(), frame_id="world"),
            campaign=cfg.campaign, trial_id=s.index, object=s.object, method=s.method,
            run=s.run, run_id=data.run_id, seed=s.seed,
            box_midpoint=[] if det is None else [float(v) for v in det.midpoint],
            box_extent=[] if det is None else [float(v) for v in det.extent],
            probe_bounds=[] if frame is None else [float(v) for v in frame.bounds.ravel()],
            n_probes=data.probes, best_x=[float(v) for v in best],
            best_world=[float(v) for v in world], best_score=data.best_score,
            best_observed=data.best_observed, best_criterion=data.best_criterion,
            n_lifts=summary.n_lifts, stable=summary.stable, partial=summary.partial,
            failure=summary.failure, success_rate=summary.success_rate,
            stability_score=summary.stability_score, outcome=data.outcome or "failed",
            reason=data.reason))
        outcome = data.outcome or "failed"
        self._publish_event(TrialEvent.TRIAL_ENDED, State.RECORD.name, outcome,
                            data.reason or self.machine.snapshot.reason)
        self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
        self._last_outcome = outcome
        self.runs_done += 1
        self.next_index = s.index + 1
        self.data = None
        if self._progress is not None:
            self._progress.update(1)
        if failed:
            self._failures_in_row += 1
            if self._failures_in_row >= cfg.max_consecutive_failures:
                self._finish_reason = f"{self._failures_in_row} failed runs in a row"
                return Trigger.ABORT, self._finish_reason
        else:
            self._failures_in_row = 0
        return Trigger.NEXT, f"run {s.index} recorded: {outcome}"

    async def _recover(self) -> tuple[Trigger, str]:
        """After a failure: open the hand and park it (the run is recorded afterwards)."""
        try:
            await self._open("to recover")
            await self._move(np.asarray(self.config.park_position_m, dtype=float),
                             "the park pose")
        except StepFailed as error:
            return Trigger.FAILED, f"recovery incomplete: {error}"
        return Trigger.RECOVERED, "hand open at the park pose"

    # ------------------------------------------------------------------ events and status
    def _event_stamp(self) -> Any:
        """Now on the node clock, strictly after the previous stamp (the recorder assigns
        messages to trials by stamp)."""
        self._last_stamp_ns = max(self.get_clock().now().nanoseconds, self._last_stamp_ns + 1)
        return stamp_from_ns(self._last_stamp_ns)

    def _publish_event(self, kind: int, state: str, outcome: str = "", reason: str = "") -> None:
        trial_id = self.data.spec.index if self.data else (self.next_index or 0)
        seed = self.data.spec.seed if self.data else 0
        self._events.publish(TrialEvent(
            stamp=self._event_stamp(), cell=self.config.cell, campaign=self.config.campaign,
            trial_id=trial_id, kind=kind, state=state, outcome=outcome, reason=reason,
            seed=seed))

    def _on_enter(self, snap: Snapshot) -> None:
        if snap.state is State.BEGIN_RUN and self.next_index is not None and (
                self.next_index < len(self.plan)):
            spec = self.plan[self.next_index]
            self.data = RunData(spec=spec, started_ns=self.get_clock().now().nanoseconds)
            self._publish_event(TrialEvent.TRIAL_STARTED, snap.state.name,
                                reason=f"seed {spec.seed}: {spec.method} run {spec.run} on "
                                f"{spec.object}")
        if self.data is not None:
            self._publish_event(TrialEvent.STATE_ENTERED, snap.state.name, reason=snap.reason)
        self._publish_status()

    def _publish_status(self) -> None:
        wall = time.monotonic() - self._run_started_wall if self._run_started_wall else 0.0
        rate = self.runs_done / wall if wall > 0 else 0.0
        probes_s = self.probes_done / wall if wall > 0 else 0.0
        lifts_s = self.lifts_done / wall if wall > 0 else 0.0
        self._status.publish(CellStatus(
            stamp=self.get_clock().now().to_msg(), cell=self.config.cell,
            campaign=self.config.campaign, state=self.machine.state.name,
            trials_done=self.next_index or 0, trials_target=len(self.plan), trials_per_s=rate,
            last_outcome=self._last_outcome,
            message=(f"{self.probes_done} probes ({probes_s:.3f}/s), {self.lifts_done} lifts "
                     f"({lifts_s:.3f}/s) this session")))

    # ------------------------------------------------------------------ the campaign
    async def _run(self) -> None:
        self._start_timer.cancel()
        cfg = self.config
        try:
            await self._ready(self._index, "bag recorder", cfg.recorder_timeout_s)
            answer = await self._wait(
                self._index.call_async(GetCampaignIndex.Request(campaign=cfg.campaign)),
                cfg.recorder_timeout_s, "bag recorder index", steady=True)
            if not answer.success:
                raise StepFailed(f"bag recorder: {answer.message}")
            deadline = time.monotonic() + cfg.recorder_timeout_s
            waited = (self._events, self._probe_pub, self._lift_pub, self._run_pub)
            while any(p.get_subscription_count() == 0 for p in waited):
                if time.monotonic() > deadline:
                    raise StepFailed("nobody subscribes to /trial_events and /haptic/*")
                await self._sleep(0.02, steady=True)
            await self._settle_leftover_goals(
                {"tactile_hand_driver (/tactile_hand_driver/command)": self._hand},
                cfg.leftover_timeout_s, ready_timeout_s=cfg.service_timeout_s)
        except StepFailed as error:
            self.get_logger().error(f"cannot start the campaign: {error}")
            self._finish_reason = str(error)
            self.finished = True
            if cfg.exit_when_done:
                request_shutdown(self)
            return
        self.next_index = int(answer.next_trial_id)
        if self.next_index:
            self.get_logger().info(f"resuming {cfg.campaign} at run {self.next_index}")
        self._run_started_wall = time.monotonic()
        self._progress = tqdm(total=len(self.plan), initial=min(self.next_index, len(self.plan)),
                              desc=f"campaign {cfg.campaign}", unit="run",
                              disable=not cfg.show_progress, file=sys.stderr)
        self.machine.fire(Trigger.START, f"campaign {cfg.campaign}: {len(self.plan)} runs")
        while self.machine.state is not State.FINISHED:
            handler = self._handlers[self.machine.state]
            try:
                trigger, reason = await handler()
            except StepFailed as error:
                self.get_logger().warning(f"{self.machine.state.name} failed: {error}")
                if self.data is not None and not self.data.failed:
                    self.data.failed = True
                    self.data.outcome = error.outcome
                    self.data.reason = str(error)
                trigger, reason = Trigger.FAILED, str(error)
            self.machine.fire(trigger, reason)
        self._progress.close()
        self._publish_event(TrialEvent.CAMPAIGN_ENDED, State.FINISHED.name, "",
                            self._finish_reason)
        self._publish_status()
        self.finished = True
        wall = time.monotonic() - self._run_started_wall
        self.get_logger().info(
            f"campaign {cfg.campaign} ended ({self._finish_reason}): {self.outcomes}; "
            f"{self.probes_done} probes, {self.lifts_done} lifts in {wall:.1f} s wall")
        if cfg.exit_when_done:
            await self._sleep(0.2, steady=True)
            request_shutdown(self)


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: HapticRunner(), args)
