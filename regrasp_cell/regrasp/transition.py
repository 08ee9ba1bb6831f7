"""One small model protocol for regrasp planning, and its three implementations (paper 000).

A planner needs, for a set of in-hand states and a set of actions, P(grasped | s, a) and one
draw of s' ~ P(s' | s, a, grasped) for every pair.  The data-driven models (III.B, III.C), the
geometric model (V.A) and the simulator baseline (V.B) answer it; the last two are
deterministic (probability 0 or 1, one s').  States are s = (x_mm, y_mm, theta_rad) with theta
folded into [-pi/4, pi/4) by the cube's quarter-turn symmetry; actions a = (d_mm, z_mm,
alpha_rad).

The data-driven answer uses that both kernel estimates factorise into a state part and an
action part: sum_j K_s(s, s_j) K_a(a, a_j) over n states and m actions is one (n x N) @ (N x m)
matrix product of the two kernel matrices instead of n m N kernel evaluations (the models'
own queries take one row per pair; a plan asks for thousands of pairs).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from scipy.special import expit

from regrasp_cell.perception.state import fold_theta

from .classifier import KDEBayesClassifier
from .conditional import ConditionalKDE
from .dataset import IN_HAND
from .errors import NotFittedError, as_matrix
from .geometric import GeometricModel
from .kernels import KernelGroup, column_slices, log_norm, sqdist
from .models import RegraspModels

STATE_DIM = 3
ACTION_DIM = 3
THETA = 2
"""Column of theta in a state row."""


class TransitionModel(Protocol):
    """P(grasped | s, a) and one draw of P(s' | s, a, grasped) for every (state, action) pair."""

    def transition(self, s: np.ndarray, a: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(p_grasped (n, m), s_next (n, m, 3)) for states s (n, 3) and actions a (m, 3);
        s_next is any finite state where p_grasped is 0."""
        ...


def fold_states(s: np.ndarray) -> np.ndarray:
    """States with theta folded into the models' range [-pi/4, pi/4)."""
    out = np.array(s, dtype=np.float64, copy=True)
    out[..., THETA] = fold_theta(out[..., THETA])
    return out


def _inputs(s: object, a: object) -> tuple[np.ndarray, np.ndarray]:
    return fold_states(as_matrix("s", s, STATE_DIM)), as_matrix("a", a, ACTION_DIM)


def _pairs(S: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (state, action) pair as rows, state-major."""
    return np.repeat(S, A.shape[0], axis=0), np.tile(A, (S.shape[0], 1))


def _log_factors(groups: Sequence[KernelGroup], h: np.ndarray, X: np.ndarray, S: np.ndarray,
                 A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The state and action parts of -sum_g D_g / (2 h_g^2) against the training rows X
    (columns s then a): shapes (n, N) and (m, N)."""
    log_s = np.zeros((S.shape[0], X.shape[0]))
    log_a = np.zeros((A.shape[0], X.shape[0]))
    for group, cols, hg in zip(groups, column_slices(groups), h, strict=True):
        if cols.stop <= STATE_DIM:
            log_s -= sqdist(group, S[:, cols], X[:, cols]) / (2.0 * hg * hg)
        elif cols.start >= STATE_DIM:
            shifted = slice(cols.start - STATE_DIM, cols.stop - STATE_DIM)
            log_a -= sqdist(group, A[:, shifted], X[:, cols]) / (2.0 * hg * hg)
        else:
            raise ValueError(f"groups: kernel group {group.name} mixes state and action "
                             f"coordinates; its kernel does not factorise")
    return log_s, log_a


def _scaled_exp(log_k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """exp(log_k - row max) and the row max, so that products of the two stay in range."""
    top = log_k.max(axis=1, keepdims=True)
    return np.exp(log_k - top), top[:, 0]


def classifier_grid(model: KDEBayesClassifier, S: np.ndarray, A: np.ndarray) -> np.ndarray:
    """P(grasped | s, a) of III.B for every (state, action) pair, shape (n, m).  Pairs where
    both class sums underflow are answered by the model's own predict_proba."""
    log_density = []
    for k in range(2):
        h = model.bandwidth_[k]
        log_s, log_a = _log_factors(model.groups_, h, model.X_[k], S, A)
        ks, top_s = _scaled_exp(log_s)
        ka, top_a = _scaled_exp(log_a)
        with np.errstate(divide="ignore"):
            total = np.log(ks @ ka.T) + top_s[:, None] + top_a[None, :]
        lnorm = sum(log_norm(g, hg)[0] for g, hg in zip(model.groups_, h, strict=True))
        log_density.append(total - np.log(model.X_[k].shape[0]) - lnorm
                           + np.log(model.priors_[k]))
    with np.errstate(invalid="ignore"):
        p = expit(log_density[1] - log_density[0])
    bad = ~np.isfinite(p)
    if bad.any():
        rows, cols = np.nonzero(bad)
        p[rows, cols] = model.predict_proba(S[rows], A[cols])
    return p


DRAW_BLOCK = 32
"""Columns per block of draw_rows' two-stage inverse-CDF draw."""


def draw_rows(w: np.ndarray, total: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One column index per row of the non-negative weights w (n, N), drawn with probability
    w / total (total: the row sums, positive).

    numpy's cumsum costs ~10 ns an element and a plan draws over millions; a block's sum is
    cheap, so this draws a block by the cumulative block sums, then a column within it."""
    n, N = w.shape
    n_blocks = -(-N // DRAW_BLOCK)
    blocks = np.zeros((n, n_blocks * DRAW_BLOCK))
    blocks[:, :N] = w
    blocks = blocks.reshape(n, n_blocks, DRAW_BLOCK)
    block_sum = blocks.sum(axis=2)
    block_cdf = np.cumsum(block_sum, axis=1)
    u = rng.uniform(size=n) * total
    row = np.arange(n)
    k = np.minimum((block_cdf < u[:, None]).sum(axis=1), n_blocks - 1)
    inner_cdf = np.cumsum(blocks[row, k], axis=1)
    rest = u - (block_cdf[row, k] - block_sum[row, k])
    j = np.minimum((inner_cdf < rest[:, None]).sum(axis=1), DRAW_BLOCK - 1)
    return np.minimum(k * DRAW_BLOCK + j, N - 1)


def conditional_grid_sample(model: ConditionalKDE, S: np.ndarray, A: np.ndarray,
                            rng: np.random.Generator) -> np.ndarray:
    """One draw of s' from III.C's mixture for every (state, action) pair, shape (n, m, 3):
    a training trial picked by its weight K_s(s, s_i) K_a(a, a_i), then a draw from its kernel
    on s' (ConditionalKDE.sample's two stages; it draws for one pair at a time)."""
    log_s, log_a = _log_factors(model.x_groups_, model.bandwidth_[len(model.y_groups_):],
                                model.X_, S, A)
    ks, _ = _scaled_exp(log_s)
    ka, _ = _scaled_exp(log_a)
    w = (ks[:, None, :] * ka[None, :, :]).reshape(-1, model.X_.shape[0])
    total = w.sum(axis=1)
    empty = total <= 0.0
    if empty.any():
        Sp, Ap = _pairs(S, A)
        w[empty] = model.weights(Sp[empty], Ap[empty])
        total[empty] = w[empty].sum(axis=1)
    idx = draw_rows(w, total, rng)
    out = model.Y_[idx].copy()
    column = 0
    for group, h in zip(model.y_groups_, model.bandwidth_[: len(model.y_groups_)],
                        strict=True):
        for coord in group.coords:
            if coord.kind == "angular":
                out[:, column] = rng.vonmises(out[:, column], coord.scale**2 / h**2)
            else:
                out[:, column] += rng.normal(0.0, h / coord.scale, size=out.shape[0])
            column += 1
    return fold_states(out).reshape(S.shape[0], A.shape[0], STATE_DIM)


class LearnedTransition:
    """The data-driven models: in-hand P(grasped | s, a) (III.B) and P(s' | s, a) (III.C)."""

    def __init__(self, models: RegraspModels) -> None:
        if models.in_hand is None:
            raise NotFittedError("models: " + models.not_fitted.get(
                "in_hand", "no fitted in-hand classifier"))
        self.classifier = models.in_hand
        self.conditional = models.conditional_for(IN_HAND)

    def transition(self, s: np.ndarray, a: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        S, A = _inputs(s, a)
        return (classifier_grid(self.classifier, S, A),
                conditional_grid_sample(self.conditional, S, A, rng))


class GeometricTransition:
    """V.A's rule: grasped iff |d - q(s)| <= g, s' from q and a (deterministic)."""

    def __init__(self, model: GeometricModel) -> None:
        self.model = model

    def transition(self, s: np.ndarray, a: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        S, A = _inputs(s, a)
        Sp, Ap = _pairs(S, A)
        shape = (S.shape[0], A.shape[0])
        return (self.model.predict_proba(Sp, Ap).reshape(shape),
                fold_states(self.model.predict_s_next(Sp, Ap)).reshape(*shape, STATE_DIM))


class Replayer(Protocol):
    """What SimulatorTransition needs of `simulator_baseline.SimulatorBaseline` (which builds a
    pybullet world; the planner does not import it)."""

    def predict(self, condition: int, s: np.ndarray,
                a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ...


class SimulatorTransition:
    """V.B's nominal simulator: one replay per pair (grasped 0/1 and s'), about a second each."""

    def __init__(self, baseline: Replayer) -> None:
        self.baseline = baseline

    def transition(self, s: np.ndarray, a: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        S, A = _inputs(s, a)
        Sp, Ap = _pairs(S, A)
        grasped, s_next = self.baseline.predict(IN_HAND, Sp, Ap)
        dropped = ~np.all(np.isfinite(s_next), axis=1)
        s_next[dropped] = Sp[dropped]
        shape = (S.shape[0], A.shape[0])
        return grasped.reshape(shape), fold_states(s_next).reshape(*shape, STATE_DIM)
