"""The closed-loop regrasp_goal cell (issue 24): regrasps chosen by a planner until the cube
reaches a goal pose in the hand.

An episode takes a cube from the queue, measures its in-hand state s, asks the planner for a
plan of at most the K regrasps left, executes the plan's first regrasp, measures s' and plans
again, until s' is in the goal region (reached), the cube is not held (dropped, or out of
plane) or K regrasps are spent.  Every regrasp is an ordinary trial of the regrasp cell
(`trials.RegraspTrials`: the same machine, handlers and RegraspTrial record, so the episodes'
trials can also be fitted); only the action comes from the planner instead of the uniform
draw, and every episode ends with a `GoalEpisodeRecord`.  Between episodes the cube in play is
taken out of the simulated world (a technician's job on a real cell) so that the next episode
starts from a queue cube.  The `random` planner variant draws the actions uniformly (the
baseline of the evaluation); it asks the planner too, whose feasibility guard every variant's
actions pass.

A cube already in the goal when its episode starts ends the episode at once (reached, no
regrasp); that trial's regrasp is then an ordinary uniform one and belongs to no episode.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from regrasp_cell.campaign import GripperAction, StepFailed, Trial, param
from regrasp_cell.regrasp.planner import GoalRegion
from regrasp_cell.regrasp.records import Condition, Outcome
from regrasp_cell.regrasp.task import queue_roi
from regrasp_cell.regrasp.trials import (
    Cube,
    RegraspConfig,
    RegraspPorts,
    RegraspTrial,
    RegraspTrials,
    Trigger,
)
from regrasp_cell.sim.scene import SceneConfig

TRIPLET = 3


class PlannerVariant(enum.StrEnum):
    """Who chooses the regrasps of an episode."""

    DATA_DRIVEN = "data_driven"  # the planner on the fitted models (III.B, III.C)
    GEOMETRIC = "geometric"  # the planner on the geometric model (V.A)
    SIMULATOR = "simulator"  # the planner on the models fitted to the nominal simulated world
    RANDOM = "random"  # uniform (feasible) actions, as the data-collecting cell draws them


class EpisodeOutcome(enum.StrEnum):
    """How an episode ended."""

    REACHED = "reached"
    DROPPED = "dropped"
    OUT_OF_PLANE = "out_of_plane"
    K_SPENT = "k_spent"
    INFEASIBLE = "infeasible"  # the planned regrasp's own motion failed (e.g. hit the platform)
    FAILED = "failed"  # any other failure of the cell (perception, planner, ...): not a result


REGRASP_MOVE = "move to regrasp"
"""How RegraspTrials names the failed moves of a regrasp (its approach, grasp and lift): the
motion the planned action itself asks for."""


@dataclass(frozen=True)
class PlanQuery:
    """What the cell asks the planner: from s, into goal, in at most max_regrasps."""

    s: np.ndarray
    goal: GoalRegion
    max_regrasps: int
    success_threshold: float
    variant: PlannerVariant
    candidate_seed: int


@dataclass(frozen=True)
class PlanAnswer:
    """The planner's plan: actions (k, 3) and its probability of reaching the goal held."""

    actions: np.ndarray
    success_probability: float
    reason: str


class GoalPlanner(Protocol):
    """The regrasp planner (over ROS: /regrasp_planner/plan)."""

    async def plan(self, query: PlanQuery, what: str) -> PlanAnswer: ...


@dataclass(frozen=True)
class GoalEpisodeRecord:
    """One episode; the units of paper 000 (mm, rad)."""

    campaign: str
    episode_id: int
    planner: str
    goal: np.ndarray
    goal_tolerance: np.ndarray
    max_regrasps: int
    s_start: np.ndarray
    regrasps: int
    reached: bool
    outcome: str
    reason: str
    predicted_success: float
    step_predicted: tuple[float, ...]
    trial_ids: tuple[int, ...]


class EpisodeRecords(Protocol):
    """Where the episode records go (the recorder's /regrasp_goal/episodes)."""

    def publish_episode(self, record: GoalEpisodeRecord) -> None: ...


@dataclass(frozen=True)
class GoalPorts(RegraspPorts):
    planner: GoalPlanner
    episodes: EpisodeRecords


def _rows(name: str, values: Sequence[float]) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.size == 0 or array.size % TRIPLET or not np.all(np.isfinite(array)):
        raise ValueError(f"parameter '{name}' must be finite x_mm, y_mm, theta_rad triplets, "
                         f"got {list(values)}")
    return array.reshape(-1, TRIPLET)


@dataclass(frozen=True)
class GoalConfig(RegraspConfig):
    cell: str = param("regrasp_goal", "cell name in events and status")
    campaign: str = param("regrasp_goal", "campaign name: folder under the recorder's bag root")
    trials: int = param(2000, "most regrasp trials of the campaign (a cap; episodes decide)")
    episodes: int = param(20, "episodes of the campaign")
    planner: str = param("data_driven", "who chooses the regrasps: data_driven, geometric, "
                         "simulator (the planner on that model: the fitted models, V.A's rule, "
                         "the models fitted to the nominal simulated world) or random (uniform "
                         "feasible actions)")
    max_regrasps: int = param(3, "K: regrasps an episode may use")
    success_threshold: float = param(
        0.0, "threshold sent with every plan; the cell executes the best plan found either way "
        "(the planner's reason says when it falls short)")
    goals: list[float] = param(
        [0.0, -10.0, 0.0, 15.0, -10.0, 0.3, -15.0, -20.0, -0.3],
        "goal centres x_mm, y_mm, theta_rad, one triplet per goal; episode k takes goal "
        "k mod the number of goals")
    goal_tolerance: list[float] = param([8.0, 6.0, 0.2], "goal tolerances x_mm, y_mm, "
                                        "theta_rad")
    dispose_cubes: bool = param(
        True, "between episodes remove the cube in play from the simulated world (a "
        "technician's job on a real cell), so that every episode starts from a queue cube")

    def __post_init__(self) -> None:
        super().__post_init__()
        PlannerVariant(self.planner)
        if self.shards > 1:  # an episode's regrasps follow each other on one cube
            raise ValueError(f"parameter 'shards' must be 1 (got {self.shards}): an episode's "
                             "trials follow each other on one cube, so goal episodes cannot "
                             "run as shards")
        for name in ("episodes", "max_regrasps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"parameter '{name}' must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.success_threshold <= 1.0:
            raise ValueError(f"parameter 'success_threshold' must be in [0, 1], got "
                             f"{self.success_threshold}")
        self.goal_regions()

    def goal_regions(self) -> list[GoalRegion]:
        tolerance = _rows("goal_tolerance", self.goal_tolerance)
        if tolerance.shape[0] != 1:
            raise ValueError(f"parameter 'goal_tolerance' must be one triplet, got "
                             f"{self.goal_tolerance}")
        return [GoalRegion(*centre, *tolerance[0]) for centre in _rows("goals", self.goals)]


@dataclass
class _Episode:
    episode_id: int
    goal: GoalRegion
    s_start: np.ndarray
    predicted: list[float] = field(default_factory=list)
    trial_ids: list[int] = field(default_factory=list)


class GoalTrials(RegraspTrials):
    """The regrasp_goal cell's trial logic: RegraspTrials with planned actions and episodes."""

    def __init__(self, config: GoalConfig, scene: SceneConfig, ports: GoalPorts) -> None:
        super().__init__(config, scene, ports)
        self.config: GoalConfig = config
        self.ports: GoalPorts = ports
        self.variant = PlannerVariant(config.planner)
        self.goals = config.goal_regions()
        self.episode: _Episode | None = None
        self.episodes_done = 0
        self.reached = 0

    def planned(self) -> int:
        return min(self.config.trials, self.config.episodes * self.config.max_regrasps)

    def open_trial(self, trial_id: int) -> RegraspTrial | None:
        if self.episodes_done >= self.config.episodes and self.episode is None:
            return None
        return super().open_trial(trial_id)

    def status_message(self) -> str:
        return (f"episodes {self.episodes_done} of {self.config.episodes}, reached "
                f"{self.reached}; {super().status_message()}")

    def progress_note(self) -> str:
        return f"episodes {self.episodes_done}, reached {self.reached}"

    # ------------------------------------------------------------------ episodes
    def _end_episode(self, outcome: EpisodeOutcome, reason: str) -> None:
        episode = self.episode
        if episode is None:
            return
        self.episode = None
        self.episodes_done += 1
        self.reached += outcome is EpisodeOutcome.REACHED
        self.ports.episodes.publish_episode(GoalEpisodeRecord(
            campaign=self.config.campaign, episode_id=episode.episode_id,
            planner=str(self.variant), goal=episode.goal.centre,
            goal_tolerance=episode.goal.tolerance, max_regrasps=self.config.max_regrasps,
            s_start=np.array(episode.s_start, dtype=float), regrasps=len(episode.trial_ids),
            reached=outcome is EpisodeOutcome.REACHED, outcome=str(outcome), reason=reason,
            predicted_success=episode.predicted[0] if episode.predicted else math.nan,
            step_predicted=tuple(episode.predicted), trial_ids=tuple(episode.trial_ids)))

    async def close_trial(self, trial: Trial) -> None:
        await super().close_trial(trial)
        episode = self.episode
        if episode is None or not isinstance(trial, RegraspTrial):
            return
        if (trial.failed and trial.outcome == Outcome.MOVE_FAILED
                and trial.reason.startswith(REGRASP_MOVE)):
            self._end_episode(EpisodeOutcome.INFEASIBLE, f"trial {trial.trial_id}: "
                              f"{trial.reason}")
        elif trial.failed:
            self._end_episode(EpisodeOutcome.FAILED, f"trial {trial.trial_id}: {trial.reason}")
        elif trial.trial_id not in episode.trial_ids:
            return
        elif trial.outcome == Outcome.OUT_OF_PLANE:
            self._end_episode(EpisodeOutcome.OUT_OF_PLANE, "the regrasp tipped the cube")
        elif not trial.grasped or trial.s_next is None:
            self._end_episode(EpisodeOutcome.DROPPED, f"cube not held ({trial.outcome})")
        elif episode.goal.contains(trial.s_next[None, :])[0]:
            self._end_episode(EpisodeOutcome.REACHED, f"s' in the goal after "
                              f"{len(episode.trial_ids)} regrasps")
        elif len(episode.trial_ids) >= self.config.max_regrasps:
            self._end_episode(EpisodeOutcome.K_SPENT, f"{self.config.max_regrasps} regrasps "
                              "spent outside the goal")

    async def _dispose(self) -> None:
        """Take the cube in play out of the world (every `object` cube outside the queue) and
        open the hand: the next episode starts from a queue cube.  Ground truth only finds
        the cubes to remove; it decides nothing about the trials."""
        poses = await self.ports.world.true_poses() or {}
        lo, hi = queue_roi(self.scene.cubes)
        for name, T in poses.items():
            in_queue = bool(np.all(T[:3, 3] >= lo) and np.all(T[:3, 3] <= hi))
            if name.startswith(f"{self.config.object}_") and not in_queue:
                await self.ports.world.remove(name, f"take {name} out of play")
        await self._gripper(GripperAction.OPEN, "open after the episode")
        self.cube, self.s_in_hand, self.platform_estimate = Cube.NONE, None, None

    async def _begin_trial(self) -> tuple[Trigger, str]:
        if (self.trial is not None and self.episode is None and self.cube is not Cube.NONE
                and self.config.dispose_cubes):
            await self._dispose()
        return await super()._begin_trial()

    async def _planned_action(self, trial: RegraspTrial, episode: _Episode) -> np.ndarray:
        """The first action of a plan from the planner (for every variant, so that its
        feasibility guard applies to all).  Each replan draws its candidates from the
        trial's seed (recorded with the trial): new candidates after an unexpected s'."""
        left = self.config.max_regrasps - len(episode.trial_ids)
        answer = await self.ports.planner.plan(PlanQuery(
            s=np.array(self.s_in_hand, dtype=float), goal=episode.goal, max_regrasps=left,
            success_threshold=self.config.success_threshold, variant=self.variant,
            candidate_seed=trial.seed), "plan the regrasps")
        if answer.actions.shape[0] == 0:
            raise StepFailed(f"plan the regrasps: no action ({answer.reason or 'no reason'})")
        episode.predicted.append(math.nan if self.variant is PlannerVariant.RANDOM
                                 else float(answer.success_probability))
        return np.array(answer.actions[0], dtype=float)

    async def _place(self) -> tuple[Trigger, str]:
        trial = self._need_trial()
        s = np.array(self.s_in_hand, dtype=float)
        if self.episode is None and self.episodes_done < self.config.episodes:
            self.episode = _Episode(self.episodes_done, self.goals[
                self.episodes_done % len(self.goals)], s)
            if self.episode.goal.contains(s[None, :])[0]:
                self._end_episode(EpisodeOutcome.REACHED, "the cube started in the goal")
        episode = self.episode
        if episode is None:
            action = self.space.sample(trial.rng)
        else:
            action = await self._planned_action(trial, episode)
            episode.trial_ids.append(trial.trial_id)
        trial.condition = Condition.IN_HAND
        trial.s = s
        trial.fitness_before = self.s_in_hand_fitness
        trial.s_true = np.array(self.s_in_hand_true)
        trial.a = action
        self._along_edge_mm = self.place.along_edge_mm
        await self._put_down("release on the platform", "retreat from the place")
        return Trigger.PLACED, "released from the place height"
