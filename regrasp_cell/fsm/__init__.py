"""Finite-state machines of the trial runners: states and transitions as data (no rclpy)."""

from .errors import InvalidMachine, InvalidTransition
from .machine import Machine, Snapshot, Transition, mermaid

__all__ = ["InvalidMachine", "InvalidTransition", "Machine", "Snapshot", "Transition", "mermaid"]
