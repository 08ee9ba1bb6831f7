"""What a cell's trial logic talks to, as Protocols over plain records (no ROS types).

A campaign's trial logic (`regrasp_cell.regrasp.trials` and the other methods' `trials`
modules) only awaits these ports. `regrasp_cell.ros.ports` implements them over the drivers'
actions and services; `regrasp_cell.testing.fake_ports` implements them over scripted worlds,
so every recovery path is a unit test without ROS or physics.

Conventions: poses are 4x4 homogeneous matrices in the `world` frame (T_world_x), lengths in
metres unless a name says mm, angles in rad, times in the cell clock's seconds (simulated
seconds under use_sim_time). A port raises `StepFailed` when the other side did not answer in
time or the call itself failed; a command that was answered returns its result code, for the
trial logic to judge.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class MoveCode(enum.IntEnum):
    """How an arm move ended (the MoveArm action's result codes)."""

    SUCCEEDED = 0
    UNREACHABLE = 1
    IK_FAILED = 2
    COLLISION = 3
    TIMEOUT = 4
    BUSY = 5
    INVALID = 6
    CANCELED = 7


@dataclass(frozen=True)
class MoveRequest:
    """A straight-line (or joint-interpolated, `linear` False) move of the tool frame."""

    T_world_hand: np.ndarray
    linear: bool = True
    speed_m_s: float = 0.0  # 0: the driver's default
    angular_speed_rad_s: float = 0.0  # 0: the driver's default
    timeout_s: float = 0.0  # the driver's time limit; 0: its default


@dataclass(frozen=True)
class MoveResult:
    code: MoveCode
    message: str
    T_world_hand: np.ndarray | None  # where the move ended, when the driver says


class GripperAction(enum.IntEnum):
    """The GripperCommand action's commands."""

    OPEN = 0
    CLOSE = 1


class GripperCode(enum.IntEnum):
    """How a gripper command ended (the GripperCommand action's result codes)."""

    SUCCEEDED = 0
    INVALID = 1
    PREEMPTED = 2
    TIMEOUT = 3
    BUSY = 4


@dataclass(frozen=True)
class GripperRequest:
    action: GripperAction
    width_m: float = 0.0  # target opening
    speed_m_s: float = 0.0  # 0: the driver's default
    force_N: float = 0.0  # force limit when closing; 0: the driver's default


@dataclass(frozen=True)
class GripperResult:
    code: GripperCode
    message: str
    gap_m: float
    object_held: bool


@dataclass(frozen=True)
class GripperReading:
    """The gripper's published state."""

    stamp_ns: int
    gap_m: float
    object_held: bool
    effort_N: float = math.nan  # grip force


class EstimateFailure(enum.IntEnum):
    """Why a pose estimate failed (the EstimatePose service's failure codes)."""

    NONE = 0
    NO_POINTS = 1
    NO_CLUSTER = 2
    TOO_FEW_POINTS = 3
    POOR_FITNESS = 4
    BAD_INPUT = 5


@dataclass(frozen=True)
class Capture:
    """A fused capture of the cameras; `cloud` is the adapter's own cloud, passed on to the
    estimator as it is."""

    success: bool
    message: str
    cloud: Any = None
    dropped: tuple[str, ...] = ()
    """Cameras whose frame was lost: the cloud holds the other views only."""


@dataclass(frozen=True)
class EstimateQuery:
    """Where and what to look for; `cloud` None lets the estimator capture by itself."""

    object: str
    roi_min: np.ndarray
    roi_max: np.ndarray
    cloud: Any = None
    T_world_hand: np.ndarray | None = None  # in-hand: the hand whose fingers are removed
    finger_gap_m: float = 0.0


@dataclass(frozen=True)
class PoseEstimate:
    success: bool
    failure: EstimateFailure
    message: str
    T_world_object: np.ndarray | None
    fitness: float


class Clock(Protocol):
    """The cell's clock (simulated under use_sim_time)."""

    def now_ns(self) -> int: ...

    async def sleep(self, seconds: float) -> None: ...


class Arm(Protocol):
    async def move(self, request: MoveRequest, what: str) -> MoveResult: ...

    def tool_pose(self) -> np.ndarray | None:
        """The latest published tool pose (T_world_hand), None before the first."""
        ...


class Gripper(Protocol):
    async def command(self, request: GripperRequest, what: str) -> GripperResult: ...

    async def fresh_state(self) -> GripperReading:
        """A reading stamped at or after now: the state after the last command."""
        ...

    def latest_state(self) -> GripperReading | None: ...


class Cameras(Protocol):
    async def capture(self, roi_min: np.ndarray, roi_max: np.ndarray, what: str) -> Capture: ...


class PoseEstimator(Protocol):
    async def estimate(self, query: EstimateQuery, what: str) -> PoseEstimate: ...


class World(Protocol):
    """The simulated world's operator services (on real hardware: a technician's tools)."""

    async def spawn(self, kind: str, T_world_object: np.ndarray, what: str) -> str:
        """Spawn an object; its name. StepFailed when the world refuses."""
        ...

    async def remove(self, name: str, what: str) -> None: ...

    async def randomize(self, seed: int, what: str) -> str:
        """Draw the hidden world parameters from `seed`; them as JSON."""
        ...

    async def true_poses(self) -> dict[str, np.ndarray] | None:
        """Ground truth of every object (for records only); None when nobody answers."""
        ...

    async def object_names(self, what: str) -> list[str]:
        """The objects in the world (StepFailed when the world does not answer)."""
        ...

    def hidden_params(self) -> str:
        """The latest published hidden parameters (JSON), "" before any."""
        ...

    async def spawn_at(self, kind: str, name: str, pose: QuatPose, what: str) -> str:
        """Spawn an object named `name` at exactly `pose` (no rounding through a matrix: a
        contact simulation amplifies the last bits of a quaternion); its name. StepFailed
        when the world refuses."""
        ...

    async def true_pose(self, name: str) -> QuatPose | None:
        """Ground truth of one object exactly as the world reports it (records only); None
        when nobody answers or there is no such object."""
        ...


class WorldSetup(Protocol):
    """The operator service that rebuilds the simulated world (on real hardware: a technician
    clearing the table)."""

    async def reset(self, seed: int, randomize: bool, what: str) -> str:
        """Rebuild the world from `seed` (nominal when not `randomize`); its hidden parameters
        as JSON. StepFailed when the world refuses."""
        ...



class Reachability(Protocol):
    """The arm's inverse-kinematics check of tool poses, without moving."""

    async def reachable(self, poses: Sequence[np.ndarray], what: str) -> list[bool]:
        """One flag per T_world_hand; StepFailed when the check is refused."""
        ...


class EventKind(enum.IntEnum):
    """The kinds of a campaign's trial events (TrialEvent's constants)."""

    TRIAL_STARTED = 0
    STATE_ENTERED = 1
    TRIAL_ENDED = 2
    CAMPAIGN_ENDED = 3
    COMMAND_RESENT = 4


@dataclass(frozen=True)
class TrialEvent:
    kind: EventKind
    trial_id: int
    seed: int
    state: str
    outcome: str = ""
    reason: str = ""


@dataclass(frozen=True)
class CampaignStatus:
    state: str
    trials_done: int
    trials_target: int
    trials_per_s: float
    last_outcome: str
    message: str


class CampaignLog(Protocol):
    """Where a campaign announces itself: the recorder's index and the event stream."""

    async def open(self) -> int:
        """Wait until the recorder listens; the id of the campaign's next trial (its index's
        next id: 0 for a new campaign). StepFailed when the recorder is not there."""
        ...

    async def settle(self) -> None:
        """End the commands an earlier (killed) runner left running on the drivers."""
        ...

    def event(self, event: TrialEvent) -> None: ...

    async def indexed(self, trial_id: int) -> bool:
        """Whether the recorder holds trial `trial_id`, which just ended: indexed, or its bag
        still closing. Fault when the recorder cannot record the campaign (its storage
        refused a write, it records another runner, it does not answer)."""
        ...

    def status(self, status: CampaignStatus) -> None: ...

    def info(self, message: str) -> None: ...

    def warning(self, message: str) -> None: ...

    def error(self, message: str) -> None: ...


@dataclass(frozen=True)
class QuatPose:
    """A pose as position (m, world) and quaternion (x, y, z, w), kept exactly as commanded or
    reported: for commands and records that must not round through a 4x4 matrix."""

    position_m: np.ndarray
    orientation_xyzw: np.ndarray


@dataclass(frozen=True)
class PointCapture:
    """The cameras' fused cloud as points (N, 3) in the world frame, in the dtype the cameras
    deliver (float32 over ROS)."""

    success: bool
    message: str
    points_m: np.ndarray


class PointCameras(Protocol):
    """Cameras whose fused cloud the trial logic segments itself."""

    async def capture_points(self, what: str, cameras: Sequence[str] = ()) -> PointCapture:
        """One fused capture of the whole views of `cameras` (empty: every camera)."""
        ...


class TactileHandAction(enum.IntEnum):
    """The TactileHandCommand action's commands."""

    OPEN = 0
    CLOSE = 1
    MOVE = 2
    LIFT = 3


class TactileHandCode(enum.IntEnum):
    """How a tactile hand command ended (the TactileHandCommand action's result codes)."""

    SUCCEEDED = 0
    INVALID = 1
    TIMEOUT = 2
    BUSY = 3
    CANCELED = 4


@dataclass(frozen=True)
class TactileHandRequest:
    """One command of a floating multi-finger hand with fingertip sensors."""

    action: TactileHandAction
    target: QuatPose | None = None  # MOVE: the palm pose
    contact_threshold_n: float = 0.0  # CLOSE: a fingertip stops at this force
    grasp_force_n: float = 0.0  # CLOSE: then squeezes with this force
    lift_height_m: float = 0.0  # LIFT (negative: down)
    speed_m_s: float = 0.0  # 0: the driver's default
    timeout_s: float = 0.0  # the driver's time limit; 0: its default


@dataclass(frozen=True)
class TactileHandResult:
    code: TactileHandCode
    message: str
    state: TactileReading | None = None  # the hand as the command ended, when the driver says


@dataclass(frozen=True)
class TactileReading:
    """The hand's published fingertip sensing (the TactileState message, field by field)."""

    stamp_ns: int
    frame_id: str
    fingers: tuple[str, ...]
    forces_n: np.ndarray  # (F, 3) net contact force on each fingertip
    in_contact: np.ndarray  # (F,) bool
    contact_finger: np.ndarray  # (C,) index into fingers of each contact point
    contact_points_m: np.ndarray  # (C, 3)
    contact_normals: np.ndarray  # (C, 3) unit, from fingertip into the object
    hand_pose: QuatPose
    state: str  # the driver's: open, opening, closing, grasping, stopped


class TactileHand(Protocol):
    async def command(self, request: TactileHandRequest, what: str) -> TactileHandResult: ...

    async def fresh_state(self) -> TactileReading:
        """A reading stamped at or after now: the fingertips after the last command."""
        ...
