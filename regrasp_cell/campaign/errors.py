"""The one failure of a campaign step: what went wrong, and the trial outcome it gives."""

from __future__ import annotations


class StepFailed(Exception):  # noqa: N818 (a step's outcome, not only an error)
    """A step of a trial could not be done; `outcome` and the message go into the record.

    `outcome` None leaves the choice to the campaign: the cell's default failure outcome."""

    def __init__(self, reason: str, outcome: str | None = None) -> None:
        super().__init__(reason)
        self.outcome = outcome
