"""regrasp_planner: plans regrasps with the regrasp models (issue 24, paper 000).

Serves `~/plan` (regrasp_cell_interfaces/srv/PlanRegrasp): the in-hand state (a point or
samples), a goal (a box region or a quadratic cost with a success threshold), K and a success
threshold -> the actions, the predicted probability of reaching the goal held within them, the
probability of holding and the expected s' after each step, and a reason when no plan meets
the threshold.  The data-driven model is the model server's saved model (`model_path`,
regrasp_cell/regrasp/model_io.py), read again when the server saves a new one; the simulator
model is the same kind of model fitted to a campaign of the nominal simulated world
(`simulator_model_path`); the geometric model (V.A) needs no data; `RANDOM` answers one uniform
action.  Every variant's candidates pass the same feasibility guard (the hand must stay clear
of the platform, `planner.FeasibilityGuard`).  The planner itself is
`regrasp_cell.regrasp.planner` (no ROS); a plan takes under 100 ms, so it runs in the callback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from regrasp_cell_interfaces.srv import PlanRegrasp

from regrasp_cell.regrasp.errors import RegraspModelError
from regrasp_cell.regrasp.geometric import GeometricModel
from regrasp_cell.regrasp.models import BUNDLE_FILE, RegraspModels
from regrasp_cell.regrasp.planner import (
    CostGoal,
    FeasibilityGuard,
    Goal,
    GoalRegion,
    HandOutline,
    Plan,
    PlannerConfig,
    plan_regrasps,
    uniform_action,
)
from regrasp_cell.regrasp.task import ActionSpace, platform_edge
from regrasp_cell.regrasp.transition import (
    GeometricTransition,
    LearnedTransition,
    TransitionModel,
)
from regrasp_cell.ros.cell import config_dirs
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.services import guarded, triplet_rows
from regrasp_cell.sim.scene import load_scene

TRIPLET = 3
"""Values of a state, action, goal or tolerance row."""
MODELS = {PlanRegrasp.Request.DATA_DRIVEN: "data-driven", PlanRegrasp.Request.GEOMETRIC:
          "geometric", PlanRegrasp.Request.SIMULATOR: "simulator", PlanRegrasp.Request.RANDOM:
          "random"}
GOAL_TYPES = {PlanRegrasp.Request.GOAL_BOX: "box", PlanRegrasp.Request.GOAL_COST: "cost"}


@dataclass(frozen=True)
class RegraspPlannerConfig:
    model_path: str = param(
        "bags/models/regrasp", "the model server's saved model (its model_path); read again "
        "when the server saves a new one")
    simulator_model_path: str = param(
        "bags/models/regrasp_nominal", "the simulator variant's saved model: the same models "
        "fitted to a campaign of the nominal (non-randomized) simulated world; read again "
        "when a new one is saved")
    max_regrasps: int = param(5, "largest K a request may ask for")
    max_states: int = param(10_000, "most state samples one request may give")
    action_low: list[float] = param(
        [0.0, 15.0, 0.0], "lower action limits d_mm, z_mm, alpha_rad (the runner's ranges)")
    action_high: list[float] = param(
        [60.0, 60.0, math.pi / 2], "upper action limits d_mm, z_mm, alpha_rad; a request's "
        "limits must lie within these")
    n_actions: int = param(32, "candidate actions per step (a scrambled Sobol set over the "
                           "limits)")
    beam_width: int = param(4, "plans kept after every step of the beam search")
    n_particles: int = param(16, "particles of the state during the search")
    n_eval_particles: int = param(
        64, "fresh particles the chosen plan is evaluated with (its predicted probability)")
    lookahead_weight: float = param(
        0.5, "weight of the held mass near the goal when ranking unfinished plans")
    lookahead_spread: float = param(
        3.0, "width of that closeness, in goal tolerances")
    min_step_gain: float = param(
        0.01, "a longer plan is chosen only when it adds more than this probability")
    seed: int = param(0, "seed of the candidate actions and of every request's particles (the "
                      "same request gets the same plan)")
    candidate_rounds: int = param(
        8, "with the guard: most Sobol draws of n_actions to find n_actions feasible "
        "candidates (a random action: most uniform draws, times n_actions)")
    feasibility_guard: bool = param(
        True, "refuse actions whose hand would touch the platform (every model, and random)")
    scene: str = param("", "the cell's scene (YAML or a file; '' = the defaults): the "
                       "platform of the guard")
    finger_half_width_mm: float = param(
        10.5, "guard: half width of a finger along hand x (panda finger collision mesh)")
    finger_z_mm: list[float] = param(
        [-46.6, 7.2], "guard: the fingers' extent along hand z from the TCP, towards the tips")
    palm_half_width_mm: float = param(
        31.6, "guard: half width of the hand body along hand x (panda hand collision mesh)")
    palm_z_mm: list[float] = param(
        [-130.9, -39.0], "guard: the hand body's extent along hand z from the TCP")
    clearance_mm: float = param(
        0.0, "guard: least height above the platform top any part of the hand may reach")
    approach_mm: float = param(60.0, "guard: the regrasp's approach along hand z (the runner's "
                               "approach_mm)")
    lift_mm: float = param(80.0, "guard: the lift after the grasp (the runner's lift_mm)")
    c_mm: float = param(30.0, "geometric model: hand centre to platform edge when placing "
                        "(the runner's place_d_mm)")
    w_mm: float = param(50.0, "geometric model: cube side (mm)")
    g_mm: float = param(15.0, "geometric model: largest horizontal miss that still grasps "
                        "(mm)")

    def __post_init__(self) -> None:
        for name in ("max_regrasps", "max_states"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")
        for name in ("action_low", "action_high"):
            if len(getattr(self, name)) != TRIPLET:
                raise ValueError(f"{name}: expected d_mm, z_mm, alpha_rad, got "
                                 f"{getattr(self, name)}")
        self.planner()
        self.space()
        self.guard()

    def planner(self) -> PlannerConfig:
        """The core planner's settings (its own checks name a bad one)."""
        return PlannerConfig(
            n_actions=self.n_actions, beam_width=self.beam_width,
            n_particles=self.n_particles, n_eval_particles=self.n_eval_particles,
            lookahead_weight=self.lookahead_weight, lookahead_spread=self.lookahead_spread,
            min_step_gain=self.min_step_gain, seed=self.seed,
            candidate_rounds=self.candidate_rounds)

    def guard(self) -> FeasibilityGuard | None:
        """The feasibility guard on the scene's platform (None when switched off)."""
        if not self.feasibility_guard:
            return None
        for name in ("finger_z_mm", "palm_z_mm"):
            if len(getattr(self, name)) != 2:
                raise ValueError(f"{name}: expected (low, high), got {getattr(self, name)}")
        hand = HandOutline(self.finger_half_width_mm, tuple(self.finger_z_mm),
                           self.palm_half_width_mm, tuple(self.palm_z_mm))
        return FeasibilityGuard.for_edge(
            platform_edge(load_scene(self.scene, config_dirs())), hand,
            clearance_mm=self.clearance_mm, approach_mm=self.approach_mm, lift_mm=self.lift_mm)

    def space(self, low: object = (), high: object = ()) -> ActionSpace:
        """The action limits: a request's (within the configured ones) or the configured."""
        lo = np.asarray(self.action_low if np.size(low) == 0 else low, dtype=float)
        hi = np.asarray(self.action_high if np.size(high) == 0 else high, dtype=float)
        space = ActionSpace(d_mm=(lo[0], hi[0]), z_mm=(lo[1], hi[1]),
                            alpha_rad=(lo[2], hi[2]))
        if np.any(space.low < np.asarray(self.action_low) - 1e-12) or np.any(
                space.high > np.asarray(self.action_high) + 1e-12):
            raise ValueError(f"action_low, action_high: expected limits within "
                             f"{self.action_low} .. {self.action_high}, got {lo.tolist()} .. "
                             f"{hi.tolist()}")
        return space


def _triplet(values: Any, name: str) -> np.ndarray:
    row = np.asarray(values, dtype=float)
    if row.shape != (TRIPLET,) or not np.all(np.isfinite(row)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {list(values)}")
    return row


def request_goal(request: PlanRegrasp.Request) -> Goal:
    """The request's goal: the box (goal, goal_tolerance) or the cost (cost_centre,
    cost_weights, cost_threshold), by goal_type; ValueError names the bad field."""
    if request.goal_type == PlanRegrasp.Request.GOAL_BOX:
        centre = _triplet(request.goal, "goal")
        tolerance = _triplet(request.goal_tolerance, "goal_tolerance")
        if np.any(tolerance <= 0):
            raise ValueError(f"goal_tolerance: expected values > 0, got {tolerance.tolist()}")
        return GoalRegion(*centre, *tolerance)
    if request.goal_type == PlanRegrasp.Request.GOAL_COST:
        centre = _triplet(request.cost_centre, "cost_centre")
        weights = _triplet(request.cost_weights, "cost_weights")
        if np.any(weights < 0) or not np.any(weights > 0):
            raise ValueError(f"cost_weights: expected values >= 0, one of them > 0, got "
                             f"{weights.tolist()}")
        threshold = float(request.cost_threshold)
        if not (math.isfinite(threshold) and threshold > 0):
            raise ValueError(f"cost_threshold: expected a finite number > 0, got {threshold}")
        return CostGoal(centre, weights, threshold)
    raise ValueError(f"goal_type: expected one of {GOAL_TYPES}, got {request.goal_type}")


class SavedModel:
    """A saved RegraspModels bundle as a LearnedTransition, read again when it changes."""

    def __init__(self, path: str, what: str, hint: str) -> None:
        self.path = Path(path)
        self.what = what
        self.hint = hint
        self._learned: LearnedTransition | None = None
        self._loaded_stamp: tuple[int, int] | None = None

    def get(self) -> tuple[LearnedTransition, bool]:
        """The model, and whether it was (re)loaded by this call."""
        bundle = self.path / BUNDLE_FILE
        try:
            stat = bundle.stat()
        except OSError:
            raise ValueError(f"model: no saved {self.what} model at {self.path} "
                             f"({self.hint})") from None
        stamp = (stat.st_mtime_ns, stat.st_ino)
        loaded = self._learned is None or stamp != self._loaded_stamp
        if loaded:
            try:
                self._learned = LearnedTransition(RegraspModels.load(self.path))
            except (RegraspModelError, OSError, KeyError, ValueError) as error:
                raise ValueError(f"model: cannot use the saved {self.what} model at "
                                 f"{self.path}: {error}") from None
            self._loaded_stamp = stamp
        assert self._learned is not None
        return self._learned, loaded


class RegraspPlanner(CellNode):
    """Answers PlanRegrasp with the saved data-driven or simulator models, the geometric model
    or a random action."""

    config_type = RegraspPlannerConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("regrasp_planner", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.geometric = GeometricTransition(GeometricModel(
            c_mm=self.config.c_mm, w_mm=self.config.w_mm, g_mm=self.config.g_mm))
        self.saved = {
            PlanRegrasp.Request.DATA_DRIVEN: SavedModel(
                self.config.model_path, "data-driven", "fit one with the model server's ~/fit"),
            PlanRegrasp.Request.SIMULATOR: SavedModel(
                self.config.simulator_model_path, "simulator", "fit one to a campaign of the "
                "nominal world with regrasp_report --save-model")}
        self._planner = self.config.planner()
        self.guard = self.config.guard()
        self.create_service(PlanRegrasp, "~/plan", guarded(self, self._on_plan))

    def _model(self, kind: int) -> TransitionModel:
        if kind == PlanRegrasp.Request.GEOMETRIC:
            return self.geometric
        if kind in self.saved:
            model, loaded = self.saved[kind].get()
            if loaded:
                self.get_logger().info(f"loaded the {MODELS[kind]} model from "
                                       f"{self.saved[kind].path}")
            return model
        raise ValueError(f"model: expected one of {MODELS}, got {kind}")

    def _random(self, s: np.ndarray, goal: Goal, space: ActionSpace,
                rng: np.random.Generator) -> tuple[np.ndarray, str]:
        """One uniform action (none when the state is in the goal already)."""
        if goal.contains(s).all():
            return np.zeros((0, TRIPLET)), "the state is in the goal"
        tries = self._planner.candidate_rounds * self._planner.n_actions
        a = uniform_action(space, rng, self.guard, tries)
        if a is None:
            raise ValueError(f"action_low, action_high: no feasible action in {tries} "
                             f"uniform draws within {space.low.tolist()} .. "
                             f"{space.high.tolist()}")
        return a[None, :], ""

    def _on_plan(self, request: PlanRegrasp.Request,
                 response: PlanRegrasp.Response) -> PlanRegrasp.Response:
        s = triplet_rows(request.states, "states", "max_states", self.config.max_states)
        if np.any(np.abs(s[:, 2]) > math.pi / 4 + 1e-9):
            raise ValueError("states: theta must lie in [-pi/4, pi/4] (the cube's symmetry)")
        goal = request_goal(request)
        if request.max_regrasps > self.config.max_regrasps:
            raise ValueError(f"max_regrasps: at most {self.config.max_regrasps}, got "
                             f"{request.max_regrasps}")
        if not 0.0 <= request.success_threshold <= 1.0:
            raise ValueError(f"success_threshold: expected a number in [0, 1], got "
                             f"{request.success_threshold}")
        low = _triplet(request.action_low, "action_low") if len(request.action_low) else ()
        high = _triplet(request.action_high, "action_high") if len(request.action_high) else ()
        space = self.config.space(low, high)
        seed = None if request.candidate_seed < 0 else int(request.candidate_seed)
        if request.model == PlanRegrasp.Request.RANDOM:
            rng = np.random.default_rng([self.config.seed, seed or 0])
            actions, why = self._random(s, goal, space, rng)
            response.success = True
            response.meets_threshold = False
            response.reason = why or "a random action has no prediction"
            response.actions = actions.ravel().tolist()
            response.success_probability = math.nan
            response.message = f"{len(actions)} random action(s)"
            return response
        plan = plan_regrasps(self._model(request.model), s, goal,
                             max_regrasps=int(request.max_regrasps),
                             success_threshold=float(request.success_threshold),
                             space=space, config=self._planner, guard=self.guard,
                             candidate_seed=seed)
        return self._answer(plan, request, response)

    @staticmethod
    def _answer(plan: Plan, request: PlanRegrasp.Request,
                response: PlanRegrasp.Response) -> PlanRegrasp.Response:
        evaluation = plan.evaluation
        response.success = True
        response.meets_threshold = plan.meets_threshold
        response.reason = plan.reason
        response.actions = evaluation.actions.ravel().tolist()
        response.success_probability = plan.success_probability
        response.step_success_probability = evaluation.reached.tolist()
        response.held_probability = evaluation.held.tolist()
        response.expected_states = evaluation.expected_states.ravel().tolist()
        response.message = (f"{len(evaluation.actions)} regrasps with the "
                            f"{MODELS[request.model]} model, {plan.candidates_evaluated} "
                            f"candidate steps evaluated")
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: RegraspPlanner(), args)
