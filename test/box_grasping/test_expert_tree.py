"""The decision tree regressor from box dimensions to hand pose (Sec. II-B)."""

import numpy as np
import pytest
from sklearn.tree import DecisionTreeRegressor

from box_grasping.candidates import face_frame
from box_grasping.demonstrations import Demonstration, synthetic_demonstrations
from box_grasping.errors import NotFittedError
from box_grasping.expert_tree import ExpertTree, holdout_mse, training_set


@pytest.fixture(scope="module")
def demos():
    return synthetic_demonstrations(np.random.default_rng(0))


def test_training_set_folds_the_180_degree_symmetry(demos):
    d = demos[0]
    T_face = face_frame(np.asarray(d.box_dims_m), d.face, d.side)
    G = np.eye(4)
    G[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    turned = T_face @ G @ np.linalg.inv(T_face) @ d.T
    d2 = Demonstration(d.box_dims_m, d.face, d.side, turned, True, d.source)
    X, Y, _ = training_set([d, d2])
    np.testing.assert_allclose(Y[0], Y[1], atol=1e-9)
    np.testing.assert_allclose(X[0], X[1])
    X, Y, groups = training_set(demos)
    assert X.shape == (648, 3) and Y.shape == (648, 6) and len(np.unique(groups)) == 56
    assert np.abs(Y[:, 3:]).max() < np.pi / 2  # canonical rotations stay far from the wrap


def test_predictions_equal_sklearn_and_survive_npz(demos, tmp_path):
    X, Y, _ = training_set(demos)
    tree = ExpertTree().fit(X, Y)
    ref = DecisionTreeRegressor(max_depth=8, random_state=0).fit(X, Y)
    Xq = np.random.default_rng(1).uniform(10, 100, (500, 3))
    np.testing.assert_array_equal(tree.predict(Xq), ref.predict(Xq))
    np.testing.assert_array_equal(tree.predict(X), ref.predict(X))
    assert tree.depth_ <= 8
    path = tmp_path / "tree.npz"
    tree.save(path)
    back = ExpertTree.load(path)
    np.testing.assert_array_equal(back.predict(Xq), ref.predict(Xq))
    assert not hasattr(back, "model_")


def test_holdout_mse_beats_constant_predictor(demos):
    r = holdout_mse(demos, test_fraction=0.25, seed=0)
    assert r["n_test"] > 0 and r["n_train"] + r["n_test"] == 648
    assert r["mse_6d"] < 0.5 * r["baseline_mse_6d"]
    # noise in the synthetic operator: 2 mm per axis, 0.03 rad per axis
    assert r["mse_position_mm2"] < 3 * 2.0**2
    assert r["mse_rotation_rad2"] < 3 * 0.03**2


def test_errors():
    with pytest.raises(NotFittedError):
        ExpertTree().predict(np.ones((1, 3)))
    with pytest.raises(ValueError, match="X must"):
        ExpertTree().fit(np.ones((5, 2)), np.ones((5, 6)))
    with pytest.raises(ValueError, match="Y must"):
        ExpertTree().fit(np.ones((5, 3)), np.ones((5, 5)))
    with pytest.raises(ValueError, match="demonstration"):
        training_set([])
