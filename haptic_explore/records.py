"""The haptic protocol's typed records (paper 003, sections 4.2 and 5): run outcomes, the grasp
metric of a probe, and the frozen probe, lift and run records a run publishes (as HapticProbe,
HapticLift and HapticRunResult messages). Lengths in m, angles in rad, forces in N, frame
`world` unless a name says otherwise; probe coordinates (along, across) in the probe frame."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from haptic_explore.protocol import Placement
from haptic_explore.stability import LiftOutcome, StabilitySummary
from regrasp_cell.campaign.errors import FAULT_OUTCOME
from regrasp_cell.campaign.ports import QuatPose, TactileReading


class Outcome(enum.StrEnum):
    """How a run ended."""

    COMPLETED = "completed"
    FAILED = "failed"
    TIMEOUT = "timeout"
    HAND_FAILED = "hand_failed"
    DETECTION_FAILED = "detection_failed"
    APPROACH_FAILED = "approach_failed"
    FAULT = FAULT_OUTCOME  # a fault of the cell ended the trial (never counted or fitted)


REPORTED_OUTCOMES = frozenset({Outcome.COMPLETED})
"""Outcomes of runs that finished their stability test, which the report's tables pool; the
other runs are listed as failed."""


@dataclass(frozen=True)
class GraspMetric:
    """The metrics of one tactile reading (the explorer's metric service)."""

    q_v: float  # N^3, eq. 2
    n_contacts: int
    gws_epsilon: float
    gws_volume: float
    force_closure: bool
    reason: str  # why q_v or the GWS is 0


@dataclass(frozen=True)
class HapticProbeRecord:
    """One probe: closed at x, the metric told to the explorer, its best after it."""

    campaign: str
    trial_id: int
    object: str
    method: str
    run: int
    run_id: str
    probe: int
    x: np.ndarray  # (2,)
    hand_position_m: np.ndarray  # (3,) commanded palm position
    metric: GraspMetric
    tactile: TactileReading
    best_x: np.ndarray  # (2,)
    best_score: float
    object_pose_true: QuatPose | None  # ground truth, recorded only


@dataclass(frozen=True)
class HapticLiftRecord:
    """One lift of the stability test at the run's best point plus its perturbation."""

    campaign: str
    trial_id: int
    object: str
    method: str
    run: int
    lift: int
    x: np.ndarray  # (2,) best + the hand's placement error
    placement: Placement
    hand_position_m: np.ndarray  # (3,)
    outcome: LiftOutcome
    reason: str
    contacts_grasp: np.ndarray  # (4,) bool
    contacts_hold_start: np.ndarray
    contacts_hold_end: np.ndarray
    load_hold_start_n: float
    load_hold_end_n: float
    q_v: float
    hold_s: float
    object_rise_true_m: float  # ground truth (nan without it), recorded only


@dataclass(frozen=True)
class HapticRunRecord:
    """One run (one trial): detection, probe box, best grasp, stability test, outcome."""

    campaign: str
    trial_id: int
    object: str
    method: str
    run: int
    run_id: str
    seed: int
    box_midpoint: np.ndarray | None  # (3,), None without a detection
    box_extent: np.ndarray | None
    probe_bounds: np.ndarray | None  # (2, 2) [[along_lo, along_hi], [across_lo, across_hi]]
    n_probes: int
    best_x: np.ndarray  # (2,), nan before the best was chosen
    best_world: np.ndarray  # (2,) palm x, y of the best
    best_score: float
    best_observed: float
    best_criterion: str
    stability: StabilitySummary
    outcome: Outcome
    reason: str
