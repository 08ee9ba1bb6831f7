"""Stability test of paper 003 (section 4.2 steps 9-10, section 5 "Stability score").

After the exploration, the object is grasped at the run's best point and lifted 20 times, each
time held in the air for 10 s. Each lift is one of three states:

- stable: three or four fingers in contact and the object held for the whole hold;
- partial: only the thumb and the first finger holding it (two fingertips). The paper's pair
  is what its hand's thumb happened to oppose; here any two-fingertip hold of the thumb and
  one finger counts (in this simulated hand it is mostly the thumb and the ring finger);
- failure: the object was not lifted, or it dropped during the hold.

The class is decided from what the hand senses (fingertip contact flags and the weight the
fingertips carry, the summed downward force on them), never from ground truth: "held" means
the fingertips carry at least ``min_load_n`` when the lift ends and still at least
``hold_fraction`` of that load after the hold. Success rate = lifted and held (stable or
partial) / lifts; stability score (eq. 4) = (10 stable + 5 partial) / (10 lifts) x 100.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

THUMB = 0


class LiftOutcome(enum.IntEnum):
    """The three lift states; values are HapticLift's constants."""

    STABLE = 0
    PARTIAL = 1
    FAILURE = 2


@dataclass(frozen=True)
class LiftSensing:
    """What the hand sensed in one lift: contact flags (4,) per fingertip (thumb, index,
    middle, ring) and the weight carried by the fingertips (N) when the lift ended and after
    the hold."""

    contacts_hold_start: np.ndarray
    contacts_hold_end: np.ndarray
    load_hold_start_n: float
    load_hold_end_n: float


@dataclass(frozen=True)
class Classification:
    outcome: LiftOutcome
    reason: str


def carried_load_n(forces: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> float:
    """Weight (N) the fingertips carry: minus the summed fingertip force along ``up``.

    The force on a fingertip is the object's push on it; a held object pushes down with its
    weight (internal grip forces cancel in the sum)."""
    f = np.asarray(forces, dtype=float).reshape(-1, 3)
    return float(-(f.sum(axis=0) @ np.asarray(up, dtype=float)))


def classify_lift(sensing: LiftSensing, *, min_load_n: float = 0.3,
                  hold_fraction: float = 0.5) -> Classification:
    """Stable / partial / failure of one lift from the hand's sensors (see the module)."""
    if not (min_load_n > 0 and 0 < hold_fraction <= 1):
        raise ValueError(f"min_load_n must be > 0 and hold_fraction in (0, 1], got "
                         f"{min_load_n}, {hold_fraction}")
    start = np.asarray(sensing.contacts_hold_start, dtype=bool).reshape(-1)
    end = np.asarray(sensing.contacts_hold_end, dtype=bool).reshape(-1)
    if start.shape != (4,) or end.shape != (4,):
        raise ValueError(f"contacts must be 4 flags (thumb, index, middle, ring), got "
                         f"{start.shape} and {end.shape}")
    load0, load1 = float(sensing.load_hold_start_n), float(sensing.load_hold_end_n)
    if not (np.isfinite(load0) and np.isfinite(load1)):
        raise ValueError(f"loads must be finite, got {load0}, {load1}")
    if load0 < min_load_n or not start.any():
        return Classification(LiftOutcome.FAILURE,
                              f"not lifted: fingertips carry {load0:.2f} N < {min_load_n:g} N")
    if load1 < max(min_load_n, hold_fraction * load0) or not end.any():
        return Classification(LiftOutcome.FAILURE,
                              f"dropped: load fell from {load0:.2f} N to {load1:.2f} N")
    n = int(end.sum())
    names = ", ".join(("thumb", "index", "middle", "ring")[i] for i in np.flatnonzero(end))
    if n >= 3:
        return Classification(LiftOutcome.STABLE, f"held by {n} fingertips ({names})")
    if n == 2 and end[THUMB]:
        return Classification(LiftOutcome.PARTIAL, f"held by two fingertips only ({names})")
    return Classification(LiftOutcome.FAILURE,
                          f"held by {n} fingertips ({names}), not an opposed grasp")


@dataclass(frozen=True)
class StabilitySummary:
    n_lifts: int
    stable: int
    partial: int
    failure: int

    @property
    def success_rate(self) -> float:
        """% of lifts that lifted and held the object (stable or partial)."""
        return 100.0 * (self.stable + self.partial) / self.n_lifts if self.n_lifts else 0.0

    @property
    def stability_score(self) -> float:
        """Eq. 4: (10 stable + 5 partial) / (10 lifts) x 100; failures score 0."""
        if not self.n_lifts:
            return 0.0
        return 100.0 * (10 * self.stable + 5 * self.partial) / (10 * self.n_lifts)


def summarize(outcomes: Iterable[int | LiftOutcome]) -> StabilitySummary:
    """Counts, success rate and stability score of a set of lifts."""
    o = [LiftOutcome(int(v)) for v in outcomes]
    return StabilitySummary(len(o), o.count(LiftOutcome.STABLE), o.count(LiftOutcome.PARTIAL),
                            o.count(LiftOutcome.FAILURE))
