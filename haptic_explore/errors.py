"""Errors of the haptic exploration package (paper 003)."""


class HapticExploreError(Exception):
    """Base class of every error raised on purpose by ``haptic_explore``."""


class NotFittedError(HapticExploreError, ValueError):
    """A model was queried before ``fit``."""


class UnknownRunError(HapticExploreError, KeyError):
    """An exploration run id that the run store does not hold."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown run id"


class BudgetExhaustedError(HapticExploreError):
    """An explorer was asked for a probe after its probe budget was used up."""


class DetectionError(HapticExploreError):
    """No dominant plane or no object of the minimum size was found in the cloud."""


class ApproachError(HapticExploreError):
    """An approach check of Algorithm 1 failed; ``message`` is the paper's exact text."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message
