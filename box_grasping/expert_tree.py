"""The expert model of paper 002, Sec. II-B: a Decision Tree Regressor from box to hand pose.

x (3, mm): the box as seen from the grasped face, (extent along the thumb axis, extent across
the jaws, extent along the face normal) - see candidates.tree_input; one demonstration gives
one sample whatever face it used, so the tree learns "how to grasp a face of this box".
y (6): the TCP pose in the face frame, position in mm and rotation vector in rad, after folding
the face's rotational symmetry (candidates.canonicalize_face_pose) so that the same grasp
demonstrated with the hand turned by 180 deg gives the same target.

scikit-learn DecisionTreeRegressor(max_depth=8) as in the paper (multi-output: squared error
summed over the six outputs, the paper's per-output criterion shares the split).  Saving writes
the fitted tree's arrays to npz (no pickle); a loaded model predicts by walking those arrays and
reproduces scikit-learn's predictions exactly (same float32 cast of the inputs).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from sklearn.tree import DecisionTreeRegressor

from box_grasping.candidates import (
    canonicalize_face_pose,
    face_frame,
    pose_to_vector,
    tree_input,
)
from box_grasping.demonstrations import Demonstration
from box_grasping.errors import NotFittedError

__all__ = ["ExpertTree", "holdout_mse", "training_set"]


def training_set(
    demos: list[Demonstration], *, successful_only: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X (n, 3) mm, Y (n, 6) mm/rad, groups (n,) box index) from demonstrations."""
    X, Y, groups, boxes = [], [], [], {}
    for d in demos:
        if successful_only and not d.success:
            continue
        dims = np.asarray(d.box_dims_m)
        T_face_hand = np.linalg.inv(face_frame(dims, d.face, d.side)) @ d.T
        x = tree_input(dims, d.face, d.side)
        square = abs(x[0] - x[1]) < 1e-6
        X.append(x)
        Y.append(pose_to_vector(canonicalize_face_pose(T_face_hand, square)))
        groups.append(boxes.setdefault(tuple(sorted(np.round(dims * 1e6))), len(boxes)))
    if not X:
        raise ValueError("demos holds no usable (successful) demonstration")
    return np.asarray(X), np.asarray(Y), np.asarray(groups)


def _check_x(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[None]
    if X.ndim != 2 or X.shape[1] != 3 or not np.isfinite(X).all():
        raise ValueError(f"X must be finite (n, 3) box dimensions in mm, got shape {X.shape}")
    return X


class ExpertTree:
    """DecisionTreeRegressor(max_depth=8) from face-frame box dimensions to the 6-D hand pose."""

    def __init__(self, *, max_depth: int = 8, min_samples_leaf: int = 1, random_state: int = 0):
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.random_state = random_state

    def fit(self, X: np.ndarray, Y: np.ndarray) -> ExpertTree:
        X = _check_x(X)
        Y = np.asarray(Y, dtype=float)
        if Y.shape != (len(X), 6) or not np.isfinite(Y).all():
            raise ValueError(f"Y must be finite (n, 6) matching X, got {Y.shape}")
        if not (isinstance(self.max_depth, int) and self.max_depth >= 1):
            raise ValueError(f"max_depth must be an int >= 1, got {self.max_depth!r}")
        model = DecisionTreeRegressor(
            max_depth=self.max_depth, min_samples_leaf=self.min_samples_leaf,
            random_state=self.random_state,
        ).fit(X, Y)
        t = model.tree_
        self.children_left_ = t.children_left.astype(np.int64)
        self.children_right_ = t.children_right.astype(np.int64)
        self.feature_ = t.feature.astype(np.int64)
        self.threshold_ = t.threshold.astype(np.float64)
        self.value_ = t.value[:, :, 0].astype(np.float64)
        self.depth_ = int(model.get_depth())
        self.n_train_ = len(X)
        self.model_ = model
        return self

    def fit_demonstrations(self, demos: list[Demonstration]) -> ExpertTree:
        X, Y, _ = training_set(demos)
        return self.fit(X, Y)

    def _check_fitted(self) -> None:
        if not hasattr(self, "value_"):
            raise NotFittedError("ExpertTree is not fitted: call fit() or load()")

    def predict(self, X: np.ndarray) -> np.ndarray:
        """6-D poses (n, 6) for box dimensions X (n, 3) in mm, by walking the tree arrays."""
        self._check_fitted()
        X = _check_x(X).astype(np.float32).astype(np.float64)
        node = np.zeros(len(X), dtype=np.int64)
        rows = np.arange(len(X))
        for _ in range(self.depth_ + 1):
            internal = self.children_left_[node] >= 0
            if not internal.any():
                break
            go_left = X[rows, np.maximum(self.feature_[node], 0)] <= self.threshold_[node]
            nxt = np.where(go_left, self.children_left_[node], self.children_right_[node])
            node = np.where(internal, nxt, node)
        return self.value_[node].copy()

    def save(self, path: str | Path) -> None:
        self._check_fitted()
        meta = {"max_depth": self.max_depth, "min_samples_leaf": self.min_samples_leaf,
                "random_state": self.random_state, "depth": self.depth_, "n_train": self.n_train_}
        np.savez(
            path, children_left=self.children_left_, children_right=self.children_right_,
            feature=self.feature_, threshold=self.threshold_, value=self.value_,
            meta=np.array(json.dumps(meta)),
        )

    @classmethod
    def load(cls, path: str | Path) -> ExpertTree:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            self = cls(max_depth=meta["max_depth"], min_samples_leaf=meta["min_samples_leaf"],
                       random_state=meta["random_state"])
            self.children_left_ = z["children_left"].astype(np.int64)
            self.children_right_ = z["children_right"].astype(np.int64)
            self.feature_ = z["feature"].astype(np.int64)
            self.threshold_ = z["threshold"].astype(np.float64)
            self.value_ = z["value"].astype(np.float64)
        n = len(self.value_)
        shapes_ok = all(len(a) == n for a in (self.children_left_, self.children_right_,
                                              self.feature_, self.threshold_))
        if not shapes_ok or self.value_.shape[1:] != (6,):
            raise ValueError(f"{path}: inconsistent tree arrays")
        self.depth_ = int(meta["depth"])
        self.n_train_ = int(meta["n_train"])
        return self


def holdout_mse(
    demos: list[Demonstration], *, test_fraction: float = 0.25, seed: int = 0, max_depth: int = 8
) -> dict:
    """Hold-out validation as in Sec. II-B, holding out whole boxes (unseen dimensions).

    Returns MSEs of the tree and of a constant (training-mean) predictor: `mse_6d` over the six
    outputs as the paper pools them (mm^2 and rad^2 mixed), and per part.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    X, Y, groups = training_set(demos)
    rng = np.random.default_rng(seed)
    ids = np.unique(groups)
    n_test = max(1, round(test_fraction * len(ids)))
    test_ids = rng.choice(ids, size=n_test, replace=False)
    test = np.isin(groups, test_ids)
    if test.all():
        raise ValueError("hold-out split left no training data")
    tree = ExpertTree(max_depth=max_depth).fit(X[~test], Y[~test])
    err = tree.predict(X[test]) - Y[test]
    base = Y[~test].mean(axis=0) - Y[test]
    return {
        "mse_6d": float(np.mean(err**2)),
        "mse_position_mm2": float(np.mean(err[:, :3] ** 2)),
        "mse_rotation_rad2": float(np.mean(err[:, 3:] ** 2)),
        "baseline_mse_6d": float(np.mean(base**2)),
        "baseline_mse_position_mm2": float(np.mean(base[:, :3] ** 2)),
        "baseline_mse_rotation_rad2": float(np.mean(base[:, 3:] ** 2)),
        "n_train": int((~test).sum()),
        "n_test": int(test.sum()),
        "n_test_boxes": int(n_test),
    }
