"""regrasp_planner: plans regrasps with the regrasp models (issue 24, paper 000).

Serves `~/plan` (regrasp_cell_interfaces/srv/PlanRegrasp): the in-hand state (a point or
samples), a goal region, K and a success threshold -> the actions, the predicted probability of
reaching the goal held within them, the probability of holding and the expected s' after each
step, and a reason when no plan meets the threshold.  The data-driven model is the model
server's saved model (`model_path`, regrasp_cell/regrasp/model_io.py), read again when the
server saves a new one; the geometric model (V.A) needs no data.  The planner itself is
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
from regrasp_cell.regrasp.planner import GoalRegion, PlannerConfig, plan_regrasps
from regrasp_cell.regrasp.task import ActionSpace
from regrasp_cell.regrasp.transition import (
    GeometricTransition,
    LearnedTransition,
    TransitionModel,
)
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.services import guarded, triplet_rows

TRIPLET = 3
"""Values of a state, action, goal or tolerance row."""
MODELS = {PlanRegrasp.Request.DATA_DRIVEN: "data-driven", PlanRegrasp.Request.GEOMETRIC:
          "geometric"}


@dataclass(frozen=True)
class RegraspPlannerConfig:
    model_path: str = param(
        "bags/models/regrasp", "the model server's saved model (its model_path); read again "
        "when the server saves a new one")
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

    def planner(self) -> PlannerConfig:
        """The core planner's settings (its own checks name a bad one)."""
        return PlannerConfig(
            n_actions=self.n_actions, beam_width=self.beam_width,
            n_particles=self.n_particles, n_eval_particles=self.n_eval_particles,
            lookahead_weight=self.lookahead_weight, lookahead_spread=self.lookahead_spread,
            min_step_gain=self.min_step_gain, seed=self.seed)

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


class RegraspPlanner(CellNode):
    """Answers PlanRegrasp with the saved data-driven models or the geometric model."""

    config_type = RegraspPlannerConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("regrasp_planner", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.geometric = GeometricTransition(GeometricModel(
            c_mm=self.config.c_mm, w_mm=self.config.w_mm, g_mm=self.config.g_mm))
        self._learned: LearnedTransition | None = None
        self._loaded_stamp: tuple[int, int] | None = None
        self._planner = self.config.planner()
        self.create_service(PlanRegrasp, "~/plan", guarded(self, self._on_plan))

    def learned(self) -> LearnedTransition:
        """The saved model, read again when the model server has saved another since."""
        bundle = Path(self.config.model_path) / BUNDLE_FILE
        try:
            stat = bundle.stat()
        except OSError:
            raise ValueError(f"model: no saved model at {bundle.parent} (fit one with the "
                             f"model server's ~/fit)") from None
        stamp = (stat.st_mtime_ns, stat.st_ino)
        if self._learned is None or stamp != self._loaded_stamp:
            try:
                self._learned = LearnedTransition(RegraspModels.load(bundle.parent))
            except (RegraspModelError, OSError, KeyError, ValueError) as error:
                raise ValueError(f"model: cannot use the saved model at {bundle.parent}: "
                                 f"{error}") from None
            self._loaded_stamp = stamp
            self.get_logger().info(f"loaded the regrasp model from {bundle.parent}")
        return self._learned

    def _model(self, kind: int) -> TransitionModel:
        if kind == PlanRegrasp.Request.GEOMETRIC:
            return self.geometric
        if kind == PlanRegrasp.Request.DATA_DRIVEN:
            return self.learned()
        raise ValueError(f"model: expected one of {MODELS}, got {kind}")

    def _on_plan(self, request: PlanRegrasp.Request,
                 response: PlanRegrasp.Response) -> PlanRegrasp.Response:
        s = triplet_rows(request.states, "states", "max_states", self.config.max_states)
        if np.any(np.abs(s[:, 2]) > math.pi / 4 + 1e-9):
            raise ValueError("states: theta must lie in [-pi/4, pi/4] (the cube's symmetry)")
        centre = _triplet(request.goal, "goal")
        tolerance = _triplet(request.goal_tolerance, "goal_tolerance")
        if np.any(tolerance <= 0):
            raise ValueError(f"goal_tolerance: expected values > 0, got {tolerance.tolist()}")
        goal = GoalRegion(*centre, *tolerance)
        if request.max_regrasps > self.config.max_regrasps:
            raise ValueError(f"max_regrasps: at most {self.config.max_regrasps}, got "
                             f"{request.max_regrasps}")
        if not 0.0 <= request.success_threshold <= 1.0:
            raise ValueError(f"success_threshold: expected a number in [0, 1], got "
                             f"{request.success_threshold}")
        low = _triplet(request.action_low, "action_low") if len(request.action_low) else ()
        high = _triplet(request.action_high, "action_high") if len(request.action_high) else ()
        space = self.config.space(low, high)
        plan = plan_regrasps(self._model(request.model), s, goal,
                             max_regrasps=int(request.max_regrasps),
                             success_threshold=float(request.success_threshold),
                             space=space, config=self._planner)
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
