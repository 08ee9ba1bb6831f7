"""The grasp-and-drop cell's trials (paper 001, sections 5.1-5.2), as a state machine over ports.

A finite-state machine (`GRASP_DROP_TRANSITIONS`) runs steps i-vii: estimate the object pose
(the pose estimator: ICP with hypotheses and a fitness threshold), produce a grasp from the
density server's density aligned to that pose (a random sample, or the best achievable grasp
of 5.2: `best_n` grasps sorted by density, the first the planner accepts), plan (the arm's
reachability of grasp and pre-grasp, then the hand against the floor and the aligned object
model: E_p), approach, close, lift, check the finger gap (collision, empty gripper, drop
during the lift: E_r), drop from `drop_height_m` and repeat. Pose failures, grasps without an
IK solution and respawns are recorded, not counted. After a rejection at step iii the next
trial starts at step ii with the same estimate (5.1), except in best achievable, where the
object is re-dropped first (`next_start`).

The protocol of section 5 (`protocol.protocol`) runs per object: initial density from the
object's cloud (edge cues), optionally a demonstration-based initial density (box planner
grasps as particles), the empirical density fitted by the server (weights 1/(h + C)) from the
successful initial grasps the recorder has closed, then best achievable. A resumed campaign
replays the recorded outcomes through the protocol (`resume`, `protocol.locate`): no trial is
lost or repeated. Ground truth (`World.true_poses`) only fills the record's `T_world_true`.

`GraspDropTrials` is the cell's `TrialLogic` for `regrasp_cell.campaign.CampaignRunner`; it
awaits only `GraspDropPorts`, so it runs the same over ROS (the grasp_drop_runner node) and over
the fakes of `regrasp_cell.testing.fake_grasp_drop`.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from grasp_density.grasp_drop.protocol import (
    GraspPlanner,
    Phase,
    Start,
    choose_grasp,
    drop_pose,
    error_class,
    in_workspace,
    locate,
    next_start,
    object_frame,
    protocol,
)
from grasp_density.grasp_drop.records import GraspDropTrialRecord, Mode, Outcome
from regrasp_cell.campaign import (
    EstimateFailure,
    EstimateQuery,
    GripperAction,
    GripperCode,
    GripperRequest,
    GripperResult,
    Handler,
    MoveCode,
    MoveRequest,
    MoveResult,
    Roles,
    StepFailed,
    Trial,
    param,
)
from regrasp_cell.campaign.config import CampaignConfig
from regrasp_cell.campaign.effects import (
    ARM_DRIVER,
    CAMERAS,
    Effect,
    Resend,
    TrialEvents,
    capture_effect,
    effective,
    effective_gripper,
    move_effect,
    publish_resend,
)
from regrasp_cell.campaign.ports import (
    Arm,
    Clock,
    Gripper,
    PointCameras,
    PointCapture,
    PoseEstimator,
    Reachability,
    World,
)
from regrasp_cell.fsm.machine import Machine, Transition
from regrasp_cell.geometry import lifted, retreat, top_down_hand
from regrasp_cell.sim.objects import model_points

OPEN_WIDTH_M = 0.08  # the gripper's full opening
SPAWN_HEIGHT_FRACTION = 0.5  # a respawned object falls from this fraction of drop_height_m
SEED_RANGE = 2**31  # the respawn orientation's seed is drawn below this


State = enum.Enum("State", [
    "IDLE", "BEGIN_TRIAL", "PREPARE_PHASE", "ESTIMATE_POSE", "RESPAWN", "PRODUCE_GRASP", "PLAN",
    "APPROACH", "CLOSE", "LIFT", "DROP", "RELEASE", "RECORD", "RECOVER", "FINISHED"])
"""The states of a trial (steps i-vii of 5.1 and the campaign's own)."""

Trigger = enum.Enum("Trigger", [
    "START", "DONE", "NEW_PHASE", "READY", "NEED_POSE", "HAVE_POSE", "REDROP", "FOUND",
    "NOT_FOUND", "LEFT_WORKSPACE", "RESPAWNED", "GRASP", "FEASIBLE", "PLANNER_COLLISION",
    "UNREACHABLE", "REACHED", "COLLIDED", "NO_PATH", "HELD", "EMPTY", "DROPPED", "AT_DROP",
    "RELEASED", "NEXT", "FAILED", "RECOVERED", "ABORT"])
"""What a state handler ends with: the transition to take."""


_S, _T = State, Trigger
_FAILING = (_S.BEGIN_TRIAL, _S.PREPARE_PHASE, _S.ESTIMATE_POSE, _S.RESPAWN, _S.PRODUCE_GRASP,
            _S.PLAN, _S.APPROACH, _S.CLOSE, _S.LIFT, _S.DROP, _S.RELEASE)
_ROWS = (
    (_S.IDLE, _T.START, _S.BEGIN_TRIAL),
    (_S.BEGIN_TRIAL, _T.DONE, _S.FINISHED),
    (_S.BEGIN_TRIAL, _T.NEW_PHASE, _S.PREPARE_PHASE),
    (_S.BEGIN_TRIAL, _T.NEED_POSE, _S.ESTIMATE_POSE),          # i: after a physical attempt
    (_S.BEGIN_TRIAL, _T.HAVE_POSE, _S.PRODUCE_GRASP),          # ii: the object did not move
    (_S.BEGIN_TRIAL, _T.REDROP, _S.RESPAWN),                   # best achievable rejected: new pose
    (_S.PREPARE_PHASE, _T.READY, _S.ESTIMATE_POSE),
    (_S.ESTIMATE_POSE, _T.FOUND, _S.PRODUCE_GRASP),
    (_S.ESTIMATE_POSE, _T.NOT_FOUND, _S.RECORD),               # pose failure: not counted
    (_S.ESTIMATE_POSE, _T.LEFT_WORKSPACE, _S.RESPAWN),
    (_S.RESPAWN, _T.RESPAWNED, _S.RECORD),                     # logged, not counted
    (_S.PRODUCE_GRASP, _T.GRASP, _S.PLAN),                     # ii
    (_S.PLAN, _T.FEASIBLE, _S.APPROACH),                       # iii
    (_S.PLAN, _T.PLANNER_COLLISION, _S.RECORD),                # E_p
    (_S.PLAN, _T.UNREACHABLE, _S.RECORD),                      # no IK: not counted
    (_S.APPROACH, _T.REACHED, _S.CLOSE),                       # iv
    (_S.APPROACH, _T.COLLIDED, _S.RECOVER),                    # E_r
    (_S.APPROACH, _T.NO_PATH, _S.RECOVER),                     # not counted
    (_S.CLOSE, _T.HELD, _S.LIFT),                              # v
    (_S.CLOSE, _T.EMPTY, _S.RECOVER),                          # E_r
    (_S.LIFT, _T.HELD, _S.DROP),                               # vi
    (_S.LIFT, _T.DROPPED, _S.RECOVER),                         # E_r
    (_S.LIFT, _T.COLLIDED, _S.RECOVER),                        # E_r
    (_S.LIFT, _T.NO_PATH, _S.RECOVER),                         # no IK for the lift: not counted
    (_S.DROP, _T.AT_DROP, _S.RELEASE),                         # vii
    (_S.RELEASE, _T.RELEASED, _S.RECORD),
    *((s, _T.FAILED, _S.RECOVER) for s in _FAILING),
    (_S.RECOVER, _T.RECOVERED, _S.RECORD),
    (_S.RECOVER, _T.FAILED, _S.RECORD),
    (_S.RECORD, _T.NEXT, _S.BEGIN_TRIAL),
    (_S.RECORD, _T.ABORT, _S.FINISHED),
)
GRASP_DROP_TRANSITIONS: tuple[Transition[State, Trigger], ...] = tuple(
    Transition(*row) for row in _ROWS
)
"""The cell's state machine as data (docs/grasp_drop.md renders it)."""

ROLES = Roles(idle=_S.IDLE, begin=_S.BEGIN_TRIAL, record=_S.RECORD, finished=_S.FINISHED,
              start=_T.START, failed=_T.FAILED, next=_T.NEXT, abort=_T.ABORT)


def grasp_drop_machine() -> Machine[State, Trigger]:
    return Machine(GRASP_DROP_TRANSITIONS, State.IDLE)


@dataclass(frozen=True)
class GraspDropConfig(CampaignConfig):
    cell: str = param("grasp_drop", "cell name in events and status")
    campaign: str = param("grasp_drop", "campaign name: folder under the recorder's bag root")
    objects: list[str] = param(["pan", "knife", "basket"], "catalog objects, in protocol order")
    trials_initial: int = param(100, "counted trials (s + e_r + e_p) from the initial density")
    trials_demo: int = param(0, "counted trials from the demonstration-based initial density")
    trials_empirical: int = param(100, "counted trials from the empirical density")
    trials_best: int = param(50, "counted trials of best achievable grasps (5.2)")
    attempts_factor: float = param(
        20.0, "a phase also ends after this many times its target trials of any outcome")
    seed: int = param(0, "campaign seed; trial k draws its random choices from seed + k")
    randomize_world: bool = param(True, "simulated cell: /sim_world/randomize per trial seed")
    initial_particles: int = param(2000, "particles of the edge-based initial density")
    importance_weighting: int = param(
        0, "GraspDensityFit weighting: 0 paper C = K(mu,mu)/n_h, 1 given C, 2 C = 0 (eq. 14)")
    importance_constant: float = param(0.0, "C when importance_weighting is 1")
    best_n: int = param(100, "grasps drawn and sorted per best-achievable trial (5.2)")
    redrop_best_rejections: bool = param(
        True, "re-drop the object (logged, not counted) after a best-achievable trial whose "
        "every candidate step iii rejected, instead of drawing again at the same pose")
    workspace_min_m: list[float] = param([0.15, -0.35, -0.02], "workspace box low corner (m)")
    workspace_max_m: list[float] = param([0.85, 0.45, 0.25], "workspace box high corner (m)")
    workspace_centre_xy_m: list[float] = param([0.5, 0.05], "where objects are dropped (m)")
    drop_spread_m: float = param(0.08, "drop point uniform within +- this of the centre (m)")
    drop_height_m: float = param(0.5, "hand height when dropping (step vii, about 50 cm)")
    settle_s: float = param(2.0, "sim seconds for a dropped object to come to rest")
    approach_m: float = param(0.08, "pre-grasp distance along the approach axis (m)")
    transit_height_m: float = param(
        0.30, "the hand reaches the pre-grasp straight down from this height (m)")
    lift_m: float = param(0.15, "lift height after the close (m)")
    floor_z_m: float = param(0.0, "height of the floor the objects lie on (m)")
    object_margin_m: float = param(
        0.004, "object points of a cloud: this far above the floor, within this of the model")
    planner_floor_z_m: float = param(
        -0.03, "the planner's floor, below the real one so thin parts can be reached (m)")
    planner_max_object_points: int = param(
        0, "object model points allowed inside the hand before the planner reports E_p")
    model_points: int = param(3000, "object model points of the planner's collision check")
    home_xyz_m: list[float] = param([0.0, 0.45, 0.45], "top-down hand pose out of the way (m)")
    max_pose_failures: int = param(
        3, "pose failures in a row before the object is respawned (the paper's supervisor)")
    max_unreachable: int = param(
        20, "grasps without an IK solution or path in a row before the object is respawned")
    speed_m_s: float = param(0.0, "Cartesian speed of arm moves (m/s); 0 = the driver's")
    move_timeout_s: float = param(
        30.0, "time limit of an arm move, sent to the driver (node clock s)")
    move_answer_grace_s: float = param(
        2.0, "how much longer than move_timeout_s to wait for the driver's answer, which "
        "comes just after its limit (node clock s)")
    gripper_timeout_s: float = param(10.0, "longest wait for a gripper command (node clock s)")
    service_timeout_s: float = param(30.0, "longest wait for a service answer (wall s)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.shards > 1:  # each phase learns from the trials before it: one sequence
            raise ValueError(f"parameter 'shards' must be 1 (got {self.shards}): the grasp-and-"
                             "drop protocol's phases learn from the trials before them, so its "
                             "trials cannot run as shards")
        for name in ("trials_initial", "trials_demo", "trials_empirical", "trials_best",
                     "planner_max_object_points", "max_pose_failures", "max_unreachable"):
            if getattr(self, name) < 0:
                raise ValueError(f"parameter '{name}' must be >= 0, got {getattr(self, name)}")
        for name in ("best_n", "initial_particles", "model_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"parameter '{name}' must be >= 1, got {getattr(self, name)}")
        for name in ("move_timeout_s", "move_answer_grace_s", "gripper_timeout_s",
                     "service_timeout_s", "recorder_timeout_s", "leftover_timeout_s",
                     "status_period_s",
                     "drop_height_m", "approach_m", "lift_m", "settle_s", "object_margin_m",
                     "transit_height_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"parameter '{name}' must be > 0, got {getattr(self, name)}")
        for name, n in (("workspace_min_m", 3), ("workspace_max_m", 3), ("home_xyz_m", 3),
                        ("workspace_centre_xy_m", 2)):
            if len(getattr(self, name)) != n:
                raise ValueError(f"parameter '{name}' must have {n} values")
        if self.importance_weighting not in (0, 1, 2):
            raise ValueError("parameter 'importance_weighting' must be 0, 1 or 2")

    def phases(self) -> list[Phase]:
        trials = {Mode.INITIAL: self.trials_initial, Mode.DEMO: self.trials_demo,
                  Mode.EMPIRICAL: self.trials_empirical, Mode.BEST: self.trials_best}
        return protocol(self.objects, trials, with_demo=self.trials_demo > 0,
                        attempts_factor=self.attempts_factor)


# ----------------------------------------------------------------------------- cell ports
@dataclass(frozen=True)
class ServerAnswer:
    success: bool
    message: str


@dataclass(frozen=True)
class FitRequest:
    """An empirical density fitted from a campaign's recorded successes (GraspDensityFit)."""

    name: str
    source: str  # the density the grasps were drawn from
    weighting: int
    importance_constant: float
    campaign: str
    campaign_object: str
    campaign_mode: Mode


@dataclass(frozen=True)
class FitAnswer:
    success: bool
    message: str
    importance_constant: float  # C used


@dataclass(frozen=True)
class GraspSample:
    """Grasps drawn from a density aligned to the object: (T_world_grasp, density) each."""

    success: bool
    message: str
    grasps: tuple[tuple[np.ndarray, float], ...]


@dataclass(frozen=True)
class DemoGrasps:
    """The box planner's ranked grasps; `grasps` is the adapter's own list of them, handed to
    `DensityServer.set_particles` as it is."""

    message: str
    count: int
    grasps: Any = None


class RecordSink(Protocol):
    """The recorder's /grasp_drop/trials."""

    def publish(self, record: GraspDropTrialRecord) -> None: ...


class DensityServer(Protocol):
    """The grasp density server: this campaign's densities by name (saved in its folder)."""

    async def load(self, name: str, path: str, what: str) -> ServerAnswer: ...

    async def set_initial(self, name: str, object_points_m: np.ndarray,
                          T_world_object: np.ndarray, n_particles: int,
                          what: str) -> ServerAnswer:
        """The edge-based initial density of the object's points (4.3), saved."""
        ...

    async def set_particles(self, name: str, grasps: Any, T_world_object: np.ndarray,
                            what: str) -> ServerAnswer:
        """A density with the planner's grasps (`DemoGrasps.grasps`) as particles, saved."""
        ...

    async def fit(self, request: FitRequest, what: str) -> FitAnswer: ...

    async def sample(self, name: str, n: int, T_world_object: np.ndarray,
                     sort_by_density: bool, what: str) -> GraspSample: ...


class DemoPlanner(Protocol):
    """The box grasp planner (paper 002) as the demonstrator of 5.3."""

    async def plan(self, object_points_m: np.ndarray, environment_points_m: np.ndarray,
                   what: str) -> DemoGrasps: ...


class RecorderIndex(Protocol):
    """What the bag recorder holds of this campaign."""

    async def outcomes(self, what: str) -> list[str]:
        """The recorded trials' outcomes in trial order (StepFailed when it cannot say)."""
        ...

    async def wait_closed(self, next_trial_id: int, timeout_s: float) -> bool:
        """Wait until every trial before `next_trial_id` is closed (its bag readable);
        False when that takes longer than `timeout_s`."""
        ...


@dataclass(frozen=True)
class GraspDropPorts:
    """What the cell's trials await; `records.publish` takes each trial's record."""

    records: RecordSink
    clock: Clock
    arm: Arm
    gripper: Gripper
    reachability: Reachability
    cameras: PointCameras
    estimator: PoseEstimator
    world: World
    density: DensityServer
    demo_planner: DemoPlanner
    recorder: RecorderIndex
    events: TrialEvents  # the campaign's event stream (COMMAND_RESENT)


@dataclass
class GraspDropTrial(Trial):
    """What a trial measures and decides while it runs."""

    phase: int = 0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    T_world_grasp: np.ndarray | None = None
    density: float = 0.0
    rejected: int = 0
    candidates: list[tuple[np.ndarray, float]] = field(default_factory=list)
    T_world_object: np.ndarray | None = None
    fitness: float = 0.0
    T_world_true: np.ndarray | None = None
    finger_gap_m: float = 0.0
    hidden_params: str = ""


class GraspDropTrials:
    """The cell's trial logic: handlers of `GRASP_DROP_TRANSITIONS` over `GraspDropPorts`."""

    roles = ROLES
    failure_outcome = Outcome.FAILED  # a failed or timed-out step: a failed trial, not counted
    unit = "trial"

    def __init__(self, config: GraspDropConfig, ports: GraspDropPorts) -> None:
        self.config = config
        self.ports = ports
        self.phases = config.phases()
        self.outcomes: list[str] = []
        self.position = locate(self.phases, [])
        self.trial: GraspDropTrial | None = None
        self.spawned: dict[str, str] = {}  # catalog name -> instance name in the world
        self.prepared_phase = -1
        self.planners: dict[str, GraspPlanner] = {}
        self.estimate: tuple[np.ndarray, float] | None = None
        self.pose_failures = 0
        self.unreachable_in_row = 0
        self.redrop_pending = False  # re-drop before the next trial (`next_start`)
        self._last_fitness = 0.0
        self._machine: Machine[State, Trigger] | None = None

    # ------------------------------------------------------------------ TrialLogic
    def machine(self) -> Machine[State, Trigger]:
        self._machine = grasp_drop_machine()
        return self._machine

    def handlers(self) -> Mapping[State, Handler]:
        return {
            State.BEGIN_TRIAL: self._begin_trial, State.PREPARE_PHASE: self._prepare_phase,
            State.ESTIMATE_POSE: self._estimate_pose, State.RESPAWN: self._respawn,
            State.PRODUCE_GRASP: self._produce_grasp, State.PLAN: self._plan,
            State.APPROACH: self._approach, State.CLOSE: self._close, State.LIFT: self._lift,
            State.DROP: self._drop, State.RELEASE: self._release, State.RECOVER: self._recover,
        }

    def planned(self) -> int:
        return 0  # phases end on counted trials: how many trials that takes is not known

    async def resume(self, next_trial_id: int) -> None:
        """Replay the recorded outcomes through the protocol: where this campaign stands."""
        self.outcomes = await self.ports.recorder.outcomes("bag recorder index")
        self.position = locate(self.phases, self.outcomes)

    def open_trial(self, trial_id: int) -> GraspDropTrial | None:
        if trial_id < len(self.outcomes):  # a re-run of a trial the recorder did not hold
            self.outcomes = self.outcomes[:trial_id]
            self.position = locate(self.phases, self.outcomes)
        if self.position.phase >= len(self.phases):
            return None
        seed = self.config.seed + trial_id
        self.trial = GraspDropTrial(trial_id=trial_id, seed=seed,
                                    started_ns=self.ports.clock.now_ns(),
                                    phase=self.position.phase, rng=np.random.default_rng(seed))
        return self.trial

    def start_reason(self, trial: Trial) -> str:
        return f"seed {trial.seed}"

    async def close_trial(self, trial: Trial) -> None:
        assert isinstance(trial, GraspDropTrial)
        start = next_start(self.phases[trial.phase].mode, trial.outcome,
                           redrop_best_rejections=self.config.redrop_best_rejections)
        if start is not Start.SAME_POSE:
            self.estimate = None
        self.redrop_pending = start is Start.REDROP
        if trial.outcome in (Outcome.UNREACHABLE, Outcome.NO_PATH):
            self.unreachable_in_row += 1
            if self.unreachable_in_row >= self.config.max_unreachable > 0:
                self.estimate = None  # the next trial estimates, then puts the object back
        elif trial.outcome != Outcome.RESPAWNED:
            self.unreachable_in_row = 0
        self.ports.records.publish(self.record(trial))
        self.outcomes.append(trial.outcome)
        self.position = locate(self.phases, self.outcomes)

    def counts_as_failure(self, trial: Trial) -> bool:
        return trial.outcome == Outcome.FAILED

    def status_message(self) -> str:
        counts = self.position.counts
        where = (f"{self.phase.object} {self.phase.mode}"
                 if self.position.phase < len(self.phases) else "done")
        return f"{where}: s {counts.s}, e_r {counts.e_r}, e_p {counts.e_p}"

    def progress_note(self) -> str:
        return f"phase {self.position.phase}"

    def record(self, trial: GraspDropTrial) -> GraspDropTrialRecord:
        """The trial's frozen record, as it ends now."""
        phase = self.phases[trial.phase]
        T_grasp, T_object = trial.T_world_grasp, trial.T_world_object
        with_grasp = T_grasp is not None and T_object is not None
        return GraspDropTrialRecord(
            campaign=self.config.campaign, trial_id=trial.trial_id, seed=trial.seed,
            object=phase.object, mode=phase.mode, phase=trial.phase,
            outcome=Outcome(trial.outcome), error_class=error_class(trial.outcome),
            reason=trial.reason, T_world_grasp=T_grasp if with_grasp else None,
            T_object_grasp=object_frame(T_object, T_grasp) if with_grasp else None,
            density=float(trial.density), rejected=int(trial.rejected),
            T_world_object=T_object, fitness=float(trial.fitness),
            T_world_true=trial.T_world_true, finger_gap_m=float(trial.finger_gap_m),
            hidden_params_json=trial.hidden_params,
            duration_s=(self.ports.clock.now_ns() - trial.started_ns) * 1e-9,
            wall_duration_s=time.monotonic() - trial.started_wall_s)

    # ------------------------------------------------------------------ helpers
    @property
    def phase(self) -> Phase:
        return self.phases[self.position.phase]

    def _name(self, mode: Mode | None = None) -> str:
        """The server's name of the current object's density of `mode` (default: the one the
        current phase draws from; best achievable grasps come from the empirical density)."""
        mode = mode or (Mode.EMPIRICAL if self.phase.mode is Mode.BEST else self.phase.mode)
        return f"{self.config.campaign}_{self.phase.object}_{mode}"

    def _need_trial(self) -> GraspDropTrial:
        if self.trial is None:
            raise StepFailed("internal: no trial is open")
        return self.trial

    def _resent(self, resend: Resend) -> None:
        publish_resend(self.ports.events, self.trial, resend)

    async def _move_to(self, T: np.ndarray, what: str, *, linear: bool) -> MoveResult:
        """The move's result; one answered SUCCEEDED that did not reach T is sent again, then
        a Fault (a failure code is the caller's to judge)."""
        cfg = self.config
        request = MoveRequest(T_world_hand=T, linear=linear, speed_m_s=float(cfg.speed_m_s),
                              timeout_s=float(cfg.move_timeout_s))

        async def attempt() -> tuple[MoveResult, Effect]:
            result = await self.ports.arm.move(request, f"move to {what}")
            if result.code is not MoveCode.SUCCEEDED:
                return result, Effect(True, result.code.name)
            reached = result.T_world_hand
            return result, move_effect(T, self.ports.arm.tool_pose()
                                       if reached is None else reached)

        return await effective(attempt, retries=cfg.command_retries, driver=ARM_DRIVER,
                               command=f"move to {what}", resent=self._resent)

    async def _gripper(self, action: GripperAction, what: str) -> GripperResult:
        width_m = 0.0 if action is GripperAction.CLOSE else OPEN_WIDTH_M
        request = GripperRequest(action, width_m=width_m)

        def judge(result: GripperResult) -> None:
            if result.code not in (GripperCode.SUCCEEDED, GripperCode.TIMEOUT):
                raise StepFailed(f"{what}: code {int(result.code)} {result.message}".strip())

        return await effective_gripper(self.ports.gripper, request, what,
                                       retries=self.config.command_retries,
                                       open_width_m=OPEN_WIDTH_M, judge=judge, resent=self._resent)

    def _home(self) -> np.ndarray:
        return top_down_hand(self.config.home_xyz_m)

    async def _remove(self, name: str, what: str) -> None:
        """Remove an object; a world that refuses (it is gone already) is no failure."""
        try:
            await self.ports.world.remove(name, what)
        except StepFailed as error:
            if error.outcome is not None:
                raise

    async def _capture_workspace(self) -> np.ndarray:
        async def attempt() -> tuple[PointCapture, Effect]:
            capture = await self.ports.cameras.capture_points("capture clouds")
            if not capture.success:
                raise StepFailed(f"capture: {capture.message}", Outcome.POSE_FAILED)
            return capture, capture_effect(capture.points_m)

        capture = await effective(attempt, retries=self.config.command_retries,
                                  driver=CAMERAS, command="capture clouds", resent=self._resent)
        points = np.asarray(capture.points_m, dtype=float)
        lo, hi = np.array(self.config.workspace_min_m), np.array(self.config.workspace_max_m)
        return points[np.all((points >= lo) & (points <= hi), axis=1)]

    async def _estimate_object(self, points: np.ndarray
                               ) -> tuple[np.ndarray | None, str, EstimateFailure]:
        """(T_world_object, why, failure code) of the current object in a workspace cloud."""
        cfg = self.config
        answer = await self.ports.estimator.estimate(EstimateQuery(
            object=self.phase.object, roi_min=np.array(cfg.workspace_min_m),
            roi_max=np.array(cfg.workspace_max_m), cloud=points),
            f"estimate the {self.phase.object}")
        if not answer.success or answer.T_world_object is None:
            return None, f"{answer.message} (fitness {answer.fitness:.2f})", answer.failure
        self._last_fitness = float(answer.fitness)
        return answer.T_world_object, "", EstimateFailure.NONE

    def _object_mask(self, points: np.ndarray, T_world_object: np.ndarray) -> np.ndarray:
        """Which cloud points are the object's: within the aligned model's bounding sphere (plus
        `object_margin_m`) and above the floor by `object_margin_m`; the rest (the floor) is
        the environment (the floor's points would give the initial density false edges)."""
        model = self.planners[self.phase.object].model_points_m
        radius = float(np.linalg.norm(model, axis=1).max()) + self.config.object_margin_m
        near = np.linalg.norm(points - T_world_object[:3, 3], axis=1) <= radius
        return near & (points[:, 2] > self.config.floor_z_m + self.config.object_margin_m)

    async def _true_pose(self) -> np.ndarray | None:
        """Ground truth for the record only; None when the simulator does not answer."""
        name = self.spawned.get(self.phase.object)
        if name is None:
            return None
        poses = await self.ports.world.true_poses()
        return None if not poses or name not in poses else poses[name]

    async def _spawn_object(self, rng: np.random.Generator) -> str:
        """Drop the current object from half the drop height at a random orientation (the
        paper's supervisor putting it back) and let it settle."""
        cfg = self.config
        name = self.phase.object
        old = self.spawned.pop(name, None)
        if old is not None:
            await self._remove(old, "remove the object")
        T = drop_pose(rng, cfg.workspace_centre_xy_m, cfg.drop_spread_m,
                      cfg.drop_height_m * SPAWN_HEIGHT_FRACTION)
        T[:3, :3] = Rotation.random(random_state=int(rng.integers(SEED_RANGE))).as_matrix()
        instance = await self.ports.world.spawn(name, T, f"spawn a {name}")
        self.spawned[name] = instance
        self.estimate, self.redrop_pending, self.unreachable_in_row = None, False, 0
        await self.ports.clock.sleep(cfg.settle_s)
        return instance

    # ------------------------------------------------------------------ state handlers
    async def _begin_trial(self) -> tuple[Trigger, str]:
        trial = self.trial
        if trial is None:
            return Trigger.DONE, f"all {len(self.phases)} phases done"
        if self.config.randomize_world:
            world = self.ports.world
            trial.hidden_params = await world.randomize(trial.seed, "randomize the world")
        if self.prepared_phase != self.position.phase:
            return Trigger.NEW_PHASE, f"phase {self.position.phase}: {self.phase}"
        if self.redrop_pending:
            return Trigger.REDROP, "every best-achievable candidate was rejected at step iii"
        if self.estimate is not None:
            return Trigger.HAVE_POSE, "the object has not moved since its last estimate"
        return Trigger.NEED_POSE, "estimate the object pose (i)"

    async def _prepare_phase(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        phase, cfg = self.phase, self.config
        await self._move_to(self._home(), "home", linear=False)  # out of the cameras' box
        for other in [n for n in self.spawned if n != phase.object]:
            await self._remove(self.spawned.pop(other), f"remove the {other}")
        if phase.object not in self.spawned:
            await self._spawn_object(trial.rng)
        if phase.object not in self.planners:
            points, _ = model_points(phase.object, cfg.model_points,
                                     np.random.default_rng(cfg.seed))
            self.planners[phase.object] = GraspPlanner(
                points, floor_z_m=cfg.planner_floor_z_m,
                max_object_points=cfg.planner_max_object_points)
        self.estimate = None
        if phase.mode in (Mode.INITIAL, Mode.DEMO):
            message = await self._initial_density(phase.mode)
        else:
            message = await self._empirical_density()
        self.prepared_phase = self.position.phase
        return Trigger.READY, message

    async def _load(self, name: str) -> bool:
        answer = await self.ports.density.load(name, f"{name}.npz", f"load {name}")
        return answer.success

    async def _initial_density(self, mode: Mode) -> str:
        """The edge-based (or demonstration-based) initial density of the object, built from
        its cloud and saved, or loaded when a previous run of this campaign saved it."""
        name = self._name(mode)
        if await self._load(name):
            return f"{name}: loaded"
        points = await self._capture_workspace()
        T, why, _ = await self._estimate_object(points)
        if T is None:
            self.pose_failures += 1
            if self.pose_failures >= self.config.max_pose_failures:
                self.pose_failures = 0
                await self._spawn_object(self._need_trial().rng)
                why += "; object put back in a new pose"
            raise StepFailed(f"initial density: pose estimate failed: {why}",
                             Outcome.POSE_FAILED)
        self.pose_failures = 0
        mask = self._object_mask(points, T)
        density = self.ports.density
        if mode is Mode.INITIAL:
            answer = await density.set_initial(name, points[mask], T,
                                               self.config.initial_particles, f"initial {name}")
        else:
            plan = await self.ports.demo_planner.plan(points[mask], points[~mask],
                                                      "box planner grasps")
            if not plan.count:
                raise StepFailed(f"demonstration density: no planner grasps: {plan.message}")
            answer = await density.set_particles(name, plan.grasps, T,
                                                 f"demonstration density {name}")
        if not answer.success:
            raise StepFailed(f"{name}: {answer.message}")
        return f"{name}: {answer.message}"

    async def _empirical_density(self) -> str:
        """Fit the empirical density from this campaign's recorded successes of the initial
        phase (read back from the bags once the recorder has closed them), or load it."""
        cfg = self.config
        name, source = self._name(Mode.EMPIRICAL), self._name(Mode.INITIAL)
        if not await self._load(source):
            raise StepFailed(f"empirical density: no saved initial density {source}")
        if await self._load(name):
            return f"{name}: loaded"
        if not await self.ports.recorder.wait_closed(self._need_trial().trial_id,
                                                     cfg.recorder_timeout_s):
            raise StepFailed("empirical density: the recorder did not close the trials")
        answer = await self.ports.density.fit(FitRequest(
            name=name, source=source, weighting=cfg.importance_weighting,
            importance_constant=float(cfg.importance_constant), campaign=cfg.campaign,
            campaign_object=self.phase.object, campaign_mode=Mode.INITIAL), f"fit {name}")
        if not answer.success:
            raise StepFailed(f"fit {name}: {answer.message}")
        return f"{name}: {answer.message}, C = {answer.importance_constant:.3g}"

    async def _estimate_pose(self) -> tuple[Trigger, str]:
        trial, cfg = self._need_trial(), self.config
        if self.pose_failures >= cfg.max_pose_failures:
            self.pose_failures = 0
            return Trigger.LEFT_WORKSPACE, "pose failures in a row: put the object back"
        if cfg.max_unreachable and self.unreachable_in_row >= cfg.max_unreachable:
            return Trigger.LEFT_WORKSPACE, "no reachable grasp in this pose: put the object back"
        points = await self._capture_workspace()
        T, why, failure = await self._estimate_object(points)
        if T is None and failure in (EstimateFailure.NO_POINTS, EstimateFailure.NO_CLUSTER):
            return Trigger.LEFT_WORKSPACE, f"no object in the workspace: {why}"
        trial.T_world_true = await self._true_pose()
        if T is None:
            self.pose_failures += 1
            trial.outcome, trial.reason = Outcome.POSE_FAILED, why
            return Trigger.NOT_FOUND, f"pose estimation failed: {why}"
        if not in_workspace(T[:3, 3], cfg.workspace_min_m, cfg.workspace_max_m):
            return Trigger.LEFT_WORKSPACE, "the estimate is outside the workspace"
        self.pose_failures = 0
        self.estimate = (T, self._last_fitness)
        return Trigger.FOUND, f"pose found, fitness {self._last_fitness:.2f}"

    async def _respawn(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        why = self._machine.snapshot.reason if self._machine is not None else ""
        trial.reason = f"re-drop: {why}" if self.redrop_pending else f"put back: {why}"
        name = await self._spawn_object(trial.rng)
        trial.outcome = Outcome.RESPAWNED
        return Trigger.RESPAWNED, f"object respawned as {name} (logged, not counted)"

    async def _produce_grasp(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        if self.estimate is None:
            raise StepFailed("internal: no pose estimate")
        T_obj, trial.fitness = self.estimate
        trial.T_world_object = T_obj
        if trial.T_world_true is None:
            trial.T_world_true = await self._true_pose()
        best = self.phase.mode is Mode.BEST
        answer = await self.ports.density.sample(
            self._name(), self.config.best_n if best else 1, T_obj, best, "sample grasps")
        if not answer.success:
            raise StepFailed(f"sample grasps: {answer.message}")
        trial.candidates = list(answer.grasps)
        trial.T_world_grasp, trial.density = trial.candidates[0]
        return Trigger.GRASP, (f"{len(trial.candidates)} grasps by decreasing density (5.2)"
                               if best else f"grasp of density {trial.density:.3g}")

    async def _plan(self) -> tuple[Trigger, str]:
        """Step iii over the trial's candidates (`choose_grasp`): the arm's batch reachability
        of grasp and pre-grasp, then the planner's collision check in decreasing density; the
        first feasible candidate is executed. None reachable: not counted; every reachable
        one colliding: E_p, recorded with the densest reachable one."""
        trial = self._need_trial()
        pairs = [(retreat(T, self.config.approach_m), T) for T, _ in trial.candidates]
        poses = [T for pair in pairs for T in pair]
        flags = await self.ports.reachability.reachable(poses, "reachability")
        if len(flags) != len(poses):
            raise StepFailed(f"reachability: {len(flags)} answers for {len(poses)} poses")
        reachable = np.asarray(flags, bool).reshape(-1, 2).all(axis=1)
        planner = self.planners[self.phase.object]
        T_object = trial.T_world_object
        choice = choose_grasp(
            [d for _, d in trial.candidates], reachable,
            lambda k: planner.check(T_object, list(pairs[k])))
        trial.rejected = choice.rejected
        if choice.outcome == Outcome.UNREACHABLE:
            trial.outcome, trial.reason = Outcome.UNREACHABLE, "no IK solution for the grasp"
            return Trigger.UNREACHABLE, trial.reason
        trial.T_world_grasp, trial.density = trial.candidates[choice.index]
        if choice.outcome == Outcome.PLANNER_COLLISION:
            trial.outcome, trial.reason = Outcome.PLANNER_COLLISION, choice.check.reason
            return Trigger.PLANNER_COLLISION, (
                f"E_p: {choice.check.reason} ({len(choice.submitted)} reachable of "
                f"{len(pairs)} collide)")
        return Trigger.FEASIBLE, (
            f"grasp {choice.rejected + 1} of {len(pairs)} feasible, floor clearance "
            f"{choice.check.floor_clearance_m:.3f} m")

    def _move_failure(self, result: MoveResult, what: str) -> tuple[Trigger, str] | None:
        """None for a successful move; the trigger of an E_r (collision, or blocked until the
        time limit) or of a path the arm cannot follow (not counted), with the outcome set;
        StepFailed for the other codes (busy, invalid, canceled: a failure of the cell)."""
        trial = self._need_trial()
        if result.code is MoveCode.SUCCEEDED:
            return None
        reason = f"{what}: code {int(result.code)} {result.message}".strip()
        if result.code in (MoveCode.COLLISION, MoveCode.TIMEOUT):
            trial.outcome, trial.reason = Outcome.COLLISION, reason
            return Trigger.COLLIDED, f"E_r: {reason}"
        if result.code in (MoveCode.UNREACHABLE, MoveCode.IK_FAILED):
            trial.outcome, trial.reason = Outcome.NO_PATH, reason
            return Trigger.NO_PATH, reason
        raise StepFailed(reason)

    async def _approach(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        T = trial.T_world_grasp
        await self._gripper(GripperAction.OPEN, "open")
        pre = retreat(T, self.config.approach_m)
        via = np.array(pre)
        via[2, 3] = max(pre[2, 3], self.config.transit_height_m)
        result = await self._move_to(via, "above the pre-grasp", linear=False)
        if result.code is MoveCode.SUCCEEDED:
            result = await self._move_to(pre, "pre-grasp", linear=True)
        failure = self._move_failure(result, "transit to the pre-grasp")
        if failure is not None and trial.outcome == Outcome.COLLISION:
            # the transit is path planning, not the grasp: a collision there is a path the
            # planner should not have given (not counted), unlike one on the approach (E_r)
            trial.outcome = Outcome.NO_PATH
            return Trigger.NO_PATH, trial.reason
        if failure is None:
            result = await self._move_to(T, "grasp", linear=True)
            failure = self._move_failure(result, "approach")
        return failure or (Trigger.REACHED, "at the grasp pose (iv)")

    async def _close(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        result = await self._gripper(GripperAction.CLOSE, "close")
        return self._held_test(trial, result.gap_m, result.object_held, "close", (
            Outcome.EMPTY, Trigger.EMPTY), "closed on the object, gap {gap} mm (v)")

    async def _lift(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        result = await self._move_to(lifted(trial.T_world_grasp, self.config.lift_m), "lift",
                                     linear=True)
        failure = self._move_failure(result, "lift")
        if failure is not None:
            return failure
        state = await self.ports.gripper.fresh_state()
        return self._held_test(trial, state.gap_m, state.object_held, "the lift", (
            Outcome.DROPPED, Trigger.DROPPED), "object lifted, gap {gap} mm (vi)")

    @staticmethod
    def _held_test(trial: GraspDropTrial, gap_m: float, held: bool, after: str,
                   lost: tuple[Outcome, Trigger], held_reason: str) -> tuple[Trigger, str]:
        """The finger gap after a close or a lift: HELD, or the E_r `lost` (outcome, trigger)."""
        trial.finger_gap_m = float(gap_m)
        gap = f"{gap_m * 1000:.1f}"
        if not held:
            trial.outcome, trigger = lost
            trial.reason = f"gap {gap} mm after {after}"
            return trigger, f"E_r: {trial.reason}"
        return Trigger.HELD, held_reason.format(gap=gap)

    async def _drop(self) -> tuple[Trigger, str]:
        trial, cfg = self._need_trial(), self.config
        T = drop_pose(trial.rng, cfg.workspace_centre_xy_m, cfg.drop_spread_m, cfg.drop_height_m)
        await self._move_to(T, "drop pose", linear=False)
        return Trigger.AT_DROP, "above the floor (vii)"

    async def _release(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        await self._gripper(GripperAction.OPEN, "release")
        trial.outcome = Outcome.SUCCESS
        try:
            await self._move_to(self._home(), "home", linear=False)
            await self.ports.clock.sleep(self.config.settle_s)
        except StepFailed as error:
            # the object is dropped: the trial stays a success, the hand is recovered
            return Trigger.FAILED, str(error)
        return Trigger.RELEASED, "dropped: the object lands in a new pose"

    async def _recover(self) -> tuple[Trigger, str]:
        """After an E_r or a failure: open, back off up, go home (the object may have moved)."""
        try:
            await self._gripper(GripperAction.OPEN, "open")
            result = await self._move_to(self._home(), "home", linear=False)
            if result.code is not MoveCode.SUCCEEDED:
                raise StepFailed(f"home: code {int(result.code)} {result.message}")
            await self.ports.clock.sleep(self.config.settle_s)
        except StepFailed as error:
            return Trigger.FAILED, f"recovery incomplete: {error}"
        return Trigger.RECOVERED, "hand open at home"
