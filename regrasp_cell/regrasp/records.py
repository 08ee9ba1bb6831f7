"""The regrasp cell's typed trial record (paper 000, section IV): outcomes, conditions, and the
frozen record a trial ends with, which the runner publishes as a RegraspTrial message."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from regrasp_cell.campaign.errors import FAULT_OUTCOME


class Condition(enum.IntEnum):
    """The two rows of Table I (RegraspTrial's condition constants)."""

    IN_HAND = 0  # s in hand, a -> grasped, s'
    PLATFORM = 1  # cube on the platform, pick action a -> grasped


class Outcome(enum.StrEnum):
    """How a regrasp trial ended."""

    GRASPED = "grasped"
    ON_PLATFORM = "on_platform"
    LOST = "lost"
    OUT_OF_PLANE = "out_of_plane"
    FAILED = "failed"
    TIMEOUT = "timeout"
    PERCEPTION_FAILED = "perception_failed"
    MOVE_FAILED = "move_failed"
    GRIPPER_FAILED = "gripper_failed"
    PICK_FAILED = "pick_failed"
    REFILL_FAILED = "refill_failed"
    FAULT = FAULT_OUTCOME  # a fault of the cell ended the trial (never counted or fitted)


USABLE_OUTCOMES = frozenset({Outcome.GRASPED, Outcome.ON_PLATFORM, Outcome.LOST,
                             Outcome.OUT_OF_PLANE})
"""Outcomes of trials that measured what the models learn; failed trials (perception, motion,
gripper, infrastructure) are recorded for audit but not fitted."""


@dataclass(frozen=True)
class RegraspTrialRecord:
    """One recorded trial; units of paper 000 (mm, rad), frame `platform_edge`. s_next is None
    when not measured; s_next_true is the true state of the cube nearest the hand at the look
    that measured s' (an out-of-plane grasp has one, and no s_next), None without that look."""

    campaign: str
    trial_id: int
    seed: int
    condition: Condition
    s: np.ndarray
    a: np.ndarray
    grasped: bool
    s_next: np.ndarray | None
    outcome: str
    reason: str
    fitness_before: float
    fitness_after: float
    s_true: np.ndarray
    s_next_true: np.ndarray | None
    hidden_params_json: str
    duration_s: float  # cell clock
    wall_duration_s: float
