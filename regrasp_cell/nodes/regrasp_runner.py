"""regrasp_runner: the trial runner of the regrasp cell (paper 000, section IV).

A finite-state machine with recovery (`REGRASP_TRANSITIONS`, executed by regrasp_cell.fsm)
that collects (s, a, grasped, s') data points: locate and pick a cube from the queue, measure
its in-hand state s with the cameras, place it from a fixed height above the platform, regrasp
with a uniformly sampled action a, check the grasp, measure s', and go on with a new action
while the cube stays in hand. A cube left on the platform is measured there and picked up (a
recorded PLATFORM trial); a cube that fell off is counted lost and replaced from the queue
(refilled through the simulator's spawn service when empty). Perception failures are retried,
then the trial ends with outcome perception_failed and the runner recovers.

It talks to the drivers only through ROS interfaces, all calls asynchronous inside one
executor (the campaign is one coroutine; timeouts in the node's clock, i.e. simulated seconds
under use_sim_time). Ground truth (/sim_world/get_object_poses) only fills the record's s_true
fields.

Publishes: `/trial_events` (TrialEvent), `/regrasp/trials` (RegraspTrial, just before
TRIAL_ENDED), `/regrasp/status` (CellStatus, latched, every `status_period_s`).
Uses: `/robot_driver/move` (MoveArm), `/gripper_driver/command` (GripperCommand),
`/gripper/state` (GripperState), `/robot/tool_pose` (PoseStamped), `/depth_camera/capture`
(CaptureClouds), `/pose_estimator/estimate` (EstimatePose), `/sim_world/spawn` (SpawnObject),
`/sim_world/remove` (RemoveObject, lost cubes at a refill),
`/sim_world/get_object_poses` (GetObjectPoses), `/sim_world/randomize` (RandomizeWorld, the
trial's hidden parameters from its seed), `/sim/world_info` (WorldInfo),
`/bag_recorder/get_index` (GetCampaignIndex).
"""

from __future__ import annotations

import enum
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionClient
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from regrasp_cell_interfaces.action import GripperCommand, MoveArm
from regrasp_cell_interfaces.msg import (
    CellStatus,
    GripperState,
    RegraspTrial,
    TrialEvent,
    WorldInfo,
)
from regrasp_cell_interfaces.srv import (
    CaptureClouds,
    EstimatePose,
    GetCampaignIndex,
    GetObjectPoses,
    RandomizeWorld,
    RemoveObject,
    SpawnObject,
)
from std_msgs.msg import Header
from tqdm import tqdm

from regrasp_cell.fsm.machine import Machine, Snapshot, Transition
from regrasp_cell.geometry import lifted, retreat, top_down_hand
from regrasp_cell.perception.state import regrasp_state
from regrasp_cell.regrasp.task import (
    MM,
    ActionSpace,
    PlacePose,
    hand_pose,
    hand_roi,
    platform_edge,
    platform_roi,
    platform_state,
    queue_roi,
    sample_platform_pick,
    top_down_grasp,
)
from regrasp_cell.ros import steps
from regrasp_cell.ros.conversions import (
    matrix_from_pose,
    point_from_vector,
    pose_from_matrix,
    pose_stamped,
    stamp_from_ns,
)
from regrasp_cell.ros.main import request_shutdown, run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import EVENT_QOS, LATCHED_QOS, SENSOR_QOS
from regrasp_cell.sim.scene import SceneConfig, scene_config_from_dict


class State(enum.Enum):
    IDLE = enum.auto()
    BEGIN_TRIAL = enum.auto()
    CHECK_HAND = enum.auto()
    LOCATE_QUEUE = enum.auto()
    REFILL_QUEUE = enum.auto()
    PICK_QUEUE = enum.auto()
    MEASURE_BEFORE = enum.auto()
    RELEASE = enum.auto()
    PLACE = enum.auto()
    LOCATE_PLATFORM = enum.auto()
    REGRASP = enum.auto()
    CHECK_GRASPED = enum.auto()
    MEASURE_AFTER = enum.auto()
    CHECK_PLATFORM = enum.auto()
    RECORD = enum.auto()
    RECOVER = enum.auto()
    FINISHED = enum.auto()


class Trigger(enum.Enum):
    START = enum.auto()
    DONE = enum.auto()
    HAVE_STATE = enum.auto()
    HELD = enum.auto()
    EMPTY = enum.auto()
    ON_PLATFORM = enum.auto()
    NO_CUBE = enum.auto()
    UNKNOWN = enum.auto()
    FOUND = enum.auto()
    NOT_FOUND = enum.auto()
    REFILLED = enum.auto()
    PICKED = enum.auto()
    MISSED = enum.auto()
    MEASURED = enum.auto()
    OUT_OF_PLANE = enum.auto()
    RELEASED = enum.auto()
    PLACED = enum.auto()
    CLOSED = enum.auto()
    NOT_HELD = enum.auto()
    LOST = enum.auto()
    NEXT = enum.auto()
    RECOVERED = enum.auto()
    FAILED = enum.auto()
    ABORT = enum.auto()


_S, _T = State, Trigger
_FAILING = (
    _S.BEGIN_TRIAL, _S.CHECK_HAND, _S.LOCATE_QUEUE, _S.REFILL_QUEUE, _S.PICK_QUEUE,
    _S.MEASURE_BEFORE, _S.RELEASE, _S.PLACE, _S.LOCATE_PLATFORM, _S.REGRASP, _S.CHECK_GRASPED,
    _S.MEASURE_AFTER, _S.CHECK_PLATFORM,
)
REGRASP_TRANSITIONS: tuple[Transition[State, Trigger], ...] = (
    Transition(_S.IDLE, _T.START, _S.BEGIN_TRIAL),
    Transition(_S.BEGIN_TRIAL, _T.DONE, _S.FINISHED),
    Transition(_S.BEGIN_TRIAL, _T.HAVE_STATE, _S.PLACE),
    Transition(_S.BEGIN_TRIAL, _T.HELD, _S.MEASURE_BEFORE),
    Transition(_S.BEGIN_TRIAL, _T.ON_PLATFORM, _S.LOCATE_PLATFORM),
    Transition(_S.BEGIN_TRIAL, _T.NO_CUBE, _S.LOCATE_QUEUE),
    Transition(_S.BEGIN_TRIAL, _T.UNKNOWN, _S.CHECK_HAND),
    Transition(_S.CHECK_HAND, _T.HELD, _S.MEASURE_BEFORE),
    Transition(_S.CHECK_HAND, _T.EMPTY, _S.LOCATE_PLATFORM),
    Transition(_S.LOCATE_QUEUE, _T.FOUND, _S.PICK_QUEUE),
    Transition(_S.LOCATE_QUEUE, _T.NOT_FOUND, _S.REFILL_QUEUE),
    Transition(_S.REFILL_QUEUE, _T.REFILLED, _S.LOCATE_QUEUE),
    Transition(_S.PICK_QUEUE, _T.PICKED, _S.MEASURE_BEFORE),
    Transition(_S.PICK_QUEUE, _T.MISSED, _S.LOCATE_QUEUE),
    Transition(_S.MEASURE_BEFORE, _T.MEASURED, _S.PLACE),
    Transition(_S.MEASURE_BEFORE, _T.OUT_OF_PLANE, _S.RELEASE),
    Transition(_S.RELEASE, _T.RELEASED, _S.LOCATE_PLATFORM),
    Transition(_S.PLACE, _T.PLACED, _S.REGRASP),
    Transition(_S.LOCATE_PLATFORM, _T.FOUND, _S.REGRASP),
    Transition(_S.LOCATE_PLATFORM, _T.NOT_FOUND, _S.LOCATE_QUEUE),
    Transition(_S.REGRASP, _T.CLOSED, _S.CHECK_GRASPED),
    Transition(_S.CHECK_GRASPED, _T.HELD, _S.MEASURE_AFTER),
    Transition(_S.CHECK_GRASPED, _T.NOT_HELD, _S.CHECK_PLATFORM),
    Transition(_S.MEASURE_AFTER, _T.MEASURED, _S.RECORD),
    Transition(_S.MEASURE_AFTER, _T.OUT_OF_PLANE, _S.RECORD),
    Transition(_S.CHECK_PLATFORM, _T.ON_PLATFORM, _S.RECORD),
    Transition(_S.CHECK_PLATFORM, _T.LOST, _S.RECORD),
    *(Transition(s, _T.FAILED, _S.RECOVER) for s in _FAILING),
    Transition(_S.RECOVER, _T.RECOVERED, _S.RECORD),
    Transition(_S.RECOVER, _T.FAILED, _S.RECORD),
    Transition(_S.RECORD, _T.NEXT, _S.BEGIN_TRIAL),
    Transition(_S.RECORD, _T.ABORT, _S.FINISHED),
)
"""The runner's state machine as data (rendered in docs/regrasp_runner.md)."""


def regrasp_machine() -> Machine[State, Trigger]:
    return Machine(REGRASP_TRANSITIONS, State.IDLE)


class Cube(enum.Enum):
    """What the runner believes about the cube between trials (never from ground truth)."""

    UNKNOWN = "unknown"
    NONE = "none"
    IN_HAND = "in_hand"  # held, in-hand state measured (the next trial's s)
    HELD = "held"  # held, not measured (or out of plane)
    ON_PLATFORM = "on_platform"


class StepFailed(steps.StepFailed):
    """A step of a trial could not be done; `outcome` and the message go into the record."""

    default_outcome = "failed"


def _pair(name: str, value: list[float]) -> tuple[float, float]:
    if len(value) != 2 or not all(math.isfinite(v) for v in value) or value[0] > value[1]:
        raise ValueError(f"parameter '{name}' must be [low, high] with low <= high, got {value}")
    return float(value[0]), float(value[1])


@dataclass(frozen=True)
class RunnerConfig:
    cell: str = param("regrasp", "cell name in events and status")
    campaign: str = param("regrasp", "campaign name: folder under the recorder's bag root")
    trials: int = param(300, "campaign size; a resumed campaign runs up to this many trials")
    seed: int = param(0, "campaign seed; trial k draws its actions from seed + k")
    scene: str = param(
        "", "scene config (YAML mapping or file path, as sim_world's): the cell's static "
        "calibration (platform edge, cube queue); empty = SceneConfig defaults"
    )
    object: str = param("cube", "catalog name of the cube for pose estimation and spawning")
    randomize_world: bool = param(
        True, "simulated cell: draw each trial's hidden world parameters from its seed "
        "(/sim_world/randomize) at trial start; false on real hardware"
    )
    action_d_mm: list[float] = param([0.0, 60.0], "range of d (mm): hand centre from the edge")
    action_z_mm: list[float] = param([15.0, 60.0], "range of z (mm): hand above the platform")
    action_alpha_rad: list[float] = param([0.0, math.pi / 2], "range of alpha (rad)")
    place_d_mm: float = param(30.0, "hand centre to edge when placing (the geometric model's c)")
    place_height_mm: float = param(60.0, "fixed hand height above the platform when placing")
    place_alpha_rad: float = param(math.pi / 2, "hand angle when placing (Fig. 1)")
    place_along_edge_mm: float = param(0.0, "hand position along the edge when placing")
    platform_pick_d_spread_mm: float = param(
        30.0, "platform picks: d uniform within +- this of the measured distance from the edge"
    )
    approach_mm: float = param(60.0, "pre-grasp distance along the approach axis")
    lift_mm: float = param(80.0, "lift after a grasp and for in-hand measurements")
    speed_m_s: float = param(0.0, "Cartesian speed of arm moves (m/s); 0 = the driver's default")
    angular_speed_rad_s: float = param(
        0.0, "peak tool rotation speed of the moves that hold or touch the cube (rad/s; the "
        "in-hand view after a grasp turns the hand back to the place's alpha); 0 = the "
        "driver's default"
    )
    queue_carry_speed_m_s: float = param(
        0.0, "Cartesian speed of the move that carries a cube picked from the queue (held "
        "top-down at its centre) across the table to the in-hand view (m/s); 0 = speed_m_s"
    )
    transit_speed_m_s: float = param(
        0.0, "Cartesian speed of the empty hand's moves to a pre-grasp pose, away from a "
        "released cube, to the platform view and home (m/s); 0 = speed_m_s. The moves that "
        "hold or touch the cube (place, grasp, lift, in-hand views) keep speed_m_s"
    )
    transit_angular_speed_rad_s: float = param(
        0.0, "peak tool rotation speed of those empty-hand moves (rad/s); 0 = the driver's "
        "default"
    )
    pregrasp_open_speed_m_s: float = param(
        0.0, "finger speed of the open before a grasp (the hand is empty; m/s); 0 = the "
        "driver's default. The release keeps the driver's default"
    )
    home_xyz_m: list[float] = param([0.40, 0.0, 0.35], "top-down hand home position (m)")
    tilt_tolerance_deg: float = param(10.0, "beyond this tilt a grasp is out of plane")
    max_in_hand_offset_mm: float = param(
        60.0, "an in-hand estimate farther than this from the hand centre is rejected (mm)"
    )
    perception_retries: int = param(2, "recaptures after a failed pose estimate")
    view_yaw_deg: float = param(
        30.0, "in-hand retries turn the hand about the vertical by +- this first (0: same view)"
    )
    pick_retries: int = param(2, "new attempts after a missed queue pick")
    refill_count: int = param(0, "cubes spawned on a refill; 0 = the scene's queue size")
    clear_lost_on_refill: bool = param(
        True, "before a refill, remove every `object` cube from the simulated world, as a "
        "technician picks up the fallen ones (at a refill none is in play); without it lost "
        "cubes pile up and slow the simulation down"
    )
    runner_captures: bool = param(
        True, "capture the fused cloud and send it to the estimator (false: it captures)"
    )
    platform_settle_s: float = param(
        0.6, "after a regrasp the hand does not hold, look at the platform no sooner than this "
        "(node clock s): a cube let go falls and tumbles for a moment (a real cell's guard; in "
        "the simulated cell it made no measurable difference)"
    )
    move_timeout_s: float = param(
        30.0, "time limit of an arm move, sent to the driver (node clock s); the runner waits "
        "state_timeout_s longer for the driver's answer")
    gripper_timeout_s: float = param(10.0, "longest wait for a gripper command (node clock s)")
    service_timeout_s: float = param(20.0, "longest wait for a service answer (node clock s)")
    state_timeout_s: float = param(2.0, "longest wait for a fresh gripper state (node clock s)")
    recorder_timeout_s: float = param(30.0, "longest wait for the bag recorder (wall s)")
    leftover_timeout_s: float = param(
        5.0, "at start and resume: longest wait for a driver to end the commands a killed runner "
        "left running, after canceling them (node clock s)")
    max_consecutive_failures: int = param(20, "failed trials in a row that end the campaign")
    status_period_s: float = param(1.0, "CellStatus period (wall s)")
    show_progress: bool = param(True, "progress bar on stderr")
    exit_when_done: bool = param(True, "end the process when the campaign has ended")
    wait_for_recorder_topics: bool = param(
        True, "start only once /regrasp/trials has a subscriber (the recorder), so no record "
        "is lost to discovery"
    )

    def __post_init__(self) -> None:
        if self.trials < 0:
            raise ValueError(f"parameter 'trials' must be >= 0, got {self.trials}")
        for name in ("action_d_mm", "action_z_mm", "action_alpha_rad"):
            _pair(name, getattr(self, name))
        for name in ("perception_retries", "pick_retries", "refill_count"):
            if getattr(self, name) < 0:
                raise ValueError(f"parameter '{name}' must be >= 0, got {getattr(self, name)}")
        for name in ("move_timeout_s", "gripper_timeout_s", "service_timeout_s",
                     "state_timeout_s", "recorder_timeout_s", "leftover_timeout_s",
                     "status_period_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"parameter '{name}' must be > 0, got {getattr(self, name)}")
        for name in ("speed_m_s", "angular_speed_rad_s", "queue_carry_speed_m_s",
                     "transit_speed_m_s",
                     "transit_angular_speed_rad_s", "pregrasp_open_speed_m_s",
                     "platform_settle_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"parameter '{name}' must be >= 0, got {v}")
        if len(self.home_xyz_m) != 3:
            raise ValueError(f"parameter 'home_xyz_m' must have 3 values, got {self.home_xyz_m}")
        if self.max_consecutive_failures < 1:
            raise ValueError("parameter 'max_consecutive_failures' must be >= 1")

    def action_space(self) -> ActionSpace:
        return ActionSpace(
            d_mm=_pair("action_d_mm", self.action_d_mm),
            z_mm=_pair("action_z_mm", self.action_z_mm),
            alpha_rad=_pair("action_alpha_rad", self.action_alpha_rad),
        )

    def place_pose(self) -> PlacePose:
        return PlacePose(self.place_d_mm, self.place_height_mm, self.place_alpha_rad,
                         self.place_along_edge_mm)


def load_scene(text: str) -> SceneConfig:
    """The scene config from a YAML mapping or a YAML file path (empty: defaults)."""
    if not text.strip():
        return SceneConfig()
    path = Path(text)
    data = yaml.safe_load(path.read_text()) if "\n" not in text and path.is_file() else (
        yaml.safe_load(text)
    )
    if isinstance(data, dict) and "scene" in data and len(data) == 1:
        data = data["scene"]
    try:
        return scene_config_from_dict(data or {})
    except ValueError as error:
        raise ValueError(f"parameter 'scene': {error}") from error


@dataclass
class TrialData:
    """What a trial measures and decides, published as its RegraspTrial."""

    trial_id: int
    seed: int
    condition: int = RegraspTrial.IN_HAND
    s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    a: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    grasped: bool = False
    s_next: np.ndarray | None = None
    outcome: str = ""
    reason: str = ""
    fitness_before: float = 0.0
    fitness_after: float = 0.0
    s_true: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    s_next_true: np.ndarray | None = None
    started_ns: int = 0
    started_wall: float = 0.0
    failed: bool = False
    hidden_params: str = ""
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))


@dataclass
class Estimate:
    T_world_cube: np.ndarray
    fitness: float


class RegraspRunner(steps.RunnerSteps, CellNode):
    """Runs the regrasp campaign; stops its cell when the campaign has ended."""

    step_failed = StepFailed

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("regrasp_runner", **node_kwargs)
        self.config = declare_config(self, RunnerConfig)
        self.scene = load_scene(self.config.scene)
        self.edge = platform_edge(self.scene)
        self.space = self.config.action_space()
        self.place = self.config.place_pose()
        self.cube_size_m = self.scene.cubes.size_m
        self.tilt_tolerance = math.radians(self.config.tilt_tolerance_deg)
        self.view_yaw = math.radians(self.config.view_yaw_deg)

        self.machine = regrasp_machine()
        self.machine.on_enter_any(self._on_enter)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

        self._events = self.create_publisher(TrialEvent, "/trial_events", EVENT_QOS)
        self._records = self.create_publisher(RegraspTrial, "/regrasp/trials", EVENT_QOS)
        self._status = self.create_publisher(CellStatus, "/regrasp/status", LATCHED_QOS)
        self._move = ActionClient(self, MoveArm, "/robot_driver/move")
        self._grip = ActionClient(self, GripperCommand, "/gripper_driver/command")
        self._capture = self.create_client(CaptureClouds, "/depth_camera/capture")
        self._estimate = self.create_client(EstimatePose, "/pose_estimator/estimate")
        self._spawn = self.create_client(SpawnObject, "/sim_world/spawn")
        self._remove = self.create_client(RemoveObject, "/sim_world/remove")
        self._truth = self.create_client(GetObjectPoses, "/sim_world/get_object_poses")
        self._randomize = self.create_client(RandomizeWorld, "/sim_world/randomize")
        self._index = self.create_client(GetCampaignIndex, "/bag_recorder/get_index")
        self._gripper_state: GripperState | None = None
        self._tool_pose: PoseStamped | None = None
        self._hand_pose: PoseStamped | None = None
        self._last_stamp_ns = 0
        self._hidden_params = ""
        self.create_subscription(GripperState, "/gripper/state", self._on_gripper, SENSOR_QOS)
        self.create_subscription(PoseStamped, "/robot/tool_pose", self._on_tool, SENSOR_QOS)
        self.create_subscription(WorldInfo, "/sim/world_info", self._on_world, LATCHED_QOS)

        self.cube = Cube.UNKNOWN
        self.s_in_hand: np.ndarray | None = None
        self.s_in_hand_true: np.ndarray | None = None
        self.s_in_hand_fitness = 0.0
        self.platform_estimate: Estimate | None = None
        # the cube on the platform could not be measured (every capture failed): counted lost,
        # so that the next trial takes a cube from the queue instead of looking again
        self._platform_cube_abandoned = False
        self.trial: TrialData | None = None
        self.next_trial_id: int | None = None
        self.trials_done = 0
        self.lost = 0
        self.outcomes: dict[str, int] = {}
        self._failures_in_row = 0
        self._pick_attempts = 0
        self._refills = 0
        self._queue_cube: Estimate | None = None
        self._along_edge_mm = self.place.along_edge_mm
        self._finish_reason = "done"
        self._last_outcome = ""
        self._started_wall = time.monotonic()
        self._run_started_wall: float | None = None
        self._progress: tqdm | None = None
        self.finished = False
        self._handlers = {
            State.BEGIN_TRIAL: self._begin_trial,
            State.CHECK_HAND: self._check_hand,
            State.LOCATE_QUEUE: self._locate_queue,
            State.REFILL_QUEUE: self._refill_queue,
            State.PICK_QUEUE: self._pick_queue,
            State.MEASURE_BEFORE: self._measure_before,
            State.RELEASE: self._release,
            State.PLACE: self._place,
            State.LOCATE_PLATFORM: self._locate_platform,
            State.REGRASP: self._regrasp,
            State.CHECK_GRASPED: self._check_grasped,
            State.MEASURE_AFTER: self._measure_after,
            State.CHECK_PLATFORM: self._check_platform,
            State.RECORD: self._record,
            State.RECOVER: self._recover,
        }
        # the campaign coroutine holds its callback group while it runs: give it its own, so
        # the default group (responses, subscriptions, timers it waits on) keeps running
        self._start_timer = self.create_timer(
            0.01, self._run, clock=self._steady, callback_group=MutuallyExclusiveCallbackGroup()
        )
        self.create_timer(self.config.status_period_s, self._publish_status, clock=self._steady)

    # ------------------------------------------------------------------ subscriptions
    def _on_gripper(self, msg: GripperState) -> None:
        self._gripper_state = msg
        self._message_arrived()

    def _on_tool(self, msg: PoseStamped) -> None:
        self._tool_pose = msg

    def _on_world(self, msg: WorldInfo) -> None:
        self._hidden_params = msg.hidden_params_json

    # ------------------------------------------------------------------ async helpers
    async def _call(self, client: Any, request: Any, what: str) -> Any:
        return await self._service_answer(client, request, what, self.config.service_timeout_s)

    async def _action(self, client: ActionClient, goal: Any, what: str, timeout_s: float) -> Any:
        return await self._action_result(client, goal, what, timeout_s,
                                         goal_timeout_s=self.config.service_timeout_s)

    async def _move_to(self, T_world_hand: np.ndarray, what: str, *,
                       transit: bool = False, speed_m_s: float = 0.0) -> None:
        """Move the hand; `transit` moves (the empty hand, clear of the cube) go at the
        transit speeds, others at `speed_m_s` (0 = the config's speed_m_s)."""
        if self._hand_pose is not None:
            here = matrix_from_pose(self._hand_pose.pose)
            angle = math.acos(min(1.0, max(-1.0, (np.trace(here[:3, :3].T @ T_world_hand[:3, :3])
                                                  - 1.0) / 2.0)))
            if np.linalg.norm(here[:3, 3] - T_world_hand[:3, 3]) < 5e-4 and angle < 1e-2:
                return  # already there (the last move ended at this pose)
        self._hand_pose = None
        speed = speed_m_s or self.config.speed_m_s
        angular_speed = self.config.angular_speed_rad_s
        if transit:
            speed = self.config.transit_speed_m_s or speed
            angular_speed = self.config.transit_angular_speed_rad_s
        goal = MoveArm.Goal(
            mode=MoveArm.Goal.CARTESIAN,
            target_pose=pose_stamped(T_world_hand, "world", self.get_clock().now().to_msg()),
            linear=True,
            speed=float(speed),
            angular_speed=float(angular_speed),
            timeout_s=float(self.config.move_timeout_s),
        )
        # the driver ends the move at move_timeout_s: wait a little longer for its answer
        result = await self._action(self._move, goal, f"move to {what}",
                                    self.config.move_timeout_s + self.config.state_timeout_s)
        if result.code != MoveArm.Result.SUCCEEDED:
            names = {v: k for k, v in vars(MoveArm.Result).items()
                     if k.isupper() and isinstance(v, int)}
            raise StepFailed(
                f"move to {what}: {names.get(result.code, result.code)} {result.message}".strip(),
                "move_failed",
            )
        final = result.final_pose.pose
        quat = (final.orientation.x, final.orientation.y, final.orientation.z,
                final.orientation.w)
        # the driver's pose at the end of the move; /robot/tool_pose may not have caught up
        self._hand_pose = result.final_pose if any(quat) else None

    async def _gripper(self, command: int, what: str, *,
                       speed_m_s: float = 0.0) -> GripperCommand.Result:
        goal = GripperCommand.Goal(command=command, width_m=0.0 if command else 0.08,
                                   speed_m_s=float(speed_m_s))
        result = await self._action(self._grip, goal, what, self.config.gripper_timeout_s)
        # a close whose fingers were still creeping at the driver's time limit (pushing the cube
        # along the platform) is not a failure: lifting and the held test decide
        timed_out_closing = (
            command == GripperCommand.Goal.CLOSE and result.code == GripperCommand.Result.TIMEOUT
        )
        if result.code != GripperCommand.Result.SUCCEEDED and not timed_out_closing:
            raise StepFailed(f"{what}: code {result.code} {result.message}".strip(),
                             "gripper_failed")
        return result

    async def _fresh_gripper_state(self) -> GripperState:
        """A GripperState stamped after now (the state after the last command)."""
        return await self._fresh(lambda: self._gripper_state, "/gripper/state",
                                 self.config.state_timeout_s)
    def _hand_stamped(self) -> PoseStamped:
        """The hand pose: from the last move's result, else the latest /robot/tool_pose."""
        pose = self._hand_pose or self._tool_pose
        if pose is None:
            raise StepFailed("no hand pose: no move result and no /robot/tool_pose", "failed")
        return pose

    def _hand(self) -> np.ndarray:
        return matrix_from_pose(self._hand_stamped().pose)

    async def _estimate_once(self, roi: tuple[np.ndarray, np.ndarray], what: str,
                             in_hand: bool) -> tuple[Estimate | None, str]:
        """One capture and estimate: (estimate, "") or (None, why); why is "" when the
        estimator found no cluster in the crop box (no cube there)."""
        request = EstimatePose.Request(object=self.config.object,
                                       roi_min=point_from_vector(roi[0]),
                                       roi_max=point_from_vector(roi[1]))
        if in_hand:
            request.in_hand = True
            request.hand_pose = self._hand_stamped()
            gap = self._gripper_state.gap_m if self._gripper_state else self.cube_size_m
            request.finger_gap_m = float(gap)
        if self.config.runner_captures:
            capture = await self._call(
                self._capture, CaptureClouds.Request(fused_only=True, roi_min=request.roi_min,
                                                     roi_max=request.roi_max),
                "capture clouds")
            if not capture.success:
                return None, f"capture: {capture.message}"
            request.cloud = capture.fused
        answer = await self._call(self._estimate, request, f"estimate {what}")
        if answer.success:
            return Estimate(matrix_from_pose(answer.pose.pose), float(answer.fitness)), ""
        # the cameras saw the box and nothing in it: only the noise of the surface under an
        # empty box reaches into it, a few points or none (NO_POINTS is "nothing" only when
        # the capture is known to have worked)
        empty = [EstimatePose.Response.NO_CLUSTER]
        if self.config.runner_captures:
            empty.append(EstimatePose.Response.NO_POINTS)
        if answer.failure in empty and not in_hand:
            return None, ""
        return None, (f"{answer.message or 'failure ' + str(answer.failure)}"
                      f" (fitness {answer.fitness:.2f})")

    def _perception_failed(self, what: str, reasons: list[str]) -> StepFailed:
        return StepFailed(
            f"{what}: pose estimation failed {len(reasons)} times: " + "; ".join(reasons),
            "perception_failed",
        )

    async def _estimate_cube(self, roi: tuple[np.ndarray, np.ndarray],
                             what: str) -> Estimate | None:
        """Capture and estimate, retried with a new capture after a failure.

        None when the estimator finds no cluster in the crop box (no cube there); StepFailed
        (outcome perception_failed) when every attempt failed otherwise.
        """
        reasons: list[str] = []
        for _ in range(1 + self.config.perception_retries):
            estimate, why = await self._estimate_once(roi, what, in_hand=False)
            if estimate is not None or not why:
                return estimate
            reasons.append(why)
        raise self._perception_failed(what, reasons)

    def _view_poses(self) -> list[np.ndarray]:
        """In-hand view poses: the measure pose, then turned about the vertical through the
        hand by +-`view_yaw_deg`, so a retry sees the cube from another side."""
        base = self._measure_pose()
        poses = [base]
        for sign in (1.0, -1.0):
            turn = np.eye(4)
            c, s_ = math.cos(sign * self.view_yaw), math.sin(sign * self.view_yaw)
            turn[:2, :2] = [[c, -s_], [s_, c]]
            T = np.array(base)
            T[:3, :3] = turn[:3, :3] @ base[:3, :3]
            poses.append(T)
        return poses if self.view_yaw > 0 else [base]

    async def _true_poses(self) -> dict[str, np.ndarray]:
        """Ground truth for the record only (the objects named like `object`, e.g. cube_3);
        empty when the simulator does not answer."""
        if not self._truth.service_is_ready():
            return {}
        try:
            answer = await self._wait(self._truth.call_async(GetObjectPoses.Request()),
                                      self.config.service_timeout_s, "ground truth")
        except StepFailed:
            return {}
        if not answer.success:
            return {}
        poses = {n: matrix_from_pose(p) for n, p in zip(answer.names, answer.poses, strict=False)}
        cubes = {n: T for n, T in poses.items() if n.startswith(self.config.object)}
        return cubes or poses

    async def _true_cube(self, T_estimate: np.ndarray) -> np.ndarray | None:
        """The ground-truth pose nearest to an estimate (to fill s_true; decides nothing)."""
        poses = await self._true_poses()
        if not poses:
            return None
        p = T_estimate[:3, 3]
        return min(poses.values(), key=lambda T: float(np.linalg.norm(T[:3, 3] - p)))

    async def _measure_in_hand(self, what: str) -> tuple[np.ndarray, bool, float, np.ndarray]:
        """(s, in_plane, fitness, s_true) of the held cube, from the cameras; a retry first
        turns the hand to the next view pose."""
        views = self._view_poses()
        reasons: list[str] = []
        estimate = None
        for attempt in range(1 + self.config.perception_retries):
            if attempt:
                await self._move_to(views[attempt % len(views)], "another in-hand view")
            T_hand = self._hand()
            estimate, why = await self._estimate_once(hand_roi(T_hand), what, in_hand=True)
            if estimate is not None:
                state = regrasp_state(T_hand, estimate.T_world_cube,
                                      tilt_tolerance_rad=self.tilt_tolerance)
                offset_mm = math.hypot(state.x_mm, state.y_mm, state.offset_closing_mm)
                if offset_mm <= self.config.max_in_hand_offset_mm:
                    break
                # a held cube sits between the fingers: this fit is of something else
                why = (f"estimate {offset_mm:.0f} mm from the hand centre, more than "
                       f"max_in_hand_offset_mm {self.config.max_in_hand_offset_mm:g}")
                estimate = None
            reasons.append(why)
        if estimate is None:
            raise self._perception_failed(what, reasons)
        truth = await self._true_cube(estimate.T_world_cube)
        s_true = np.full(3, np.nan) if truth is None else regrasp_state(T_hand, truth).as_array()
        return state.as_array(), state.in_plane, estimate.fitness, s_true

    # ------------------------------------------------------------------ events and status
    def _event_stamp(self) -> Time:
        """Now on the node clock, strictly after the previous event: a simulated clock that
        ticks coarsely must not give a trial's end and the next trial's start one stamp (the
        recorder assigns messages to trials by stamp)."""
        self._last_stamp_ns = max(self.get_clock().now().nanoseconds, self._last_stamp_ns + 1)
        return stamp_from_ns(self._last_stamp_ns)

    def _publish_event(self, kind: int, state: str, outcome: str = "", reason: str = "") -> None:
        trial_id = self.trial.trial_id if self.trial else (self.next_trial_id or 0)
        seed = self.trial.seed if self.trial else 0
        self._events.publish(
            TrialEvent(
                stamp=self._event_stamp(), cell=self.config.cell,
                campaign=self.config.campaign, trial_id=trial_id, kind=kind, state=state,
                outcome=outcome, reason=reason, seed=seed,
            )
        )

    def _on_enter(self, snap: Snapshot) -> None:
        if snap.state is State.BEGIN_TRIAL and self.next_trial_id is not None and (
            self.next_trial_id < self.config.trials
        ):
            seed = self.config.seed + self.next_trial_id
            self.trial = TrialData(
                trial_id=self.next_trial_id, seed=seed,
                started_ns=self.get_clock().now().nanoseconds, started_wall=time.monotonic(),
                rng=np.random.default_rng(seed),
            )
            self._pick_attempts = 0
            self._publish_event(TrialEvent.TRIAL_STARTED, snap.state.name,
                                reason=f"seed {seed}")
        if self.trial is not None:
            self._publish_event(TrialEvent.STATE_ENTERED, snap.state.name, reason=snap.reason)

    def _publish_status(self) -> None:
        rate = 0.0
        if self._run_started_wall is not None and self.trials_done:
            rate = self.trials_done / max(time.monotonic() - self._run_started_wall, 1e-9)
        done = (self.next_trial_id or 0)
        self._status.publish(
            CellStatus(
                stamp=self.get_clock().now().to_msg(), cell=self.config.cell,
                campaign=self.config.campaign, state=self.machine.state.name,
                trials_done=done, trials_target=self.config.trials, trials_per_s=rate,
                last_outcome=self._last_outcome,
                message=f"cube {self.cube.value}, lost {self.lost}, refills {self._refills}",
            )
        )

    # ------------------------------------------------------------------ the campaign
    async def _run(self) -> None:
        self._start_timer.cancel()
        try:
            await self._ready(self._index, "bag recorder", self.config.recorder_timeout_s)
            answer = await self._wait(
                self._index.call_async(GetCampaignIndex.Request(campaign=self.config.campaign)),
                self.config.recorder_timeout_s, "bag recorder index", steady=True,
            )
            if not answer.success:
                raise StepFailed(f"bag recorder: {answer.message}")
            deadline = time.monotonic() + self.config.recorder_timeout_s
            waited = [self._events] + ([self._records] if self.config.wait_for_recorder_topics
                                       else [])
            while any(p.get_subscription_count() == 0 for p in waited):
                if time.monotonic() > deadline:
                    raise StepFailed("nobody subscribes to /trial_events and /regrasp/trials")
                await self._sleep(0.02, steady=True)
            await self._settle_leftover_goals(
                {"robot_driver (/robot_driver/move)": self._move,
                 "gripper_driver (/gripper_driver/command)": self._grip},
                self.config.leftover_timeout_s, ready_timeout_s=self.config.service_timeout_s)
        except StepFailed as error:
            self.get_logger().error(f"cannot start the campaign: {error}")
            self._finish_reason = str(error)
            self.finished = True
            if self.config.exit_when_done:
                request_shutdown(self)
            return
        self.next_trial_id = int(answer.next_trial_id)
        if self.next_trial_id:
            self.get_logger().info(f"resuming {self.config.campaign} at trial {self.next_trial_id}")
        self._run_started_wall = time.monotonic()
        self._progress = tqdm(
            total=self.config.trials, initial=min(self.next_trial_id, self.config.trials),
            desc=f"campaign {self.config.campaign}", unit="trial",
            disable=not self.config.show_progress, file=sys.stderr,
        )
        self.machine.fire(Trigger.START, f"campaign {self.config.campaign}")
        while self.machine.state is not State.FINISHED:
            handler = self._handlers[self.machine.state]
            try:
                trigger, reason = await handler()
            except StepFailed as error:
                if self.trial is not None and not self.trial.failed:
                    self.trial.failed = True
                    self.trial.outcome = error.outcome
                    self.trial.reason = str(error)
                trigger, reason = Trigger.FAILED, str(error)
            self.machine.fire(trigger, reason)
        self._progress.close()
        self.trial = None
        self._publish_event(TrialEvent.CAMPAIGN_ENDED, State.FINISHED.name, "",
                            self._finish_reason)
        self._publish_status()
        self.finished = True
        self.get_logger().info(
            f"campaign {self.config.campaign} ended ({self._finish_reason}): "
            f"{self.outcomes}, lost {self.lost}"
        )
        if self.config.exit_when_done:
            await self._sleep(0.2, steady=True)
            request_shutdown(self)

    # ------------------------------------------------------------------ state handlers
    async def _begin_trial(self) -> tuple[Trigger, str]:
        if self.trial is None:
            return Trigger.DONE, f"{self.config.trials} trials recorded"
        if self.config.randomize_world:
            answer = await self._call(self._randomize, RandomizeWorld.Request(
                seed=self.trial.seed), "randomize the world")
            if not answer.success:
                raise StepFailed(f"randomize the world: {answer.message}", "failed")
            self.trial.hidden_params = answer.hidden_params_json
        if self.cube is Cube.IN_HAND and self.s_in_hand is not None:
            return Trigger.HAVE_STATE, "cube in hand, s measured after the last regrasp"
        return {
            Cube.HELD: (Trigger.HELD, "cube held, not measured"),
            Cube.IN_HAND: (Trigger.HELD, "cube held, not measured"),
            Cube.ON_PLATFORM: (Trigger.ON_PLATFORM, "cube left on the platform"),
            Cube.NONE: (Trigger.NO_CUBE, "no cube: take one from the queue"),
            Cube.UNKNOWN: (Trigger.UNKNOWN, "cube whereabouts unknown"),
        }[self.cube]

    async def _check_hand(self) -> tuple[Trigger, str]:
        state = await self._fresh_gripper_state()
        if state.object_held:
            self.cube = Cube.HELD
            return Trigger.HELD, f"gripper holds an object (gap {state.gap_m * 1000:.1f} mm)"
        self.cube = Cube.UNKNOWN
        return Trigger.EMPTY, "gripper empty: look on the platform"

    async def _locate_queue(self) -> tuple[Trigger, str]:
        estimate = await self._estimate_cube(queue_roi(self.scene.cubes), "cube in the queue")
        if estimate is None:
            return Trigger.NOT_FOUND, "no cube in the queue"
        self._queue_cube = estimate
        p = estimate.T_world_cube[:3, 3]
        return Trigger.FOUND, f"cube at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"

    async def _refill_queue(self) -> tuple[Trigger, str]:
        if self.config.clear_lost_on_refill:
            await self._clear_lost_cubes()
        count = self.config.refill_count or self.scene.cubes.count
        names = []
        for x, y in self.scene.cubes.positions()[:count]:
            T = np.eye(4)
            yaw = self.scene.cubes.yaw_rad
            T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
            T[:3, 3] = [x, y, 0.5 * self.cube_size_m]
            answer = await self._call(
                self._spawn, SpawnObject.Request(kind=self.config.object,
                                                 pose=pose_from_matrix(T)), "refill the queue")
            if not answer.success:
                raise StepFailed(f"refill the queue: {answer.message}", "refill_failed")
            names.append(answer.name)
        self._refills += 1
        return Trigger.REFILLED, f"queue refilled with {len(names)} cubes"

    async def _clear_lost_cubes(self) -> None:
        """Remove the cubes left from before (fallen off the platform, or given up): the
        simulator's stand-in for a technician; their poses decide nothing."""
        answer = await self._call(self._truth, GetObjectPoses.Request(), "list the lost cubes")
        if not answer.success:
            raise StepFailed(f"list the lost cubes: {answer.message}", "refill_failed")
        for name in answer.names:
            if not name.startswith(f"{self.config.object}_"):
                continue
            removed = await self._call(self._remove, RemoveObject.Request(name=name),
                                       f"remove the lost {name}")
            if not removed.success:
                raise StepFailed(f"remove the lost {name}: {removed.message}", "refill_failed")

    async def _grasp_and_lift(self, T_grasp: np.ndarray, what: str) -> GripperCommand.Result:
        await self._gripper(GripperCommand.Goal.OPEN, f"open before {what}",
                            speed_m_s=self.config.pregrasp_open_speed_m_s)
        await self._move_to(retreat(T_grasp, self.config.approach_mm * MM), f"{what} approach",
                            transit=True)
        await self._move_to(T_grasp, what)
        result = await self._gripper(GripperCommand.Goal.CLOSE, f"close at {what}")
        await self._move_to(lifted(T_grasp, self.config.lift_mm * MM), f"{what} lift")
        return result

    def _measure_pose(self) -> np.ndarray:
        """Where in-hand states are measured: above the place pose, in view of the cameras."""
        return lifted(self.place.pose(self.edge), self.config.lift_mm * MM)

    async def _pick_queue(self) -> tuple[Trigger, str]:
        self._pick_attempts += 1
        if self._queue_cube is None:
            raise StepFailed("internal: queue pick without a located cube")
        T_grasp = top_down_grasp(self._queue_cube.T_world_cube)
        await self._grasp_and_lift(T_grasp, "queue pick")
        state = await self._fresh_gripper_state()
        if not state.object_held:
            if self._pick_attempts > self.config.pick_retries:
                raise StepFailed(f"queue pick missed {self._pick_attempts} times", "pick_failed")
            return Trigger.MISSED, f"queue pick {self._pick_attempts} missed"
        self.cube = Cube.HELD
        await self._move_to(self._measure_pose(), "in-hand view",
                            speed_m_s=self.config.queue_carry_speed_m_s)
        return Trigger.PICKED, "cube picked from the queue"

    async def _measure_before(self) -> tuple[Trigger, str]:
        await self._move_to(self._measure_pose(), "in-hand view")
        s, in_plane, fitness, s_true = await self._measure_in_hand("cube in hand (s)")
        if not in_plane:
            self.cube = Cube.HELD
            return Trigger.OUT_OF_PLANE, "out-of-plane grasp: put the cube on the platform"
        self.cube, self.s_in_hand = Cube.IN_HAND, s
        self.s_in_hand_fitness, self.s_in_hand_true = fitness, s_true
        return Trigger.MEASURED, f"s = ({s[0]:.1f} mm, {s[1]:.1f} mm, {s[2]:.3f} rad)"

    async def _release(self) -> tuple[Trigger, str]:
        T_place = self.place.pose(self.edge)
        await self._move_to(lifted(T_place, self.config.lift_mm * MM), "above the place pose")
        await self._move_to(T_place, "place pose")
        await self._gripper(GripperCommand.Goal.OPEN, "release")
        await self._move_to(retreat(T_place, self.config.approach_mm * MM), "retreat", transit=True)
        self.cube, self.s_in_hand, self.platform_estimate = Cube.ON_PLATFORM, None, None
        return Trigger.RELEASED, "cube released onto the platform"

    async def _place(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        trial.condition = RegraspTrial.IN_HAND
        trial.s = np.array(self.s_in_hand)
        trial.fitness_before = self.s_in_hand_fitness
        trial.s_true = np.array(self.s_in_hand_true)
        trial.a = self.space.sample(trial.rng)
        self._along_edge_mm = self.place.along_edge_mm
        T_place = self.place.pose(self.edge)
        await self._move_to(lifted(T_place, self.config.lift_mm * MM), "above the place pose")
        await self._move_to(T_place, "place pose")
        await self._gripper(GripperCommand.Goal.OPEN, "release on the platform")
        await self._move_to(retreat(T_place, self.config.approach_mm * MM),
                            "retreat from the place", transit=True)
        self.cube, self.s_in_hand, self.platform_estimate = Cube.ON_PLATFORM, None, None
        return Trigger.PLACED, "released from the place height"

    async def _locate_platform(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        estimate = self.platform_estimate
        reason = "pose measured at the end of the last trial"
        if self._platform_cube_abandoned:
            self._platform_cube_abandoned = False
            self.cube = Cube.NONE
            return Trigger.NOT_FOUND, ("the cube on the platform could not be measured: "
                                       "counted lost, take one from the queue")
        if estimate is None:
            roi = platform_roi(self.edge, cube_size_m=self.cube_size_m)
            try:
                estimate = await self._estimate_cube(roi, "cube on the platform")
            except StepFailed as error:
                # the cameras are fixed: another trial would see the same thing (e.g. a cube
                # hanging over the edge); without this the campaign looped on it to its end
                self.lost += 1
                self._platform_cube_abandoned = True
                raise StepFailed(f"{error} (cube counted lost)", error.outcome) from error
            reason = "pose measured on the platform"
        self.platform_estimate = None
        if estimate is None:
            if self.cube is Cube.ON_PLATFORM:
                self.lost += 1
            self.cube = Cube.NONE
            return Trigger.NOT_FOUND, "no cube on the platform: take one from the queue"
        state = platform_state(self.edge, estimate.T_world_cube,
                               tilt_tolerance_rad=self.tilt_tolerance)
        trial.condition = RegraspTrial.PLATFORM
        trial.s = state.as_array()
        trial.fitness_before = estimate.fitness
        truth = await self._true_cube(estimate.T_world_cube)
        if truth is not None:
            trial.s_true = platform_state(self.edge, truth).as_array()
        trial.a = sample_platform_pick(trial.rng, state, self.space,
                                       d_spread_mm=self.config.platform_pick_d_spread_mm)
        self._along_edge_mm = state.y_mm
        self.cube = Cube.ON_PLATFORM
        return Trigger.FOUND, (f"{reason}: x {state.x_mm:.1f} mm, y {state.y_mm:.1f} mm, "
                               f"theta {state.theta_rad:.3f} rad")

    async def _regrasp(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        T_grasp = hand_pose(self.edge, trial.a, along_edge_mm=self._along_edge_mm)
        await self._grasp_and_lift(T_grasp, "regrasp")
        a = trial.a
        return Trigger.CLOSED, f"a = ({a[0]:.1f} mm, {a[1]:.1f} mm, {a[2]:.3f} rad)"

    async def _check_grasped(self) -> tuple[Trigger, str]:
        state = await self._fresh_gripper_state()
        if state.object_held:
            self.cube = Cube.HELD
            return Trigger.HELD, f"object held (gap {state.gap_m * 1000:.1f} mm)"
        return Trigger.NOT_HELD, f"fingers closed on nothing (gap {state.gap_m * 1000:.1f} mm)"

    async def _measure_after(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        await self._move_to(self._measure_pose(), "in-hand view")
        s, in_plane, fitness, s_true = await self._measure_in_hand("cube in hand (s')")
        trial.fitness_after = fitness
        trial.s_next_true = s_true
        if not in_plane:
            trial.grasped, trial.outcome = False, "out_of_plane"
            self.cube = Cube.HELD
            return Trigger.OUT_OF_PLANE, "out-of-plane grasp counts as not grasped"
        trial.grasped, trial.outcome, trial.s_next = True, "grasped", s
        self.cube, self.s_in_hand = Cube.IN_HAND, s
        self.s_in_hand_fitness, self.s_in_hand_true = fitness, s_true
        return Trigger.MEASURED, f"s' = ({s[0]:.1f} mm, {s[1]:.1f} mm, {s[2]:.3f} rad)"

    async def _check_platform(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        trial.grasped = False
        let_go_ns = self.get_clock().now().nanoseconds
        await self._move_to(self._measure_pose(), "view of the platform", transit=True)
        settle_s = (self.config.platform_settle_s
                    - (self.get_clock().now().nanoseconds - let_go_ns) * 1e-9)
        if settle_s > 0:
            await self._sleep(settle_s)
        roi = platform_roi(self.edge, cube_size_m=self.cube_size_m)
        estimate = await self._estimate_cube(roi, "cube on the platform")
        if estimate is None:
            trial.outcome = "lost"
            self.lost += 1
            self.cube, self.platform_estimate = Cube.NONE, None
            return Trigger.LOST, "no cube on the platform: it fell off, count it lost"
        trial.outcome = "on_platform"
        self.cube, self.platform_estimate = Cube.ON_PLATFORM, estimate
        return Trigger.ON_PLATFORM, "cube still on the platform"

    async def _record(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        failed = trial.failed
        if not trial.outcome:
            trial.outcome = "failed"
        self._publish_record(trial)
        self._publish_event(TrialEvent.TRIAL_ENDED, State.RECORD.name, trial.outcome,
                            trial.reason or self.machine.snapshot.reason)
        self.outcomes[trial.outcome] = self.outcomes.get(trial.outcome, 0) + 1
        self._last_outcome = trial.outcome
        self.trials_done += 1
        self.next_trial_id = trial.trial_id + 1
        self.trial = None
        if self._progress is not None:
            self._progress.update(1)
            self._progress.set_postfix_str(f"lost {self.lost}", refresh=False)
        if failed:
            self._failures_in_row += 1
            if self._failures_in_row >= self.config.max_consecutive_failures:
                self._finish_reason = f"{self._failures_in_row} failed trials in a row"
                return Trigger.ABORT, self._finish_reason
        else:
            self._failures_in_row = 0
        return Trigger.NEXT, f"trial {trial.trial_id} recorded: {trial.outcome}"

    async def _recover(self) -> tuple[Trigger, str]:
        """After a failure: put down whatever is held on the platform, go home (the trial
        is recorded afterwards, with the failure's outcome and reason)."""
        self.s_in_hand, self.platform_estimate = None, None
        if self.trial is not None:
            self.trial.grasped, self.trial.s_next = False, None
        let_go = ""
        try:
            state = await self._fresh_gripper_state()
            if state.object_held:
                try:
                    await self._release()
                except StepFailed as error:
                    # the held cube itself can block the way down (caught on the platform):
                    # let go where the hand is, else every later trial meets the same block
                    await self._gripper(GripperCommand.Goal.OPEN, "let go where the hand is")
                    let_go = f"; let go where the hand was ({error})"
            await self._move_to(self._home(), "home", transit=True)
        except StepFailed as error:
            self.cube = Cube.UNKNOWN
            return Trigger.FAILED, f"recovery incomplete: {error}{let_go}"
        self.cube = Cube.UNKNOWN
        return Trigger.RECOVERED, f"hand empty at home{let_go}"

    def _home(self) -> np.ndarray:
        return top_down_hand(self.config.home_xyz_m)

    def _need_trial(self) -> TrialData:
        if self.trial is None:
            raise StepFailed("internal: no trial is open")
        return self.trial

    def _publish_record(self, trial: TrialData) -> None:
        now_ns = self.get_clock().now().nanoseconds
        nan3 = [math.nan] * 3
        s_next = trial.s_next if trial.s_next is not None else None
        self._records.publish(
            RegraspTrial(
                header=Header(stamp=self._event_stamp(), frame_id="platform_edge"),
                campaign=self.config.campaign, trial_id=trial.trial_id, seed=trial.seed,
                condition=trial.condition,
                s=[float(v) for v in trial.s], a=[float(v) for v in trial.a],
                grasped=bool(trial.grasped),
                s_next_valid=s_next is not None,
                s_next=nan3 if s_next is None else [float(v) for v in s_next],
                outcome=trial.outcome, reason=trial.reason,
                fitness_before=float(trial.fitness_before),
                fitness_after=float(trial.fitness_after),
                s_true=[float(v) for v in trial.s_true],
                s_next_true=nan3 if trial.s_next_true is None or s_next is None
                else [float(v) for v in trial.s_next_true],
                s_next_true_valid=trial.s_next_true is not None and s_next is not None
                and bool(np.all(np.isfinite(trial.s_next_true))),
                hidden_params_json=trial.hidden_params or self._hidden_params,
                duration_s=(now_ns - trial.started_ns) * 1e-9,
                wall_duration_s=time.monotonic() - trial.started_wall,
            )
        )


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: RegraspRunner(), args)
