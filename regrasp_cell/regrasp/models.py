"""The regrasp model bundle a server fits, saves and queries: both classifiers and P(s'|s,a)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sklearn.metrics import log_loss

from .classifier import KDEBayesClassifier
from .conditional import ConditionalKDE
from .dataset import IN_HAND, PLATFORM, RegraspDataset
from .errors import FitError, NotFittedError
from .kernels import RHO_MM, platform_pose_group
from .model_io import load_model, save_model

BUNDLE_FILE = "bundle.json"


@dataclass
class FitSummary:
    """What a fit used and found (bandwidths in mm, CV scores of III.B and III.C)."""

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
    folds stratified by class, each refitting the bandwidths) is below that of h1, h2.
    """
    y = np.asarray(grasped, dtype=bool)
    if min(int(y.sum()), int((~y).sum())) >= min_class_trials:
        return True
    rng = np.random.default_rng(seed)
    fold = np.empty(y.size, dtype=np.int64)
    for rows in (np.flatnonzero(~y), np.flatnonzero(y)):
        fold[rng.permutation(rows)] = np.arange(rows.size) % PER_COORDINATE_CV_FOLDS
    losses = []
    for per_coordinate in (False, True):
        held_out_p = np.empty(y.size)
        try:
            for k in range(PER_COORDINATE_CV_FOLDS):
                test = fold == k
                model = KDEBayesClassifier(per_coordinate=per_coordinate, **classifier).fit(
                    s[~test], a[~test], y[~test])
                held_out_p[test] = model.predict_proba(s[test], a[test])
        except FitError:  # a fold left fewer than two trials of a class to fit on
            return False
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
                 per_coordinate_min_class_trials: int = 100) -> None:
        """hand_criterion, platform_criterion: each classifier's bandwidth criterion
        (`KDEBayesClassifier.criterion`): "likelihood" is III.B's, "posterior" the leave-one-out
        log-loss of P(grasped | s, a).  hand_per_coordinate, platform_per_coordinate: one
        bandwidth per coordinate (`KDEBayesClassifier.per_coordinate`) instead of III.B's h1,
        h2.  The defaults (posterior, per coordinate) are the more accurate and calibrated
        classifiers of docs/regrasp_evidence.md; "likelihood" with False is III.B exactly.
        per_coordinate_min_class_trials: a condition whose smaller class has fewer training
        trials gets per-coordinate bandwidths only where cross-validation prefers them
        (`choose_per_coordinate`)."""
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
        self.in_hand: KDEBayesClassifier | None = None
        self.platform: KDEBayesClassifier | None = None
        self.conditional: ConditionalKDE | None = None
        self.platform_conditional: ConditionalKDE | None = None
        self.summary: FitSummary | None = None

    def fit(self, data: RegraspDataset) -> RegraspModels:
        """Fit from recorded trials; FitError when a condition lacks data or has one class."""
        started = time.perf_counter()
        hand = data.subset(data.condition_rows(IN_HAND))
        if len(hand) == 0:
            raise FitError("no in-hand trials to fit")
        if hand.grasped.all() or not hand.grasped.any():
            raise FitError(f"in-hand trials have one class only ({len(hand)} trials)")
        in_hand = self.fit_classifier(IN_HAND, hand)
        keep = hand.grasped & hand.s_next_valid & np.all(np.isfinite(hand.s_next), axis=1)
        if keep.sum() < 3:
            raise FitError(f"only {int(keep.sum())} grasped trials with a measured s'")
        conditional = ConditionalKDE(rho_mm=self.rho_mm, seed=self.seed).fit(
            hand.s[keep], hand.a[keep], hand.s_next[keep]
        )
        plat = data.subset(data.condition_rows(PLATFORM))
        platform = platform_conditional = None
        if len(plat) and plat.grasped.any() and not plat.grasped.all():
            platform = self.fit_classifier(PLATFORM, plat)
        plat_keep = plat.grasped & plat.s_next_valid & np.all(np.isfinite(plat.s_next), axis=1)
        if plat_keep.sum() >= 3:
            # the platform pose and s' are both planar poses with the D_s kernel of III.B
            platform_conditional = ConditionalKDE(rho_mm=self.rho_mm, seed=self.seed).fit(
                plat.s[plat_keep], plat.a[plat_keep], plat.s_next[plat_keep]
            )
        self.in_hand, self.platform, self.conditional = in_hand, platform, conditional
        self.platform_conditional = platform_conditional
        self.summary = FitSummary(
            trials_used=len(hand) + len(plat),
            n_grasped=int(hand.grasped.sum()),
            n_dropped=int((~hand.grasped).sum()),
            n_platform=len(plat),
            classifier_bandwidths_mm=[float(v) for v in np.ravel(in_hand.bandwidth_)],
            conditional_bandwidths_mm=[float(v) for v in np.ravel(conditional.bandwidth_)],
            cv_scores=[
                *(float(v) for v in np.ravel(in_hand.cv_nll_)), float(conditional.cv_score_)
            ],
            fit_time_s=time.perf_counter() - started,
            platform_fitted=platform is not None,
            extra={"classifier_bandwidth_names": bandwidth_names(in_hand),
                   "in_hand_per_coordinate": in_hand.per_coordinate,
                   "platform_per_coordinate": None if platform is None
                   else platform.per_coordinate},
        )
        return self

    def fit_classifier(self, condition: int, rows: RegraspDataset) -> KDEBayesClassifier:
        """P(grasped | s, a) of one condition (IN_HAND or PLATFORM) fitted on `rows`, that
        condition's trials, with this bundle's options; the bundle itself is unchanged."""
        if condition == IN_HAND:
            options = {"rho_mm": self.rho_mm, "criterion": self.hand_criterion}
            wanted = self.hand_per_coordinate
        else:
            options = {"state": platform_pose_group(self.rho_mm), "rho_mm": self.rho_mm,
                       "criterion": self.platform_criterion}
            wanted = self.platform_per_coordinate
        per_coordinate = wanted and choose_per_coordinate(
            rows.s, rows.a, rows.grasped, min_class_trials=self.per_coordinate_min_class_trials,
            seed=self.seed, **options)
        return KDEBayesClassifier(per_coordinate=per_coordinate, **options).fit(
            rows.s, rows.a, rows.grasped)

    def _require(self, condition: int) -> KDEBayesClassifier:
        model = self.in_hand if condition == IN_HAND else self.platform
        if model is None:
            which = "in-hand" if condition == IN_HAND else "platform"
            raise NotFittedError(f"condition: no fitted {which} model")
        return model

    def p_grasped(self, condition: int, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self._require(condition).predict_proba(s, a)

    def conditional_for(self, condition: int) -> ConditionalKDE:
        model = self.conditional if condition == IN_HAND else self.platform_conditional
        if model is None:
            which = "in-hand" if condition == IN_HAND else "platform"
            raise NotFittedError(f"condition: no fitted {which} model of s'")
        return model

    def s_next(
        self, s: np.ndarray, a: np.ndarray, condition: int = IN_HAND
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and mode of s' for each (s, a) row."""
        model = self.conditional_for(condition)
        return model.mean(s, a), model.mode_batch(s, a)

    def save(self, folder: Path | str) -> Path:
        """Write the bundle to a folder (npz + json per model, bundle.json), no pickle."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        if self.in_hand is None or self.conditional is None or self.summary is None:
            raise NotFittedError("nothing fitted to save")
        save_model(self.in_hand, folder / "in_hand")
        save_model(self.conditional, folder / "conditional")
        if self.platform is not None:
            save_model(self.platform, folder / "platform")
        if self.platform_conditional is not None:
            save_model(self.platform_conditional, folder / "platform_conditional")
        meta = {"rho_mm": self.rho_mm, "seed": self.seed, "hand_criterion": self.hand_criterion,
                "platform_criterion": self.platform_criterion,
                "hand_per_coordinate": self.hand_per_coordinate,
                "platform_per_coordinate": self.platform_per_coordinate,
                "per_coordinate_min_class_trials": self.per_coordinate_min_class_trials,
                "summary": self.summary.__dict__}
        (folder / BUNDLE_FILE).write_text(json.dumps(meta, indent=2))
        return folder

    @classmethod
    def load(cls, folder: Path | str) -> RegraspModels:
        folder = Path(folder)
        meta = json.loads((folder / BUNDLE_FILE).read_text())
        models = cls(rho_mm=meta["rho_mm"], seed=meta["seed"],
                     hand_criterion=meta.get("hand_criterion", "likelihood"),
                     platform_criterion=meta.get("platform_criterion", "likelihood"),
                     hand_per_coordinate=meta.get("hand_per_coordinate", False),
                     platform_per_coordinate=meta.get("platform_per_coordinate", False),
                     per_coordinate_min_class_trials=meta.get(
                         "per_coordinate_min_class_trials", 100))
        models.in_hand = load_model(folder / "in_hand")
        models.conditional = load_model(folder / "conditional")
        if (folder / "platform.json").exists():
            models.platform = load_model(folder / "platform")
        if (folder / "platform_conditional.json").exists():
            models.platform_conditional = load_model(folder / "platform_conditional")
        models.summary = FitSummary(**meta["summary"])
        return models
