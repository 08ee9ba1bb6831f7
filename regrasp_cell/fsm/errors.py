"""Errors of the state-machine engine."""

from __future__ import annotations


class FsmError(Exception):
    """Base class of errors raised by regrasp_cell.fsm."""


class InvalidTransition(FsmError):  # noqa: N818 (the name the runner and its docs use)
    """A trigger that has no transition out of the current state."""

    def __init__(self, state: str, trigger: str, allowed: list[str]) -> None:
        self.state = state
        self.trigger = trigger
        self.allowed = allowed
        super().__init__(
            f"trigger {trigger!r} is not valid in state {state!r}; valid: {', '.join(allowed)}"
        )


class InvalidMachine(FsmError):  # noqa: N818
    """A transition table that is not well formed (unknown state, duplicate transition)."""
