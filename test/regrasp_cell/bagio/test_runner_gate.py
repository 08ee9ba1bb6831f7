"""The recorder admits the trial events of the runner it records, and no one else's."""

from __future__ import annotations

from regrasp_cell.bagio.runner_gate import Admission, Binding, RunnerGate


def admit(gate: RunnerGate, runner: str, sequence: int, *, campaign: str = "c",
          start: bool = False, end: bool = False) -> Admission:
    return gate.admit(runner, campaign, sequence, starts_trial=start, ends_campaign=end)


def test_the_first_trial_start_binds_and_a_foreign_one_is_refused() -> None:
    gate = RunnerGate()
    assert admit(gate, "a", 0, start=True) is Admission.ACCEPTED
    assert gate.binding == Binding("a", "c")
    assert admit(gate, "b", 0, start=True) is Admission.FOREIGN
    assert admit(gate, "", 0, start=True) is Admission.FOREIGN
    assert admit(gate, "a", 1) is Admission.ACCEPTED
    assert admit(gate, "a", 2, campaign="other", start=True) is Admission.OTHER_CAMPAIGN


def test_a_sequence_that_does_not_rise_is_refused_and_a_gap_counted() -> None:
    gate = RunnerGate()
    assert admit(gate, "a", 5, start=True) is Admission.ACCEPTED
    assert admit(gate, "a", 5) is Admission.OUT_OF_ORDER
    assert admit(gate, "a", 3) is Admission.OUT_OF_ORDER
    assert gate.gaps == 0
    assert admit(gate, "a", 8) is Admission.ACCEPTED
    assert gate.gaps == 2 and gate.last_sequence == 8


def test_the_handshake_moves_the_binding_to_a_restarted_runner() -> None:
    gate = RunnerGate()
    assert gate.bind("a", "c") is None
    assert admit(gate, "a", 0, start=True) is Admission.ACCEPTED
    assert admit(gate, "a", 1) is Admission.ACCEPTED
    assert gate.bind("b", "c") == Binding("a", "c")
    assert admit(gate, "a", 2) is Admission.FOREIGN
    assert admit(gate, "b", 0, start=True) is Admission.ACCEPTED  # its own numbering
    assert gate.bind("", "c") == Binding("b", "c") and gate.binds("b")  # a query binds nothing


def test_events_without_a_runner_id_pass_only_while_nothing_is_bound() -> None:
    gate = RunnerGate()
    assert admit(gate, "", 0, start=True) is Admission.ACCEPTED
    assert admit(gate, "", 0) is Admission.ACCEPTED
    assert gate.binding is None
    gate.bind("a", "c")
    assert admit(gate, "", 1) is Admission.FOREIGN


def test_the_bound_runners_campaign_end_unbinds_it() -> None:
    gate = RunnerGate()
    gate.bind("a", "c")
    assert admit(gate, "a", 0, end=True) is Admission.ACCEPTED
    assert gate.binding is None
    assert admit(gate, "b", 0, start=True) is Admission.ACCEPTED and gate.binds("b")


def test_handled_says_whether_the_bound_runners_event_has_been_admitted() -> None:
    gate = RunnerGate()
    gate.bind("a", "c")
    assert not gate.handled(0)  # bound by the handshake, no event yet
    admit(gate, "a", 0, start=True)
    admit(gate, "a", 1)
    assert gate.handled(0) and gate.handled(1) and not gate.handled(2)
