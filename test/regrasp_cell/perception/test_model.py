"""Object models: sampling, normals, save/load."""

import numpy as np
import pytest

from regrasp_cell.perception.model import ObjectModel
from regrasp_cell.perception.segmentation import robust_diameter


def test_cube_model_samples_lie_on_the_faces_with_outward_normals():
    m = ObjectModel.cube(0.05, n_points=2000)
    assert m.points.shape == (2000, 3) and len(m.symmetry) == 24
    # every point is on a face: its largest |coordinate| is the half side
    assert np.allclose(np.abs(m.points).max(axis=1), 0.025, atol=1e-9)
    # outward normal: along the axis of that coordinate, same sign
    k = np.argmax(np.abs(m.points), axis=1)
    expect = np.zeros_like(m.points)
    expect[np.arange(len(k)), k] = np.sign(m.points[np.arange(len(k)), k])
    assert np.allclose(m.normals, expect, atol=1e-9)
    assert m.diameter_m == pytest.approx(0.05 * np.sqrt(3), rel=0.02)


def test_save_load_round_trip(tmp_path):
    m = ObjectModel.cube(0.04, n_points=500)
    m.save(tmp_path / "cube.npz")
    back = ObjectModel.load(tmp_path / "cube.npz")
    assert np.array_equal(back.points, m.points) and np.array_equal(back.normals, m.normals)
    assert np.array_equal(back.symmetry.rotations, m.symmetry.rotations)
    assert back.name == "cube" and back.symmetry.name == "cube"


def test_bad_model_input():
    with pytest.raises(ValueError, match="normals"):
        ObjectModel(np.zeros((10, 3)), np.zeros((9, 3)))
    with pytest.raises(ValueError, match="size_m"):
        ObjectModel.cube(-1.0)


def test_robust_diameter_against_brute_force():
    from scipy.spatial.distance import pdist
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.02, 0.02, (800, 3)) * [2.0, 1.0, 0.5]
    pts = Rotation.random(random_state=rng).apply(pts)
    assert robust_diameter(pts, keep=100.0) == pytest.approx(pdist(pts).max(), rel=1e-12)
    # an outlier does not count with the default trimming
    with_outlier = np.vstack([pts, [[1.0, 1.0, 1.0]]])
    assert robust_diameter(with_outlier) <= pdist(pts).max() + 1e-12
    flat = np.column_stack([rng.uniform(0, 0.03, 100), rng.uniform(0, 0.04, 100), np.zeros(100)])
    assert robust_diameter(flat, keep=100.0) == pytest.approx(pdist(flat).max(), rel=1e-12)
