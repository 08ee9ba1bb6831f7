"""Whether a condition has enough trials to fit a regrasp model: the one rule that the fit
(RegraspModels), the report (validation) and the model server share.

Each estimator's minimum is the estimator's own:
- P(grasped | s, a) (KDEBayesClassifier): KDEBayesClassifier.MIN_CLASS_TRIALS trials of each
  class, since its leave-one-out bandwidth search scores each trial by the others of its class;
- P(s' | s, a, grasped) (ConditionalKDE): CONDITIONAL_MIN_TRIALS grasped trials with a
  measured s'.

A model whose data falls short is not fitted; `Sufficiency.message` says so with the counts
and the minimum ("platform classifier not fitted: 1 failure and 12 successes among the training
trials, needs at least 2 of each").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .classifier import KDEBayesClassifier
from .conditional import ConditionalKDE
from .dataset import IN_HAND, PLATFORM, RegraspDataset

MIN_TRIALS_PER_CLASS = KDEBayesClassifier.MIN_CLASS_TRIALS
"""Trials of each class (grasped, not grasped) a classifier needs."""

CONDITIONAL_MIN_TRIALS = ConditionalKDE.MIN_TRIALS
"""Grasped trials with a measured s' a model of s' needs."""

CLASSIFIER = "classifier"
S_NEXT = "s' model"

MODELS: dict[str, tuple[int, str]] = {
    "in_hand": (IN_HAND, CLASSIFIER),
    "conditional": (IN_HAND, S_NEXT),
    "platform": (PLATFORM, CLASSIFIER),
    "platform_conditional": (PLATFORM, S_NEXT),
}
"""The models of a RegraspModels bundle (its attribute and file names): condition and kind."""

CONDITION_LABELS = {IN_HAND: "in-hand", PLATFORM: "platform"}


def model_key(condition: int, kind: str) -> str:
    """The bundle's name of a condition's classifier or model of s'."""
    return next(k for k, v in MODELS.items() if v == (condition, kind))


def _plural(n: int, one: str, many: str) -> str:
    return f"{n} {one if n == 1 else many}"


@dataclass(frozen=True)
class Sufficiency:
    """Whether one model of one condition can be fitted from the trials it would be fitted on.

    counts: classifier {"failures", "successes"}; model of s' {"grasped", "grasped_with_s_next"}.
    """

    model: str
    condition: int
    kind: str
    counts: dict[str, int] = field(default_factory=dict)
    minimum: int = 0
    label: str = ""

    @property
    def name(self) -> str:
        """What is (not) fitted, e.g. "platform classifier"."""
        return self.label or f"{CONDITION_LABELS[self.condition]} {self.kind}"

    @property
    def fittable(self) -> bool:
        if self.kind == CLASSIFIER:
            return min(self.counts["failures"], self.counts["successes"]) >= self.minimum
        return self.counts["grasped_with_s_next"] >= self.minimum

    @property
    def reason(self) -> str:
        """The counts and the minimum, e.g. "1 failure and 12 successes among the training
        trials, needs at least 2 of each"."""
        among = "among the training trials"
        if self.kind == CLASSIFIER:
            failures, successes = self.counts["failures"], self.counts["successes"]
            if failures + successes == 0:
                return (f"no {CONDITION_LABELS[self.condition]} trials {among}, needs at least "
                        f"{self.minimum} failures and {self.minimum} successes")
            return (f"{_plural(failures, 'failure', 'failures')} and "
                    f"{_plural(successes, 'success', 'successes')} {among}, needs at least "
                    f"{self.minimum} of each")
        measured, grasped = self.counts["grasped_with_s_next"], self.counts["grasped"]
        of = f" (of {grasped} grasped)" if grasped != measured else ""
        return (f"{_plural(measured, 'grasped trial', 'grasped trials')} with a measured s'{of} "
                f"{among}, needs at least {self.minimum}")

    def message(self) -> str:
        """"<name> not fitted: <reason>", or "<name> fitted: <counts>"."""
        return f"{self.name} {'fitted' if self.fittable else 'not fitted'}: {self.reason}"

    def to_dict(self) -> dict:
        """JSON record (bundle.json, summary.json, ~/status)."""
        return {"model": self.model, "name": self.name, "kind": self.kind,
                "fitted": self.fittable,
                "counts": dict(self.counts), "minimum": self.minimum,
                "reason": None if self.fittable else self.message()}


def class_counts_enough(n_failures: int, n_successes: int) -> bool:
    """Whether a classifier can be fitted on this many failures and successes."""
    return min(int(n_failures), int(n_successes)) >= MIN_TRIALS_PER_CLASS


def classifier_sufficiency(condition: int, grasped: np.ndarray, *,
                           label: str = "") -> Sufficiency:
    """The rule for P(grasped | s, a) of `condition` on trials with these outcomes."""
    y = np.asarray(grasped, dtype=bool)
    return Sufficiency(model_key(condition, CLASSIFIER), condition, CLASSIFIER,
                       {"failures": int((~y).sum()), "successes": int(y.sum())},
                       MIN_TRIALS_PER_CLASS, label)


def measured_s_next(rows: RegraspDataset) -> np.ndarray:
    """Trials a model of s' learns from: grasped, with a measured, finite s'."""
    return rows.grasped & rows.s_next_valid & np.all(np.isfinite(rows.s_next), axis=1)


def conditional_sufficiency(condition: int, rows: RegraspDataset) -> Sufficiency:
    """The rule for P(s' | s, a, grasped) of `condition` on that condition's trials `rows`."""
    return Sufficiency(model_key(condition, S_NEXT), condition, S_NEXT,
                       {"grasped": int(rows.grasped.sum()),
                        "grasped_with_s_next": int(measured_s_next(rows).sum())},
                       CONDITIONAL_MIN_TRIALS)


def assess(data: RegraspDataset) -> dict[str, Sufficiency]:
    """The rule for every model of a bundle fitted on `data` (both conditions), by MODELS key."""
    out = {}
    for key, (condition, kind) in MODELS.items():
        rows = data.subset(data.condition_rows(condition))
        out[key] = (classifier_sufficiency(condition, rows.grasped) if kind == CLASSIFIER
                    else conditional_sufficiency(condition, rows))
    return out
