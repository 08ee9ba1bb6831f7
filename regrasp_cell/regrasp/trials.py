"""The regrasp cell's trials (paper 000, section IV), as a state machine over the cell's ports.

A finite-state machine with recovery (`REGRASP_TRANSITIONS`) that collects (s, a, grasped, s')
data points: locate and pick a cube from the queue, measure its in-hand state s with the
cameras, place it from a fixed height above the platform, regrasp with a uniformly sampled
action a, check the grasp, measure s', and go on with a new action while the cube stays in
hand. A cube left on the platform is measured there and picked up (a recorded PLATFORM trial);
a cube that fell off is counted lost and replaced from the queue (refilled through the world's
spawn service when empty). Perception failures are retried, then the trial ends with outcome
perception_failed and the machine recovers. A state s measured in an earlier trial (the cube
kept in hand, or left on the platform) is measured again right before its use, and that
measurement is the trial's s; a cube that moved beyond a tolerance in between is a fault
(`recheck_before_use`, docs/nodes.md "Faults").

`RegraspTrials` is the cell's `TrialLogic` for `regrasp_cell.campaign.CampaignRunner`; it
awaits only the ports (`RegraspPorts`), so it runs the same over ROS (the regrasp_runner node)
and over the scripted fakes of the tests. Ground truth (`World.true_poses`) only fills the
record's s_true fields (the truth when s is used, s' when measured).
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol, TypeVar

import numpy as np

from regrasp_cell.campaign import (
    Arm,
    Cameras,
    Capture,
    Clock,
    EstimateFailure,
    EstimateQuery,
    Fault,
    Gripper,
    GripperAction,
    GripperCode,
    GripperReading,
    GripperRequest,
    GripperResult,
    Handler,
    MoveCode,
    MoveRequest,
    MoveResult,
    PoseEstimator,
    Roles,
    StepFailed,
    Trial,
    World,
    param,
)
from regrasp_cell.campaign.config import CampaignConfig
from regrasp_cell.campaign.effects import (
    ARM_DRIVER,
    CAMERAS,
    Effect,
    Resend,
    TrialEvents,
    effective,
    effective_gripper,
    move_effect,
    publish_resend,
    views_effect,
)
from regrasp_cell.fsm.machine import Machine, Transition
from regrasp_cell.geometry import lifted, retreat, top_down_hand
from regrasp_cell.perception.state import regrasp_state
from regrasp_cell.regrasp.records import Condition, Outcome, RegraspTrialRecord
from regrasp_cell.regrasp.sealed import split_note
from regrasp_cell.regrasp.task import (
    MM,
    ActionSpace,
    PlacePose,
    hand_pose,
    hand_roi,
    on_platform,
    platform_edge,
    platform_roi,
    platform_state,
    queue_roi,
    sample_platform_pick,
    top_down_grasp,
)
from regrasp_cell.sim.scene import SceneConfig

OPEN_WIDTH_M = 0.08  # the gripper's full opening
ALREADY_THERE_M = 5e-4  # a move to within this of the hand's pose (and ALREADY_THERE_RAD) is
ALREADY_THERE_RAD = 1e-2  # skipped: the last move ended there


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
    Transition(_S.MEASURE_AFTER, _T.NOT_HELD, _S.CHECK_PLATFORM),
    Transition(_S.CHECK_PLATFORM, _T.ON_PLATFORM, _S.RECORD),
    Transition(_S.CHECK_PLATFORM, _T.LOST, _S.RECORD),
    *(Transition(s, _T.FAILED, _S.RECOVER) for s in _FAILING),
    Transition(_S.RECOVER, _T.RECOVERED, _S.RECORD),
    Transition(_S.RECOVER, _T.FAILED, _S.RECORD),
    Transition(_S.RECORD, _T.NEXT, _S.BEGIN_TRIAL),
    Transition(_S.RECORD, _T.ABORT, _S.FINISHED),
)
"""The cell's state machine as data (rendered in docs/regrasp_runner.md)."""

ROLES = Roles(idle=_S.IDLE, begin=_S.BEGIN_TRIAL, record=_S.RECORD, finished=_S.FINISHED,
              start=_T.START, failed=_T.FAILED, next=_T.NEXT, abort=_T.ABORT)


def regrasp_machine() -> Machine[State, Trigger]:
    return Machine(REGRASP_TRANSITIONS, State.IDLE)


CUBE_PERIOD_RAD = math.pi / 2  # a cube's state angle is defined up to a quarter turn


def moved_by(s_before: np.ndarray, s_now: np.ndarray) -> tuple[float, float]:
    """How far a cube state moved between two measurements: (distance of (x, y) in mm, angle
    of theta in rad up to a quarter turn)."""
    distance_mm = math.hypot(float(s_now[0] - s_before[0]), float(s_now[1] - s_before[1]))
    turn = abs(float(s_now[2] - s_before[2])) % CUBE_PERIOD_RAD
    return distance_mm, min(turn, CUBE_PERIOD_RAD - turn)


class Cube(enum.Enum):
    """What the runner believes about the cube between trials (never from ground truth)."""

    UNKNOWN = "unknown"
    NONE = "none"
    IN_HAND = "in_hand"  # held, in-hand state measured (the next trial's s)
    HELD = "held"  # held, not measured (or out of plane)
    ON_PLATFORM = "on_platform"


def _pair(name: str, value: list[float]) -> tuple[float, float]:
    if len(value) != 2 or not all(math.isfinite(v) for v in value) or value[0] > value[1]:
        raise ValueError(f"parameter '{name}' must be [low, high] with low <= high, got {value}")
    return float(value[0]), float(value[1])


@dataclass(frozen=True)
class RegraspConfig(CampaignConfig):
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
    refill_after_loss: bool = param(
        True, "after a cube is counted lost, the next cube comes from a refilled queue (every "
        "cube removed, the queue spawned again), as a technician who picks a fallen cube up at "
        "once; otherwise up to a queue's worth of lost cubes piles up at the platform's foot, "
        "and the top of a pile of three stands in the platform's view at the height of a cube "
        "on it (soak: 2 trials in 300 recorded on_platform from such a pile)"
    )
    platform_rest_margin_mm: float = param(
        10.0, "a platform estimate whose centre is farther than this outside the platform top "
        "(or higher than a cube resting on it) is of something else and the look fails: a cube "
        "whose centre is beyond the edge cannot rest there (mm; soak: an estimate 21.5 mm "
        "beyond the edge, fitted to a pile of lost cubes)"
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
    state_timeout_s: float = param(2.0, "longest wait for a fresh gripper state (node clock s)")
    recheck_before_use: bool = param(
        True, "a cube state s measured in an earlier trial (the cube kept in hand, or left on "
        "the platform) is measured again right before its use and that is the trial's s; a "
        "cube that moved beyond the tolerances since is a fault (a disturbance of the cell "
        "between two trials, e.g. a nudge)"
    )
    moved_tolerance_mm: float = param(
        8.0, "a re-measured cube whose (x, y) is farther than this from s moved (mm); above "
        "the spread of two estimates of a still cube (soak: one in-hand estimate is within "
        "4.7 mm of the truth in 99 of 100 trials)"
    )
    moved_tolerance_rad: float = param(
        0.3, "the same for the angle theta, up to a quarter turn (rad)"
    )
    capture_retries: int = param(
        3, "a crop capture with a camera's view missing is taken again this many times (each a "
        "COMMAND_RESENT event), then the trial ends as a fault: an estimate from a partial cloud "
        "can fit something else (soak: a platform cube 165 mm from the truth after a drop)"
    )
    platform_looks: int = param(
        2, "looks at the platform (a cube's state, or that none is there) that must agree "
        "before a first measurement or a regrasp's outcome is taken; 1: one look. A cube still "
        "moving (tumbling, sliding off another) gives looks that disagree"
    )
    max_platform_looks: int = param(
        3, "looks at the platform before the trial ends perception_failed because no "
        "platform_looks of them agree"
    )
    s_next_looks: int = param(
        2, "in-hand looks at s' (each from its own view pose) that must agree before s' is "
        "recorded; 1: the first look is s'. One look can be wrong by 6 to 11 mm and 0.2 to "
        "0.33 rad with a good fitness (soak: 2 to 4 in 190 grasped trials, the cube near a "
        "diagonal theta), a second look from another view is not wrong the same way"
    )
    max_s_next_looks: int = param(
        3, "looks at s' before the trial ends perception_failed because no s_next_looks of "
        "them agree"
    )
    look_agreement_mm: float = param(
        4.0, "two looks agree when their (x, y) are within this (mm): above the spread of "
        "two estimates of a still cube (soak: 2.4 mm from the truth at the 95th percentile)"
    )
    look_agreement_rad: float = param(
        0.12, "... and their theta within this, up to a quarter turn (rad; soak: 0.09 rad "
        "from the truth at the 95th percentile)"
    )
    wait_for_recorder_topics: bool = param(
        True, "start only once /regrasp/trials has a subscriber (the recorder), so no record "
        "is lost to discovery"
    )
    sealed_test_fraction: float = param(
        0.3, "fraction of trials sealed as the report's test set, fixed when the campaign "
        "starts: a trial is a test trial when the SHA-256 of its seed falls below it "
        "(regrasp.sealed); recorded in every trial's start event"
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.trials < 0:
            raise ValueError(f"parameter 'trials' must be >= 0, got {self.trials}")
        for name in ("action_d_mm", "action_z_mm", "action_alpha_rad"):
            _pair(name, getattr(self, name))
        for name in ("perception_retries", "pick_retries", "refill_count"):
            if getattr(self, name) < 0:
                raise ValueError(f"parameter '{name}' must be >= 0, got {getattr(self, name)}")
        for name in ("move_timeout_s", "gripper_timeout_s", "state_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"parameter '{name}' must be > 0, got {getattr(self, name)}")
        if self.capture_retries < 0:
            raise ValueError(f"parameter 'capture_retries' must be >= 0, got "
                             f"{self.capture_retries}")
        if not 1 <= self.platform_looks <= self.max_platform_looks:
            raise ValueError("parameters 'platform_looks' and 'max_platform_looks' must satisfy "
                             f"1 <= platform_looks <= max_platform_looks, got "
                             f"{self.platform_looks} and {self.max_platform_looks}")
        if not 1 <= self.s_next_looks <= self.max_s_next_looks:
            raise ValueError("parameters 's_next_looks' and 'max_s_next_looks' must satisfy "
                             f"1 <= s_next_looks <= max_s_next_looks, got {self.s_next_looks} "
                             f"and {self.max_s_next_looks}")
        for name in ("moved_tolerance_mm", "moved_tolerance_rad", "look_agreement_mm",
                     "look_agreement_rad", "platform_rest_margin_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"parameter '{name}' must be > 0, got {getattr(self, name)}")
        for name in ("speed_m_s", "angular_speed_rad_s", "queue_carry_speed_m_s",
                     "transit_speed_m_s", "transit_angular_speed_rad_s",
                     "pregrasp_open_speed_m_s", "platform_settle_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"parameter '{name}' must be >= 0, got {v}")
        if len(self.home_xyz_m) != 3:
            raise ValueError(f"parameter 'home_xyz_m' must have 3 values, got {self.home_xyz_m}")
        if not 0.0 < self.sealed_test_fraction < 1.0:
            raise ValueError(f"parameter 'sealed_test_fraction' must be in (0, 1), got "
                             f"{self.sealed_test_fraction}")

    def action_space(self) -> ActionSpace:
        return ActionSpace(
            d_mm=_pair("action_d_mm", self.action_d_mm),
            z_mm=_pair("action_z_mm", self.action_z_mm),
            alpha_rad=_pair("action_alpha_rad", self.action_alpha_rad),
        )

    def place_pose(self) -> PlacePose:
        return PlacePose(self.place_d_mm, self.place_height_mm, self.place_alpha_rad,
                         self.place_along_edge_mm)


@dataclass
class RegraspTrial(Trial):
    """What a trial measures and decides while it runs."""

    condition: Condition = Condition.IN_HAND
    s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    a: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    grasped: bool = False
    s_next: np.ndarray | None = None
    fitness_before: float = 0.0
    fitness_after: float = 0.0
    s_true: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    s_next_true: np.ndarray | None = None
    hidden_params: str = ""
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))


@dataclass(frozen=True)
class Estimate:
    T_world_cube: np.ndarray
    fitness: float
    truth: dict[str, np.ndarray] | None = None
    """Ground-truth poses right after the capture (in-hand looks; decides nothing): the world
    goes on while the estimator works, and a held cube can slip in that time."""


@dataclass(frozen=True)
class InHandLook:
    """One in-hand measurement: s (mm, mm, rad), whether the grasp is in plane, the
    estimate's fitness and the true state then (NaN without ground truth; decides nothing)."""

    s: np.ndarray
    in_plane: bool
    fitness: float
    s_true: np.ndarray


class TrialRecords(Protocol):
    """Where the cell's trial records go (the recorder's /regrasp/trials)."""

    def publish(self, record: RegraspTrialRecord) -> None: ...


@dataclass(frozen=True)
class RegraspPorts:
    clock: Clock
    arm: Arm
    gripper: Gripper
    cameras: Cameras
    estimator: PoseEstimator
    world: World
    records: TrialRecords
    events: TrialEvents  # the campaign's event stream (COMMAND_RESENT)


R = TypeVar("R")
L = TypeVar("L")  # one look: an in-hand look, or a platform estimate (None: no cube)


async def _refused_as(outcome: Outcome, call: Awaitable[R]) -> R:
    """The call's result; a refusal (a StepFailed without an outcome) gets `outcome`."""
    try:
        return await call
    except StepFailed as error:
        if error.outcome is not None:
            raise
        raise StepFailed(str(error), outcome) from error


class RegraspTrials:
    """The regrasp cell's trial logic: handlers of `REGRASP_TRANSITIONS` over `RegraspPorts`."""

    roles = ROLES
    failure_outcome = Outcome.FAILED
    unit = "trial"

    def __init__(self, config: RegraspConfig, scene: SceneConfig, ports: RegraspPorts) -> None:
        self.config = config
        self.scene = scene
        self.ports = ports
        self.edge = platform_edge(scene)
        self.space = config.action_space()
        self.place = config.place_pose()
        self.cube_size_m = scene.cubes.size_m
        self.tilt_tolerance = math.radians(config.tilt_tolerance_deg)
        self.view_yaw = math.radians(config.view_yaw_deg)
        self.trial: RegraspTrial | None = None
        self.cube = Cube.UNKNOWN
        self.s_in_hand: np.ndarray | None = None
        self.s_in_hand_true: np.ndarray | None = None
        self.s_in_hand_fitness = 0.0
        self._s_in_hand_trial = -1  # the trial that measured s_in_hand
        self.platform_estimate: Estimate | None = None
        # the cube on the platform could not be measured (every capture failed): counted lost,
        # so that the next trial takes a cube from the queue instead of looking again
        self._platform_cube_abandoned = False
        self.lost = 0
        self._lost_at_refill = 0  # `lost` when the queue was last refilled
        self.refills = 0
        self._pick_attempts = 0
        self._queue_cube: Estimate | None = None
        self._along_edge_mm = self.place.along_edge_mm
        self._T_world_hand: np.ndarray | None = None  # where the last move ended

    # ------------------------------------------------------------------ TrialLogic
    def machine(self) -> Machine[State, Trigger]:
        return regrasp_machine()

    def handlers(self) -> Mapping[State, Handler]:
        return {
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
            State.RECOVER: self._recover,
        }

    def planned(self) -> int:
        return self.config.trials

    def open_trial(self, trial_id: int) -> RegraspTrial | None:
        if trial_id >= self.config.trials:
            return None
        seed = self.config.seed + trial_id
        self.trial = RegraspTrial(trial_id=trial_id, seed=seed,
                                  started_ns=self.ports.clock.now_ns(),
                                  rng=np.random.default_rng(seed))
        self._pick_attempts = 0
        return self.trial

    def start_reason(self, trial: Trial) -> str:
        """The seed and the trial's sealed split, recorded in its bag before it runs."""
        return f"seed {trial.seed}; {split_note(trial.seed, self.config.sealed_test_fraction)}"

    async def close_trial(self, trial: Trial) -> None:
        assert isinstance(trial, RegraspTrial)
        self.ports.records.publish(self.record(trial))

    def counts_as_failure(self, trial: Trial) -> bool:
        return trial.failed

    def status_message(self) -> str:
        return f"cube {self.cube.value}, lost {self.lost}, refills {self.refills}"

    def progress_note(self) -> str:
        return f"lost {self.lost}"

    def record(self, trial: RegraspTrial) -> RegraspTrialRecord:
        """The trial's frozen record, as it ends now."""
        measured = trial.s_next is not None
        return RegraspTrialRecord(
            campaign=self.config.campaign, trial_id=trial.trial_id, seed=trial.seed,
            condition=trial.condition, s=np.array(trial.s, dtype=float),
            a=np.array(trial.a, dtype=float), grasped=bool(trial.grasped),
            s_next=np.array(trial.s_next, dtype=float) if measured else None,
            outcome=trial.outcome, reason=trial.reason,
            fitness_before=float(trial.fitness_before),
            fitness_after=float(trial.fitness_after),
            s_true=np.array(trial.s_true, dtype=float),
            s_next_true=(None if trial.s_next_true is None
                         else np.array(trial.s_next_true, dtype=float)),
            hidden_params_json=trial.hidden_params or self.ports.world.hidden_params(),
            duration_s=(self.ports.clock.now_ns() - trial.started_ns) * 1e-9,
            wall_duration_s=time.monotonic() - trial.started_wall_s,
        )

    # ------------------------------------------------------------------ moved since measured
    def _moved_fault(self, s_before: np.ndarray, s_now: np.ndarray, where: str) -> None:
        """A Fault when the cube moved beyond the tolerances between two measurements."""
        distance_mm, angle_rad = moved_by(s_before, s_now)
        if (distance_mm > self.config.moved_tolerance_mm
                or angle_rad > self.config.moved_tolerance_rad):
            raise Fault(f"cube moved by {distance_mm:.1f} mm and {angle_rad:.2f} rad since it "
                        f"was measured ({where})")

    async def _recheck_in_hand(self, s: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """Measure the held cube again before the place (s came from an earlier trial): a
        Fault when it moved beyond the tolerances, else (s, fitness, s_true) now, the state
        the place starts from (a held cube also turns a little in the fingers between trials)."""
        now = await self._measure_in_hand("cube in hand before the place (s again)")
        if not now.in_plane:
            raise Fault("cube tilted out of plane since it was measured (in hand)")
        self._moved_fault(s, now.s, "in hand")
        return now.s, now.fitness, now.s_true

    async def _recheck_on_platform(self, estimate: Estimate, roi: tuple[np.ndarray, np.ndarray]
                                   ) -> Estimate | None:
        """Measure the cube left on the platform by an earlier trial again before the grasp:
        a Fault when it moved beyond the tolerances, else the new estimate; None when it is not
        there any more (as a first look finds)."""
        now = await self._estimate_cube(roi, "cube on the platform (again)",
                                        check=self._rests_on_platform)
        if now is None:
            return None
        self._moved_fault(platform_state(self.edge, estimate.T_world_cube).as_array(),
                          platform_state(self.edge, now.T_world_cube).as_array(), "on the platform")
        return now

    # ------------------------------------------------------------------ commands
    def _resent(self, resend: Resend) -> None:
        publish_resend(self.ports.events, self.trial, resend)

    async def _move_to(self, T_world_hand: np.ndarray, what: str, *,
                       transit: bool = False, speed_m_s: float = 0.0) -> None:
        """Move the hand; `transit` moves (the empty hand, clear of the cube) go at the
        transit speeds, others at `speed_m_s` (0 = the config's speed_m_s)."""
        cfg = self.config
        here = self._T_world_hand
        if here is not None:
            cos_angle = (np.trace(here[:3, :3].T @ T_world_hand[:3, :3]) - 1.0) / 2.0
            angle = math.acos(min(1.0, max(-1.0, cos_angle)))
            if (np.linalg.norm(here[:3, 3] - T_world_hand[:3, 3]) < ALREADY_THERE_M
                    and angle < ALREADY_THERE_RAD):
                return
        self._T_world_hand = None
        speed = speed_m_s or cfg.speed_m_s
        angular_speed = cfg.angular_speed_rad_s
        if transit:
            speed = cfg.transit_speed_m_s or speed
            angular_speed = cfg.transit_angular_speed_rad_s
        request = MoveRequest(
            T_world_hand=T_world_hand, linear=True, speed_m_s=float(speed),
            angular_speed_rad_s=float(angular_speed), timeout_s=float(cfg.move_timeout_s))

        async def attempt() -> tuple[MoveResult, Effect]:
            result = await self.ports.arm.move(request, f"move to {what}")
            if result.code is not MoveCode.SUCCEEDED:
                raise StepFailed(f"move to {what}: {result.code.name} {result.message}".strip(),
                                 Outcome.MOVE_FAILED)
            reached = result.T_world_hand
            return result, move_effect(T_world_hand, self.ports.arm.tool_pose()
                                       if reached is None else reached)

        result = await effective(attempt, retries=cfg.command_retries, driver=ARM_DRIVER,
                                 command=f"move to {what}", resent=self._resent)
        # the driver's pose at the end of the move; the published tool pose may lag behind
        self._T_world_hand = result.T_world_hand

    async def _gripper(self, action: GripperAction, what: str, *,
                       speed_m_s: float = 0.0) -> GripperResult:
        width_m = 0.0 if action is GripperAction.CLOSE else OPEN_WIDTH_M
        request = GripperRequest(action, width_m=width_m, speed_m_s=float(speed_m_s))

        def judge(result: GripperResult) -> None:
            # a close whose fingers were still creeping at the driver's time limit (pushing the
            # cube along the platform) is not a failure: lifting and the held test decide
            timed_out_closing = (action is GripperAction.CLOSE
                                 and result.code is GripperCode.TIMEOUT)
            if result.code is not GripperCode.SUCCEEDED and not timed_out_closing:
                raise StepFailed(f"{what}: code {int(result.code)} {result.message}".strip(),
                                 Outcome.GRIPPER_FAILED)

        return await effective_gripper(self.ports.gripper, request, what,
                                       retries=self.config.command_retries,
                                       open_width_m=OPEN_WIDTH_M, judge=judge, resent=self._resent)

    async def _fresh_gripper_state(self) -> GripperReading:
        return await self.ports.gripper.fresh_state()

    def _hand(self) -> np.ndarray:
        """The hand pose: from the last move's result, else the latest published tool pose."""
        T = self._T_world_hand if self._T_world_hand is not None else self.ports.arm.tool_pose()
        if T is None:
            raise StepFailed("no hand pose: no move result and no /robot/tool_pose",
                             Outcome.FAILED)
        return T

    # ------------------------------------------------------------------ perception
    async def _estimate_once(self, roi: tuple[np.ndarray, np.ndarray], what: str,
                             in_hand: bool) -> tuple[Estimate | None, str]:
        """One capture and estimate: (estimate, "") or (None, why); why is "" when the
        estimator found no cluster in the crop box (no cube there)."""
        T_world_hand, gap_m = None, 0.0
        if in_hand:
            T_world_hand = self._hand()
            latest = self.ports.gripper.latest_state()
            gap_m = float(latest.gap_m if latest is not None else self.cube_size_m)
        cloud, truth = None, None
        if self.config.runner_captures:
            capture = await self._capture(roi)
            if not capture.success:
                return None, f"capture: {capture.message}"
            cloud = capture.cloud
            if in_hand:
                truth = await self.ports.world.true_poses()
        answer = await self.ports.estimator.estimate(
            EstimateQuery(object=self.config.object, roi_min=roi[0], roi_max=roi[1],
                          cloud=cloud, T_world_hand=T_world_hand, finger_gap_m=gap_m),
            f"estimate {what}")
        if answer.success and answer.T_world_object is not None:
            return Estimate(answer.T_world_object, float(answer.fitness), truth), ""
        # the cameras saw the box and nothing in it: only the noise of the surface under an
        # empty box reaches into it, a few points or none (NO_POINTS is "nothing" only when
        # the capture is known to have worked)
        empty = [EstimateFailure.NO_CLUSTER]
        if self.config.runner_captures:
            empty.append(EstimateFailure.NO_POINTS)
        if answer.failure in empty and not in_hand:
            return None, ""
        return None, (f"{answer.message or 'failure ' + str(int(answer.failure))}"
                      f" (fitness {answer.fitness:.2f})")

    async def _capture(self, roi: tuple[np.ndarray, np.ndarray]) -> Capture:
        """A capture of every camera's view of the crop box, taken again while a view is
        missing (`capture_retries` times, each a COMMAND_RESENT event; then a Fault)."""
        async def attempt() -> tuple[Capture, Effect]:
            capture = await self.ports.cameras.capture(roi[0], roi[1], "capture clouds")
            return capture, views_effect(capture.dropped if capture.success else ())

        return await effective(attempt, retries=self.config.capture_retries, driver=CAMERAS,
                               command="capture clouds", resent=self._resent)

    def _perception_failed(self, what: str, reasons: list[str]) -> StepFailed:
        return StepFailed(
            f"{what}: pose estimation failed {len(reasons)} times: " + "; ".join(reasons),
            Outcome.PERCEPTION_FAILED,
        )

    async def _estimate_cube_agreed(self, roi: tuple[np.ndarray, np.ndarray],
                                    what: str) -> Estimate | None:
        """Looks at the platform (`_estimate_cube`) until `platform_looks` of them agree (the
        same state within the look tolerances, or no cube in each)."""
        async def look_at(k: int, label: str) -> Estimate | None:
            return await self._estimate_cube(roi, label, check=self._rests_on_platform)

        def words(look: Estimate | None) -> str:
            if look is None:
                return "no cube"
            state = platform_state(self.edge, look.T_world_cube)
            return f"({state.x_mm:.1f} mm, {state.y_mm:.1f} mm, {state.theta_rad:.3f} rad)"

        return await self._agreed_looks(what, look_at, self._same_on_platform, words,
                                        self.config.platform_looks,
                                        self.config.max_platform_looks)

    def _same_on_platform(self, one: Estimate | None, other: Estimate | None) -> bool:
        if one is None or other is None:
            return one is None and other is None
        return self._within_look_tolerances(
            platform_state(self.edge, one.T_world_cube).as_array(),
            platform_state(self.edge, other.T_world_cube).as_array())

    def _within_look_tolerances(self, s_one: np.ndarray, s_other: np.ndarray) -> bool:
        distance_mm, angle_rad = moved_by(s_one, s_other)
        return (distance_mm <= self.config.look_agreement_mm
                and angle_rad <= self.config.look_agreement_rad)

    async def _agreed_looks(self, what: str, look_at: Callable[[int, str], Awaitable[L]],
                            agree: Callable[[L, L], bool], words: Callable[[L], str],
                            needed: int, max_looks: int) -> L:
        """Looks (`look_at(k, label)`, k = 0, 1, ...) until `needed` of them agree: the earliest
        look that enough others agree with (one pose estimate can be far off with a good
        fitness; two rarely are the same way). StepFailed (perception_failed) when `max_looks`
        looks leave no such look."""
        looks: list[L] = []
        for k in range(max_looks):
            looks.append(await look_at(k, what if needed == 1 else f"{what}, look {k + 1}"))
            for look in looks:
                if sum(agree(look, other) for other in looks) >= needed:
                    return look
        raise StepFailed(f"{what}: no {needed} of {len(looks)} looks agree within "
                         f"{self.config.look_agreement_mm:g} mm and "
                         f"{self.config.look_agreement_rad:g} rad: "
                         + "; ".join(words(k) for k in looks), Outcome.PERCEPTION_FAILED)

    async def _estimate_cube(self, roi: tuple[np.ndarray, np.ndarray], what: str,
                             check: Callable[[Estimate], str] | None = None) -> Estimate | None:
        """Capture and estimate, retried with a new capture after a failure or after an
        estimate that `check` refuses (it says why, "" to accept).

        None when the estimator finds no cluster in the crop box (no cube there); StepFailed
        (outcome perception_failed) when every attempt failed otherwise.
        """
        reasons: list[str] = []
        for _ in range(1 + self.config.perception_retries):
            estimate, why = await self._estimate_once(roi, what, in_hand=False)
            if estimate is not None and check is not None:
                why = check(estimate)
                estimate = None if why else estimate
            if estimate is not None or not why:
                return estimate
            reasons.append(why)
        raise self._perception_failed(what, reasons)

    def _rests_on_platform(self, estimate: Estimate) -> str:
        """Why a platform estimate cannot be a cube resting on the platform top ("" if it can):
        its centre beyond the top's outline or above a resting cube's height, by more than
        `platform_rest_margin_mm` (a fit to a fallen cube by the edge, or to clutter)."""
        T = estimate.T_world_cube
        margin_mm = self.config.platform_rest_margin_mm
        if on_platform(self.edge, T, cube_size_mm=self.cube_size_m / MM, margin_mm=margin_mm):
            return ""
        p = self.edge.to_edge(T[:3, 3]) / MM
        return (f"estimate at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm in the edge frame does "
                f"not rest on the platform top (platform_rest_margin_mm {margin_mm:g})")

    def _measure_pose(self) -> np.ndarray:
        """Where in-hand states are measured: above the place pose, in view of the cameras."""
        return lifted(self.place.pose(self.edge), self.config.lift_mm * MM)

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

    async def _true_cube(self, estimate: Estimate) -> np.ndarray | None:
        """The ground-truth pose nearest to an estimate (to fill s_true; decides nothing), as
        it was at the capture when known: among the objects named like `object` (e.g.
        cube_3), else among all."""
        poses = estimate.truth or await self.ports.world.true_poses()
        T_estimate = estimate.T_world_cube
        if not poses:
            return None
        cubes = {n: T for n, T in poses.items() if n.startswith(self.config.object)} or poses
        p = T_estimate[:3, 3]
        return min(cubes.values(), key=lambda T: float(np.linalg.norm(T[:3, 3] - p)))

    async def _measure_in_hand(self, what: str, first_view: int = 0) -> InHandLook:
        """The held cube's state from the cameras, looking from view pose `first_view` (0: the
        hand where it is); a retry first turns the hand to the next view pose."""
        views = self._view_poses()
        reasons: list[str] = []
        estimate = None
        for attempt in range(1 + self.config.perception_retries):
            if attempt or first_view:
                await self._move_to(views[(first_view + attempt) % len(views)],
                                    "another in-hand view")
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
        truth = await self._true_cube(estimate)
        s_true = np.full(3, np.nan) if truth is None else regrasp_state(T_hand, truth).as_array()
        return InHandLook(state.as_array(), state.in_plane, estimate.fitness, s_true)

    def _agree(self, one: InHandLook, other: InHandLook) -> bool:
        """Two looks at a held cube agree: both out of plane, or both in plane with states
        within the look agreement tolerances."""
        if one.in_plane != other.in_plane:
            return False
        return not one.in_plane or self._within_look_tolerances(one.s, other.s)

    async def _measure_in_hand_agreed(self, what: str) -> InHandLook:
        """Looks at the held cube from the view poses in turn (look k from view k) until
        `s_next_looks` of them agree (`_agreed_looks`)."""
        async def look_at(k: int, label: str) -> InHandLook:
            return await self._measure_in_hand(label, first_view=k)

        def words(look: InHandLook) -> str:
            return (f"({look.s[0]:.1f} mm, {look.s[1]:.1f} mm, {look.s[2]:.3f} rad)"
                    if look.in_plane else "out of plane")

        return await self._agreed_looks(what, look_at, self._agree, words,
                                        self.config.s_next_looks, self.config.max_s_next_looks)

    # ------------------------------------------------------------------ state handlers
    def _need_trial(self) -> RegraspTrial:
        if self.trial is None:
            raise StepFailed("internal: no trial is open")
        return self.trial

    async def _begin_trial(self) -> tuple[Trigger, str]:
        if self.trial is None:
            return Trigger.DONE, f"{self.config.trials} trials recorded"
        if self.config.randomize_world:
            self.trial.hidden_params = await self.ports.world.randomize(
                self.trial.seed, "randomize the world")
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
        if self.config.refill_after_loss and self.lost > self._lost_at_refill:
            return Trigger.NOT_FOUND, "a cube was lost since the last refill: refill the queue"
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
            names.append(await _refused_as(Outcome.REFILL_FAILED, self.ports.world.spawn(
                self.config.object, T, "refill the queue")))
        self.refills += 1
        self._lost_at_refill = self.lost
        return Trigger.REFILLED, f"queue refilled with {len(names)} cubes"

    async def _clear_lost_cubes(self) -> None:
        """Remove the cubes left from before (fallen off the platform, or given up): the
        simulator's stand-in for a technician; their poses decide nothing."""
        names = await _refused_as(Outcome.REFILL_FAILED,
                                  self.ports.world.object_names("list the lost cubes"))
        for name in names:
            if name.startswith(f"{self.config.object}_"):
                await _refused_as(Outcome.REFILL_FAILED,
                                  self.ports.world.remove(name, f"remove the lost {name}"))

    async def _grasp_and_lift(self, T_grasp: np.ndarray, what: str) -> GripperResult:
        await self._gripper(GripperAction.OPEN, f"open before {what}",
                            speed_m_s=self.config.pregrasp_open_speed_m_s)
        await self._move_to(retreat(T_grasp, self.config.approach_mm * MM), f"{what} approach",
                            transit=True)
        await self._move_to(T_grasp, what)
        result = await self._gripper(GripperAction.CLOSE, f"close at {what}")
        await self._move_to(lifted(T_grasp, self.config.lift_mm * MM), f"{what} lift")
        return result

    async def _pick_queue(self) -> tuple[Trigger, str]:
        self._pick_attempts += 1
        if self._queue_cube is None:
            raise StepFailed("internal: queue pick without a located cube")
        T_grasp = top_down_grasp(self._queue_cube.T_world_cube)
        await self._grasp_and_lift(T_grasp, "queue pick")
        state = await self._fresh_gripper_state()
        if not state.object_held:
            if self._pick_attempts > self.config.pick_retries:
                raise StepFailed(f"queue pick missed {self._pick_attempts} times",
                                 Outcome.PICK_FAILED)
            return Trigger.MISSED, f"queue pick {self._pick_attempts} missed"
        self.cube = Cube.HELD
        await self._move_to(self._measure_pose(), "in-hand view",
                            speed_m_s=self.config.queue_carry_speed_m_s)
        return Trigger.PICKED, "cube picked from the queue"

    async def _measure_before(self) -> tuple[Trigger, str]:
        await self._move_to(self._measure_pose(), "in-hand view")
        look = await self._measure_in_hand("cube in hand (s)")
        s, in_plane, fitness, s_true = look.s, look.in_plane, look.fitness, look.s_true
        if not in_plane:
            self.cube = Cube.HELD
            return Trigger.OUT_OF_PLANE, "out-of-plane grasp: put the cube on the platform"
        self.cube, self.s_in_hand = Cube.IN_HAND, s
        self.s_in_hand_fitness, self.s_in_hand_true = fitness, s_true
        self._s_in_hand_trial = self._need_trial().trial_id
        return Trigger.MEASURED, f"s = ({s[0]:.1f} mm, {s[1]:.1f} mm, {s[2]:.3f} rad)"

    async def _put_down(self, release_what: str, retreat_what: str) -> None:
        """Carry the held cube to the place pose, open, and back off."""
        T_place = self.place.pose(self.edge)
        await self._move_to(lifted(T_place, self.config.lift_mm * MM), "above the place pose")
        await self._move_to(T_place, "place pose")
        await self._gripper(GripperAction.OPEN, release_what)
        await self._move_to(retreat(T_place, self.config.approach_mm * MM), retreat_what,
                            transit=True)
        self.cube, self.s_in_hand, self.platform_estimate = Cube.ON_PLATFORM, None, None

    async def _release(self) -> tuple[Trigger, str]:
        await self._put_down("release", "retreat")
        return Trigger.RELEASED, "cube released onto the platform"

    async def _place(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        trial.condition = Condition.IN_HAND
        trial.s = np.array(self.s_in_hand)
        trial.fitness_before = self.s_in_hand_fitness
        trial.s_true = np.array(self.s_in_hand_true)
        if self.config.recheck_before_use and self._s_in_hand_trial != trial.trial_id:
            trial.s, trial.fitness_before, trial.s_true = await self._recheck_in_hand(trial.s)
        trial.a = self.space.sample(trial.rng)
        self._along_edge_mm = self.place.along_edge_mm
        await self._put_down("release on the platform", "retreat from the place")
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
        roi = platform_roi(self.edge, cube_size_m=self.cube_size_m)
        looked = estimate is not None and self.config.recheck_before_use
        if looked:
            estimate = await self._recheck_on_platform(estimate, roi)
            reason = "pose measured at the end of the last trial and again now"
        if estimate is None and not looked:
            try:
                estimate = await self._estimate_cube_agreed(roi, "cube on the platform")
            except Fault:
                raise  # the cell failed, not the look at this cube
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
        trial.condition = Condition.PLATFORM
        trial.s = state.as_array()
        trial.fitness_before = estimate.fitness
        truth = await self._true_cube(estimate)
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
        look, failed = None, None
        try:
            look = await self._measure_in_hand_agreed("cube in hand (s')")
        except StepFailed as failure:
            if failure.outcome != Outcome.PERCEPTION_FAILED or isinstance(failure, Fault):
                raise
            failed = failure
        gripper = await self._fresh_gripper_state()
        if not gripper.object_held:
            # it slipped out while the cameras looked: a grasp that does not hold the cube
            trial.grasped = False
            return Trigger.NOT_HELD, (f"the cube left the hand while s' was measured (gap "
                                      f"{gripper.gap_m * 1000:.1f} mm)")
        if look is None:
            raise failed
        s, in_plane, fitness, s_true = look.s, look.in_plane, look.fitness, look.s_true
        trial.fitness_after = fitness
        trial.s_next_true = s_true
        if not in_plane:
            trial.grasped, trial.outcome = False, Outcome.OUT_OF_PLANE
            self.cube = Cube.HELD
            return Trigger.OUT_OF_PLANE, "out-of-plane grasp counts as not grasped"
        trial.grasped, trial.outcome, trial.s_next = True, Outcome.GRASPED, s
        self.cube, self.s_in_hand = Cube.IN_HAND, s
        self.s_in_hand_fitness, self.s_in_hand_true = fitness, s_true
        self._s_in_hand_trial = self._need_trial().trial_id
        return Trigger.MEASURED, f"s' = ({s[0]:.1f} mm, {s[1]:.1f} mm, {s[2]:.3f} rad)"

    async def _check_platform(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        trial.grasped = False
        clock = self.ports.clock
        let_go_ns = clock.now_ns()
        await self._move_to(self._measure_pose(), "view of the platform", transit=True)
        settle_s = self.config.platform_settle_s - (clock.now_ns() - let_go_ns) * 1e-9
        if settle_s > 0:
            await clock.sleep(settle_s)
        roi = platform_roi(self.edge, cube_size_m=self.cube_size_m)
        estimate = await self._estimate_cube_agreed(roi, "cube on the platform")
        if estimate is None:
            trial.outcome = Outcome.LOST
            self.lost += 1
            self.cube, self.platform_estimate = Cube.NONE, None
            return Trigger.LOST, "no cube on the platform: it fell off, count it lost"
        trial.outcome = Outcome.ON_PLATFORM
        self.cube, self.platform_estimate = Cube.ON_PLATFORM, estimate
        return Trigger.ON_PLATFORM, "cube still on the platform"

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
                    await self._gripper(GripperAction.OPEN, "let go where the hand is")
                    let_go = f"; let go where the hand was ({error})"
            await self._move_to(top_down_hand(self.config.home_xyz_m), "home", transit=True)
        except StepFailed as error:
            self.cube = Cube.UNKNOWN
            return Trigger.FAILED, f"recovery incomplete: {error}{let_go}"
        self.cube = Cube.UNKNOWN
        return Trigger.RECOVERED, f"hand empty at home{let_go}"
