"""The nominal-simulator baseline (paper 000, V.B) replays trials in the cell's geometry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.state import regrasp_state
from regrasp_cell.regrasp.dataset import PLATFORM
from regrasp_cell.regrasp.geometric import GeometricModel
from regrasp_cell.regrasp.simulator_baseline import SimulatorBaseline, hand_cube_pose


@pytest.mark.parametrize("s", [(0.0, 0.0, 0.0), (3.0, -2.0, 0.4), (-5.0, 4.0, -0.7)])
def test_cube_pose_in_hand_inverts_the_state(s) -> None:
    T_world_hand = np.eye(4)
    T_world_hand[:3, :3] = Rotation.from_euler("xz", [180, 35], degrees=True).as_matrix()
    T_world_hand[:3, 3] = [0.5, 0.1, 0.3]
    state = regrasp_state(T_world_hand, T_world_hand @ hand_cube_pose(np.array(s)))
    np.testing.assert_allclose(state.as_array(), s, atol=1e-9)
    assert state.in_plane


@pytest.fixture(scope="module")
def baseline():
    sim = SimulatorBaseline()
    yield sim
    sim.close()


@pytest.mark.parametrize("d_mm", [20.0, 30.0, 40.0])
def test_top_down_regrasps_agree_with_the_geometric_model(baseline, d_mm: float) -> None:
    # s = 0 placed from d = c = 30 mm lands flat with its centre q = 30 mm from the edge (V.A);
    # a top-down grasp (alpha = 0) at z = 20 mm gives s' = (q - d, -(z - w/2), 0)
    geometric = GeometricModel(c_mm=30.0, w_mm=50.0, g_mm=15.0)
    a = np.array([d_mm, 20.0, 0.0])
    expected = geometric.predict_s_next(np.zeros((1, 3)), a[None])[0]
    grasped, s_next = baseline.replay(np.zeros(3), a)
    assert grasped
    np.testing.assert_allclose(s_next[:2], expected[:2], atol=3.0)
    assert abs(s_next[2] - expected[2]) < 0.1


def test_a_grasp_beside_the_cube_misses(baseline) -> None:
    grasped, s_next = baseline.replay(np.zeros(3), np.array([95.0, 25.0, 0.0]))
    assert not grasped and np.all(np.isnan(s_next))
    with pytest.raises(ValueError, match="condition"):
        baseline.predict(7, np.zeros((1, 3)), np.zeros((1, 3)))


@pytest.mark.parametrize("q_mm", [30.0, 45.0])
def test_platform_picks_agree_with_the_geometric_model(baseline, q_mm: float) -> None:
    # a cube lying flat q mm from the edge, picked top-down at d = q + 5 mm, z = 20 mm:
    # grasped, with s' = (q - d, -(z - w/2), 0) as V.A predicts
    geometric = GeometricModel(c_mm=30.0, w_mm=50.0, g_mm=15.0)
    s = np.array([q_mm, 10.0, 0.0])
    a = np.array([q_mm + 5.0, 20.0, 0.0])
    grasped, s_next = baseline.predict(PLATFORM, s[None], a[None])
    assert grasped[0] == 1.0
    expected = geometric.s_next_from_q(np.array([q_mm]), a[None])[0]
    np.testing.assert_allclose(s_next[0, :2], expected[:2], atol=3.0)


def test_a_platform_pick_beside_the_cube_misses(baseline) -> None:
    grasped, s_next = baseline.predict(PLATFORM, np.array([[30.0, 0.0, 0.0]]),
                                       np.array([[95.0, 25.0, 0.0]]))
    assert grasped[0] == 0.0 and np.all(np.isnan(s_next))
