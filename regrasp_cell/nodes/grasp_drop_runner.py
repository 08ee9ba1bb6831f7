"""grasp_drop_runner: the grasp-and-drop trial runner of paper 001 (sections 5.1-5.2).

A finite-state machine (`grasp_density.grasp_drop.GRASP_DROP_TRANSITIONS`) runs steps i-vii:
estimate the object pose (pose_estimator: ICP with hypotheses and a fitness threshold), produce
a grasp from the density server's density aligned to that pose (a random sample, or the best
achievable grasp of 5.2: `best_n` grasps sorted by density, the first the planner accepts),
plan (the arm's reachability of grasp and pre-grasp, then the hand against the floor and the
aligned object model: E_p), approach, close, lift, check the finger
gap (collision, empty gripper, drop during the lift: E_r), drop from `drop_height_m` and
repeat. Pose failures, grasps without an IK solution and respawns are recorded, not counted.
After a rejection at step iii the next trial starts at step ii with the same estimate (5.1),
except in best achievable, where the object is re-dropped first (`gd.next_start`).
The protocol of section 5 (`grasp_density.grasp_drop.protocol`) runs per object: initial
density from the object's cloud (edge cues, server `~/set_density`), optionally a
demonstration-based initial density (box planner grasps as particles, server
`~/set_particles`), the empirical density fitted by the server (`~/fit`, weights 1/(h + C))
from the successful initial grasps read back from this campaign's bags, then best achievable.

Every trial is published as GraspDropTrial on `/grasp_drop/trials` before TRIAL_ENDED, for the
bag recorder. A restarted runner asks the recorder's `~/get_index` for the recorded outcomes
and replays them through the protocol (`locate`): no trial is lost or repeated. Ground truth
(/sim_world/get_object_poses) only fills the record's `object_true`.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseArray
from rclpy.action import ActionClient
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from regrasp_cell_interfaces.action import GripperCommand, MoveArm
from regrasp_cell_interfaces.msg import CellStatus, GraspDropTrial, GripperState, TrialEvent
from regrasp_cell_interfaces.srv import (
    BoxGraspPlan,
    CaptureClouds,
    CheckReachability,
    EstimatePose,
    GetCampaignIndex,
    GetObjectPoses,
    GraspDensityFit,
    GraspDensitySample,
    GraspDensitySet,
    GraspDensitySetParticles,
    RandomizeWorld,
    RemoveObject,
    SpawnObject,
)
from scipy.spatial.transform import Rotation
from std_msgs.msg import Header
from tqdm import tqdm

from grasp_density import grasp_drop as gd
from grasp_density.grasp_drop import State, Trigger
from regrasp_cell.fsm.machine import Snapshot
from regrasp_cell.geometry import lifted, retreat, top_down_hand
from regrasp_cell.ros import steps
from regrasp_cell.ros.conversions import (
    cloud_from_points,
    matrix_from_pose,
    point_from_vector,
    points_from_cloud,
    pose_from_matrix,
    pose_stamped,
    stamp_from_ns,
)
from regrasp_cell.ros.futures import wait_for
from regrasp_cell.ros.main import request_shutdown, run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import EVENT_QOS, LATCHED_QOS, SENSOR_QOS
from regrasp_cell.sim.objects import model_points

TRIALS_TOPIC = "/grasp_drop/trials"


@dataclass(frozen=True)
class GraspDropConfig:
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
    recorder_timeout_s: float = param(30.0, "longest wait for the bag recorder (wall s)")
    leftover_timeout_s: float = param(
        5.0, "at start and resume: longest wait for a driver to end the commands a killed runner "
        "left running, after canceling them (node clock s)")
    max_consecutive_failures: int = param(20, "failed trials in a row that end the campaign")
    status_period_s: float = param(1.0, "CellStatus period (wall s)")
    show_progress: bool = param(True, "progress bar on stderr")
    exit_when_done: bool = param(True, "end the process when the campaign has ended")

    def __post_init__(self) -> None:
        for name in ("trials_initial", "trials_demo", "trials_empirical", "trials_best",
                     "planner_max_object_points", "max_pose_failures", "max_unreachable"):
            if getattr(self, name) < 0:
                raise ValueError(f"parameter '{name}' must be >= 0, got {getattr(self, name)}")
        for name in ("best_n", "initial_particles", "model_points", "max_consecutive_failures"):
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

    def phases(self) -> list[gd.Phase]:
        trials = {"initial": self.trials_initial, "demo": self.trials_demo,
                  "empirical": self.trials_empirical, "best": self.trials_best}
        return gd.protocol(self.objects, trials, with_demo=self.trials_demo > 0,
                           attempts_factor=self.attempts_factor)


class StepFailed(steps.StepFailed):
    """A step could not be done; `outcome` goes into the record (default: not counted)."""

    default_outcome = gd.FAILED


@dataclass
class Trial:
    trial_id: int
    seed: int
    phase: int
    rng: np.random.Generator
    started_ns: int
    started_wall: float
    outcome: str = ""
    reason: str = ""
    T_world_grasp: np.ndarray | None = None
    density: float = 0.0
    rejected: int = 0
    candidates: list[tuple[np.ndarray, float]] = field(default_factory=list)
    T_world_object: np.ndarray | None = None
    fitness: float = 0.0
    T_world_true: np.ndarray | None = None
    finger_gap_m: float = 0.0
    hidden_params: str = ""


class GraspDropRunner(steps.RunnerSteps, CellNode):
    """Runs a grasp-and-drop campaign over objects and densities; stops its cell at the end."""

    step_failed = StepFailed
    timeout_outcome = gd.FAILED  # a step that timed out is a failed trial, not counted

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("grasp_drop_runner", **node_kwargs)
        self.config = declare_config(self, GraspDropConfig)
        self.phases = self.config.phases()
        self.machine = gd.grasp_drop_machine()
        self.machine.on_enter_any(self._on_enter)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._events = self.create_publisher(TrialEvent, "/trial_events", EVENT_QOS)
        self._records = self.create_publisher(GraspDropTrial, TRIALS_TOPIC, EVENT_QOS)
        self._status = self.create_publisher(CellStatus, "/grasp_drop/status", LATCHED_QOS)
        self._move = ActionClient(self, MoveArm, "/robot_driver/move")
        self._grip = ActionClient(self, GripperCommand, "/gripper_driver/command")
        client = self.create_client
        self._reach = client(CheckReachability, "/robot_driver/check_reachability")
        self._capture = client(CaptureClouds, "/depth_camera/capture")
        self._estimate = client(EstimatePose, "/pose_estimator/estimate")
        self._spawn = client(SpawnObject, "/sim_world/spawn")
        self._remove = client(RemoveObject, "/sim_world/remove")
        self._truth = client(GetObjectPoses, "/sim_world/get_object_poses")
        self._randomize = client(RandomizeWorld, "/sim_world/randomize")
        self._index = client(GetCampaignIndex, "/bag_recorder/get_index")
        self._sample = client(GraspDensitySample, "/grasp_density_server/sample")
        self._set = client(GraspDensitySet, "/grasp_density_server/set_density")
        self._particles = client(GraspDensitySetParticles, "/grasp_density_server/set_particles")
        self._fit = client(GraspDensityFit, "/grasp_density_server/fit")
        self._box_plan = client(BoxGraspPlan, "/box_grasp_planner/plan")
        self._gripper_state: GripperState | None = None
        self.create_subscription(GripperState, "/gripper/state", self._on_gripper, SENSOR_QOS)

        self.outcomes: list[str] = []
        self.position = gd.locate(self.phases, [])
        self.trial: Trial | None = None
        self.next_trial_id = 0
        self.spawned: dict[str, str] = {}  # catalog name -> instance name in the world
        self.prepared_phase = -1
        self.planners: dict[str, gd.GraspPlanner] = {}
        self.estimate: tuple[np.ndarray, float] | None = None
        self.pose_failures = 0
        self.unreachable_in_row = 0
        self.redrop_pending = False  # re-drop before the next trial (`gd.next_start`)
        self._failures_in_row = 0
        self._last_stamp_ns = 0
        self._finish_reason = "done"
        self._progress: tqdm | None = None
        self._run_started_wall: float | None = None
        self.finished = False
        self._handlers = {
            State.BEGIN_TRIAL: self._begin_trial, State.PREPARE_PHASE: self._prepare_phase,
            State.ESTIMATE_POSE: self._estimate_pose, State.RESPAWN: self._respawn,
            State.PRODUCE_GRASP: self._produce_grasp, State.PLAN: self._plan,
            State.APPROACH: self._approach, State.CLOSE: self._close, State.LIFT: self._lift,
            State.DROP: self._drop, State.RELEASE: self._release, State.RECORD: self._record,
            State.RECOVER: self._recover,
        }
        self._start_timer = self.create_timer(
            0.01, self._run, clock=self._steady, callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(self.config.status_period_s, self._publish_status, clock=self._steady)

    # ------------------------------------------------------------------ helpers
    def _on_gripper(self, msg: GripperState) -> None:
        self._gripper_state = msg
        self._message_arrived()

    @property
    def phase(self) -> gd.Phase:
        return self.phases[self.position.phase]

    def _name(self, mode: str | None = None) -> str:
        """The server's name of the current object's density of `mode` (default: the one the
        current phase draws from; best achievable grasps come from the empirical density)."""
        mode = mode or ("empirical" if self.phase.mode == "best" else self.phase.mode)
        return f"{self.config.campaign}_{self.phase.object}_{mode}"

    async def _call(self, client: Any, request: Any, what: str) -> Any:
        """A service answer; the deadline is wall time (services compute, the sim runs on)."""
        return await self._service_answer(client, request, what, self.config.service_timeout_s,
                                          steady=True)

    async def _action(self, client: ActionClient, goal: Any, what: str, timeout_s: float) -> Any:
        """An action result; the goal is sent within a wall deadline, the result awaited in the
        node clock (a physical motion), canceled when it does not come."""
        return await self._action_result(client, goal, what, timeout_s,
                                         goal_timeout_s=self.config.service_timeout_s,
                                         goal_steady=True)

    async def _move_to(self, T: np.ndarray, what: str, *, linear: bool) -> MoveArm.Result:
        goal = MoveArm.Goal(
            mode=MoveArm.Goal.CARTESIAN, linear=linear, speed=float(self.config.speed_m_s),
            target_pose=pose_stamped(T, "world", self.get_clock().now().to_msg()),
            timeout_s=float(self.config.move_timeout_s))
        return await self._action(self._move, goal, f"move to {what}",
                                  self.config.move_timeout_s + self.config.move_answer_grace_s)

    async def _gripper(self, command: int, what: str) -> GripperCommand.Result:
        goal = GripperCommand.Goal(command=command, width_m=0.0 if command else 0.08)
        result = await self._action(self._grip, goal, what, self.config.gripper_timeout_s)
        if result.code not in (GripperCommand.Result.SUCCEEDED, GripperCommand.Result.TIMEOUT):
            raise StepFailed(f"{what}: code {result.code} {result.message}".strip())
        return result

    async def _fresh_gripper_state(self) -> GripperState:
        return await self._fresh(lambda: self._gripper_state, "/gripper/state",
                                 self.config.gripper_timeout_s)
    def _home(self) -> np.ndarray:
        return top_down_hand(self.config.home_xyz_m)

    def _need_trial(self) -> Trial:
        if self.trial is None:
            raise StepFailed("internal: no trial is open")
        return self.trial

    async def _capture_workspace(self) -> np.ndarray:
        answer = await self._call(self._capture, CaptureClouds.Request(fused_only=True),
                                  "capture clouds")
        if not answer.success:
            raise StepFailed(f"capture: {answer.message}", gd.POSE_FAILED)
        points = points_from_cloud(answer.fused).astype(float)
        lo, hi = np.array(self.config.workspace_min_m), np.array(self.config.workspace_max_m)
        return points[np.all((points >= lo) & (points <= hi), axis=1)]

    async def _estimate_object(self, points: np.ndarray) -> tuple[np.ndarray | None, str, int]:
        """(T_world_object, why, failure code) of the current object in a workspace cloud."""
        cloud = cloud_from_points(points.astype(np.float32), "world",
                                  self.get_clock().now().to_msg())
        request = EstimatePose.Request(
            object=self.phase.object, cloud=cloud,
            roi_min=point_from_vector(self.config.workspace_min_m),
            roi_max=point_from_vector(self.config.workspace_max_m))
        answer = await self._call(self._estimate, request, f"estimate the {self.phase.object}")
        if not answer.success:
            return None, f"{answer.message} (fitness {answer.fitness:.2f})", answer.failure
        self._last_fitness = float(answer.fitness)
        return matrix_from_pose(answer.pose.pose), "", 0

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
        if name is None or not self._truth.service_is_ready():
            return None
        answer = await wait_for(self, self._truth.call_async(GetObjectPoses.Request(
            names=[name])), self.config.service_timeout_s, steady=True)
        if answer is None or not answer.success or not answer.poses:
            return None
        return matrix_from_pose(answer.poses[0])

    async def _spawn_object(self, rng: np.random.Generator) -> str:
        """Drop the current object from the drop height at a random orientation (the paper's
        supervisor putting it back) and let it settle."""
        name = self.phase.object
        old = self.spawned.pop(name, None)
        if old is not None:
            await self._call(self._remove, RemoveObject.Request(name=old), "remove the object")
        T = gd.drop_pose(rng, self.config.workspace_centre_xy_m, self.config.drop_spread_m,
                         self.config.drop_height_m * 0.5)
        T[:3, :3] = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
        answer = await self._call(self._spawn, SpawnObject.Request(
            kind=name, pose=pose_from_matrix(T)), f"spawn a {name}")
        if not answer.success:
            raise StepFailed(f"spawn a {name}: {answer.message}")
        self.spawned[name] = answer.name
        self.estimate, self.redrop_pending, self.unreachable_in_row = None, False, 0
        await self._sleep(self.config.settle_s)
        return answer.name

    # ------------------------------------------------------------------ state handlers
    async def _begin_trial(self) -> tuple[Trigger, str]:
        if self.trial is None:
            return Trigger.DONE, f"all {len(self.phases)} phases done"
        if self.config.randomize_world:
            answer = await self._call(self._randomize, RandomizeWorld.Request(
                seed=self.trial.seed), "randomize the world")
            if not answer.success:
                raise StepFailed(f"randomize the world: {answer.message}")
            self.trial.hidden_params = answer.hidden_params_json
        if self.prepared_phase != self.position.phase:
            return Trigger.NEW_PHASE, f"phase {self.position.phase}: {self.phase}"
        if self.redrop_pending:
            return Trigger.REDROP, "every best-achievable candidate was rejected at step iii"
        if self.estimate is not None:
            return Trigger.HAVE_POSE, "the object has not moved since its last estimate"
        return Trigger.NEED_POSE, "estimate the object pose (i)"

    async def _prepare_phase(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        phase = self.phase
        await self._move_to(self._home(), "home", linear=False)  # out of the cameras' box
        for other in [n for n in self.spawned if n != phase.object]:
            await self._call(self._remove, RemoveObject.Request(name=self.spawned.pop(other)),
                             f"remove the {other}")
        if phase.object not in self.spawned:
            await self._spawn_object(trial.rng)
        if phase.object not in self.planners:
            points, _ = model_points(phase.object, self.config.model_points,
                                     np.random.default_rng(self.config.seed))
            self.planners[phase.object] = gd.GraspPlanner(
                points, floor_z_m=self.config.planner_floor_z_m,
                max_object_points=self.config.planner_max_object_points)
        self.estimate = None
        if phase.mode in ("initial", "demo"):
            message = await self._initial_density(phase.mode)
        else:
            message = await self._empirical_density()
        self.prepared_phase = self.position.phase
        return Trigger.READY, message

    async def _load(self, name: str) -> bool:
        answer = await self._call(self._set, GraspDensitySet.Request(object=name,
                                  path=f"{name}.npz"), f"load {name}")
        return bool(answer.success)

    async def _initial_density(self, mode: str) -> str:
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
            raise StepFailed(f"initial density: pose estimate failed: {why}", gd.POSE_FAILED)
        self.pose_failures = 0
        stamp = self.get_clock().now().to_msg()
        mask = self._object_mask(points, T)
        cloud = cloud_from_points(points[mask].astype(np.float32), "world", stamp)
        object_pose = pose_stamped(T, "world", stamp)
        if mode == "initial":
            answer = await self._call(self._set, GraspDensitySet.Request(
                object=name, cloud=cloud, object_pose=object_pose,
                n_particles=self.config.initial_particles, save=True), f"initial {name}")
        else:
            environment = cloud_from_points(points[~mask].astype(np.float32), "world", stamp)
            plan = await self._call(self._box_plan, BoxGraspPlan.Request(
                object_cloud=cloud, environment_cloud=environment), "box planner grasps")
            if not plan.ranked_grasps.poses:
                raise StepFailed(f"demonstration density: no planner grasps: {plan.message}")
            answer = await self._call(self._particles, GraspDensitySetParticles.Request(
                object=name, grasps=plan.ranked_grasps, object_pose=object_pose, save=True),
                f"demonstration density {name}")
        if not answer.success:
            raise StepFailed(f"{name}: {answer.message}")
        return f"{name}: {answer.message}"

    async def _empirical_density(self) -> str:
        """Fit the empirical density from this campaign's recorded successes of the initial
        phase (read back from the bags once the recorder has closed them), or load it."""
        name, source = self._name("empirical"), self._name("initial")
        if not await self._load(source):
            raise StepFailed(f"empirical density: no saved initial density {source}")
        if await self._load(name):
            return f"{name}: loaded"
        start = time.monotonic()
        while True:
            index = await self._call(self._index, GetCampaignIndex.Request(
                campaign=self.config.campaign), "recorder index")
            if index.success and index.next_trial_id >= self.next_trial_id:
                break
            if time.monotonic() - start > self.config.recorder_timeout_s:
                raise StepFailed("empirical density: the recorder did not close the trials")
            await self._sleep(0.1, steady=True)
        request = GraspDensityFit.Request(
            object=name, source=source, weighting=self.config.importance_weighting,
            importance_constant=float(self.config.importance_constant),
            campaign=self.config.campaign, campaign_object=self.phase.object,
            campaign_mode="initial")
        answer = await self._call(self._fit, request, f"fit {name}")
        if not answer.success:
            raise StepFailed(f"fit {name}: {answer.message}")
        return f"{name}: {answer.message}, C = {answer.importance_constant:.3g}"

    async def _estimate_pose(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        if self.pose_failures >= self.config.max_pose_failures:
            self.pose_failures = 0
            return Trigger.LEFT_WORKSPACE, "pose failures in a row: put the object back"
        if self.config.max_unreachable and self.unreachable_in_row >= self.config.max_unreachable:
            return Trigger.LEFT_WORKSPACE, "no reachable grasp in this pose: put the object back"
        points = await self._capture_workspace()
        T, why, failure = await self._estimate_object(points)
        if T is None and failure in (EstimatePose.Response.NO_POINTS,
                                     EstimatePose.Response.NO_CLUSTER):
            return Trigger.LEFT_WORKSPACE, f"no object in the workspace: {why}"
        trial.T_world_true = await self._true_pose()
        if T is None:
            self.pose_failures += 1
            trial.outcome, trial.reason = gd.POSE_FAILED, why
            return Trigger.NOT_FOUND, f"pose estimation failed: {why}"
        if not gd.in_workspace(T[:3, 3], self.config.workspace_min_m,
                               self.config.workspace_max_m):
            return Trigger.LEFT_WORKSPACE, "the estimate is outside the workspace"
        self.pose_failures = 0
        self.estimate = (T, self._last_fitness)
        return Trigger.FOUND, f"pose found, fitness {self._last_fitness:.2f}"

    async def _respawn(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        why = self.machine.snapshot.reason
        trial.reason = f"re-drop: {why}" if self.redrop_pending else f"put back: {why}"
        name = await self._spawn_object(trial.rng)
        trial.outcome = gd.RESPAWNED
        return Trigger.RESPAWNED, f"object respawned as {name} (logged, not counted)"

    async def _produce_grasp(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        if self.estimate is None:
            raise StepFailed("internal: no pose estimate")
        T_obj, trial.fitness = self.estimate
        trial.T_world_object = T_obj
        if trial.T_world_true is None:
            trial.T_world_true = await self._true_pose()
        object_pose = pose_stamped(T_obj, "world", self.get_clock().now().to_msg())
        best = self.phase.mode == "best"
        answer = await self._call(self._sample, GraspDensitySample.Request(
            object=self._name(), n=self.config.best_n if best else 1, object_pose=object_pose,
            sort_by_density=best), "sample grasps")
        if not answer.success:
            raise StepFailed(f"sample grasps: {answer.message}")
        trial.candidates = [(matrix_from_pose(p), float(d))
                            for p, d in zip(answer.grasps.poses, answer.densities, strict=True)]
        trial.T_world_grasp, trial.density = trial.candidates[0]
        return Trigger.GRASP, (f"{len(trial.candidates)} grasps by decreasing density (5.2)"
                               if best else f"grasp of density {trial.density:.3g}")

    async def _plan(self) -> tuple[Trigger, str]:
        """Step iii over the trial's candidates (`gd.choose_grasp`): the arm's batch
        reachability of grasp and pre-grasp, then the planner's collision check in decreasing
        density; the first feasible candidate is executed. None reachable: not counted; every
        reachable one colliding: E_p, recorded with the densest reachable one."""
        trial = self._need_trial()
        pairs = [(retreat(T, self.config.approach_m), T) for T, _ in trial.candidates]
        poses = PoseArray(poses=[pose_from_matrix(T) for pair in pairs for T in pair])
        poses.header.frame_id = "world"
        answer = await self._call(self._reach, CheckReachability.Request(poses=poses),
                                  "reachability")
        if not answer.success or len(answer.reachable) != len(poses.poses):
            raise StepFailed(f"reachability: {answer.message}")
        reachable = np.asarray(answer.reachable, bool).reshape(-1, 2).all(axis=1)
        planner = self.planners[self.phase.object]
        choice = gd.choose_grasp(
            [d for _, d in trial.candidates], reachable,
            lambda k: planner.check(trial.T_world_object, list(pairs[k])))
        trial.rejected = choice.rejected
        if choice.outcome == gd.UNREACHABLE:
            trial.outcome, trial.reason = gd.UNREACHABLE, "no IK solution for the grasp"
            return Trigger.UNREACHABLE, trial.reason
        trial.T_world_grasp, trial.density = trial.candidates[choice.index]
        if choice.outcome == gd.PLANNER_COLLISION:
            trial.outcome, trial.reason = gd.PLANNER_COLLISION, choice.check.reason
            return Trigger.PLANNER_COLLISION, (
                f"E_p: {choice.check.reason} ({len(choice.submitted)} reachable of "
                f"{len(pairs)} collide)")
        return Trigger.FEASIBLE, (
            f"grasp {choice.rejected + 1} of {len(pairs)} feasible, floor clearance "
            f"{choice.check.floor_clearance_m:.3f} m")

    def _move_failure(self, result: MoveArm.Result, what: str) -> tuple[Trigger, str] | None:
        """None for a successful move; the trigger of an E_r (collision, or blocked until the
        time limit) or of a path the arm cannot follow (not counted), with the outcome set;
        StepFailed for the other codes (busy, invalid, canceled: a failure of the cell)."""
        trial = self._need_trial()
        if result.code == MoveArm.Result.SUCCEEDED:
            return None
        reason = f"{what}: code {result.code} {result.message}".strip()
        if result.code in (MoveArm.Result.COLLISION, MoveArm.Result.TIMEOUT):
            trial.outcome, trial.reason = gd.COLLISION, reason
            return Trigger.COLLIDED, f"E_r: {reason}"
        if result.code in (MoveArm.Result.UNREACHABLE, MoveArm.Result.IK_FAILED):
            trial.outcome, trial.reason = gd.NO_PATH, reason
            return Trigger.NO_PATH, reason
        raise StepFailed(reason)

    async def _approach(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        T = trial.T_world_grasp
        await self._gripper(GripperCommand.Goal.OPEN, "open")
        pre = retreat(T, self.config.approach_m)
        via = np.array(pre)
        via[2, 3] = max(pre[2, 3], self.config.transit_height_m)
        result = await self._move_to(via, "above the pre-grasp", linear=False)
        if result.code == MoveArm.Result.SUCCEEDED:
            result = await self._move_to(pre, "pre-grasp", linear=True)
        failure = self._move_failure(result, "transit to the pre-grasp")
        if failure is not None and trial.outcome == gd.COLLISION:
            # the transit is path planning, not the grasp: a collision there is a path the
            # planner should not have given (not counted), unlike one on the approach (E_r)
            trial.outcome = gd.NO_PATH
            return Trigger.NO_PATH, trial.reason
        if failure is None:
            result = await self._move_to(T, "grasp", linear=True)
            failure = self._move_failure(result, "approach")
        return failure or (Trigger.REACHED, "at the grasp pose (iv)")

    async def _close(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        result = await self._gripper(GripperCommand.Goal.CLOSE, "close")
        trial.finger_gap_m = float(result.gap_m)
        if not result.object_held:
            trial.outcome, trial.reason = gd.EMPTY, f"gap {result.gap_m * 1000:.1f} mm after close"
            return Trigger.EMPTY, f"E_r: {trial.reason}"
        return Trigger.HELD, f"closed on the object, gap {result.gap_m * 1000:.1f} mm (v)"

    async def _lift(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        result = await self._move_to(lifted(trial.T_world_grasp, self.config.lift_m), "lift",
                                     linear=True)
        failure = self._move_failure(result, "lift")
        if failure is not None:
            return failure
        state = await self._fresh_gripper_state()
        trial.finger_gap_m = float(state.gap_m)
        if not state.object_held:
            trial.outcome = gd.DROPPED
            trial.reason = f"gap {state.gap_m * 1000:.1f} mm after the lift"
            return Trigger.DROPPED, f"E_r: {trial.reason}"
        return Trigger.HELD, f"object lifted, gap {state.gap_m * 1000:.1f} mm (vi)"

    async def _drop(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        T = gd.drop_pose(trial.rng, self.config.workspace_centre_xy_m, self.config.drop_spread_m,
                         self.config.drop_height_m)
        await self._move_to(T, "drop pose", linear=False)
        return Trigger.AT_DROP, "above the floor (vii)"

    async def _release(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        await self._gripper(GripperCommand.Goal.OPEN, "release")
        trial.outcome = gd.SUCCESS
        await self._move_to(self._home(), "home", linear=False)
        await self._sleep(self.config.settle_s)
        return Trigger.RELEASED, "dropped: the object lands in a new pose"

    async def _recover(self) -> tuple[Trigger, str]:
        """After an E_r or a failure: open, back off up, go home (the object may have moved)."""
        try:
            await self._gripper(GripperCommand.Goal.OPEN, "open")
            result = await self._move_to(self._home(), "home", linear=False)
            if result.code != MoveArm.Result.SUCCEEDED:
                raise StepFailed(f"home: code {result.code} {result.message}")
            await self._sleep(self.config.settle_s)
        except StepFailed as error:
            return Trigger.FAILED, f"recovery incomplete: {error}"
        return Trigger.RECOVERED, "hand open at home"

    async def _record(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        if not trial.outcome:
            trial.outcome = gd.FAILED
        start = gd.next_start(self.phases[trial.phase].mode, trial.outcome,
                              redrop_best_rejections=self.config.redrop_best_rejections)
        if start is not gd.Start.SAME_POSE:
            self.estimate = None
        self.redrop_pending = start is gd.Start.REDROP
        if trial.outcome in (gd.UNREACHABLE, gd.NO_PATH):
            self.unreachable_in_row += 1
            if self.unreachable_in_row >= self.config.max_unreachable > 0:
                self.estimate = None  # the next trial estimates, then puts the object back
        elif trial.outcome != gd.RESPAWNED:
            self.unreachable_in_row = 0
        self._publish_record(trial)
        self._publish_event(TrialEvent.TRIAL_ENDED, State.RECORD.name, trial.outcome,
                            trial.reason or self.machine.snapshot.reason)
        self.outcomes.append(trial.outcome)
        self.position = gd.locate(self.phases, self.outcomes)
        self.next_trial_id = trial.trial_id + 1
        self.trial = None
        if self._progress is not None:
            self._progress.update(1)
            self._progress.set_postfix_str(f"phase {self.position.phase}", refresh=False)
        if trial.outcome == gd.FAILED:
            self._failures_in_row += 1
            if self._failures_in_row >= self.config.max_consecutive_failures:
                self._finish_reason = f"{self._failures_in_row} failed trials in a row"
                return Trigger.ABORT, self._finish_reason
        else:
            self._failures_in_row = 0
        return Trigger.NEXT, f"trial {trial.trial_id}: {trial.outcome}"

    # ------------------------------------------------------------------ records and events
    def _event_stamp(self) -> Any:
        self._last_stamp_ns = max(self.get_clock().now().nanoseconds, self._last_stamp_ns + 1)
        return stamp_from_ns(self._last_stamp_ns)

    def _publish_event(self, kind: int, state: str, outcome: str = "", reason: str = "") -> None:
        trial_id = self.trial.trial_id if self.trial else self.next_trial_id
        self._events.publish(TrialEvent(
            stamp=self._event_stamp(), cell=self.config.cell, campaign=self.config.campaign,
            trial_id=trial_id, kind=kind, state=state, outcome=outcome, reason=reason,
            seed=self.trial.seed if self.trial else 0))

    def _publish_record(self, trial: Trial) -> None:
        phase = self.phases[trial.phase]
        msg = GraspDropTrial(
            header=Header(stamp=self._event_stamp(), frame_id="world"),
            campaign=self.config.campaign, trial_id=trial.trial_id, seed=trial.seed,
            object=phase.object, mode=phase.mode, phase=trial.phase, outcome=trial.outcome,
            error_class=gd.error_class(trial.outcome), reason=trial.reason,
            density=float(trial.density), rejected=int(trial.rejected),
            fitness=float(trial.fitness), finger_gap_m=float(trial.finger_gap_m),
            hidden_params_json=trial.hidden_params,
            duration_s=(self.get_clock().now().nanoseconds - trial.started_ns) * 1e-9,
            wall_duration_s=time.monotonic() - trial.started_wall)
        if trial.T_world_grasp is not None and trial.T_world_object is not None:
            msg.grasp_valid = True
            msg.grasp_world = pose_from_matrix(trial.T_world_grasp)
            msg.grasp_object = pose_from_matrix(gd.object_frame(trial.T_world_object,
                                                                trial.T_world_grasp))
        if trial.T_world_object is not None:
            msg.pose_valid = True
            msg.object_perceived = pose_from_matrix(trial.T_world_object)
        if trial.T_world_true is not None:
            msg.object_true_valid = True
            msg.object_true = pose_from_matrix(trial.T_world_true)
        self._records.publish(msg)

    def _on_enter(self, snap: Snapshot) -> None:
        if snap.state is State.BEGIN_TRIAL and self.position.phase < len(self.phases):
            seed = self.config.seed + self.next_trial_id
            self.trial = Trial(
                trial_id=self.next_trial_id, seed=seed, phase=self.position.phase,
                rng=np.random.default_rng(seed), started_ns=self.get_clock().now().nanoseconds,
                started_wall=time.monotonic())
            self._publish_event(TrialEvent.TRIAL_STARTED, snap.state.name, reason=f"seed {seed}")
        if self.trial is not None:
            self._publish_event(TrialEvent.STATE_ENTERED, snap.state.name, reason=snap.reason)

    def _publish_status(self) -> None:
        rate = 0.0
        if self._run_started_wall is not None and self.outcomes:
            rate = len(self.outcomes) / max(time.monotonic() - self._run_started_wall, 1e-9)
        counts = self.position.counts
        where = (f"{self.phase.object} {self.phase.mode}" if self.position.phase < len(
            self.phases) else "done")
        self._status.publish(CellStatus(
            stamp=self.get_clock().now().to_msg(), cell=self.config.cell,
            campaign=self.config.campaign, state=self.machine.state.name,
            trials_done=self.next_trial_id, trials_target=0, trials_per_s=rate,
            last_outcome=self.outcomes[-1] if self.outcomes else "",
            message=f"{where}: s {counts.s}, e_r {counts.e_r}, e_p {counts.e_p}"))

    # ------------------------------------------------------------------ the campaign
    async def _run(self) -> None:
        self._start_timer.cancel()
        try:
            answer = await self._call(self._index, GetCampaignIndex.Request(
                campaign=self.config.campaign), "bag recorder index")
            if not answer.success:
                raise StepFailed(f"bag recorder: {answer.message}")
            deadline = time.monotonic() + self.config.recorder_timeout_s
            while any(p.get_subscription_count() == 0 for p in (self._events, self._records)):
                if time.monotonic() > deadline:
                    raise StepFailed(f"nobody subscribes to /trial_events and {TRIALS_TOPIC}")
                await self._sleep(0.02, steady=True)
            await self._settle_leftover_goals(
                {"robot_driver (/robot_driver/move)": self._move,
                 "gripper_driver (/gripper_driver/command)": self._grip},
                self.config.leftover_timeout_s, ready_timeout_s=self.config.service_timeout_s)
        except StepFailed as error:
            self.get_logger().error(f"cannot start the campaign: {error}")
            self._finish_reason, self.finished = str(error), True
            if self.config.exit_when_done:
                request_shutdown(self)
            return
        entries = sorted(answer.trials, key=lambda e: e.trial_id)
        self.outcomes = [e.outcome for e in entries]
        self.next_trial_id = int(answer.next_trial_id)
        self.position = gd.locate(self.phases, self.outcomes)
        if self.next_trial_id:
            self.get_logger().info(
                f"resuming {self.config.campaign} at trial {self.next_trial_id}, phase "
                f"{self.position.phase} of {len(self.phases)}")
        self._run_started_wall = time.monotonic()
        self._progress = tqdm(desc=f"campaign {self.config.campaign}", unit="trial",
                              initial=self.next_trial_id, disable=not self.config.show_progress,
                              file=sys.stderr)
        self.machine.fire(Trigger.START, f"campaign {self.config.campaign}")
        while self.machine.state is not State.FINISHED:
            try:
                trigger, reason = await self._handlers[self.machine.state]()
            except StepFailed as error:
                if self.trial is not None and not self.trial.outcome:
                    self.trial.outcome, self.trial.reason = error.outcome, str(error)
                trigger, reason = Trigger.FAILED, str(error)
            self.machine.fire(trigger, reason)
        self._progress.close()
        self._publish_event(TrialEvent.CAMPAIGN_ENDED, State.FINISHED.name, "",
                            self._finish_reason)
        self._publish_status()
        self.finished = True
        self.get_logger().info(f"campaign {self.config.campaign} ended ({self._finish_reason})")
        if self.config.exit_when_done:
            await self._sleep(0.2, steady=True)
            request_shutdown(self)


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: GraspDropRunner(), args)
