"""Shared hand geometry: the pose helpers (m) and point counting inside the boxes approximating
the hand (Alg. 3, CheckCollisions)."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.geometry import (
    HandCollisionChecker,
    HandModel,
    count_points_in_hand,
    lifted,
    retreat,
    top_down_hand,
)
from regrasp_cell.regrasp.task import MM, hand_pose, platform_edge
from regrasp_cell.sim.scene import SceneConfig


def pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_hand_made_points():
    hand = HandModel.panda()
    T = pose(Rotation.from_euler("x", np.pi).as_matrix(), [0.1, 0.2, 0.3])  # approach down
    local = np.array([
        [0.0, 0.0, 0.0],        # TCP, between the jaws: free
        [0.0, 0.03, -0.02],     # between the jaws: free
        [0.0, 0.0, -0.07],      # palm
        [0.0, 0.049, -0.02],    # +y finger at 80 mm opening
        [0.0, -0.049, 0.005],   # -y finger near its tip
        [0.0, 0.0, 0.05],       # beyond the fingertips: free
        [0.0, 0.12, -0.07],     # beside the palm: free
    ])
    world = local @ T[:3, :3].T + T[:3, 3]
    for counter in (lambda p, P: count_points_in_hand(p, P, hand),
                    lambda p, P: HandCollisionChecker(p, hand).count(P)):
        assert counter(world, T[None]).tolist() == [3]
        for i, want in enumerate([0, 0, 1, 1, 1, 0, 0]):
            assert counter(world[i:i + 1], T[None]).tolist() == [want]


def test_checker_matches_brute_force_and_direct_geometry():
    rng = np.random.default_rng(0)
    hand = HandModel.panda()
    pts = rng.uniform(-0.15, 0.15, (4000, 3))
    poses = np.stack([pose(Rotation.random(random_state=rng).as_matrix(),
                           rng.uniform(-0.05, 0.05, 3)) for _ in range(30)])
    fast = HandCollisionChecker(pts, hand).count(poses)
    brute = count_points_in_hand(pts, poses, hand)
    np.testing.assert_array_equal(fast, brute)
    direct = []
    for T in poses:
        local = (pts - T[:3, 3]) @ T[:3, :3]
        inside = np.zeros(len(pts), bool)
        for c, e in zip(hand.centers, hand.extents, strict=True):
            inside |= ((local >= c - e / 2) & (local <= c + e / 2)).all(axis=1)
        direct.append(inside.sum())
    np.testing.assert_array_equal(brute, direct)
    assert brute.max() > 0
    for cap in (0, 5, 50):
        capped = HandCollisionChecker(pts, hand).count(poses, cap=cap)
        np.testing.assert_array_equal(capped > cap, brute > cap)
        np.testing.assert_array_equal(capped[brute <= cap], brute[brute <= cap])
        assert np.all(capped <= brute)  # above the cap: a lower bound


def test_single_box_and_validation():
    hand = HandModel.single_box(extent_m=(0.1, 0.1, 0.1), offset_m=0.1)
    pts = np.array([[0, 0, -0.1], [0, 0, -0.04], [0, 0, -0.16]])
    assert count_points_in_hand(pts, np.eye(4), hand).tolist() == [1]
    assert HandCollisionChecker(np.zeros((0, 3)), hand).count(np.eye(4)).tolist() == [0]
    with pytest.raises(ValueError, match="T_world_hand"):
        count_points_in_hand(pts, np.eye(3), hand)
    with pytest.raises(ValueError, match="extents"):
        HandModel(np.zeros((1, 3)), np.array([[0.1, -0.1, 0.1]]))


def test_top_down_hand_is_the_yawed_downward_hand() -> None:
    for yaw in (0.0, 0.7, -2.5):
        T = top_down_hand([0.4, -0.1, 0.3], yaw)
        c, s = np.cos(yaw), np.sin(yaw)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        np.testing.assert_allclose(T[:3, :3], Rz @ np.diag([1.0, -1.0, -1.0]), atol=1e-15)
        np.testing.assert_allclose(T[:3, 3], [0.4, -0.1, 0.3])
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_retreat_and_lift_of_a_regrasp_hand_pose() -> None:
    """The regrasp cell's call: its mm parameters converted at the call site."""
    edge = platform_edge(SceneConfig())
    T = hand_pose(edge, [20.0, 40.0, math.pi / 2])
    np.testing.assert_allclose(retreat(T, 50.0 * MM)[:3, 3] - T[:3, 3], 0.05 * -T[:3, 2],
                               atol=1e-12)
    np.testing.assert_allclose(lifted(T, 80.0 * MM)[:3, 3] - T[:3, 3], [0, 0, 0.08], atol=1e-12)
    np.testing.assert_allclose(retreat(T, 50.0 * MM)[:3, :3], T[:3, :3])


def test_retreat_and_lift_of_a_top_down_grasp() -> None:
    T = top_down_hand([0.5, 0.0, 0.1])
    assert retreat(T, 0.08)[:3, 3] == pytest.approx([0.5, 0.0, 0.18])
    assert lifted(T, 0.15)[:3, 3] == pytest.approx([0.5, 0.0, 0.25])
