"""The haptic protocol's trials (paper 003, sections 4.2 and 5), as a state machine over ports.

One trial = one run: place the object (the operator's step, through the world's spawn
service), detect it with the depth cameras (Algorithm 1: crop, RANSAC plane, cluster, box,
midpoint), approach in two steps, explore it with ``n_probes`` probes of the run's method
through the explorer (ask -> move the hand -> close until contact, grasp force -> metric ->
tell), then the stability test at the run's best point: ``n_lifts`` lifts held ``hold_s``, each
with a seeded perturbation of the object pose and of the hand placement, classified stable /
partial / failure from the hand's tactile state (haptic_explore.stability). The campaign is
``runs`` x ``objects`` x ``methods`` (haptic_explore.protocol); a resumed campaign redoes a run
cut short from its start, under a new explorer run id.

`HapticTrials` is the cell's `TrialLogic` for `regrasp_cell.campaign.CampaignRunner`; it
awaits only `HapticPorts`, so it runs the same over ROS (the haptic_runner node) and over the
fakes of `regrasp_cell.testing.fake_haptic`. Ground truth (`World.true_pose`) only fills the
records' ``*_true`` fields.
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
from haptic_explore.records import (
    GraspMetric,
    HapticLiftRecord,
    HapticProbeRecord,
    HapticRunRecord,
    Outcome,
)
from haptic_explore.stability import LiftSensing, carried_load_n, classify_lift, summarize
from regrasp_cell.campaign import (
    Clock,
    Handler,
    PointCameras,
    PointCapture,
    QuatPose,
    Roles,
    StepFailed,
    TactileHand,
    TactileHandAction,
    TactileHandCode,
    TactileHandRequest,
    TactileHandResult,
    TactileReading,
    Trial,
    World,
    param,
)
from regrasp_cell.campaign.config import CampaignConfig
from regrasp_cell.campaign.effects import (
    CAMERAS,
    TACTILE_HAND_DRIVER,
    Effect,
    Resend,
    TrialEvents,
    capture_effect,
    effective,
    publish_resend,
    tactile_effect,
)
from regrasp_cell.fsm.machine import Machine, Transition
from regrasp_cell.sim import objects as catalog

MIN_QUATERNION_NORM = 1e-9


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
ROLES = Roles(idle=_S.IDLE, begin=_S.BEGIN_RUN, record=_S.RECORD, finished=_S.FINISHED,
              start=_T.START, failed=_T.FAILED, next=_T.NEXT, abort=_T.ABORT)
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
    *ROLES.recovery_transitions(_FAILING, _S.RECOVER, _T.RECOVERED),
)
"""The cell's state machine as data (rendered in docs/haptic_protocol.md)."""


def haptic_machine() -> Machine[State, Trigger]:
    return Machine(HAPTIC_TRANSITIONS, State.IDLE)


def _check(config: object, names: tuple[str, ...], *, strict: bool) -> None:
    """Each named field finite and > 0 (`strict`) or >= 0."""
    for name in names:
        v = getattr(config, name)
        if not (math.isfinite(v) and (v > 0 if strict else v >= 0)):
            raise ValueError(f"parameter '{name}' must be {'>' if strict else '>='} 0, "
                             f"got {v!r}")


@dataclass(frozen=True)
class HapticConfig(CampaignConfig):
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
    state_timeout_s: float = param(2.0, "longest wait for a fresh tactile state (node clock s)")
    max_consecutive_failures: int = param(5, "failed runs in a row that end the campaign")

    def __post_init__(self) -> None:
        super().__post_init__()
        protocol_runs(self.objects, self.methods, self.runs, self.seed)  # names the bad one
        for name in self.objects:
            if name not in catalog.object_names():
                raise ValueError(f"parameter 'objects': unknown catalog object {name!r}")
        for name in ("n_probes", "n_lifts", "min_object_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"parameter '{name}' must be >= 1, got {getattr(self, name)}")
        for name, n in (("object_xy_m", 2), ("hand_orientation_xyzw", 4),
                        ("park_position_m", 3), ("workspace_min_m", 3),
                        ("workspace_max_m", 3), ("hand_offset_m", 3)):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"parameter '{name}' must be {n} finite numbers, got "
                                 f"{getattr(self, name)}")
        if np.linalg.norm(self.hand_orientation_xyzw) < MIN_QUATERNION_NORM:
            raise ValueError("parameter 'hand_orientation_xyzw' must be a non-zero quaternion")
        if np.any(np.asarray(self.workspace_max_m) <= np.asarray(self.workspace_min_m)):
            raise ValueError("parameter 'workspace_max_m' must exceed workspace_min_m")
        _check(self, ("hold_s", "plane_distance_m", "cluster_eps_m", "grip_size_m",
                      "min_palm_height_m", "along_fraction", "across_half_m",
                      "contact_threshold_n", "grasp_force_n", "lift_height_m", "min_load_n",
                      "hold_fraction", "speed_m_s", "hand_timeout_s", "open_timeout_s",
                      "service_timeout_s", "state_timeout_s", "recorder_timeout_s",
                      "leftover_timeout_s", "status_period_s"), strict=True)
        _check(self, ("safe_height_m", "ubo_input_sigma_m", "probe_object_sigma_m",
                      "lift_object_sigma_m", "object_yaw_sigma_rad", "hand_sigma_m",
                      "settle_s", "lift_settle_s"), strict=False)


# ---------------------------------------------------------------------- the explorer's port
@dataclass(frozen=True)
class ExplorationRun:
    """What `create_run` starts: a run of `method` over the probe box (m, probe frame)."""

    method: str
    run_id: str
    bounds: np.ndarray  # (2, 2) [[along_lo, along_hi], [across_lo, across_hi]]
    input_noise_cov: np.ndarray  # (2, 2) UBO's Sigma_x (m^2)
    n_probes: int
    seed: int


@dataclass(frozen=True)
class Suggestion:
    done: bool  # the budget is used: no probe
    x: np.ndarray  # (2,) the next probe
    n_observed: int


@dataclass(frozen=True)
class Recommendation:
    x: np.ndarray  # (2,)
    score: float  # the value it was chosen by (named by criterion)
    observed: float  # its measured metric
    criterion: str


class Explorer(Protocol):
    """The exploration server (haptic_explorer): ask/tell runs and the grasp metric. Every
    call raises StepFailed when it is refused (success false) or not answered."""

    async def run_ids(self, what: str) -> list[str]: ...

    async def create_run(self, run: ExplorationRun, what: str) -> None: ...

    async def ask(self, run_id: str, what: str) -> Suggestion: ...

    async def tell(self, run_id: str, x: np.ndarray, metric: float, what: str
                   ) -> Recommendation:
        """Record an observation; the run's best after it (`observed` not filled)."""
        ...

    async def best(self, run_id: str, what: str) -> Recommendation: ...

    async def metric(self, reading: TactileReading, what: str) -> GraspMetric: ...


class HapticRecords(Protocol):
    """Where the records go (the recorder's /haptic/probes, /haptic/lifts, /haptic/runs)."""

    def probe(self, record: HapticProbeRecord) -> None: ...

    def lift(self, record: HapticLiftRecord) -> None: ...

    def run(self, record: HapticRunRecord) -> None: ...


@dataclass(frozen=True)
class HapticPorts:
    clock: Clock
    hand: TactileHand
    cameras: PointCameras
    explorer: Explorer
    world: World
    records: HapticRecords
    events: TrialEvents  # the campaign's event stream (COMMAND_RESENT)


@dataclass
class HapticRun(Trial):
    """What one run measures and decides while it runs."""

    object: str = ""
    method: str = ""
    run: int = 0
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


class HapticTrials:
    """The haptic cell's trial logic: handlers of `HAPTIC_TRANSITIONS` over `HapticPorts`."""

    roles = ROLES
    failure_outcome = Outcome.FAILED
    unit = "run"

    def __init__(self, config: HapticConfig, ports: HapticPorts) -> None:
        self.config = config
        self.ports = ports
        self.plan = protocol_runs(config.objects, config.methods, config.runs, config.seed)
        q = np.asarray(config.hand_orientation_xyzw, dtype=float)
        self._hand_q = q / np.linalg.norm(q)
        self._palm_goal_m: np.ndarray | None = None  # where the last MOVE or LIFT put the palm
        self.trial: HapticRun | None = None
        self.probes_done = 0
        self.lifts_done = 0
        self._session_wall_s: float | None = None

    # ------------------------------------------------------------------ TrialLogic
    def machine(self) -> Machine[State, Trigger]:
        return haptic_machine()

    def handlers(self) -> Mapping[State, Handler]:
        return {
            State.BEGIN_RUN: self._begin_run,
            State.PLACE_OBJECT: self._place_object,
            State.DETECT: self._detect,
            State.APPROACH: self._approach,
            State.START_EXPLORATION: self._start_exploration,
            State.PROBE: self._probe,
            State.BEST: self._choose_best,
            State.LIFT: self._lift,
            State.RECOVER: self._recover,
        }

    def planned(self) -> int:
        return len(self.plan)

    def open_trial(self, trial_id: int) -> HapticRun | None:
        if self._session_wall_s is None:
            self._session_wall_s = time.monotonic()
        if trial_id >= len(self.plan):
            return None
        spec: RunSpec = self.plan[trial_id]
        self.trial = HapticRun(trial_id=spec.index, seed=spec.seed,
                               started_ns=self.ports.clock.now_ns(), object=spec.object,
                               method=spec.method, run=spec.run)
        return self.trial

    def start_reason(self, trial: HapticRun) -> str:
        return f"seed {trial.seed}: {trial.method} run {trial.run} on {trial.object}"

    async def close_trial(self, trial: HapticRun) -> None:
        self.ports.records.run(self.record(trial))

    def counts_as_failure(self, trial: Trial) -> bool:
        return trial.failed

    def status_message(self) -> str:
        wall = time.monotonic() - self._session_wall_s if self._session_wall_s else 0.0
        probes_s = self.probes_done / wall if wall > 0 else 0.0
        lifts_s = self.lifts_done / wall if wall > 0 else 0.0
        return (f"{self.probes_done} probes ({probes_s:.3f}/s), {self.lifts_done} lifts "
                f"({lifts_s:.3f}/s) this session")

    def progress_note(self) -> str:
        return ""

    def record(self, trial: HapticRun) -> HapticRunRecord:
        """The run's frozen record, as it ends now."""
        det, frame = trial.detection, trial.frame
        chosen = trial.best_x is not None
        best = trial.best_x if chosen else np.full(2, math.nan)
        world = frame.palm_position(best)[:2] if (frame is not None and chosen) else (
            np.full(2, math.nan))
        return HapticRunRecord(
            campaign=self.config.campaign, trial_id=trial.trial_id, object=trial.object,
            method=trial.method, run=trial.run, run_id=trial.run_id, seed=trial.seed,
            box_midpoint=None if det is None else np.array(det.midpoint, dtype=float),
            box_extent=None if det is None else np.array(det.extent, dtype=float),
            probe_bounds=None if frame is None else np.array(frame.bounds, dtype=float),
            n_probes=trial.probes, best_x=np.array(best, dtype=float), best_world=world,
            best_score=trial.best_score, best_observed=trial.best_observed,
            best_criterion=trial.best_criterion, stability=summarize(trial.lift_outcomes),
            outcome=Outcome(trial.outcome), reason=trial.reason)

    # ------------------------------------------------------------------ hand commands
    def _resent(self, resend: Resend) -> None:
        publish_resend(self.ports.events, self.trial, resend)

    async def _hand(self, request: TactileHandRequest, what: str, *,
                    tolerate_timeout: bool = False) -> None:
        """Command the hand; one answered SUCCEEDED that did not take effect is sent again,
        then a Fault."""
        target = None
        if request.action is TactileHandAction.MOVE and request.target is not None:
            target = np.array(request.target.position_m, dtype=float)
        elif request.action is TactileHandAction.LIFT and self._palm_goal_m is not None:
            target = self._palm_goal_m + np.array([0.0, 0.0, request.lift_height_m])
        if request.action in (TactileHandAction.MOVE, TactileHandAction.LIFT):
            self._palm_goal_m = None

        async def attempt() -> tuple[TactileHandResult, Effect]:
            result = await self.ports.hand.command(request, what)
            if tolerate_timeout and result.code is TactileHandCode.TIMEOUT:
                return result, Effect(True, "timed out (tolerated)")
            if result.code is not TactileHandCode.SUCCEEDED:
                raise StepFailed(f"{what}: code {int(result.code)} {result.message}".strip(),
                                 Outcome.HAND_FAILED)
            return result, tactile_effect(request, target, result)

        await effective(attempt, retries=self.config.command_retries,
                        driver=TACTILE_HAND_DRIVER, command=what, resent=self._resent)
        if target is not None:
            self._palm_goal_m = target

    def _request(self, action: TactileHandAction, *, timeout_s: float = 0.0,
                 **fields: Any) -> TactileHandRequest:
        """A command at the configured speed, limited to `timeout_s` (0: hand_timeout_s)."""
        cfg = self.config
        return TactileHandRequest(action, speed_m_s=float(cfg.speed_m_s),
                                  timeout_s=float(timeout_s or cfg.hand_timeout_s), **fields)

    async def _move(self, position: np.ndarray, what: str) -> None:
        target = QuatPose(np.array(position, dtype=float), self._hand_q)
        await self._hand(self._request(TactileHandAction.MOVE, target=target), f"move to {what}")

    async def _open(self, what: str) -> None:
        """Release. A finger wedged against the object may not reach the open posture in
        ``open_timeout_s``: the hand then moves away regardless (the object is placed anew
        before the next grasp), so that is not a failure."""
        await self._hand(self._request(TactileHandAction.OPEN,
                                       timeout_s=self.config.open_timeout_s),
                         f"open {what}", tolerate_timeout=True)

    async def _close(self, what: str) -> None:
        cfg = self.config
        await self._hand(self._request(TactileHandAction.CLOSE,
                                       contact_threshold_n=float(cfg.contact_threshold_n),
                                       grasp_force_n=float(cfg.grasp_force_n)), f"close {what}")

    async def _lift_hand(self, height_m: float, what: str) -> None:
        await self._hand(self._request(TactileHandAction.LIFT, lift_height_m=float(height_m)),
                         what)

    # ------------------------------------------------------------------ the operator
    async def _place(self, placement: Placement | None) -> None:
        """The operator puts the object at its nominal pose plus ``placement``'s object
        error (simulated cell: remove and spawn through the world)."""
        cfg = self.config
        if not cfg.place_objects:
            return
        run = self._need_run()
        world = self.ports.world
        try:
            await world.remove(cfg.object_name, "remove the object")
        except StepFailed as error:
            if error.outcome is not None:  # refused: there was none (the run's first)
                raise
        spec = catalog.object_spec(run.object)
        # long side across the grip axis (world x), so the probes run along the object
        yaw = math.pi / 2 if spec.dimensions_m[0] > spec.dimensions_m[1] else 0.0
        xy = np.asarray(cfg.object_xy_m, dtype=float)
        if placement is not None:
            xy = xy + placement.object_dxy_m
            yaw += placement.object_dyaw_rad
        pose = QuatPose(np.array([float(xy[0]), float(xy[1]), float(spec.rest_height_m)]),
                        Rotation.from_euler("z", yaw).as_quat())
        await world.spawn_at(run.object, cfg.object_name, pose, "place the object")

    async def _grasp_at(self, x: np.ndarray, placement: Placement, what: str
                        ) -> tuple[np.ndarray, GraspMetric, TactileReading]:
        """Re-place the object, approach x (+ the hand error) in two steps, close, apply the
        grasp force, read the fingertips and compute the metric (through the explorer)."""
        frame = self._need_run().frame
        if frame is None:
            raise StepFailed("internal: no probe frame")
        await self._place(placement)
        target = np.asarray(x, dtype=float) + placement.hand_m
        await self._move(frame.palm_position(target, above=True), f"above the {what}")
        palm = frame.palm_position(target)
        await self._move(palm, what)
        await self._close(f"at the {what}")
        await self.ports.clock.sleep(self.config.settle_s)
        state = await self.ports.hand.fresh_state()
        metric = await self.ports.explorer.metric(state, f"metric of the {what}")
        return palm, metric, state

    async def _release_to_above(self, palm: np.ndarray, what: str) -> None:
        await self._open(f"after the {what}")
        frame = self._need_run().frame
        above = palm.copy()
        above[2] = frame.above_z if frame is not None else palm[2]
        await self._move(above, f"above the {what}")

    def _need_run(self) -> HapticRun:
        if self.trial is None:
            raise StepFailed("internal: no run is open")
        return self.trial

    # ------------------------------------------------------------------ state handlers
    async def _begin_run(self) -> tuple[Trigger, str]:
        run = self.trial
        if run is None:
            return Trigger.DONE, f"{len(self.plan)} runs recorded"
        cfg = self.config
        if cfg.randomize_world:
            await self.ports.world.randomize(run.seed, "randomize the world")
        taken = set(await self.ports.explorer.run_ids("list exploration runs"))
        base = f"{cfg.campaign}-{run.trial_id:04d}"
        attempt = 0
        while f"{base}-{attempt}" in taken:
            attempt += 1
        run.run_id = f"{base}-{attempt}"
        await self._open("at the run start")
        await self._move(np.asarray(cfg.park_position_m, dtype=float), "the park pose")
        return Trigger.READY, f"run {run.run} of {run.method} on {run.object} ({run.run_id})"

    async def _place_object(self) -> tuple[Trigger, str]:
        await self._place(None)
        return Trigger.PLACED, "object at its nominal place"

    async def _detect(self) -> tuple[Trigger, str]:
        cfg = self.config
        run = self._need_run()

        async def attempt() -> tuple[PointCapture, Effect]:
            capture = await self.ports.cameras.capture_points("capture clouds")
            if not capture.success:
                raise StepFailed(f"capture clouds: {capture.message}")
            return capture, capture_effect(capture.points_m)

        capture = await effective(attempt, retries=cfg.command_retries, driver=CAMERAS,
                                  command="capture clouds", resent=self._resent)
        try:
            det = detect_object(capture.points_m, workspace_min=np.asarray(cfg.workspace_min_m),
                                workspace_max=np.asarray(cfg.workspace_max_m),
                                plane_distance_m=cfg.plane_distance_m,
                                cluster_eps_m=cfg.cluster_eps_m,
                                min_object_points=cfg.min_object_points, seed=run.seed)
        except HapticExploreError as error:
            raise StepFailed(f"detection: {error}", Outcome.DETECTION_FAILED) from error
        run.detection = det
        m, e = det.midpoint, det.extent
        return Trigger.DETECTED, (f"box {e[0] * 100:.1f} x {e[1] * 100:.1f} x {e[2] * 100:.1f} "
                                  f"cm at ({m[0]:.3f}, {m[1]:.3f}, {m[2]:.3f}) m")

    async def _approach(self) -> tuple[Trigger, str]:
        cfg = self.config
        run = self._need_run()
        det = run.detection
        if det is None:
            raise StepFailed("internal: approach without a detection")
        try:
            plan = plan_approach(det, grip_size_m=cfg.grip_size_m,
                                 hand_offset_m=np.asarray(cfg.hand_offset_m),
                                 safe_height_m=cfg.safe_height_m)
        except HapticExploreError as error:  # ApproachError: the paper's exact messages
            raise StepFailed(str(error), Outcome.APPROACH_FAILED) from error
        table_z = float(det.midpoint[2] - det.midpoint_height)
        close_z = max(float(plan.close[2]), table_z + cfg.min_palm_height_m)
        run.frame = probe_frame(det, close_z=close_z, safe_height_m=cfg.safe_height_m,
                                along_fraction=cfg.along_fraction,
                                across_half_m=cfg.across_half_m)
        above = plan.above.copy()
        above[2] = run.frame.above_z
        await self._move(above, "above the object (approach step 1)")
        close = plan.close.copy()
        close[2] = close_z
        await self._move(close, "close to the object (approach step 2)")
        await self._move(above, "the exploration start pose")
        return Trigger.APPROACHED, f"palm down to {close_z:.3f} m"

    async def _start_exploration(self) -> tuple[Trigger, str]:
        cfg = self.config
        run = self._need_run()
        frame = run.frame
        if frame is None:
            raise StepFailed("internal: no probe frame")
        var = float(cfg.ubo_input_sigma_m) ** 2
        await self.ports.explorer.create_run(ExplorationRun(
            method=run.method, run_id=run.run_id, bounds=np.array(frame.bounds, dtype=float),
            input_noise_cov=np.array([[var, 0.0], [0.0, var]]), n_probes=int(cfg.n_probes),
            seed=int(run.seed)), "create the exploration run")
        index = cfg.objects.index(run.object)
        run.probe_rng = disturbance_rng(cfg.seed, index, run.run, 0)
        run.lift_rng = disturbance_rng(cfg.seed, index, run.run, 1)
        b = frame.bounds * 100
        return Trigger.STARTED, (f"{run.method} over along [{b[0, 0]:.1f}, {b[0, 1]:.1f}] "
                                 f"x across [{b[1, 0]:.1f}, {b[1, 1]:.1f}] cm")

    async def _probe(self) -> tuple[Trigger, str]:
        cfg = self.config
        run = self._need_run()
        explorer = self.ports.explorer
        ask = await explorer.ask(run.run_id, "ask")
        if ask.done:
            return Trigger.EXPLORED, f"{ask.n_observed} probes observed"
        x = np.asarray(ask.x, dtype=float)
        placement = draw_placement(run.probe_rng, object_sigma_m=cfg.probe_object_sigma_m,
                                   yaw_sigma_rad=0.0, hand_sigma_m=0.0)
        k = run.probes
        palm, metric, state = await self._grasp_at(x, placement, f"probe {k}")
        truth = await self.ports.world.true_pose(cfg.object_name)
        told = await explorer.tell(run.run_id, x, float(metric.q_v), "tell")
        self.ports.records.probe(HapticProbeRecord(
            campaign=cfg.campaign, trial_id=run.trial_id, object=run.object,
            method=run.method, run=run.run, run_id=run.run_id, probe=k, x=x,
            hand_position_m=palm, metric=metric, tactile=state, best_x=told.x,
            best_score=told.score, object_pose_true=truth))
        run.probes += 1
        self.probes_done += 1
        await self._release_to_above(palm, f"probe {k}")
        return Trigger.PROBED, (f"probe {run.probes}: x ({x[0] * 100:.1f}, {x[1] * 100:.1f}) "
                                f"cm, Q_v {metric.q_v:.3g} from {metric.n_contacts} contacts")

    async def _choose_best(self) -> tuple[Trigger, str]:
        run = self._need_run()
        best = await self.ports.explorer.best(run.run_id, "best")
        run.best_x = np.asarray(best.x, dtype=float)
        run.best_score, run.best_observed = float(best.score), float(best.observed)
        run.best_criterion = best.criterion
        x = run.best_x * 100
        return Trigger.CHOSEN, (f"best by {best.criterion}: ({x[0]:.1f}, {x[1]:.1f}) cm, "
                                f"observed Q_v {best.observed:.3g}")

    async def _lift(self) -> tuple[Trigger, str]:
        cfg = self.config
        run = self._need_run()
        k = len(run.lift_outcomes)
        if k >= cfg.n_lifts:
            summary = summarize(run.lift_outcomes)
            run.outcome = Outcome.COMPLETED
            return Trigger.TESTED, (f"{summary.stable} stable, {summary.partial} partial, "
                                    f"{summary.failure} failure: score "
                                    f"{summary.stability_score:.1f}")
        if run.best_x is None:
            raise StepFailed("internal: lift without a best point")
        placement = draw_placement(run.lift_rng, object_sigma_m=cfg.lift_object_sigma_m,
                                   yaw_sigma_rad=cfg.object_yaw_sigma_rad,
                                   hand_sigma_m=cfg.hand_sigma_m)
        palm, metric, grasped = await self._grasp_at(run.best_x, placement, f"lift {k}")
        world, clock, hand = self.ports.world, self.ports.clock, self.ports.hand
        before = await world.true_pose(cfg.object_name)
        await self._lift_hand(cfg.lift_height_m, f"lift {k}")
        await clock.sleep(cfg.lift_settle_s)
        start = await hand.fresh_state()
        await clock.sleep(cfg.hold_s)
        end = await hand.fresh_state()
        after = await world.true_pose(cfg.object_name)
        sensing = LiftSensing(np.asarray(start.in_contact, dtype=bool),
                              np.asarray(end.in_contact, dtype=bool),
                              carried_load_n(start.forces_n), carried_load_n(end.forces_n))
        result = classify_lift(sensing, min_load_n=cfg.min_load_n,
                               hold_fraction=cfg.hold_fraction)
        rise = (after.position_m[2] - before.position_m[2]) if (after and before) else math.nan
        self.ports.records.lift(HapticLiftRecord(
            campaign=cfg.campaign, trial_id=run.trial_id, object=run.object,
            method=run.method, run=run.run, lift=k, x=run.best_x + placement.hand_m,
            placement=placement, hand_position_m=palm, outcome=result.outcome,
            reason=result.reason, contacts_grasp=np.asarray(grasped.in_contact, dtype=bool),
            contacts_hold_start=sensing.contacts_hold_start,
            contacts_hold_end=sensing.contacts_hold_end,
            load_hold_start_n=sensing.load_hold_start_n,
            load_hold_end_n=sensing.load_hold_end_n, q_v=float(metric.q_v),
            hold_s=float(cfg.hold_s), object_rise_true_m=float(rise)))
        run.lift_outcomes.append(int(result.outcome))
        self.lifts_done += 1
        await self._lift_hand(-cfg.lift_height_m, f"put down after lift {k}")
        await self._release_to_above(palm, f"lift {k}")
        return Trigger.LIFTED, f"lift {k}: {result.outcome.name.lower()} ({result.reason})"

    async def _recover(self) -> tuple[Trigger, str]:
        """After a failure: open the hand and park it (the run is recorded afterwards)."""
        try:
            await self._open("to recover")
            await self._move(np.asarray(self.config.park_position_m, dtype=float),
                             "the park pose")
        except StepFailed as error:
            return Trigger.FAILED, f"recovery incomplete: {error}"
        return Trigger.RECOVERED, "hand open at the park pose"
