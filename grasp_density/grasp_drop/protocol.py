"""Grasp-and-drop accounting and protocol of paper 001, section 5.1: no ROS.

The cell's trial logic (`grasp_density.grasp_drop.trials`) decides with the functions here:

- error accounting (5.1-5.2): every trial ends with an outcome; `error_class` maps it to
  s (success), e_r (E_r: collision on approach or close, empty gripper, drop during the lift),
  e_p (E_p: planner-predicted collision with the floor or the object), or "" for the trials
  the paper ignores (pose-estimation failures, grasps without an inverse-kinematics solution,
  respawns of an object that left the workspace, infrastructure failures);
- rates: r_rp = s / (s + e_r + e_p) (eq. 17) and r_r = s / (s + e_r) (eq. 18);
- the learning protocol (section 5): per object, phases initial -> [demo] -> empirical -> best,
  each running until it has `target` counted trials (or `max_attempts` trials); `locate`
  replays the recorded outcomes to find where a resumed campaign stands, so nothing else
  needs to be remembered across a kill;
- the planner's collision check (E_p): the hand's cuboids at the grasp and pre-grasp poses
  against the aligned object model and a floor plane defined below the real floor (the paper's
  planner floor "a few centimeters below the foam surface");
- step iii over a trial's candidates (`choose_grasp`, 5.2: in decreasing density, the first
  feasible one is executed) and where the next trial starts (`next_start`: step i, step ii at
  the same pose, or a re-drop first).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from grasp_density.grasp_drop.records import (
    ERROR_CLASS,
    MODES,
    OUTCOMES,
    ErrorClass,
    Mode,
    Outcome,
)
from regrasp_cell.geometry import HandCollisionChecker, HandModel, top_down_hand


def error_class(outcome: str) -> ErrorClass:
    """s, e_r, e_p or "" (not counted) of a trial outcome; ValueError for an unknown one."""
    if outcome not in OUTCOMES:
        raise ValueError(f"outcome: expected one of {', '.join(OUTCOMES)}, got {outcome!r}")
    return ERROR_CLASS.get(Outcome(outcome), ErrorClass.NONE)


@dataclass(frozen=True)
class Counts:
    """s, e_r, e_p of a set of trials (Fig. 15) and the uncounted ones."""

    s: int = 0
    e_r: int = 0
    e_p: int = 0
    uncounted: int = 0

    @property
    def counted(self) -> int:
        return self.s + self.e_r + self.e_p

    @property
    def r_rp(self) -> float:
        """Eq. 17: success rate of the grasps the density suggests (NaN without trials)."""
        return self.s / self.counted if self.counted else math.nan

    @property
    def r_r(self) -> float:
        """Eq. 18: success rate of the grasps physically executed (NaN without any)."""
        return self.s / (self.s + self.e_r) if self.s + self.e_r else math.nan

    def add(self, outcome: str) -> Counts:
        cls = error_class(outcome)
        return Counts(
            self.s + (cls is ErrorClass.S), self.e_r + (cls is ErrorClass.E_R),
            self.e_p + (cls is ErrorClass.E_P), self.uncounted + (cls is ErrorClass.NONE),
        )


def count(outcomes: Iterable[str]) -> Counts:
    """Counts of a sequence of outcomes."""
    total = Counts()
    for outcome in outcomes:
        total = total.add(outcome)
    return total


# ----------------------------------------------------------------------------- protocol
@dataclass(frozen=True)
class Phase:
    """One block of trials: grasps of `object` from its `mode` density until `target` counted
    trials (s + e_r + e_p), or `max_attempts` trials of any outcome, are recorded."""

    object: str
    mode: Mode
    target: int
    max_attempts: int

    def done(self, counts: Counts) -> bool:
        return counts.counted >= self.target or counts.counted + counts.uncounted >= (
            self.max_attempts
        )


def protocol(
    objects: Sequence[str],
    trials: dict[str, int],
    *,
    with_demo: bool,
    attempts_factor: float,
) -> list[Phase]:
    """The phases of section 5 for each object in turn: initial, [demo], empirical, best.

    `trials` maps mode -> counted trials of its phase (0 skips the phase); each phase stops at
    `attempts_factor * target` trials whatever their outcomes (a density whose grasps are
    never reachable must not stall the campaign).
    """
    if not objects:
        raise ValueError("objects: expected at least one object")
    if attempts_factor < 1:
        raise ValueError(f"attempts_factor: expected >= 1, got {attempts_factor}")
    modes = [m for m in Mode if with_demo or m is not Mode.DEMO]
    phases = []
    for name in objects:
        for mode in modes:
            target = int(trials.get(mode, 0))
            if target < 0:
                raise ValueError(f"trials['{mode}']: expected >= 0, got {target}")
            if target:
                phases.append(Phase(name, mode, target, max(target, math.ceil(
                    attempts_factor * target))))
    if not phases:
        raise ValueError("trials: every phase has 0 trials")
    return phases


@dataclass(frozen=True)
class Position:
    """Where a campaign stands: the current phase (len(phases) when done) and its counts."""

    phase: int
    counts: Counts
    successes_in_source: int  # successes of the object's initial phase (the fit's grasps)


def locate(phases: Sequence[Phase], outcomes: Sequence[str]) -> Position:
    """Replay recorded outcomes (in trial order) through the phases.

    An empirical or best phase of an object whose initial phase had no success is skipped (no
    empirical density can be fitted), as the runner does.
    """
    k, counts = 0, Counts()
    initial_s: dict[str, int] = {}

    def settle() -> None:
        nonlocal k, counts
        while k < len(phases) and (phases[k].done(counts) or _unfittable(phases[k], initial_s)):
            if phases[k].mode is Mode.INITIAL:
                initial_s[phases[k].object] = counts.s
            k, counts = k + 1, Counts()

    settle()
    for outcome in outcomes:
        if k >= len(phases):
            break
        counts = counts.add(outcome)
        settle()
    name = phases[k].object if k < len(phases) else ""
    return Position(k, counts, initial_s.get(name, 0))


def _unfittable(phase: Phase, initial_s: dict[str, int]) -> bool:
    return phase.mode in (Mode.EMPIRICAL, Mode.BEST) and initial_s.get(phase.object, 1) == 0


# ----------------------------------------------------------------------------- geometry
def object_frame(T_world_object: np.ndarray, T_world_grasp: np.ndarray) -> np.ndarray:
    """T_object_grasp: the grasp in the (perceived) object frame."""
    return np.linalg.inv(T_world_object) @ T_world_grasp


def drop_pose(rng: np.random.Generator, centre_xy_m: Sequence[float], spread_m: float,
              height_m: float) -> np.ndarray:
    """Where the object is let go (step vii): a top-down hand `height_m` above the floor over
    a random point within `spread_m` of the workspace centre, wrist turned at random."""
    yaw = rng.uniform(-math.pi, math.pi)
    xy = np.asarray(centre_xy_m, float) + rng.uniform(-spread_m, spread_m, 2)
    return top_down_hand([xy[0], xy[1], height_m], yaw)


def in_workspace(position_m: Sequence[float], low_m: Sequence[float],
                 high_m: Sequence[float]) -> bool:
    p = np.asarray(position_m, float)
    return bool(np.all(p >= np.asarray(low_m)) and np.all(p <= np.asarray(high_m)))


@dataclass(frozen=True)
class PlanCheck:
    """The planner's verdict on one grasp (E_p when `collision`)."""

    collision: bool
    reason: str
    object_points: int
    floor_clearance_m: float


class GraspPlanner:
    """Collision part of the path planner (5.1): the hand's cuboids at the pre-grasp and grasp
    poses against the object model aligned to the estimate (which covers occluded parts, as
    the paper's aligned accumulated reconstruction) and the floor plane `floor_z_m`."""

    def __init__(self, model_points_m: np.ndarray, *, hand: HandModel | None = None,
                 floor_z_m: float = 0.0, max_object_points: int = 0) -> None:
        pts = np.asarray(model_points_m, float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
            raise ValueError(f"model_points_m: expected finite (n, 3) points, got {pts.shape}")
        if max_object_points < 0:
            raise ValueError(f"max_object_points: expected >= 0, got {max_object_points}")
        self.model_points_m = pts
        self.hand = hand or HandModel.panda()
        self.floor_z_m = float(floor_z_m)
        self.max_object_points = int(max_object_points)
        half = self.hand.extents / 2.0
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        self._corners = (self.hand.centers[:, None, :] + signs[None] * half[:, None, :]).reshape(
            -1, 3)

    def floor_clearance_m(self, T_world_hand: np.ndarray) -> float:
        """Height of the hand's lowest cuboid corner above the planner's floor (m)."""
        z = T_world_hand[2, :3] @ self._corners.T + T_world_hand[2, 3]
        return float(z.min() - self.floor_z_m)

    def check(self, T_world_object: np.ndarray, poses: Sequence[np.ndarray]) -> PlanCheck:
        """Collision of the hand at each of `poses` (world, m) with floor or aligned object."""
        world = self.model_points_m @ T_world_object[:3, :3].T + T_world_object[:3, 3]
        checker = HandCollisionChecker(world, self.hand)
        clearance = min(self.floor_clearance_m(T) for T in poses)
        hits = int(checker.count(np.stack(poses), cap=self.max_object_points).max())
        if clearance < 0:
            return PlanCheck(True, f"hand {-clearance * 1000:.1f} mm under the planner's floor",
                             hits, clearance)
        if hits > self.max_object_points:
            return PlanCheck(True, f"{hits} object points inside the hand", hits, clearance)
        return PlanCheck(False, "collision-free", hits, clearance)


# ----------------------------------------------------------------------------- step iii, next start
@dataclass(frozen=True)
class Choice:
    """What step iii makes of a trial's candidates: the grasp to execute (`outcome` ""), or the
    one recorded with the trial's outcome (E_p, or unreachable with `index` -1)."""

    index: int
    outcome: str  # "" for the grasp to execute, else the trial's Outcome
    rejected: int  # candidates of higher density, rejected (no IK solution, or E_p) before it
    submitted: tuple[int, ...]  # candidates given to the planner's collision check, in order
    check: PlanCheck | None


def choose_grasp(densities: Sequence[float], reachable: Sequence[bool],
                 check: Callable[[int], PlanCheck]) -> Choice:
    """Step iii over a trial's candidates (5.2: "sorting these grasps in decreasing order of
    probability ... sequentially submitted to the path planner and the first feasible grasp is
    executed").

    Candidates with an IK solution (`reachable`) go to the collision check `check(index)` in
    decreasing density; the first collision-free one is executed. None reachable: UNREACHABLE
    (not counted); every reachable one collides: E_p, recorded with the densest reachable one.
    """
    d = np.asarray(densities, float)
    ok = np.asarray(reachable, bool)
    if d.ndim != 1 or len(d) == 0 or not np.isfinite(d).all():
        raise ValueError(f"densities: expected a non-empty finite 1-d sequence, got {d.shape}")
    if ok.shape != d.shape:
        raise ValueError(f"reachable: expected {len(d)} flags, got {ok.shape}")
    order = [int(k) for k in np.argsort(-d, kind="stable")]
    rank = {k: r for r, k in enumerate(order)}
    submitted: list[int] = []
    first: tuple[int, PlanCheck] | None = None
    for k in (k for k in order if ok[k]):
        submitted.append(k)
        verdict = check(k)
        if not verdict.collision:
            return Choice(k, "", rank[k], tuple(submitted), verdict)
        first = first or (k, verdict)
    if first is None:
        return Choice(-1, Outcome.UNREACHABLE, len(d), (), None)
    return Choice(first[0], Outcome.PLANNER_COLLISION, rank[first[0]], tuple(submitted), first[1])


class Start(enum.Enum):
    """Where the trial after a given one starts."""

    ESTIMATE = "estimate"  # step i: the object may have moved
    SAME_POSE = "same_pose"  # step ii with the same estimate: the object did not move
    REDROP = "redrop"  # the object is re-dropped first (a logged, uncounted respawn trial)


def next_start(mode: str, outcome: str, *, redrop_best_rejections: bool) -> Start:
    """Where the trial after one of `mode` ending in `outcome` starts.

    5.1: "the FSM starts over at step ii, or at step i if the error involved an object
    displacement": only a grasp rejected at step iii (E_p, no IK solution) leaves the object
    where it was. A best-achievable trial rejected there had every candidate of its sorted
    draw rejected; the next draw from the same density at the same pose holds the same
    high-density grasps, so with `redrop_best_rejections` the object is re-dropped instead
    (the paper is silent here; docs/grasp_drop.md).
    """
    error_class(outcome)
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if outcome not in (Outcome.PLANNER_COLLISION, Outcome.UNREACHABLE):
        return Start.ESTIMATE
    if mode == Mode.BEST and redrop_best_rejections:
        return Start.REDROP
    return Start.SAME_POSE
