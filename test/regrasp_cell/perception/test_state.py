"""Regrasp state s = (x, y, theta) in the hand frame against hand-built cases."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.state import fold_theta, regrasp_state
from regrasp_cell.perception.symmetry import SymmetryGroup


def _pose(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def test_fold_theta_against_brute_force():
    rng = np.random.default_rng(0)
    for a in rng.uniform(-10, 10, 200):
        cands = a + np.arange(-10, 11) * np.pi / 2
        inside = cands[(cands >= -np.pi / 4) & (cands < np.pi / 4)]
        assert len(inside) == 1
        assert fold_theta(a) == pytest.approx(inside[0], abs=1e-12)
    assert fold_theta(np.pi / 2 + 0.1) == pytest.approx(0.1)
    assert np.allclose(fold_theta(np.array([0.0, np.pi])), [0.0, 0.0], atol=1e-12)


def test_hand_built_downward_hand():
    # hand at (0.1, 0.2, 0.3) pointing down: R = Rx(pi), closing axis = world -y;
    # state x = world x, state y = world z (up). The cube is 10 mm along +x and 10 mm below
    # the TCP, rotated 0.2 rad about world +y, which is -0.2 rad about the closing axis.
    T_wh = _pose(Rotation.from_euler("x", np.pi).as_matrix(), [0.1, 0.2, 0.3])
    T_wc = _pose(Rotation.from_euler("y", 0.2).as_matrix(), [0.11, 0.203, 0.29])
    s = regrasp_state(T_wh, T_wc)
    assert s.x_mm == pytest.approx(10.0)
    assert s.y_mm == pytest.approx(-10.0)
    assert s.theta_rad == pytest.approx(-0.2)
    assert s.offset_closing_mm == pytest.approx(-3.0)
    assert s.in_plane and s.tilt_rad == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(s.as_array(), [10.0, -10.0, -0.2])


def test_state_is_invariant_to_cube_symmetry_and_folds_theta():
    rng = np.random.default_rng(1)
    for _ in range(10):
        T_wh = _pose(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-1, 1, 3))
        x, y, theta = rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-np.pi, np.pi)
        T_hc = _pose(Rotation.from_euler("y", theta).as_matrix(), [x / 1e3, 0.0, -y / 1e3])
        for g in SymmetryGroup.cube().rotations:
            s = regrasp_state(T_wh, T_wh @ T_hc @ _pose(g, np.zeros(3)))
            assert s.x_mm == pytest.approx(x)
            assert s.y_mm == pytest.approx(y)
            assert np.cos(4 * (s.theta_rad - theta)) == pytest.approx(1.0)
            assert -np.pi / 4 <= s.theta_rad < np.pi / 4
            assert s.in_plane


def test_out_of_plane_grasp_is_reported():
    T_wh = np.eye(4)
    for tilt_deg, expect in ((5.0, True), (15.0, False), (40.0, False)):
        T_hc = _pose((Rotation.from_euler("x", tilt_deg, degrees=True)
                   * Rotation.from_euler("y", 0.3)).as_matrix(), np.zeros(3))
        s = regrasp_state(T_wh, T_hc, tilt_tolerance_rad=np.deg2rad(10))
        assert s.in_plane is expect
        assert np.rad2deg(s.tilt_rad) == pytest.approx(tilt_deg, abs=1e-6)


def test_bad_input():
    with pytest.raises(ValueError, match="T_world_hand"):
        regrasp_state(np.eye(3), np.eye(4))
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="T_world_cube"):
        regrasp_state(np.eye(4), bad)
