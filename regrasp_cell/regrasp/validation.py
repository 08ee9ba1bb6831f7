"""Paper 000, section V: sealed test set, data-driven vs geometric (vs simulator) models.

The test trials are the campaign's sealed ones (regrasp.sealed); every choice (each
condition's classifier variant) is made by cross-validation on the training trials
(choose_classifier), the models are fitted on the training trials, and only then are the test
trials predicted, once."""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from sklearn.metrics import log_loss
from sklearn.model_selection import StratifiedKFold

from .classifier import KDEBayesClassifier
from .dataset import IN_HAND, PLATFORM, RegraspDataset
from .errors import FitError, NotFittedError
from .evaluation import holdout_split
from .geometric import GeometricModel
from .kernels import RHO_MM, platform_pose_group
from .models import PER_COORDINATE_CV_FOLDS, RegraspModels, classifier_options
from .report import DATA_DRIVEN, ConditionResult, DensityExample, density_example
from .sealed import TRAIN_CV, SealedSplit, sealed_split
from .sufficiency import (
    CLASSIFIER,
    CONDITION_LABELS,
    MODELS,
    Sufficiency,
    class_counts_enough,
    classifier_sufficiency,
)

SimulatorPredict = Callable[[int, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""(condition, s, a) -> (grasped 0/1, s' prediction) of a simulator baseline."""

DATA_DRIVEN_MEAN = "data-driven (mean)"
"""Table II column of the conditional density's mean (the data-driven column is its mode)."""

PAPER_DATA_DRIVEN = "data-driven (III.B)"
"""Table I column of the paper's classifier, shown when the configured one is an extension."""

CONDITIONS = ((IN_HAND, "in hand"), (PLATFORM, "platform"))
"""Conditions in report order, with their report names."""


@dataclass(frozen=True)
class ValidationConfig:
    """Hold-out and geometric-baseline settings (mm); see config/regrasp_validation.yaml.

    The classifier options are the ones the report falls back to where cross-validation on
    the training trials cannot choose (too few trials of a class for its folds), and the
    model server's; the report's own variant is chosen by choose_classifier."""

    n_test: int = 1000
    test_fraction: float = 0.3
    seed: int = 0
    c_mm: float = 30.0
    w_mm: float = 50.0
    g_mm: float = 15.0
    hand_criterion: str = "posterior"
    platform_criterion: str = "posterior"
    hand_per_coordinate: bool = True
    platform_per_coordinate: bool = True
    per_coordinate_min_class_trials: int = 100

    def model_options(self) -> dict:
        """RegraspModels keyword arguments (seed and each classifier's options)."""
        return {"seed": self.seed, **classifier_options(self)}

    def is_paper_classifier(self, condition: int) -> bool:
        """Whether the condition's classifier is III.B's exactly (likelihood, h1 and h2)."""
        if condition == IN_HAND:
            return self.hand_criterion == "likelihood" and not self.hand_per_coordinate
        return self.platform_criterion == "likelihood" and not self.platform_per_coordinate


@dataclass
class Validation:
    conditions: list[ConditionResult]
    density: DensityExample | None
    models: RegraspModels
    n_train: int
    n_test: int
    not_fitted: dict[str, list[dict]] = field(default_factory=dict)
    """Per condition (report name): the models the training trials were too few for, as
    Sufficiency.to_dict records plus the report `columns` each leaves out."""
    split: SealedSplit | None = None
    choices: dict[str, dict] = field(default_factory=dict)
    """Per condition (report name): the classifier choice (Choice.to_dict, split TRAIN_CV),
    or the configured variant with the reason cross-validation could not choose."""
    config: ValidationConfig | None = None
    """The configuration the models were fitted with (the chosen variants in it)."""


def split(data: RegraspDataset, config: ValidationConfig) -> tuple[np.ndarray, np.ndarray]:
    """A random hold-out (the benches' repeated hold-outs; the report uses the sealed split):
    the paper's 1000 test trials when there are more than twice as many, else a fraction."""
    rng = np.random.default_rng(config.seed)
    if len(data) > 2 * config.n_test:
        return holdout_split(len(data), n_test=config.n_test, rng=rng)
    return holdout_split(len(data), n_test=None, test_fraction=config.test_fraction, rng=rng)


VARIANTS: dict[str, dict] = {
    "III.B (likelihood, h1 h2)": {"criterion": "likelihood", "per_coordinate": False},
    "posterior, h1 h2": {"criterion": "posterior", "per_coordinate": False},
    "posterior, per coordinate": {"criterion": "posterior", "per_coordinate": True},
}
"""The classifier variants the report chooses among (KDEBayesClassifier options)."""


@dataclass
class Choice:
    """One condition's classifier choice: each variant's cross-validated log-loss and
    accuracy on the training trials (TRAIN_CV), and the variant of lowest log-loss."""

    variant: str
    folds: int
    trials: int
    options_: dict = field(default_factory=dict)
    """The chosen variant's KDEBayesClassifier options."""
    log_loss: dict[str, float] = field(default_factory=dict)
    accuracy: dict[str, float] = field(default_factory=dict)

    @property
    def options(self) -> dict:
        return dict(self.options_)

    def to_dict(self) -> dict:
        return {"variant": self.variant, "split": TRAIN_CV, "folds": self.folds,
                "trials": self.trials, "cv_log_loss": self.log_loss,
                "cv_accuracy": self.accuracy, "options": self.options}


def kernel_options(condition: int, rho_mm: float = RHO_MM) -> dict:
    """KDEBayesClassifier keyword arguments a condition's kernels need."""
    if condition == PLATFORM:
        return {"state": platform_pose_group(rho_mm), "rho_mm": rho_mm}
    return {"rho_mm": rho_mm}


def choose_classifier(condition: int, rows: RegraspDataset, *, folds: int, seed: int,
                      rho_mm: float = RHO_MM,
                      variants: Mapping[str, dict] = VARIANTS) -> Choice | None:
    """The variant (of `variants`, VARIANTS' form) of lowest `folds`-fold cross-validated
    log-loss of P(grasped | s, a) on `rows` (one condition's training trials; folds
    stratified by class, every fold refits the bandwidths).  None when a fold would leave
    too few trials of a class to fit on (sufficiency): the caller then keeps its configured
    variant and says so."""
    y = np.asarray(rows.grasped, dtype=bool)
    if min(int(y.sum()), int((~y).sum())) < folds:
        return None
    splitter = StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed)
    splits = list(splitter.split(rows.s, y))
    if not all(class_counts_enough((~y[tr]).sum(), y[tr].sum()) for tr, _ in splits):
        return None
    choice = Choice(variant="", folds=folds, trials=int(y.size))
    for name, variant in variants.items():
        held_out = np.empty(y.size)
        for tr, te in splits:
            model = KDEBayesClassifier(**kernel_options(condition, rho_mm), **variant)
            model.fit(rows.s[tr], rows.a[tr], y[tr])
            held_out[te] = model.predict_proba(rows.s[te], rows.a[te])
        choice.log_loss[name] = float(log_loss(y, np.clip(held_out, 1e-12, 1 - 1e-12),
                                               labels=[False, True]))
        choice.accuracy[name] = float(np.mean((held_out >= 0.5) == y))
    choice.variant = min(choice.log_loss, key=choice.log_loss.__getitem__)
    choice.options_ = dict(variants[choice.variant])
    return choice


def chosen_config(trained: RegraspDataset, config: ValidationConfig,
                  variants: Mapping[str, dict] = VARIANTS
                  ) -> tuple[ValidationConfig, dict[str, dict]]:
    """`config` with each condition's classifier variant chosen among `variants` by
    cross-validation on the training trials `trained` (choose_classifier), and what was
    chosen per condition.

    A condition cross-validation cannot choose for keeps its configured variant (and says so);
    per_coordinate_min_class_trials is then kept too, else it is 0 (the choice is already
    cross-validated on these trials)."""
    changes: dict = {}
    choices: dict[str, dict] = {}
    every_chosen = True
    for condition, name in CONDITIONS:
        rows = trained.subset(trained.condition_rows(condition))
        if len(rows) == 0:
            continue
        prefix = "hand" if condition == IN_HAND else "platform"
        found = choose_classifier(condition, rows, folds=PER_COORDINATE_CV_FOLDS,
                                  seed=config.seed, variants=variants)
        if found is None:
            every_chosen = False
            options = {"criterion": getattr(config, f"{prefix}_criterion"),
                       "per_coordinate": getattr(config, f"{prefix}_per_coordinate")}
            named = [v for v, o in VARIANTS.items() if o == options]
            choices[name] = {
                "variant": "configured", "split": TRAIN_CV, "options": options,
                "configured": named[0] if named else str(options),
                "reason": f"fewer than {PER_COORDINATE_CV_FOLDS} training trials of a class "
                          f"(or a fold too small to fit): the configured variant is kept"}
            continue
        choices[name] = found.to_dict()
        changes[f"{prefix}_criterion"] = found.options["criterion"]
        changes[f"{prefix}_per_coordinate"] = found.options["per_coordinate"]
    if every_chosen:
        changes["per_coordinate_min_class_trials"] = 0
    return dataclasses.replace(config, **changes), choices


def validate(
    data: RegraspDataset,
    config: ValidationConfig,
    simulator: SimulatorPredict | None = None,
    variants: Mapping[str, dict] = VARIANTS,
) -> Validation:
    """Choose (among `variants`) and fit on the sealed split's training trials, then predict
    its test trials with every model, per condition (the test trials are read only there).

    A model whose condition has too few training trials (sufficiency) is not fitted: its
    columns are left out, `Validation.not_fitted` says why, and the baselines (geometric,
    simulator) are still scored on that condition's test trials."""
    if len(data) == 0:
        raise ValueError("trials: no usable trials to validate")
    sealed = sealed_split(data, config.test_fraction)
    train, test = sealed.train, sealed.test
    trained = data.subset(train)
    config, choices = chosen_config(trained, config, variants)
    models = RegraspModels(**config.model_options()).fit(trained, require_classifier=False)
    held = data.subset(test)
    geometric = GeometricModel(c_mm=config.c_mm, w_mm=config.w_mm, g_mm=config.g_mm)
    conditions = []
    density = None
    not_fitted: dict[str, list[dict]] = {}
    for condition, name in CONDITIONS:
        notes = not_fitted_notes(models, config, condition)
        if notes:
            not_fitted[name] = notes
        left_out = {c for note in notes for c in note["columns"]}
        rows = held.subset(held.condition_rows(condition))
        if len(rows) == 0:
            continue
        s, a = rows.s, rows.a
        p = {}
        if DATA_DRIVEN not in left_out:
            p[DATA_DRIVEN] = models.p_grasped(condition, s, a)
        if not config.is_paper_classifier(condition) and PAPER_DATA_DRIVEN not in left_out:
            p[PAPER_DATA_DRIVEN] = paper_classifier(trained, condition).predict_proba(s, a)
        if condition == IN_HAND:
            p["geometric"] = geometric.predict_proba(s, a).astype(float)
            s_geo = geometric.predict_s_next(s, a)
        else:  # the platform pose's x is the distance q of the cube centre from the edge
            p["geometric"] = geometric.grasped_from_q(s[:, 0], a).astype(float)
            s_geo = geometric.s_next_from_q(s[:, 0], a)
        s_pred = {"geometric": s_geo}
        if simulator is not None:
            sim_grasped, sim_s = simulator(condition, s, a)
            p["simulation"] = np.asarray(sim_grasped, dtype=float)
            s_pred["simulation"] = sim_s
        measured = rows.grasped & rows.s_next_valid & np.all(np.isfinite(rows.s_next), axis=1)
        s_pred = {k: v[measured] for k, v in s_pred.items()}
        if measured.any():  # else no test trial has an s' to predict
            with contextlib.suppress(NotFittedError):
                mean, mode = models.s_next(s[measured], a[measured], condition)
                s_pred[DATA_DRIVEN] = mode
                s_pred[DATA_DRIVEN_MEAN] = mean
        s_true = rows.s_next[measured]
        trained_rows = trained.grasped[trained.condition_rows(condition)]
        conditions.append(
            ConditionResult(
                name, rows.grasped, p,
                s_true=s_true if measured.any() else None,
                s_pred=s_pred if measured.any() else {},
                majority_grasped=(bool(2 * trained_rows.sum() >= trained_rows.size)
                                  if trained_rows.size else None),
            )
        )
        if condition == IN_HAND and measured.any() and models.conditional is not None:
            k = int(np.flatnonzero(measured)[0])
            density = density_example(
                models.conditional, s[k : k + 1], a[k : k + 1], rows.s_next[k]
            )
    return Validation(conditions, density, models, len(train), len(test), not_fitted,
                      sealed, choices, config)


def not_fitted_notes(models: RegraspModels, config: ValidationConfig,
                     condition: int) -> list[dict]:
    """The condition's models that `models` lacks: their Sufficiency.to_dict records with the
    report columns each leaves out (a classifier's includes III.B's column when the report
    shows it: the same rule on the same trials)."""
    notes = []
    for key, (c, kind) in MODELS.items():
        if c == condition and getattr(models, key) is None:
            if kind == CLASSIFIER:
                columns = [DATA_DRIVEN] + (
                    [] if config.is_paper_classifier(condition) else [PAPER_DATA_DRIVEN])
            else:
                columns = [DATA_DRIVEN, DATA_DRIVEN_MEAN]
            notes.append({**models.summary.models[key], "columns": columns})
    return notes


def paper_sufficiency(trained: RegraspDataset, condition: int) -> Sufficiency:
    """The rule (sufficiency) for III.B's classifier of the condition on these trials."""
    rows = trained.subset(trained.condition_rows(condition))
    return classifier_sufficiency(
        condition, rows.grasped, label=f"{CONDITION_LABELS[condition]} classifier (III.B)")


def paper_classifier(trained: RegraspDataset, condition: int) -> KDEBayesClassifier:
    """III.B's classifier exactly (leave-one-out likelihood, bandwidths h1 and h2) on the
    condition's training trials; FitError naming the counts when they are too few for it
    (sufficiency)."""
    check = paper_sufficiency(trained, condition)
    if not check.fittable:
        raise FitError(check.message())
    rows = trained.subset(trained.condition_rows(condition))
    state = platform_pose_group() if condition == PLATFORM else None
    return KDEBayesClassifier(state=state).fit(rows.s, rows.a, rows.grasped)
