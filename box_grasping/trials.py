"""The expert-grasping evaluation's trials (paper 002, Sec. IV), as a state machine over ports.

One grasp per trial (`EXPERT_TRANSITIONS`): rebuild the world from the placement's seed (hidden
friction, mass, size, noise), set the object down at its seeded position and yaw (the operator
placing it), capture the depth cameras' fused cloud, split it into object and environment
clouds (`box_grasping.evaluation.split_object_environment`), plan with the trial's method,
execute (open, pre-grasp `approach_m` behind the grasp along the approach axis, straight
descent, close), lift `lift_m` in `lift_s` and decide success from the gripper alone: the
fingers are still apart after the lift. Ground truth (the object's pose before and after) is
recorded for audit only. Any failed step ends the trial with its outcome; the next trial starts
from a rebuilt world.

Methods, on the same placements (trials alternate methods placement by placement):
- `expert`: the box planner (MVBB, Alg. 2, the expert tree's 48 candidates, Alg. 3 with the
  arm's reachability) and its chosen grasp;
- `centered`: the same Algorithms 1-3 with `CenteredPredictor` instead of the tree (a second
  planner node, `centered_planner_service`): what the learning adds;
- `geometric`: the top-ranked box of the expert planner's decomposition, TCP at its centre,
  closing across its shortest side (`box_grasping.evaluation.baseline_grasps`), the first pose
  the arm can reach (no collision check, as in the paper's [20]);
- `geometric_checked`: the same centre grasps on every box in Alg. 2 order with Alg. 3's
  collision, jaw-span and kinematic checks and the recovery (a planner node with
  `candidate_rule: box_center`, `geometric_planner_service`): the fair baseline.

`ExpertTrials` is the cell's `TrialLogic` for `regrasp_cell.campaign.CampaignRunner`; it awaits
only its ports (`ExpertPorts`), so it runs the same over ROS (the expert_grasp_runner node) and
over the fakes of the tests (`regrasp_cell.testing.fake_expert`).
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from box_grasping.evaluation import (
    Placement,
    SplitConfig,
    baseline_grasps,
    placements,
    spawn_height_m,
    split_object_environment,
    trial_schedule,
)
from box_grasping.planner import CENTER_FACE, CENTER_SIDE
from box_grasping.records import ExpertTrialRecord, Method, Outcome
from regrasp_cell.campaign import (
    Arm,
    Clock,
    Gripper,
    GripperAction,
    GripperCode,
    GripperRequest,
    GripperResult,
    Handler,
    MoveCode,
    MoveRequest,
    MoveResult,
    PointCameras,
    PointCapture,
    QuatPose,
    Reachability,
    Roles,
    StepFailed,
    Trial,
    World,
    WorldSetup,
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
from regrasp_cell.fsm.machine import Machine, Transition
from regrasp_cell.sim.objects import object_names

SPAWN_SCALE = 1.0  # objects at their catalog size
SPAWNED_NAME = "target"  # the world's name of the trial's object
QUINTIC_TIME_PER_SPEED = 1.875  # MoveArm's quintic profile takes 1.875 d / v for a distance d
RECORD_LEAD_S = 0.05  # cell clock s between a trial's record and its TRIAL_ENDED event


class State(enum.Enum):
    IDLE = enum.auto()
    BEGIN_TRIAL = enum.auto()
    PLACE_OBJECT = enum.auto()
    PERCEIVE = enum.auto()
    PLAN = enum.auto()
    GRASP = enum.auto()
    LIFT = enum.auto()
    RECORD = enum.auto()
    FINISHED = enum.auto()


class Trigger(enum.Enum):
    START = enum.auto()
    NEXT = enum.auto()
    DONE = enum.auto()
    OK = enum.auto()
    FAILED = enum.auto()
    ABORT = enum.auto()


_S, _T = State, Trigger
EXPERT_TRANSITIONS: tuple[Transition[State, Trigger], ...] = (
    Transition(_S.IDLE, _T.START, _S.BEGIN_TRIAL),
    Transition(_S.BEGIN_TRIAL, _T.NEXT, _S.PLACE_OBJECT),
    Transition(_S.BEGIN_TRIAL, _T.DONE, _S.FINISHED),
    Transition(_S.PLACE_OBJECT, _T.OK, _S.PERCEIVE),
    Transition(_S.PERCEIVE, _T.OK, _S.PLAN),
    Transition(_S.PLAN, _T.OK, _S.GRASP),
    Transition(_S.GRASP, _T.OK, _S.LIFT),
    Transition(_S.LIFT, _T.OK, _S.RECORD),
    # recovery: any failed step ends the trial with its outcome; the next trial resets the world
    *(Transition(s, _T.FAILED, _S.RECORD) for s in (
        _S.BEGIN_TRIAL, _S.PLACE_OBJECT, _S.PERCEIVE, _S.PLAN, _S.GRASP, _S.LIFT)),
    Transition(_S.RECORD, _T.OK, _S.BEGIN_TRIAL),
    Transition(_S.RECORD, _T.ABORT, _S.FINISHED),
)
"""The cell's state machine as data (rendered in docs/expert_grasping.md)."""

ROLES = Roles(idle=_S.IDLE, begin=_S.BEGIN_TRIAL, record=_S.RECORD, finished=_S.FINISHED,
              start=_T.START, failed=_T.FAILED, next=_T.OK, abort=_T.ABORT)


def expert_machine() -> Machine[State, Trigger]:
    return Machine(EXPERT_TRANSITIONS, State.IDLE)


@dataclass(frozen=True)
class ExpertConfig(CampaignConfig):
    cell: str = param("expert", "cell name written into the trial events")
    campaign: str = param("expert_grasping", "campaign name: folder under the recorder's root")
    seed: int = param(0, "seed of the placements and of each placement's world")
    service_timeout_s: float = param(
        30.0, "longest service answer (sim s; a stopped clock is a fault)")
    objects: list[str] = param([], "catalog objects to grasp; empty = the 21 'expert' objects")
    placements_per_object: int = param(5, "random placements per object (paper: 5)")
    methods: list[str] = param([str(m) for m in Method],
                               "methods compared on the same placements (records.Method)")
    max_trials: int = param(0, "stop after this many trials in total; 0 = all placements")
    randomize_world: bool = param(True, "randomized hidden parameters per placement")
    x_range_m: list[float] = param([0.42, 0.58], "placement x range on the table (m)")
    y_range_m: list[float] = param([-0.12, 0.12], "placement y range on the table (m)")
    settle_s: float = param(1.0, "time the object settles after spawning (sim s)")
    spawn_clearance_m: float = param(0.005, "object spawned this far above the table (m)")
    cameras: list[str] = param(["cam0", "cam1"], "depth cameras to capture (paper: two)")
    roi_min_m: list[float] = param([0.15, -0.45, -0.02], "workspace box lower corner (m)")
    roi_max_m: list[float] = param([0.85, 0.45, 0.45], "workspace box upper corner (m)")
    plane_distance_m: float = param(0.004, "RANSAC table plane inlier distance (m)")
    plane_min_points: int = param(500, "fewest inliers of the table plane")
    plane_min_extent_m: float = param(0.2, "smallest in-plane extent of the table plane (m)")
    above_plane_m: float = param(0.006, "object points are this far above the table (m)")
    cluster_eps_m: float = param(0.012, "DBSCAN neighbourhood of the object cluster (m)")
    cluster_min_points: int = param(10, "DBSCAN core points")
    touch_m: float = param(0.02, "the object's cluster reaches this close to the table (m)")
    planner_service: str = param("/box_grasp_planner/plan", "BoxGraspPlan service (expert tree)")
    centered_planner_service: str = param(
        "/box_grasp_planner_centered/plan", "BoxGraspPlan service of method 'centered'")
    geometric_planner_service: str = param(
        "/box_grasp_planner_geometric/plan", "BoxGraspPlan service of 'geometric_checked'")
    open_width_m: float = param(0.08, "gripper opening before a grasp (m): the hand's stroke")
    approach_m: float = param(0.08, "pre-grasp distance behind the grasp along approach (m)")
    min_grasp_z_m: float = param(0.004, "lowest TCP height above the table (m)")
    grip_force_N: float = param(40.0, "gripper force limit when closing (N)")
    lift_m: float = param(0.15, "lift height after closing (paper: 150 mm)")
    lift_s: float = param(5.5, "lift duration (paper: 5.5 s; sets the move speed)")
    speed_m_s: float = param(0.25, "Cartesian speed of the other moves (m/s)")
    move_timeout_s: float = param(15.0, "longest move (sim s)")
    gripper_timeout_s: float = param(10.0, "longest gripper command (sim s)")
    state_timeout_s: float = param(2.0, "longest wait for a fresh gripper state (sim s)")

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("settle_s", "approach_m", "grip_force_N", "lift_m", "lift_s", "speed_m_s",
                     "move_timeout_s", "gripper_timeout_s", "service_timeout_s",
                     "state_timeout_s", "recorder_timeout_s", "leftover_timeout_s",
                     "plane_distance_m", "plane_min_extent_m", "cluster_eps_m", "open_width_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"parameter {name!r} must be > 0, got {v!r}")
        if self.placements_per_object < 1 or self.max_trials < 0 or self.seed < 0:
            raise ValueError("placements_per_object must be >= 1, max_trials and seed >= 0")
        known = [str(m) for m in Method]
        if not self.methods or any(m not in known for m in self.methods):
            raise ValueError(f"methods must be a non-empty subset of {tuple(known)}, got "
                             f"{self.methods!r}")
        unknown = sorted(set(self.objects) - set(object_names()))
        if unknown:
            raise ValueError(f"objects: unknown catalog names {unknown}")
        for name, n in (("x_range_m", 2), ("y_range_m", 2), ("roi_min_m", 3), ("roi_max_m", 3)):
            if len(getattr(self, name)) != n:
                raise ValueError(f"parameter {name!r} must hold {n} numbers")
        if not self.cameras:
            raise ValueError("parameter 'cameras' must name at least one camera")

    def split(self) -> SplitConfig:
        return SplitConfig(tuple(self.roi_min_m), tuple(self.roi_max_m), self.plane_distance_m,
                           self.plane_min_points, self.plane_min_extent_m, self.above_plane_m,
                           self.cluster_eps_m, self.cluster_min_points, self.touch_m, self.seed)


@dataclass(frozen=True)
class PlannedGrasp:
    """The planner's chosen grasp: TCP pose, its box's rank (Alg. 2) and the face and side."""

    T_world_hand: np.ndarray
    box_rank: int
    face: str
    side: str


@dataclass(frozen=True)
class BoxPlan:
    """The box planner's answer: `grasp` None when it chose none; the top-ranked box of its
    decomposition (pose and full edge lengths, m) None when it had no boxes."""

    success: bool
    message: str
    plan_ms: float
    n_boxes: int
    grasp: PlannedGrasp | None
    T_world_top_box: np.ndarray | None
    top_box_extent_m: np.ndarray | None


class BoxPlanner(Protocol):
    """The method's planner (box_grasp_planner's BoxGraspPlan)."""

    async def plan(self, object_points: np.ndarray, environment_points: np.ndarray,
                   what: str) -> BoxPlan:
        """Plan on the two clouds ((N, 3), world, m); StepFailed when no answer comes."""
        ...


class ExpertOutputs(Protocol):
    """What the cell publishes for the recorder: each trial's clouds and its record."""

    def clouds(self, object_points: np.ndarray, environment_points: np.ndarray) -> None: ...

    def publish(self, record: ExpertTrialRecord) -> None: ...


class ErrorLog(Protocol):
    """Where a defect in a step is reported (the node's logger)."""

    def error(self, message: str) -> None: ...


@dataclass(frozen=True)
class ExpertPorts:
    clock: Clock
    arm: Arm
    gripper: Gripper
    cameras: PointCameras
    planner: BoxPlanner  # the expert tree's (methods expert and geometric)
    reachability: Reachability
    world: World  # ground truth, for audit only
    setup: WorldSetup
    outputs: ExpertOutputs
    log: ErrorLog
    events: TrialEvents  # the campaign's event stream (COMMAND_RESENT)
    # the planners of the other methods that plan with their own node (centered, ...)
    method_planners: Mapping[Method, BoxPlanner] = field(default_factory=dict)

    def planner_of(self, method: Method) -> BoxPlanner:
        """The planner a method asks: its own node, else the expert tree's."""
        if method in (Method.EXPERT, Method.GEOMETRIC):
            return self.planner
        try:
            return self.method_planners[method]
        except KeyError:
            raise ValueError(f"methods: {method} needs a planner port, none given") from None


@dataclass(kw_only=True)
class ExpertTrial(Trial):
    """What one trial collects for its record."""

    placement: Placement
    method: Method
    object: str = ""
    method_ran: bool = False  # the trial reached the method's own steps (PLAN on)
    success: bool = False
    gap_m: float = math.nan
    effort_N: float = math.nan
    T_grasp: np.ndarray | None = None
    n_boxes: int = 0
    box_rank: int = 0
    face: str = ""
    side: str = ""
    plan_ms: float = 0.0
    hidden: str = ""
    object_cloud: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    env_cloud: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    pose_before: np.ndarray | None = None
    pose_after: np.ndarray | None = None


def _expert(trial: Trial) -> ExpertTrial:
    """The engine hands back the trials `open_trial` made: ExpertTrials."""
    if not isinstance(trial, ExpertTrial):
        raise TypeError(f"trial: expected an ExpertTrial, got {type(trial).__name__}")
    return trial


class ExpertTrials:
    """The evaluation's trial logic: handlers of `EXPERT_TRANSITIONS` over `ExpertPorts`."""

    roles = ROLES
    failure_outcome = Outcome.EXECUTION_FAILED
    unit = "trial"

    def __init__(self, config: ExpertConfig, ports: ExpertPorts) -> None:
        self.config = cfg = config
        self.ports = ports
        names = list(cfg.objects) or object_names("expert")
        self.placements = placements(names, cfg.placements_per_object, cfg.seed,
                                     tuple(cfg.x_range_m), tuple(cfg.y_range_m))
        self.methods = [Method(m) for m in cfg.methods]
        for method in self.methods:
            ports.planner_of(method)
        total = len(self.placements) * len(self.methods)
        self.total_trials = min(total, cfg.max_trials) if cfg.max_trials else total
        self.trial: ExpertTrial | None = None
        self.successes = dict.fromkeys(self.methods, 0)
        self.attempts = dict.fromkeys(self.methods, 0)

    # ------------------------------------------------------------------ TrialLogic
    def machine(self) -> Machine[State, Trigger]:
        return expert_machine()

    def handlers(self) -> Mapping[State, Handler]:
        return {state: self._guarded(handler) for state, handler in (
            (State.BEGIN_TRIAL, self._begin_trial),
            (State.PLACE_OBJECT, self._place_object),
            (State.PERCEIVE, self._perceive),
            (State.PLAN, self._plan_grasp),
            (State.GRASP, self._grasp),
            (State.LIFT, self._lift),
        )}

    def planned(self) -> int:
        return self.total_trials

    def open_trial(self, trial_id: int) -> ExpertTrial | None:
        if trial_id >= self.total_trials:
            return None
        k, method = trial_schedule(trial_id, len(self.placements),
                                   [str(m) for m in self.methods])
        placement = self.placements[k]
        self.trial = ExpertTrial(trial_id=trial_id, seed=placement.seed,
                                 started_ns=self.ports.clock.now_ns(), placement=placement,
                                 method=Method(method))
        return self.trial

    def start_reason(self, trial: Trial) -> str:
        trial = _expert(trial)
        return f"{trial.method} on {trial.placement.name} #{trial.placement.index}"

    async def close_trial(self, trial: Trial) -> None:
        trial = _expert(trial)
        if trial.object:
            trial.pose_after = await self._true_pose(trial.object)
        self.ports.outputs.publish(self.record(trial))
        # the record reaches the recorder before TRIAL_ENDED closes the trial's bag
        await self.ports.clock.sleep(RECORD_LEAD_S)
        self.attempts[trial.method] += 1
        self.successes[trial.method] += trial.success

    def counts_as_failure(self, trial: Trial) -> bool:
        """The cell failed, not the method: a step before the method's own failed (world,
        spawn, capture, perception), or a driver or service timed out. A method that cannot
        grasp an object (plan_failed, a pre-grasp it cannot reach, a drop) is a result."""
        trial = _expert(trial)
        return trial.failed and (not trial.method_ran or trial.outcome == Outcome.TIMEOUT)

    def status_message(self) -> str:
        return ", ".join(f"{m}: {self.successes[m]}/{self.attempts[m]} success"
                         for m in self.methods)

    def progress_note(self) -> str:
        return ""

    def record(self, trial: ExpertTrial) -> ExpertTrialRecord:
        """The trial's frozen record, as it ends now."""
        pl, before, after = trial.placement, trial.pose_before, trial.pose_after
        rise = (float(after[2, 3] - before[2, 3]) if before is not None and after is not None
                else math.nan)
        return ExpertTrialRecord(
            campaign=self.config.campaign, trial_id=trial.trial_id, seed=trial.seed,
            method=trial.method, object_name=pl.name, placement=pl.index,
            placement_xy_yaw=(pl.x_m, pl.y_m, pl.yaw_rad), outcome=trial.outcome,
            reason=trial.reason, success=trial.success, gap_after_lift_m=trial.gap_m,
            effort_after_lift_N=trial.effort_N, T_world_grasp=trial.T_grasp,
            object_points=len(trial.object_cloud), environment_points=len(trial.env_cloud),
            n_boxes=trial.n_boxes, box_rank=trial.box_rank, face=trial.face, side=trial.side,
            plan_ms=trial.plan_ms, T_world_object_before=before, T_world_object_after=after,
            true_rise_m=rise, hidden_params_json=trial.hidden,
            duration_s=(self.ports.clock.now_ns() - trial.started_ns) * 1e-9,
            wall_duration_s=time.monotonic() - trial.started_wall_s,
        )

    def _guarded(self, handler: Handler) -> Handler:
        """The handler, with a bug in it ending its trial (execution_failed) instead of the
        campaign."""
        async def guarded() -> tuple[Trigger, str]:
            try:
                return await handler()
            except StepFailed:
                raise
            except Exception as error:
                self.ports.log.error(f"trial step failed: {error!r}")
                raise StepFailed(f"{type(error).__name__}: {error}",
                                 Outcome.EXECUTION_FAILED) from error
        return guarded

    # ------------------------------------------------------------------ commands
    def _resent(self, resend: Resend) -> None:
        publish_resend(self.ports.events, self.trial, resend)

    async def _move_to(self, T: np.ndarray, what: str, *, speed_m_s: float = 0.0,
                       linear: bool = True) -> None:
        cfg = self.config
        # the driver ends the move at move_timeout_s; its port waits a little longer
        request = MoveRequest(T_world_hand=T, linear=linear,
                              speed_m_s=float(speed_m_s or cfg.speed_m_s),
                              timeout_s=float(cfg.move_timeout_s))

        async def attempt() -> tuple[MoveResult, Effect]:
            result = await self.ports.arm.move(request, f"move to {what}")
            if result.code is not MoveCode.SUCCEEDED:
                raise StepFailed(f"move to {what}: {result.code.name} {result.message}".strip())
            reached = result.T_world_hand
            return result, move_effect(T, self.ports.arm.tool_pose()
                                       if reached is None else reached)

        await effective(attempt, retries=cfg.command_retries, driver=ARM_DRIVER,
                        command=f"move to {what}", resent=self._resent)

    async def _gripper(self, action: GripperAction, what: str) -> GripperResult:
        closing = action is GripperAction.CLOSE
        request = GripperRequest(action, width_m=0.0 if closing else self.config.open_width_m,
                                 force_N=self.config.grip_force_N if closing else 0.0)

        def judge(result: GripperResult) -> None:
            # fingers still creeping at the driver's time limit: the lift and the held test
            # decide
            closing_timed_out = closing and result.code is GripperCode.TIMEOUT
            if result.code is not GripperCode.SUCCEEDED and not closing_timed_out:
                raise StepFailed(f"{what}: code {int(result.code)} {result.message}".strip())

        return await effective_gripper(self.ports.gripper, request, what,
                                       retries=self.config.command_retries,
                                       open_width_m=self.config.open_width_m, judge=judge,
                                       resent=self._resent)

    async def _true_pose(self, name: str) -> np.ndarray | None:
        """Ground truth of the object, for the audit fields only."""
        poses = await self.ports.world.true_poses()
        return None if poses is None else poses.get(name)

    def _need(self) -> ExpertTrial:
        if self.trial is None:
            raise StepFailed("internal: no trial is open")
        return self.trial

    # ------------------------------------------------------------------ state handlers
    async def _begin_trial(self) -> tuple[Trigger, str]:
        if self.trial is None:
            return Trigger.DONE, f"{self.total_trials} trials recorded"
        trial = self.trial
        trial.hidden = await self.ports.setup.reset(trial.seed, self.config.randomize_world,
                                                    "reset the world")
        return Trigger.NEXT, f"world seed {trial.seed}"

    async def _place_object(self) -> tuple[Trigger, str]:
        trial = self._need()
        pl = trial.placement
        z_m = spawn_height_m(pl.name, SPAWN_SCALE, self.config.spawn_clearance_m)
        # upright, turned about the vertical: the yaw's quaternion reaches the world as it is
        upright = QuatPose(np.array([pl.x_m, pl.y_m, z_m]),
                           Rotation.from_euler("z", pl.yaw_rad).as_quat())
        trial.object = await self.ports.world.spawn_at(pl.name, SPAWNED_NAME, upright,
                                                       f"spawn {pl.name}")
        await self.ports.clock.sleep(self.config.settle_s)
        trial.pose_before = await self._true_pose(trial.object)
        await self._gripper(GripperAction.OPEN, "open")
        return Trigger.OK, f"{pl.name} at ({pl.x_m:.3f}, {pl.y_m:.3f}) yaw {pl.yaw_rad:.2f}"

    async def _perceive(self) -> tuple[Trigger, str]:
        trial = self._need()
        what = "capture clouds"

        async def attempt() -> tuple[PointCapture, Effect]:
            capture = await self.ports.cameras.capture_points(what, self.config.cameras)
            if not capture.success:
                raise StepFailed(f"{what}: {capture.message}")
            return capture, capture_effect(capture.points_m)

        capture = await effective(attempt, retries=self.config.command_retries,
                                  driver=CAMERAS, command=what, resent=self._resent)
        obj, env, note = split_object_environment(capture.points_m, self.config.split())
        trial.object_cloud, trial.env_cloud = obj, env
        self.ports.outputs.clouds(obj, env)
        if len(obj) == 0:
            raise StepFailed(f"perception: {note}", Outcome.PERCEPTION_FAILED)
        return Trigger.OK, f"{len(obj)} object and {len(env)} table points ({note})"

    async def _plan_grasp(self) -> tuple[Trigger, str]:
        trial = self._need()
        trial.method_ran = True
        planner = self.ports.planner_of(trial.method)
        plan = await planner.plan(trial.object_cloud, trial.env_cloud, f"plan ({trial.method})")
        trial.plan_ms, trial.n_boxes = plan.plan_ms, plan.n_boxes
        if trial.method.planner_chooses:
            if not plan.success:
                raise StepFailed(f"planner: {plan.message}", Outcome.PLAN_FAILED)
            if plan.grasp is None:
                raise StepFailed(f"planner: success without a chosen grasp ({plan.message})",
                                 Outcome.PLAN_FAILED)
            grasp = plan.grasp
            trial.T_grasp, trial.box_rank = grasp.T_world_hand, grasp.box_rank
            trial.face, trial.side = grasp.face, grasp.side
            return Trigger.OK, plan.message
        if plan.T_world_top_box is None or plan.top_box_extent_m is None:
            raise StepFailed(f"planner gave no boxes: {plan.message}", Outcome.PLAN_FAILED)
        top = plan.T_world_top_box
        poses = baseline_grasps(top[:3, 3], top[:3, :3], plan.top_box_extent_m)
        ok = await self.ports.reachability.reachable(list(poses), "reachability")
        if not any(ok):
            raise StepFailed("geometric: no reachable centre grasp on the top box",
                             Outcome.PLAN_FAILED)
        first = ok.index(True)
        trial.T_grasp = poses[first]
        trial.face, trial.side, trial.box_rank = CENTER_FACE, CENTER_SIDE, 0
        return Trigger.OK, f"geometric grasp {first} of {len(poses)}"

    def _grasp_pose(self, trial: ExpertTrial) -> np.ndarray:
        """The planned TCP pose, no lower than `min_grasp_z_m` above the table."""
        if trial.T_grasp is None:
            raise StepFailed("internal: no grasp planned")
        T = trial.T_grasp.copy()
        T[2, 3] = max(T[2, 3], self.config.min_grasp_z_m)
        return T

    async def _grasp(self) -> tuple[Trigger, str]:
        T = self._grasp_pose(self._need())
        pre = T.copy()
        pre[:3, 3] -= self.config.approach_m * T[:3, 2]
        await self._move_to(pre, "pre-grasp", linear=False)
        await self._move_to(T, "grasp")
        result = await self._gripper(GripperAction.CLOSE, "close")
        return Trigger.OK, f"closed at gap {1e3 * result.gap_m:.1f} mm"

    async def _lift(self) -> tuple[Trigger, str]:
        trial = self._need()
        cfg = self.config
        T = self._grasp_pose(trial)
        T[2, 3] += cfg.lift_m
        await self._move_to(T, "lift", speed_m_s=QUINTIC_TIME_PER_SPEED * cfg.lift_m / cfg.lift_s)
        state = await self.ports.gripper.fresh_state()
        trial.gap_m, trial.effort_N = float(state.gap_m), float(state.effort_N)
        trial.success = bool(state.object_held)
        trial.outcome = Outcome.SUCCESS if trial.success else Outcome.DROPPED
        trial.reason = (f"gap {1e3 * state.gap_m:.1f} mm after the lift"
                        + ("" if trial.success else " (fingers closed or open: not held)"))
        return Trigger.OK, trial.reason

