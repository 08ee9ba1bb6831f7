"""Errors of the simulated cell (core layer, no ROS)."""

from __future__ import annotations


class SimError(Exception):
    """Base class for errors raised by the simulated world."""


class UnknownObjectError(SimError, KeyError):
    """An object name that the world or the catalog does not know."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown object"


class NotReadyError(SimError):
    """A query that needs state the world does not have yet (e.g. no camera configured)."""
