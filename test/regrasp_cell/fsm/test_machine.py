"""The FSM engine: table lookups, invalid triggers, hooks, snapshots, mermaid export."""

from __future__ import annotations

import enum

import numpy as np
import pytest

from regrasp_cell.fsm.errors import InvalidMachine, InvalidTransition
from regrasp_cell.fsm.machine import Machine, Transition, mermaid


class Light(enum.Enum):
    OFF = enum.auto()
    ON = enum.auto()
    BROKEN = enum.auto()


class Push(enum.Enum):
    TOGGLE = enum.auto()
    SMASH = enum.auto()
    REPAIR = enum.auto()


TABLE = (
    Transition(Light.OFF, Push.TOGGLE, Light.ON),
    Transition(Light.ON, Push.TOGGLE, Light.OFF),
    Transition(Light.ON, Push.SMASH, Light.BROKEN),
    Transition(Light.OFF, Push.SMASH, Light.BROKEN),
    Transition(Light.BROKEN, Push.REPAIR, Light.OFF),
)


def test_valid_triggers_follow_the_table_like_a_dict_reference() -> None:
    rng = np.random.default_rng(5)
    machine = Machine(TABLE, Light.OFF)
    reference = {(t.source, t.trigger): t.dest for t in TABLE}
    state = Light.OFF
    fired = 0
    for _ in range(300):
        trigger = list(Push)[int(rng.integers(len(Push)))]
        if (state, trigger) in reference:
            snap = machine.fire(trigger, f"step {fired}")
            state = reference[(state, trigger)]
            fired += 1
            assert snap.state is state is machine.state
            assert snap.trigger is trigger and snap.step == fired
        else:
            with pytest.raises(InvalidTransition) as info:
                machine.fire(trigger)
            assert info.value.state == state.name and info.value.trigger == trigger.name
            assert machine.state is state  # an invalid trigger changes nothing
    assert fired > 50
    assert len(machine.history) == fired + 1


def test_invalid_trigger_names_the_valid_ones() -> None:
    machine = Machine(TABLE, Light.BROKEN)
    with pytest.raises(InvalidTransition, match=r"TOGGLE.*BROKEN.*REPAIR"):
        machine.fire(Push.TOGGLE)
    assert machine.allowed() == [Push.REPAIR]
    assert not machine.can_fire(Push.SMASH) and machine.can_fire(Push.REPAIR)
    with pytest.raises(ValueError, match="trigger"):
        machine.fire(Light.ON)  # a state is not a trigger


def test_enter_hooks_run_in_order_after_the_state_changed() -> None:
    machine = Machine(TABLE, Light.OFF)
    seen: list[tuple[str, Light, Light]] = []
    machine.on_enter_any(lambda s: seen.append(("any", s.state, machine.state)))
    machine.on_enter(Light.BROKEN, lambda s: seen.append(("broken", s.state, machine.state)))
    machine.fire(Push.TOGGLE)
    machine.fire(Push.SMASH, "dropped it")
    assert seen == [
        ("any", Light.ON, Light.ON),
        ("any", Light.BROKEN, Light.BROKEN),
        ("broken", Light.BROKEN, Light.BROKEN),
    ]
    snap = machine.snapshot
    assert (snap.source, snap.trigger, snap.state, snap.reason) == (
        Light.ON, Push.SMASH, Light.BROKEN, "dropped it"
    )
    assert machine.history[0].trigger is None and machine.history[0].reason == "initial"
    with pytest.raises(ValueError, match="state"):
        machine.on_enter(Push.SMASH, lambda s: None)


def test_default_reason_is_the_trigger_and_reset_runs_hooks() -> None:
    machine = Machine(TABLE, Light.OFF)
    entered: list[Light] = []
    machine.on_enter(Light.OFF, lambda s: entered.append(s.state))
    assert machine.fire(Push.SMASH).reason == "smash"
    snap = machine.reset("operator")
    assert snap.state is Light.OFF and snap.trigger is None and snap.source is Light.BROKEN
    assert entered == [Light.OFF]


def test_history_is_bounded_and_keeps_the_latest() -> None:
    machine = Machine(TABLE, Light.OFF, history=5)
    for _ in range(12):
        machine.fire(Push.TOGGLE)
    assert len(machine.history) == 5
    assert [s.step for s in machine.history] == list(range(8, 13))


def test_malformed_tables_are_refused() -> None:
    with pytest.raises(InvalidMachine, match="duplicate"):
        Machine((*TABLE, Transition(Light.OFF, Push.TOGGLE, Light.BROKEN)), Light.OFF)
    with pytest.raises(InvalidMachine, match="at least one"):
        Machine((), Light.OFF)
    with pytest.raises(InvalidMachine, match="not a Light"):
        Machine((Transition(Light.OFF, Push.TOGGLE, Push.SMASH),), Light.OFF)


def test_mermaid_has_one_edge_per_transition() -> None:
    text = Machine(TABLE, Light.OFF).to_mermaid(direction="LR")
    lines = text.strip().splitlines()
    assert lines[:3] == ["stateDiagram-v2", "    direction LR", "    [*] --> OFF"]
    edges = {tuple(line.split()[i] for i in (0, 2, 3)) for line in lines[3:]}
    assert edges == {(t.source.name, t.dest.name + ":", t.trigger.name) for t in TABLE}
    assert len(lines) == 3 + len(TABLE)
    with pytest.raises(ValueError, match="direction"):
        mermaid(TABLE, Light.OFF, direction="sideways")
    one_way = (*TABLE[:2], Transition(Light.ON, Push.SMASH, Light.BROKEN))
    assert mermaid(one_way, Light.OFF).strip().splitlines()[-1] == "    BROKEN --> [*]"


def test_regrasp_runner_table_is_well_formed() -> None:
    from regrasp_cell.regrasp.trials import REGRASP_TRANSITIONS, State, Trigger

    machine = Machine(REGRASP_TRANSITIONS, State.IDLE)
    sources = {t.source for t in REGRASP_TRANSITIONS}
    # every state but the final one can be left, and every state is reachable from IDLE
    assert sources == set(State) - {State.FINISHED}
    reach, frontier = {State.IDLE}, [State.IDLE]
    while frontier:
        s = frontier.pop()
        for t in REGRASP_TRANSITIONS:
            if t.source == s and t.dest not in reach:
                reach.add(t.dest)
                frontier.append(t.dest)
    assert reach == set(State)
    # every working state can fail (into RECOVER)
    for s in set(State) - {State.IDLE, State.RECORD, State.FINISHED}:
        assert Trigger.FAILED in machine.allowed(s), s
    assert set(machine.allowed(State.RECORD)) == {Trigger.NEXT, Trigger.ABORT}
    # a failure is recovered from inside its trial, then recorded
    assert {t.dest for t in REGRASP_TRANSITIONS if t.trigger is Trigger.FAILED} == {
        State.RECOVER, State.RECORD}
