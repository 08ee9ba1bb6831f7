"""expert_grasp_runner: the evaluation cell of paper 002, Sec. IV (21 objects x 5 placements).

A finite-state machine (`EXPERT_TRANSITIONS`, executed by regrasp_cell.fsm) runs one grasp per
trial: reset the world with the placement's seed (hidden friction, mass, size, noise), spawn the
object at its seeded position and yaw (the operator placing it), capture the clouds of the depth
cameras, split them into object and environment clouds (RANSAC table removal,
`box_grasping.evaluation.split_object_environment`), plan, execute (open, pre-grasp
`approach_m` behind the grasp along the approach axis, straight descent, close), lift
`lift_m` in `lift_s` and decide success from the gripper alone: the fingers are still apart
after the lift (GripperState.object_held, the finger-gap test).  Ground truth (the object's
pose before and after, /sim_world/get_object_poses) is recorded for audit only.

Methods, on the same placements (trials alternate methods placement by placement):
- `expert`: box_grasp_planner (MVBB, Alg. 2, the expert tree's 48 candidates, Alg. 3 with the
  arm's reachability) -> its chosen grasp;
- `baseline`: the geometric grasp in the spirit of the paper's [20]: the top-ranked box of the
  same planner's decomposition, TCP at its centre, closing across its shortest side
  (`box_grasping.evaluation.baseline_grasps`), the first pose the arm can reach.

Every trial is recorded (TrialEvents for bag_recorder, ExpertGraspTrial on `/expert/trials`,
the object and environment clouds on `/expert/object_cloud`, `/expert/environment_cloud`); the
campaign resumes after a kill at the recorder's next trial id.

Uses: `/sim_world/reset` (ResetWorld), `/sim_world/spawn` (SpawnObject),
`/sim_world/get_object_poses` (GetObjectPoses), `/depth_camera/capture` (CaptureClouds),
`<planner_service>` (BoxGraspPlan), `/robot_driver/check_reachability` (CheckReachability),
`/robot_driver/move` (MoveArm), `/gripper_driver/command` (GripperCommand), `/gripper/state`,
`/bag_recorder/get_index` (GetCampaignIndex).
"""

from __future__ import annotations

import enum
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rclpy.action import ActionClient
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from regrasp_cell_interfaces.action import GripperCommand, MoveArm
from regrasp_cell_interfaces.msg import ExpertGraspTrial, GripperState, TrialEvent
from regrasp_cell_interfaces.srv import (
    BoxGraspPlan,
    CaptureClouds,
    CheckReachability,
    GetCampaignIndex,
    GetObjectPoses,
    ResetWorld,
    SpawnObject,
)
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from tqdm import tqdm

from box_grasping.evaluation import (
    Placement,
    SplitConfig,
    baseline_grasps,
    placements,
    spawn_height_m,
    split_object_environment,
    trial_schedule,
)
from regrasp_cell.fsm.machine import Machine, Snapshot, Transition
from regrasp_cell.ros import steps
from regrasp_cell.ros.conversions import (
    cloud_from_points,
    matrix_from_pose,
    points_from_cloud,
    pose_from_matrix,
    pose_stamped,
    stamp_from_ns,
)
from regrasp_cell.ros.main import request_shutdown, run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import EVENT_QOS, SENSOR_QOS, SNAPSHOT_QOS
from regrasp_cell.sim.objects import object_names

METHODS = ("expert", "baseline")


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
)


class StepFailed(steps.StepFailed):
    """A step of the trial failed; `outcome` is the trial's outcome."""

    default_outcome = "execution_failed"


@dataclass(frozen=True)
class ExpertRunnerConfig:
    cell: str = param("expert", "cell name written into the trial events")
    campaign: str = param("expert_grasping", "campaign name: folder under the recorder's root")
    objects: list[str] = param([], "catalog objects to grasp; empty = the 21 'expert' objects")
    placements_per_object: int = param(5, "random placements per object (paper: 5)")
    methods: list[str] = param(list(METHODS), "methods compared on the same placements")
    max_trials: int = param(0, "stop after this many trials in total; 0 = all placements")
    seed: int = param(0, "seed of the placements and of each placement's world")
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
    planner_service: str = param("/box_grasp_planner/plan", "BoxGraspPlan service")
    approach_m: float = param(0.08, "pre-grasp distance behind the grasp along approach (m)")
    min_grasp_z_m: float = param(0.004, "lowest TCP height above the table (m)")
    grip_force_N: float = param(40.0, "gripper force limit when closing (N)")
    lift_m: float = param(0.15, "lift height after closing (paper: 150 mm)")
    lift_s: float = param(5.5, "lift duration (paper: 5.5 s; sets the move speed)")
    speed_m_s: float = param(0.25, "Cartesian speed of the other moves (m/s)")
    move_timeout_s: float = param(15.0, "longest move (sim s)")
    gripper_timeout_s: float = param(10.0, "longest gripper command (sim s)")
    service_timeout_s: float = param(30.0, "longest service answer (sim s; wall backstop 10x)")
    state_timeout_s: float = param(2.0, "longest wait for a fresh gripper state (sim s)")
    recorder_timeout_s: float = param(30.0, "wait for the recorder at start (wall s)")
    leftover_timeout_s: float = param(
        5.0, "at start and resume: longest wait for a driver to end the commands a killed runner "
        "left running, after canceling them (node clock s)")
    show_progress: bool = param(True, "tqdm progress bar on stderr")
    exit_when_done: bool = param(True, "end the cell when the campaign is done")

    def __post_init__(self) -> None:
        for name in ("settle_s", "approach_m", "grip_force_N", "lift_m", "lift_s", "speed_m_s",
                     "move_timeout_s", "gripper_timeout_s", "service_timeout_s",
                     "state_timeout_s", "recorder_timeout_s", "leftover_timeout_s",
                     "plane_distance_m",
                     "plane_min_extent_m", "cluster_eps_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"parameter {name!r} must be > 0, got {v!r}")
        if self.placements_per_object < 1 or self.max_trials < 0 or self.seed < 0:
            raise ValueError("placements_per_object must be >= 1, max_trials and seed >= 0")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ValueError(f"methods must be a non-empty subset of {METHODS}, got "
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


@dataclass
class TrialData:
    """What one trial collects for its ExpertGraspTrial record."""

    trial_id: int
    placement: Placement
    method: str
    world_seed: int
    started_ns: int
    started_wall: float
    object: str = ""
    outcome: str = ""
    reason: str = ""
    success: bool = False
    gap_m: float = math.nan
    effort: float = math.nan
    T_grasp: np.ndarray | None = None
    n_object: int = 0
    n_env: int = 0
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


def expert_machine() -> Machine[State, Trigger]:
    return Machine(EXPERT_TRANSITIONS, State.IDLE)


class ExpertGraspRunner(steps.RunnerSteps, CellNode):
    """Runs the Sec. IV campaign through the cell's ROS interfaces."""

    step_failed = StepFailed

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("expert_grasp_runner", **node_kwargs)
        self.config = cfg = declare_config(self, ExpertRunnerConfig)
        names = list(cfg.objects) or object_names("expert")
        self.placements = placements(names, cfg.placements_per_object, cfg.seed,
                                     tuple(cfg.x_range_m), tuple(cfg.y_range_m))
        total = len(self.placements) * len(cfg.methods)
        self.total_trials = min(total, cfg.max_trials) if cfg.max_trials else total
        self.machine = expert_machine()
        self.machine.on_enter_any(self._on_enter)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._events = self.create_publisher(TrialEvent, "/trial_events", EVENT_QOS)
        self._records = self.create_publisher(ExpertGraspTrial, "/expert/trials", EVENT_QOS)
        self._object_pub = self.create_publisher(PointCloud2, "/expert/object_cloud",
                                                 SNAPSHOT_QOS)
        self._env_pub = self.create_publisher(PointCloud2, "/expert/environment_cloud",
                                              SNAPSHOT_QOS)
        self._move = ActionClient(self, MoveArm, "/robot_driver/move")
        self._grip = ActionClient(self, GripperCommand, "/gripper_driver/command")
        self._capture = self.create_client(CaptureClouds, "/depth_camera/capture")
        self._plan = self.create_client(BoxGraspPlan, cfg.planner_service)
        self._reach = self.create_client(CheckReachability, "/robot_driver/check_reachability")
        self._reset = self.create_client(ResetWorld, "/sim_world/reset")
        self._spawn = self.create_client(SpawnObject, "/sim_world/spawn")
        self._truth = self.create_client(GetObjectPoses, "/sim_world/get_object_poses")
        self._index = self.create_client(GetCampaignIndex, "/bag_recorder/get_index")
        self._gripper_state: GripperState | None = None
        self.create_subscription(GripperState, "/gripper/state", self._on_gripper, SENSOR_QOS)
        self.trial: TrialData | None = None
        self.next_trial_id: int | None = None
        self.outcomes: dict[str, int] = {}
        self.finished = False
        self._last_stamp_ns = 0
        self._progress: tqdm | None = None
        self._handlers = {
            State.BEGIN_TRIAL: self._begin_trial,
            State.PLACE_OBJECT: self._place_object,
            State.PERCEIVE: self._perceive,
            State.PLAN: self._plan_grasp,
            State.GRASP: self._grasp,
            State.LIFT: self._lift,
            State.RECORD: self._record,
        }
        # the campaign coroutine holds its own group; responses run in the default group
        self._start_timer = self.create_timer(
            0.01, self._run, clock=self._steady, callback_group=MutuallyExclusiveCallbackGroup()
        )

    def _on_gripper(self, msg: GripperState) -> None:
        self._gripper_state = msg
        self._message_arrived()

    # ------------------------------------------------------------------ async helpers
    async def _call(self, client: Any, request: Any, what: str) -> Any:
        answer = await self._service_answer(client, request, what,
                                            self.config.service_timeout_s)
        if hasattr(answer, "success") and not answer.success and not isinstance(
                answer, BoxGraspPlan.Response):
            raise StepFailed(f"{what}: {answer.message}")
        return answer

    async def _action(self, client: ActionClient, goal: Any, what: str, timeout_s: float) -> Any:
        return await self._action_result(client, goal, what, timeout_s,
                                         goal_timeout_s=self.config.service_timeout_s)

    async def _move_to(self, T: np.ndarray, what: str, *, speed: float | None = None,
                       linear: bool = True) -> None:
        goal = MoveArm.Goal(
            mode=MoveArm.Goal.CARTESIAN, linear=linear,
            target_pose=pose_stamped(T, "world", self.get_clock().now().to_msg()),
            speed=float(speed or self.config.speed_m_s),
            timeout_s=float(self.config.move_timeout_s),
        )
        # the driver ends the move at move_timeout_s: wait a little longer for its answer
        result = await self._action(self._move, goal, f"move to {what}",
                                    self.config.move_timeout_s + self.config.state_timeout_s)
        if result.code != MoveArm.Result.SUCCEEDED:
            names = {v: k for k, v in vars(MoveArm.Result).items()
                     if k.isupper() and isinstance(v, int)}
            raise StepFailed(f"move to {what}: {names.get(result.code, result.code)} "
                             f"{result.message}".strip())

    async def _gripper(self, command: int, what: str) -> GripperCommand.Result:
        goal = GripperCommand.Goal(command=command, width_m=0.0 if command else 0.08,
                                   force=self.config.grip_force_N if command else 0.0)
        result = await self._action(self._grip, goal, what, self.config.gripper_timeout_s)
        closing_timed_out = (command == GripperCommand.Goal.CLOSE
                             and result.code == GripperCommand.Result.TIMEOUT)
        if result.code != GripperCommand.Result.SUCCEEDED and not closing_timed_out:
            raise StepFailed(f"{what}: code {result.code} {result.message}".strip())
        return result

    async def _fresh_gripper_state(self) -> GripperState:
        return await self._fresh(lambda: self._gripper_state, "/gripper/state",
                                 self.config.state_timeout_s)
    async def _true_pose(self, name: str) -> np.ndarray | None:
        """Ground truth of the object, for the audit fields only."""
        try:
            answer = await self._call(self._truth, GetObjectPoses.Request(names=[name]),
                                      "ground truth")
        except StepFailed:
            return None
        return matrix_from_pose(answer.poses[0]) if answer.poses else None

    def _stamp(self) -> Any:
        self._last_stamp_ns = max(self.get_clock().now().nanoseconds, self._last_stamp_ns + 1)
        return stamp_from_ns(self._last_stamp_ns)

    def _publish_event(self, kind: int, state: str, outcome: str = "", reason: str = "") -> None:
        trial = self.trial
        self._events.publish(TrialEvent(
            stamp=self._stamp(), cell=self.config.cell, campaign=self.config.campaign,
            trial_id=trial.trial_id if trial else (self.next_trial_id or 0), kind=kind,
            state=state, outcome=outcome, reason=reason,
            seed=trial.world_seed if trial else 0,
        ))

    def _on_enter(self, snap: Snapshot) -> None:
        if snap.state is State.BEGIN_TRIAL and self.next_trial_id is not None and (
                self.next_trial_id < self.total_trials):
            k, method = trial_schedule(self.next_trial_id, len(self.placements),
                                       list(self.config.methods))
            placement = self.placements[k]
            self.trial = TrialData(
                trial_id=self.next_trial_id, placement=placement, method=method,
                world_seed=placement.seed, started_ns=self.get_clock().now().nanoseconds,
                started_wall=time.monotonic(),
            )
            self._publish_event(TrialEvent.TRIAL_STARTED, snap.state.name,
                                reason=f"{method} on {placement.name} #{placement.index}")
        if self.trial is not None:
            self._publish_event(TrialEvent.STATE_ENTERED, snap.state.name, reason=snap.reason)

    # ------------------------------------------------------------------ the campaign
    async def _run(self) -> None:
        self._start_timer.cancel()
        try:
            await self._ready(self._index, "bag recorder", self.config.recorder_timeout_s)
            answer = await self._wait(
                self._index.call_async(GetCampaignIndex.Request(campaign=self.config.campaign)),
                self.config.recorder_timeout_s, "bag recorder index", steady=True)
            deadline = time.monotonic() + self.config.recorder_timeout_s
            while any(p.get_subscription_count() == 0 for p in (self._events, self._records)):
                if time.monotonic() > deadline:
                    raise StepFailed("nobody subscribes to /trial_events and /expert/trials")
                await self._sleep(0.02, steady=True)
            await self._settle_leftover_goals(
                {"robot_driver (/robot_driver/move)": self._move,
                 "gripper_driver (/gripper_driver/command)": self._grip},
                self.config.leftover_timeout_s, ready_timeout_s=self.config.service_timeout_s)
        except StepFailed as error:
            self.get_logger().error(f"cannot start the campaign: {error}")
            self.finished = True
            if self.config.exit_when_done:
                request_shutdown(self)
            return
        self.next_trial_id = int(answer.next_trial_id) if answer.success else 0
        if self.next_trial_id:
            self.get_logger().info(f"resuming {self.config.campaign} at trial "
                                   f"{self.next_trial_id}")
        self._progress = tqdm(total=self.total_trials,
                              initial=min(self.next_trial_id, self.total_trials),
                              desc=f"campaign {self.config.campaign}", unit="trial",
                              disable=not self.config.show_progress, file=sys.stderr)
        self.machine.fire(Trigger.START, f"campaign {self.config.campaign}")
        while self.machine.state is not State.FINISHED:
            try:
                trigger, reason = await self._handlers[self.machine.state]()
            except StepFailed as error:
                if self.trial is not None and not self.trial.outcome:
                    self.trial.outcome, self.trial.reason = error.outcome, str(error)
                trigger, reason = Trigger.FAILED, str(error)
            except Exception as error:  # a bug in one trial must not end the campaign
                self.get_logger().error(f"trial step failed: {error!r}")
                if self.trial is not None and not self.trial.outcome:
                    self.trial.outcome = "execution_failed"
                    self.trial.reason = f"{type(error).__name__}: {error}"
                trigger, reason = Trigger.FAILED, str(error)
            self.machine.fire(trigger, reason)
        self._progress.close()
        self.trial = None
        self._publish_event(TrialEvent.CAMPAIGN_ENDED, State.FINISHED.name)
        self.finished = True
        self.get_logger().info(f"campaign {self.config.campaign} ended: {self.outcomes}")
        if self.config.exit_when_done:
            await self._sleep(0.5, steady=True)
            request_shutdown(self)

    def _need(self) -> TrialData:
        if self.trial is None:
            raise StepFailed("internal: no trial is open")
        return self.trial

    # ------------------------------------------------------------------ state handlers
    async def _begin_trial(self) -> tuple[Trigger, str]:
        if self.trial is None:
            return Trigger.DONE, f"{self.total_trials} trials recorded"
        trial = self.trial
        answer = await self._call(self._reset, ResetWorld.Request(
            seed=trial.world_seed, randomize=self.config.randomize_world), "reset the world")
        trial.hidden = answer.hidden_params_json
        return Trigger.NEXT, f"world seed {trial.world_seed}"

    async def _place_object(self) -> tuple[Trigger, str]:
        trial = self._need()
        pl = trial.placement
        request = SpawnObject.Request(kind=pl.name, name="target")
        request.pose.position.x, request.pose.position.y = pl.x_m, pl.y_m
        request.pose.position.z = spawn_height_m(pl.name, 1.0, self.config.spawn_clearance_m)
        q = Rotation.from_euler("z", pl.yaw_rad).as_quat()
        o = request.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        answer = await self._call(self._spawn, request, f"spawn {pl.name}")
        trial.object = answer.name
        await self._sleep(self.config.settle_s)
        trial.pose_before = await self._true_pose(trial.object)
        await self._gripper(GripperCommand.Goal.OPEN, "open")
        return Trigger.OK, f"{pl.name} at ({pl.x_m:.3f}, {pl.y_m:.3f}) yaw {pl.yaw_rad:.2f}"

    async def _perceive(self) -> tuple[Trigger, str]:
        trial = self._need()
        capture = await self._call(self._capture, CaptureClouds.Request(
            cameras=list(self.config.cameras), fused_only=True), "capture clouds")
        points = points_from_cloud(capture.fused)
        obj, env, note = split_object_environment(points, self.config.split())
        trial.object_cloud, trial.env_cloud = obj, env
        trial.n_object, trial.n_env = len(obj), len(env)
        stamp = self.get_clock().now().to_msg()
        self._object_pub.publish(cloud_from_points(obj.astype(np.float32), "world", stamp))
        self._env_pub.publish(cloud_from_points(env.astype(np.float32), "world", stamp))
        if len(obj) == 0:
            raise StepFailed(f"perception: {note}", "perception_failed")
        return Trigger.OK, f"{len(obj)} object and {len(env)} table points ({note})"

    async def _plan_grasp(self) -> tuple[Trigger, str]:
        trial = self._need()
        stamp = self.get_clock().now().to_msg()
        request = BoxGraspPlan.Request(
            object_cloud=cloud_from_points(trial.object_cloud.astype(np.float32), "world", stamp),
            environment_cloud=cloud_from_points(trial.env_cloud.astype(np.float32), "world",
                                                stamp),
        )
        answer = await self._call(self._plan, request, "plan")
        trial.plan_ms = float(answer.plan_ms)
        trial.n_boxes = len(answer.boxes.poses)
        if trial.method == "expert":
            if not answer.success:
                raise StepFailed(f"planner: {answer.message}", "plan_failed")
            i = int(answer.chosen_index)
            trial.T_grasp = matrix_from_pose(answer.grasp.pose)
            trial.box_rank = int(answer.grasp_box_rank[i])
            trial.face, trial.side = answer.grasp_face[i], answer.grasp_side[i]
            return Trigger.OK, answer.message
        if not answer.boxes.poses:
            raise StepFailed(f"planner gave no boxes: {answer.message}", "plan_failed")
        top = matrix_from_pose(answer.boxes.poses[0])
        extent = np.asarray(answer.box_extents_m[:3], dtype=float)
        poses = baseline_grasps(top[:3, 3], top[:3, :3], extent)
        reach = CheckReachability.Request()
        reach.poses.header = Header(frame_id="world", stamp=stamp)
        reach.poses.poses = [pose_from_matrix(T) for T in poses]
        ok = (await self._call(self._reach, reach, "reachability")).reachable
        if not any(ok):
            raise StepFailed("baseline: no reachable centre grasp on the top box", "plan_failed")
        trial.T_grasp = poses[list(ok).index(True)]
        trial.face, trial.side, trial.box_rank = "center", "shortest", 0
        return Trigger.OK, f"baseline grasp {list(ok).index(True)} of {len(poses)}"

    async def _grasp(self) -> tuple[Trigger, str]:
        trial = self._need()
        T = trial.T_grasp.copy()
        T[2, 3] = max(T[2, 3], self.config.min_grasp_z_m)
        pre = T.copy()
        pre[:3, 3] -= self.config.approach_m * T[:3, 2]
        await self._move_to(pre, "pre-grasp", linear=False)
        await self._move_to(T, "grasp")
        result = await self._gripper(GripperCommand.Goal.CLOSE, "close")
        return Trigger.OK, f"closed at gap {1e3 * result.gap_m:.1f} mm"

    async def _lift(self) -> tuple[Trigger, str]:
        trial = self._need()
        T = trial.T_grasp.copy()
        T[2, 3] = max(T[2, 3], self.config.min_grasp_z_m) + self.config.lift_m
        # MoveArm's quintic profile takes 1.875 d / v: this speed lifts lift_m in lift_s
        await self._move_to(T, "lift", speed=1.875 * self.config.lift_m / self.config.lift_s)
        state = await self._fresh_gripper_state()
        trial.gap_m, trial.effort = float(state.gap_m), float(state.effort)
        trial.success = bool(state.object_held)
        trial.outcome = "success" if trial.success else "dropped"
        trial.reason = (f"gap {1e3 * state.gap_m:.1f} mm after the lift"
                        + ("" if trial.success else " (fingers closed or open: not held)"))
        return Trigger.OK, trial.reason

    async def _record(self) -> tuple[Trigger, str]:
        trial = self._need()
        if trial.object:
            trial.pose_after = await self._true_pose(trial.object)
        if not trial.outcome:
            trial.outcome = "execution_failed"
        self._publish_record(trial)
        await self._sleep(0.05)
        self._publish_event(TrialEvent.TRIAL_ENDED, State.RECORD.name, trial.outcome,
                            trial.reason)
        self.outcomes[trial.outcome] = self.outcomes.get(trial.outcome, 0) + 1
        self.next_trial_id = trial.trial_id + 1
        self.trial = None
        if self._progress is not None:
            self._progress.update(1)
        return Trigger.OK, f"trial {self.next_trial_id - 1}: {trial.outcome}"

    def _publish_record(self, trial: TrialData) -> None:
        pl = trial.placement
        before, after = trial.pose_before, trial.pose_after
        rise = (float(after[2, 3] - before[2, 3]) if before is not None and after is not None
                else math.nan)
        msg = ExpertGraspTrial(
            header=Header(stamp=self._stamp(), frame_id="world"),
            campaign=self.config.campaign, trial_id=trial.trial_id, seed=trial.world_seed,
            method=trial.method, object_name=pl.name, placement=pl.index,
            placement_xy_yaw=[pl.x_m, pl.y_m, pl.yaw_rad], outcome=trial.outcome,
            reason=trial.reason, success=trial.success, gap_after_lift_m=trial.gap_m,
            effort_after_lift=trial.effort, object_points=trial.n_object,
            environment_points=trial.n_env, n_boxes=trial.n_boxes, box_rank=trial.box_rank,
            face=trial.face, side=trial.side, plan_ms=trial.plan_ms, true_rise_m=rise,
            hidden_params_json=trial.hidden,
            duration_s=(self.get_clock().now().nanoseconds - trial.started_ns) * 1e-9,
            wall_duration_s=time.monotonic() - trial.started_wall,
        )
        if trial.T_grasp is not None:
            msg.grasp = pose_from_matrix(trial.T_grasp)
        if before is not None:
            msg.object_pose_before = pose_from_matrix(before)
        if after is not None:
            msg.object_pose_after = pose_from_matrix(after)
        self._records.publish(msg)


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: ExpertGraspRunner(), args)
