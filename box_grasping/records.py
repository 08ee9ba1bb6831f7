"""The expert-grasping evaluation's typed trial record (paper 002, Sec. IV): the methods
compared, the outcomes, and the frozen record a trial ends with, which the runner publishes as
an ExpertGraspTrial message."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from regrasp_cell.campaign.errors import FAULT_OUTCOME


class Method(enum.StrEnum):
    """The grasp planners compared on the same placements."""

    EXPERT = "expert"  # box_grasp_planner: MVBB, Alg. 2, the tree's 48 candidates, Alg. 3
    CENTERED = "centered"  # the same Algorithms 1-3 with CenteredPredictor instead of the tree
    GEOMETRIC = "geometric"  # the top-ranked box, TCP at its centre, across its shortest side
    # the geometric centre grasps of every box in Alg. 2 order with Alg. 3's collision, jaw-span
    # and kinematic checks and the recovery values of t: the fair baseline
    GEOMETRIC_CHECKED = "geometric_checked"

    @property
    def planner_chooses(self) -> bool:
        """The grasp is the planner's choice (Alg. 3), not a pose the runner derives."""
        return self is not Method.GEOMETRIC


class Outcome(enum.StrEnum):
    """How an expert-grasping trial ended."""

    SUCCESS = "success"
    DROPPED = "dropped"
    PLAN_FAILED = "plan_failed"
    PERCEPTION_FAILED = "perception_failed"
    EXECUTION_FAILED = "execution_failed"
    TIMEOUT = "timeout"
    FAULT = FAULT_OUTCOME  # a fault of the cell ended the trial (never counted or fitted)


@dataclass(frozen=True)
class ExpertTrialRecord:
    """One recorded trial; SI units, frame world. Poses are None when not known (no grasp
    chosen, no ground truth)."""

    campaign: str
    trial_id: int
    seed: int  # the placement's world seed
    method: Method
    object_name: str
    placement: int
    placement_xy_yaw: tuple[float, float, float]
    outcome: str
    reason: str
    success: bool
    gap_after_lift_m: float
    effort_after_lift_N: float
    T_world_grasp: np.ndarray | None
    object_points: int
    environment_points: int
    n_boxes: int
    box_rank: int
    face: str
    side: str
    plan_ms: float
    T_world_object_before: np.ndarray | None  # ground truth, for audit only
    T_world_object_after: np.ndarray | None
    true_rise_m: float
    hidden_params_json: str
    duration_s: float  # cell clock
    wall_duration_s: float
