"""Geometric baseline (paper 000 V.A) on hand-computed cases."""

import math

import numpy as np
import pytest

from regrasp_cell.regrasp import GeometricModel

M = GeometricModel(c_mm=30.0, w_mm=50.0, g_mm=10.0)


def test_q_both_theta_branches():
    s = np.array([[0.0, 2.0, 0.0], [0.0, 2.0, math.pi / 6], [0.0, 2.0, -math.pi / 6]])
    # theta = +-pi/6: w/2 (+-(1/2) -+ sqrt(3)/2 +- 1) = +-25 (3/2 - sqrt(3)/2) = +-15.849 mm
    off = 25.0 * (1.5 - math.sqrt(3) / 2)
    np.testing.assert_allclose(M.q(s), [32.0, 32.0 + off, 32.0 - off], rtol=1e-12)


def test_grasp_rule_is_inclusive_at_g():
    s = np.array([[0.0, 0.0, 0.0]] * 4)
    a = np.array([[40.0, 20, 0], [20.0, 20, 0], [40.0001, 20, 0], [19.9, 20, 0]])
    np.testing.assert_array_equal(M.predict_grasped(s, a), [True, True, False, False])
    np.testing.assert_array_equal(M.predict_proba(s, a), [1.0, 1.0, 0.0, 0.0])


def test_final_pose_formula_and_gamma():
    q = np.array([30.0, 30.0, 30.0, 30.0])
    a = np.array([[25.0, 35.0, 0.0], [25.0, 35.0, math.pi / 2],
                  [25.0, 35.0, math.pi / 3], [25.0, 35.0, math.pi / 4]])
    out = M.s_next_from_q(q, a)
    # alpha = 0: (q - d, -(z - w/2), 0); alpha = pi/2: (z - w/2, q - d, 0)
    np.testing.assert_allclose(out[0], [5.0, -10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(out[1], [10.0, 5.0, 0.0], atol=1e-12)
    c, s_ = math.cos(math.pi / 3), math.sin(math.pi / 3)
    np.testing.assert_allclose(out[2], [5 * c + 10 * s_, 5 * s_ - 10 * c, -math.pi / 6],
                               atol=1e-12)
    assert out[3, 2] == pytest.approx(math.pi / 4)


def test_in_hand_prediction_composes_q_and_pose():
    s = np.array([[1.0, -3.0, 0.2]])
    a = np.array([[20.0, 30.0, 0.3]])
    np.testing.assert_allclose(M.predict_s_next(s, a), M.s_next_from_q(M.q(s), a))


def test_bad_inputs():
    with pytest.raises(ValueError, match="s: non-finite"):
        M.q([[0.0, np.nan, 0.0]])
    with pytest.raises(ValueError, match="q_mm: expected 2"):
        M.grasped_from_q([1.0, 2.0, 3.0], np.zeros((2, 3)))
    with pytest.raises(ValueError, match="g_mm"):
        GeometricModel(c_mm=1.0, g_mm=float("nan")).q([[0.0, 0.0, 0.0]])
