"""The grasp-and-drop cell's typed trial record (paper 001, section 5.1): outcomes, their error
classes, the densities a grasp comes from, and the frozen record a trial ends with, which the
runner publishes as a GraspDropTrial message."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from regrasp_cell.campaign.errors import FAULT_OUTCOME


class Outcome(enum.StrEnum):
    """How a grasp-and-drop trial ended."""

    SUCCESS = "success"
    EMPTY = "empty"
    COLLISION = "collision"
    DROPPED = "dropped"
    PLANNER_COLLISION = "planner_collision"
    UNREACHABLE = "unreachable"
    NO_PATH = "no_path"
    POSE_FAILED = "pose_failed"
    RESPAWNED = "respawned"
    FAILED = "failed"
    FAULT = FAULT_OUTCOME  # a fault of the cell ended the trial (never counted or fitted)


class ErrorClass(enum.StrEnum):
    """The classes of section 5.1 a trial is counted in; NONE: logged, not counted."""

    S = "s"
    E_R = "e_r"
    E_P = "e_p"
    NONE = ""


class Mode(enum.StrEnum):
    """Density a trial's grasp comes from: edge-based initial h, demonstration-based initial,
    empirical (random samples), best achievable (5.2)."""

    INITIAL = "initial"
    DEMO = "demo"
    EMPIRICAL = "empirical"
    BEST = "best"


ERROR_CLASS = {
    Outcome.SUCCESS: ErrorClass.S,
    Outcome.EMPTY: ErrorClass.E_R,
    Outcome.COLLISION: ErrorClass.E_R,
    Outcome.DROPPED: ErrorClass.E_R,
    Outcome.PLANNER_COLLISION: ErrorClass.E_P,
}
"""Outcome -> counted class; outcomes not listed are logged but not counted (section 5.1)."""

OUTCOMES = tuple(Outcome)
MODES = tuple(Mode)


@dataclass(frozen=True)
class GraspDropTrialRecord:
    """One recorded trial; poses in the world frame (m) unless named otherwise, None when the
    trial did not get that far (no estimate, no grasp, no ground truth)."""

    campaign: str
    trial_id: int
    seed: int
    object: str
    mode: Mode
    phase: int
    outcome: Outcome
    error_class: ErrorClass
    reason: str
    T_world_grasp: np.ndarray | None
    T_object_grasp: np.ndarray | None  # the grasp in the perceived object frame
    density: float
    rejected: int
    T_world_object: np.ndarray | None  # the estimate the grasp was aligned to
    fitness: float
    T_world_true: np.ndarray | None  # ground truth, for evaluation only
    finger_gap_m: float
    hidden_params_json: str
    duration_s: float  # cell clock
    wall_duration_s: float
