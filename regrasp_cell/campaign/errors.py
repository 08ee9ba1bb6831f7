"""The one failure of a campaign step: what went wrong, and the trial outcome it gives."""

from __future__ import annotations


class StepFailed(Exception):  # noqa: N818 (a step's outcome, not only an error)
    """A step of a trial could not be done; `outcome` and the message go into the record.

    `outcome` None leaves the choice to the campaign: the cell's default failure outcome."""

    def __init__(self, reason: str, outcome: str | None = None) -> None:
        super().__init__(reason)
        self.outcome = outcome


FAULT_OUTCOME = "fault"
"""The outcome of a trial that a fault of the cell ended: in no cell's set of fitted outcomes."""


class Fault(StepFailed):
    """The cell itself failed, not the trial: its clock stopped, a driver or server is gone.

    The trial ends with outcome `FAULT_OUTCOME` and a reason naming what is gone; a campaign
    ends (incomplete) after `max_consecutive_faults` of them in a row."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason, FAULT_OUTCOME)
