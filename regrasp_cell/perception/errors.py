"""Errors and failure reasons of the perception core."""

from __future__ import annotations

from enum import StrEnum


class PerceptionError(Exception):
    """Base class of errors raised by regrasp_cell.perception."""


class FailureReason(StrEnum):
    """Why a pose estimate could not be produced (the node maps these to its result codes)."""

    NO_POINTS = "no_points"
    NO_CLUSTER = "no_cluster"
    TOO_FEW_POINTS = "too_few_points"
    POOR_FITNESS = "poor_fitness"


class EstimationFailedError(PerceptionError):
    """Raised by ``PoseEstimate.raise_if_failed`` for callers that prefer exceptions."""

    def __init__(self, reason: FailureReason, message: str) -> None:
        super().__init__(f"{reason.value}: {message}")
        self.reason = reason
        self.message = message
