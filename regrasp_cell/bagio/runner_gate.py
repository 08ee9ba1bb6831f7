"""Which trial events a recorder accepts: those of the one runner it records.

Any process on the DDS domain can publish on the trial event topic; a stray TRIAL_STARTED used
to abort the trial in flight. So a runner names itself (a random id per runner process) and
numbers its events 0, 1, 2, ...; the gate binds to one runner and admits its events only while
their sequence rises. It binds to the runner that asks for the campaign's index (the resume
handshake, which moves the binding to a restarted runner's new id) or, while nothing is bound,
to the first runner whose TRIAL_STARTED arrives. The bound runner's CAMPAIGN_ENDED unbinds it.
Events without a runner id (hand-written publishers, old runners) pass only while nothing is
bound.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Admission(enum.Enum):
    """What the gate made of an event (the value is the reason a refused one is logged with)."""

    ACCEPTED = "accepted"
    FOREIGN = "not from the runner being recorded"
    OUT_OF_ORDER = "sequence not above the last accepted one (a replay or a duplicate)"
    OTHER_CAMPAIGN = "the runner being recorded runs another campaign"


@dataclass(frozen=True)
class Binding:
    runner_id: str
    campaign: str


class RunnerGate:
    """Admits the trial events of the bound runner (see the module docstring)."""

    def __init__(self) -> None:
        self.binding: Binding | None = None
        self.last_sequence: int | None = None  # of the bound runner; None: none accepted yet
        self.gaps = 0  # events of the bound runner that never arrived

    def bind(self, runner_id: str, campaign: str) -> Binding | None:
        """Record `runner_id`'s events of `campaign` from now on; the binding it replaces.

        An empty id binds nothing (a query that is not a runner's)."""
        previous = self.binding
        if runner_id and previous != Binding(runner_id, campaign):
            self.binding = Binding(runner_id, campaign)
            self.last_sequence = None
        return previous

    def admit(self, runner_id: str, campaign: str, sequence: int, *, starts_trial: bool,
              ends_campaign: bool) -> Admission:
        """Whether to record an event; binds on a named runner's TRIAL_STARTED while unbound,
        unbinds on the bound runner's CAMPAIGN_ENDED."""
        if self.binding is None:
            if runner_id and starts_trial:
                self.bind(runner_id, campaign)
            else:
                return Admission.ACCEPTED
        binding = self.binding
        if runner_id != binding.runner_id:
            return Admission.FOREIGN
        if campaign != binding.campaign:
            return Admission.OTHER_CAMPAIGN
        if self.last_sequence is not None:
            if sequence <= self.last_sequence:
                return Admission.OUT_OF_ORDER
            self.gaps += sequence - self.last_sequence - 1
        self.last_sequence = sequence
        if ends_campaign:
            self.binding = None
            self.last_sequence = None
        return Admission.ACCEPTED

    def binds(self, runner_id: str) -> bool:
        """True when `runner_id` is the runner being recorded."""
        return self.binding is not None and self.binding.runner_id == runner_id

    def handled(self, sequence: int) -> bool:
        """True when the bound runner's event `sequence` (or a later one) has been admitted:
        events and service requests travel apart, so a runner's question about a trial can
        arrive before the event that ended it."""
        return self.last_sequence is not None and self.last_sequence >= sequence
