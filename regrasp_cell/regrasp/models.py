"""The regrasp model bundle a server fits, saves and queries: both classifiers and P(s'|s,a)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sklearn.metrics import log_loss

from .bandwidth import PAIRS, check_engine
from .classifier import KDEBayesClassifier
from .conditional import ConditionalKDE
from .dataset import IN_HAND, PLATFORM, RegraspDataset
from .errors import FitError, NotFittedError
from .kernels import RHO_MM, platform_pose_group
from .model_io import load_model, replace_folder, save_model
from .sufficiency import (
    CLASSIFIER,
    CONDITION_LABELS,
    MODELS,
    Sufficiency,
    assess,
    class_counts_enough,
    classifier_sufficiency,
    measured_s_next,
)

BUNDLE_FILE = "bundle.json"


@dataclass
class FitSummary:
    """What a fit used and found (bandwidths in mm, CV scores of III.B and III.C).

    The bandwidths and CV scores are the in-hand models' (empty for one not fitted; extra names
    them).  models: per bundle model (sufficiency.MODELS) whether it was fitted, the counts it
    was judged on and the minimum (Sufficiency.to_dict); empty in bundles saved before it.
    """

    trials_used: int
    n_grasped: int
    n_dropped: int
    n_platform: int
    classifier_bandwidths_mm: list[float]
    conditional_bandwidths_mm: list[float]
    cv_scores: list[float]
    fit_time_s: float
    platform_fitted: bool
    extra: dict = field(default_factory=dict)
    models: dict = field(default_factory=dict)


CLASSIFIER_OPTIONS = ("hand_criterion", "platform_criterion", "hand_per_coordinate",
                      "platform_per_coordinate", "per_coordinate_min_class_trials")
"""RegraspModels' classifier options, under the same names in every config that sets them."""


def classifier_options(config: object) -> dict:
    """The CLASSIFIER_OPTIONS of a config object (ValidationConfig, ModelServerConfig)."""
    return {name: getattr(config, name) for name in CLASSIFIER_OPTIONS}


PER_COORDINATE_CV_FOLDS = 5
"""Folds of the cross-validation that decides for per-coordinate bandwidths on small sets."""


def choose_per_coordinate(s: np.ndarray, a: np.ndarray, grasped: np.ndarray, *,
                          min_class_trials: int, seed: int, **classifier: object) -> bool:
    """Whether a classifier (`classifier`: KDEBayesClassifier options) should have one
    bandwidth per coordinate on these training trials.

    Yes when both classes have at least min_class_trials trials.  With fewer, twelve
    bandwidths can overfit the leave-one-out criterion (the 200-trial demo: 118 in-hand
    training trials, 37 of them failures: test log-loss 1.9 against 0.30 with h1, h2), so
    only when their cross-validated log-loss of P(grasped | s, a) (PER_COORDINATE_CV_FOLDS
    folds stratified by class, each refitting the bandwidths) is below that of h1, h2.  No
    when a fold would leave too few trials of a class to fit on (sufficiency).
    """
    y = np.asarray(grasped, dtype=bool)
    if min(int(y.sum()), int((~y).sum())) >= min_class_trials:
        return True
    rng = np.random.default_rng(seed)
    fold = np.empty(y.size, dtype=np.int64)
    for rows in (np.flatnonzero(~y), np.flatnonzero(y)):
        fold[rng.permutation(rows)] = np.arange(rows.size) % PER_COORDINATE_CV_FOLDS
    for k in range(PER_COORDINATE_CV_FOLDS):
        train = fold != k
        if not class_counts_enough((~y[train]).sum(), y[train].sum()):
            return False  # a fold leaves too few trials of a class to fit on (sufficiency)
    losses = []
    for per_coordinate in (False, True):
        held_out_p = np.empty(y.size)
        for k in range(PER_COORDINATE_CV_FOLDS):
            test = fold == k
            if not test.any():  # fewer trials than folds
                continue
            model = KDEBayesClassifier(per_coordinate=per_coordinate, **classifier).fit(
                s[~test], a[~test], y[~test])
            held_out_p[test] = model.predict_proba(s[test], a[test])
        losses.append(log_loss(y, held_out_p, labels=[False, True]))
    return losses[1] < losses[0]


def bandwidth_names(model: KDEBayesClassifier) -> list[str]:
    """What each value of np.ravel(model.bandwidth_) is: class, then kernel group."""
    return [f"{label}:{g.name}" for label in ("not_grasped", "grasped") for g in model.groups_]


class RegraspModels:
    """P(grasped | s, a) in hand and on the platform, and P(s' | s, a, grasped)."""

    def __init__(self, *, rho_mm: float = RHO_MM, seed: int = 0,
                 hand_criterion: str = "posterior",
                 platform_criterion: str = "posterior",
                 hand_per_coordinate: bool = True,
                 platform_per_coordinate: bool = True,
                 per_coordinate_min_class_trials: int = 100, engine: str = PAIRS,
                 large_fits: bool = True) -> None:
        """hand_criterion, platform_criterion: each classifier's bandwidth criterion
        (`KDEBayesClassifier.criterion`): "likelihood" is III.B's, "posterior" the leave-one-out
        log-loss of P(grasped | s, a).  hand_per_coordinate, platform_per_coordinate: one
        bandwidth per coordinate (`KDEBayesClassifier.per_coordinate`) instead of III.B's h1,
        h2.  The defaults (posterior, per coordinate) are the more accurate and calibrated
        classifiers of docs/regrasp_evidence.md; "likelihood" with False is III.B exactly.
        per_coordinate_min_class_trials: a condition whose smaller class has fewer training
        trials gets per-coordinate bandwidths only where cross-validation prefers them
        (`choose_per_coordinate`).  engine: the classifiers' CV pair sums
        (`KDEBayesClassifier.engine`); the models of s' choose theirs where the fit runs
        (`ConditionalKDE.engine`: dense in process, streamed on Ray).  large_fits: above a
        few thousand trials search on a subsample first (`KDEBayesClassifier.warm_start_n`,
        `ConditionalKDE.search_n`); False searches over every trial exactly (the fit before
        issue 21)."""
        for name, value in (("hand_criterion", hand_criterion),
                            ("platform_criterion", platform_criterion)):
            if value not in KDEBayesClassifier.CRITERIA:
                raise ValueError(
                    f"{name}: expected one of {KDEBayesClassifier.CRITERIA}, got {value!r}")
        if int(per_coordinate_min_class_trials) < 0:
            raise ValueError(f"per_coordinate_min_class_trials: expected >= 0, got "
                             f"{per_coordinate_min_class_trials}")
        self.rho_mm = rho_mm
        self.seed = seed
        self.hand_criterion = hand_criterion
        self.platform_criterion = platform_criterion
        self.hand_per_coordinate = bool(hand_per_coordinate)
        self.platform_per_coordinate = bool(platform_per_coordinate)
        self.per_coordinate_min_class_trials = int(per_coordinate_min_class_trials)
        self.engine = check_engine(engine)
        self.large_fits = bool(large_fits)
        self.in_hand: KDEBayesClassifier | None = None
        self.platform: KDEBayesClassifier | None = None
        self.conditional: ConditionalKDE | None = None
        self.platform_conditional: ConditionalKDE | None = None
        self.summary: FitSummary | None = None
        self.not_fitted: dict[str, str] = {}
        """Why each model of MODELS that is None is (key -> "<name> not fitted: <reason>")."""

    def fit(self, data: RegraspDataset, *, require_classifier: bool = True) -> RegraspModels:
        """Fit from recorded trials every model whose condition has enough of them
        (sufficiency.assess); the others stay None and `not_fitted` says why (their counts and
        the minimum).  FitError, before any fitting, when neither classifier can be fitted (a
        bundle without one answers no query), naming the counts; require_classifier=False
        fits whatever can be (the report, which scores the baselines anyway)."""
        started = time.perf_counter()
        checks = assess(data)
        if require_classifier and not (checks["in_hand"].fittable
                                       or checks["platform"].fittable):
            raise FitError("nothing to predict with: " + "; ".join(
                checks[k].message() for k in ("in_hand", "platform")))
        rows = {IN_HAND: data.subset(data.condition_rows(IN_HAND)),
                PLATFORM: data.subset(data.condition_rows(PLATFORM))}
        fitted: dict[str, KDEBayesClassifier | ConditionalKDE | None] = {}
        for key, (condition, kind) in MODELS.items():
            if not checks[key].fittable:
                fitted[key] = None
            elif kind == CLASSIFIER:
                fitted[key] = self.fit_classifier(condition, rows[condition])
            else:  # on the platform too: its pose and s' are planar poses with III.B's D_s
                fitted[key] = self.fit_conditional(rows[condition])
        for key, model in fitted.items():
            setattr(self, key, model)
        self.not_fitted = {k: c.message() for k, c in checks.items() if not c.fittable}
        in_hand, conditional, platform = (fitted["in_hand"], fitted["conditional"],
                                          fitted["platform"])
        hand = rows[IN_HAND]
        cv_names = ([] if in_hand is None else ["in_hand:not_grasped", "in_hand:grasped"]) + (
            [] if conditional is None else ["conditional"])
        self.summary = FitSummary(
            trials_used=len(hand) + len(rows[PLATFORM]),
            n_grasped=int(hand.grasped.sum()),
            n_dropped=int((~hand.grasped).sum()),
            n_platform=len(rows[PLATFORM]),
            classifier_bandwidths_mm=[] if in_hand is None
            else [float(v) for v in np.ravel(in_hand.bandwidth_)],
            conditional_bandwidths_mm=[] if conditional is None
            else [float(v) for v in np.ravel(conditional.bandwidth_)],
            cv_scores=[*([] if in_hand is None else (float(v) for v in np.ravel(in_hand.cv_nll_))),
                       *([] if conditional is None else [float(conditional.cv_score_)])],
            fit_time_s=time.perf_counter() - started,
            platform_fitted=platform is not None,
            extra={"classifier_bandwidth_names": [] if in_hand is None
                   else bandwidth_names(in_hand),
                   "cv_score_names": cv_names,
                   "in_hand_per_coordinate": None if in_hand is None else in_hand.per_coordinate,
                   "platform_per_coordinate": None if platform is None
                   else platform.per_coordinate},
            models={k: c.to_dict() for k, c in checks.items()},
        )
        return self

    def fitted(self) -> list[str]:
        """The MODELS keys of the models this bundle has."""
        return [key for key in MODELS if getattr(self, key) is not None]

    def fit_classifier(self, condition: int, rows: RegraspDataset) -> KDEBayesClassifier:
        """P(grasped | s, a) of one condition (IN_HAND or PLATFORM) fitted on `rows`, that
        condition's trials, with this bundle's options; the bundle itself is unchanged.
        FitError naming the counts when they are too few (sufficiency)."""
        check = classifier_sufficiency(condition, rows.grasped)
        if not check.fittable:
            raise FitError(check.message())
        if condition == IN_HAND:
            options = {"rho_mm": self.rho_mm, "criterion": self.hand_criterion}
            wanted = self.hand_per_coordinate
        else:
            options = {"state": platform_pose_group(self.rho_mm), "rho_mm": self.rho_mm,
                       "criterion": self.platform_criterion}
            wanted = self.platform_per_coordinate
        options["engine"] = self.engine
        if not self.large_fits:
            options["warm_start_n"] = None
        per_coordinate = wanted and choose_per_coordinate(
            rows.s, rows.a, rows.grasped, min_class_trials=self.per_coordinate_min_class_trials,
            seed=self.seed, **options)
        return KDEBayesClassifier(per_coordinate=per_coordinate, **options).fit(
            rows.s, rows.a, rows.grasped)

    def fit_conditional(self, rows: RegraspDataset) -> ConditionalKDE:
        """P(s' | s, a, grasped) of one condition on its trials `rows` (their grasped trials
        with a measured s'); FitError when they are too few (sufficiency)."""
        keep = measured_s_next(rows)
        search_n = {} if self.large_fits else {"search_n": None}
        return ConditionalKDE(rho_mm=self.rho_mm, seed=self.seed, **search_n).fit(
            rows.s[keep], rows.a[keep], rows.s_next[keep])

    def _why_not(self, key: str) -> str:
        condition, kind = MODELS[key]
        return self.not_fitted.get(key) or (
            f"no fitted {CONDITION_LABELS[condition]} {kind}: call fit() or load() first")

    def _require(self, condition: int) -> KDEBayesClassifier:
        key = "in_hand" if condition == IN_HAND else "platform"
        model = getattr(self, key)
        if model is None:
            raise NotFittedError(f"condition: {self._why_not(key)}")
        return model

    def p_grasped(self, condition: int, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self._require(condition).predict_proba(s, a)

    def conditional_for(self, condition: int) -> ConditionalKDE:
        key = "conditional" if condition == IN_HAND else "platform_conditional"
        model = getattr(self, key)
        if model is None:
            raise NotFittedError(f"condition: {self._why_not(key)}")
        return model

    def s_next(
        self, s: np.ndarray, a: np.ndarray, condition: int = IN_HAND
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and mode of s' for each (s, a) row."""
        model = self.conditional_for(condition)
        return model.mean(s, a), model.mode_batch(s, a)

    def s_next_mean(self, s: np.ndarray, a: np.ndarray, condition: int = IN_HAND) -> np.ndarray:
        """Mean of s' for each (s, a) row (circular in theta)."""
        return self.conditional_for(condition).mean(s, a)

    def s_next_mode(self, s: np.ndarray, a: np.ndarray, condition: int = IN_HAND) -> np.ndarray:
        """Main mode of s' for each (s, a) row (ConditionalKDE.mode_batch)."""
        return self.conditional_for(condition).mode_batch(s, a)

    def save(self, folder: Path | str) -> Path:
        """Write the bundle to a folder (npz + json per fitted model, bundle.json), no pickle.

        bundle.json records which models are in it and why the others are not.  The folder is
        replaced whole (`model_io.replace_folder`): nothing of an earlier model is left in it,
        and a save that fails leaves the earlier model as it was.  NotFittedError when the
        bundle has no classifier."""
        folder = Path(folder)
        if self.summary is None or (self.in_hand is None and self.platform is None):
            raise NotFittedError("nothing fitted to save" + "".join(
                f"; {m}" for m in self.not_fitted.values()))
        meta = {"rho_mm": self.rho_mm, "seed": self.seed, "hand_criterion": self.hand_criterion,
                "platform_criterion": self.platform_criterion,
                "hand_per_coordinate": self.hand_per_coordinate,
                "platform_per_coordinate": self.platform_per_coordinate,
                "per_coordinate_min_class_trials": self.per_coordinate_min_class_trials,
                "fitted": {key: getattr(self, key) is not None for key in MODELS},
                "not_fitted": dict(self.not_fitted),
                "summary": self.summary.__dict__}

        def write(staging: Path) -> None:
            for key in MODELS:
                model = getattr(self, key)
                if model is not None:
                    save_model(model, staging / key)
            (staging / BUNDLE_FILE).write_text(json.dumps(meta, indent=2))

        return replace_folder(folder, write)

    @classmethod
    def load(cls, folder: Path | str) -> RegraspModels:
        """Read a bundle written by save, also one from before partial bundles (always both
        in-hand models, the platform ones where their files exist)."""
        folder = Path(folder)
        meta = json.loads((folder / BUNDLE_FILE).read_text())
        models = cls(rho_mm=meta["rho_mm"], seed=meta["seed"],
                     hand_criterion=meta.get("hand_criterion", "likelihood"),
                     platform_criterion=meta.get("platform_criterion", "likelihood"),
                     hand_per_coordinate=meta.get("hand_per_coordinate", False),
                     platform_per_coordinate=meta.get("platform_per_coordinate", False),
                     per_coordinate_min_class_trials=meta.get(
                         "per_coordinate_min_class_trials", 100))
        fitted = meta.get("fitted") or {
            "in_hand": True, "conditional": True,
            "platform": (folder / "platform.json").exists(),
            "platform_conditional": (folder / "platform_conditional.json").exists()}
        for key in MODELS:
            if fitted.get(key):
                setattr(models, key, load_model(folder / key))
        summary = meta["summary"]
        models.summary = FitSummary(**{k: v for k, v in summary.items()
                                       if k in FitSummary.__dataclass_fields__})
        if "not_fitted" in meta:
            models.not_fitted = dict(meta["not_fitted"])
        else:
            models.not_fitted = {
                key: f"{Sufficiency(key, *MODELS[key]).name} not fitted (the bundle was saved "
                     f"without its reason)" for key in MODELS if not fitted.get(key)}
        return models
