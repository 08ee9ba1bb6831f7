"""The planner's model protocol: the factorised KDE queries against the models' own."""

import math

import numpy as np
import pytest
from scipy import stats

from regrasp_cell.regrasp import ConditionalKDE, KDEBayesClassifier, NotFittedError
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.synthetic import make_regrasp_data
from regrasp_cell.regrasp.transition import (
    LearnedTransition,
    SimulatorTransition,
    classifier_grid,
    conditional_grid_sample,
    draw_rows,
)


@pytest.fixture(scope="module")
def data():
    return make_regrasp_data(600, seed=5)


def _queries(seed):
    rng = np.random.default_rng(seed)
    s = np.column_stack([rng.normal(0, 3, 7), rng.normal(0, 4, 7),
                         rng.uniform(-math.pi / 4, math.pi / 4, 7)])
    a = np.column_stack([rng.uniform(0, 40, 5), rng.uniform(10, 40, 5),
                         rng.uniform(0, math.pi / 2, 5)])
    return s, a


@pytest.mark.parametrize("per_coordinate", [False, True])
def test_classifier_grid_equals_predict_proba(data, per_coordinate):
    bw = np.array([[4.0, 6.0, 3.0, 7.0, 5.0, 9.0], [5.0, 3.0, 4.0, 6.0, 8.0, 4.0]])
    model = KDEBayesClassifier(per_coordinate=per_coordinate,
                               bandwidth=bw if per_coordinate else bw[:, :2]).fit(
        data.s, data.a, data.grasped)
    s, a = _queries(1)
    grid = classifier_grid(model, s, a)
    reference = model.predict_proba(np.repeat(s, 5, axis=0), np.tile(a, (7, 1))).reshape(7, 5)
    assert reference.std() > 0.05
    np.testing.assert_allclose(grid, reference, rtol=1e-9, atol=1e-12)


def test_classifier_grid_falls_back_where_the_sums_underflow(data):
    model = KDEBayesClassifier(bandwidth=[0.05, 0.05]).fit(data.s, data.a, data.grasped)
    s = np.array([[0.0, 0.0, 0.0]])
    a = np.array([[20.0, 20.0, 0.5]])
    grid = classifier_grid(model, s, a)
    assert np.isfinite(grid).all()
    np.testing.assert_allclose(grid, model.predict_proba(s, a)[:, None])


def test_draw_rows_draws_in_proportion_to_the_weights():
    rng = np.random.default_rng(0)
    w = rng.uniform(size=(3, 70)) ** 4
    w[1, 40:] = 0.0
    n = 60000
    rows = np.repeat(w, n, axis=0)
    idx = draw_rows(rows, rows.sum(axis=1), rng).reshape(3, n)
    for r in range(3):
        freq = np.bincount(idx[r], minlength=70) / n
        np.testing.assert_allclose(freq, w[r] / w[r].sum(), atol=0.006)
    assert idx[1].max() < 40


def test_conditional_grid_sample_has_the_models_distribution(data):
    g = data.grasped
    model = ConditionalKDE(bandwidth=[3.0, 4.0, 5.0]).fit(data.s[g], data.a[g],
                                                           data.s_next[g])
    s = np.array([[1.0, -2.0, 0.2]])
    a = np.array([[22.0, 30.0, 0.9]])
    n = 3000
    ours = conditional_grid_sample(model, np.repeat(s, n, axis=0), a,
                                   np.random.default_rng(1))[:, 0]
    theirs = model.sample(s, a, n, np.random.default_rng(2))
    for j in range(2):
        assert stats.ks_2samp(ours[:, j], theirs[:, j]).pvalue > 1e-3
    assert np.all(np.abs(ours[:, 2]) <= math.pi / 4)
    np.testing.assert_allclose(ours[:, :2].mean(axis=0), model.mean(s, a)[0, :2], atol=0.5)


def test_learned_transition_needs_the_in_hand_models():
    with pytest.raises(NotFittedError, match=r"^models:"):
        LearnedTransition(RegraspModels())


class ScriptedReplayer:
    """Answers like SimulatorBaseline.predict: held when d > 20, s' NaN when dropped."""

    def predict(self, condition, s, a):
        held = a[:, 0] > 20.0
        s_next = np.where(held[:, None], s + np.array([1.0, 1.0, 0.05]), np.nan)
        return held.astype(float), s_next


def test_simulator_transition_pairs_every_state_with_every_action():
    s = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.1]])
    a = np.array([[10.0, 20.0, 0.0], [30.0, 20.0, 0.0], [40.0, 20.0, 0.0]])
    p, s_next = SimulatorTransition(ScriptedReplayer()).transition(
        s, a, np.random.default_rng(0))
    np.testing.assert_array_equal(p, [[0, 1, 1], [0, 1, 1]])
    np.testing.assert_allclose(s_next[1, 2], [2.0, 2.0, 0.15])
    np.testing.assert_allclose(s_next[1, 0], s[1])
