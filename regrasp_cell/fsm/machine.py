"""A small finite-state machine whose states, triggers and transitions are data.

States and triggers are Enums; the transition table is a tuple of (source, trigger, dest).
The machine owns every transition: `fire(trigger, reason)` looks the transition up (an unknown
one raises `InvalidTransition`), records a `Snapshot`, then calls the destination's enter hooks.
Hooks are plain callables registered per state (no callbacks resolved by name), so static
typing can follow them. `to_mermaid()` renders the table for the docs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Generic, TypeVar

from .errors import InvalidMachine, InvalidTransition

S = TypeVar("S", bound=Enum)
T = TypeVar("T", bound=Enum)


@dataclass(frozen=True)
class Transition(Generic[S, T]):
    """Firing `trigger` in `source` moves the machine to `dest`."""

    source: S
    trigger: T
    dest: S


@dataclass(frozen=True)
class Snapshot(Generic[S, T]):
    """One step of the machine: where it came from, why, and where it is now.

    `trigger` is None for the initial snapshot; `step` counts transitions from 0.
    """

    step: int
    source: S | None
    trigger: T | None
    state: S
    reason: str


EnterHook = Callable[[Snapshot], None]


class Machine(Generic[S, T]):
    """Executes a transition table; keeps the history of snapshots (bounded)."""

    def __init__(
        self,
        transitions: Iterable[Transition[S, T]],
        initial: S,
        *,
        history: int = 1000,
    ) -> None:
        self.transitions: tuple[Transition[S, T], ...] = tuple(transitions)
        if not self.transitions:
            raise InvalidMachine("transitions: expected at least one transition")
        self.state_type: type[S] = type(initial)
        self.trigger_type: type[T] = type(self.transitions[0].trigger)
        self._table: dict[tuple[S, T], S] = {}
        for t in self.transitions:
            for name, value, kind in (
                ("source", t.source, self.state_type),
                ("dest", t.dest, self.state_type),
                ("trigger", t.trigger, self.trigger_type),
            ):
                if not isinstance(value, kind):
                    raise InvalidMachine(
                        f"transition {t}: {name} {value!r} is not a {kind.__name__}"
                    )
            key = (t.source, t.trigger)
            if key in self._table:
                raise InvalidMachine(
                    f"duplicate transition from {t.source.name} on {t.trigger.name}"
                )
            self._table[key] = t.dest
        if history < 1:
            raise InvalidMachine(f"history: expected >= 1, got {history}")
        self.initial = initial
        self._history_limit = history
        self._hooks: dict[S, list[EnterHook]] = {}
        self._any_hooks: list[EnterHook] = []
        self._step = 0
        self.state: S = initial
        self.history: list[Snapshot[S, T]] = [Snapshot(0, None, None, initial, "initial")]

    @property
    def snapshot(self) -> Snapshot[S, T]:
        """The latest snapshot (the current state and how it was reached)."""
        return self.history[-1]

    def on_enter(self, state: S, hook: EnterHook) -> None:
        """Call `hook(snapshot)` every time the machine enters `state`."""
        if not isinstance(state, self.state_type):
            raise ValueError(f"state: expected a {self.state_type.__name__}, got {state!r}")
        self._hooks.setdefault(state, []).append(hook)

    def on_enter_any(self, hook: EnterHook) -> None:
        """Call `hook(snapshot)` on every state entry (before the state's own hooks)."""
        self._any_hooks.append(hook)

    def allowed(self, state: S | None = None) -> list[T]:
        """Triggers valid in `state` (default: the current state), in table order."""
        state = self.state if state is None else state
        return [t.trigger for t in self.transitions if t.source == state]

    def can_fire(self, trigger: T) -> bool:
        return (self.state, trigger) in self._table

    def fire(self, trigger: T, reason: str = "") -> Snapshot[S, T]:
        """Take the transition of `trigger` from the current state and run the enter hooks."""
        if not isinstance(trigger, self.trigger_type):
            raise ValueError(f"trigger: expected a {self.trigger_type.__name__}, got {trigger!r}")
        dest = self._table.get((self.state, trigger))
        if dest is None:
            raise InvalidTransition(
                self.state.name, trigger.name, [t.name for t in self.allowed()]
            )
        return self._enter(self.state, trigger, dest, reason or trigger.name.lower())

    def reset(self, reason: str = "reset") -> Snapshot[S, T]:
        """Go back to the initial state (a recovery outside the table), running its hooks."""
        return self._enter(self.state, None, self.initial, reason)

    def _enter(self, source: S, trigger: T | None, dest: S, reason: str) -> Snapshot[S, T]:
        self._step += 1
        snap = Snapshot(self._step, source, trigger, dest, reason)
        self.state = dest
        self.history.append(snap)
        if len(self.history) > self._history_limit:
            del self.history[: len(self.history) - self._history_limit]
        for hook in (*self._any_hooks, *self._hooks.get(dest, ())):
            hook(snap)
        return snap

    def states(self) -> list[S]:
        return list(self.state_type)

    def to_mermaid(self, *, direction: str = "TD") -> str:
        """The table as a mermaid `stateDiagram-v2` (one edge per transition)."""
        return mermaid(self.transitions, self.initial, direction=direction)


def mermaid(
    transitions: Sequence[Transition], initial: Enum, *, direction: str = "TD"
) -> str:
    """Mermaid state diagram of a transition table; edges labelled with their triggers, states
    without a way out marked final."""
    if direction not in ("TD", "LR", "TB", "RL", "BT"):
        raise ValueError(f"direction: expected TD, LR, TB, RL or BT, got {direction!r}")
    lines = ["stateDiagram-v2", f"    direction {direction}", f"    [*] --> {initial.name}"]
    lines += [f"    {t.source.name} --> {t.dest.name}: {t.trigger.name}" for t in transitions]
    sources = {t.source for t in transitions}
    finals = dict.fromkeys(t.dest for t in transitions if t.dest not in sources)
    lines += [f"    {state.name} --> [*]" for state in finals]
    return "\n".join(lines) + "\n"
