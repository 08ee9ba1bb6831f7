"""Regrasp task geometry: edge frame, action -> hand pose, place pose, platform state."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.state import fold_theta, regrasp_state
from regrasp_cell.regrasp.task import (
    ActionSpace,
    PlacePose,
    action_of_hand,
    hand_pose,
    on_platform,
    platform_edge,
    platform_roi,
    platform_state,
    queue_roi,
    sample_platform_pick,
    top_down_grasp,
)
from regrasp_cell.sim.scene import PlatformConfig, SceneConfig
from regrasp_cell.sim.world import SimWorld

W_MM = 50.0


def cube_on_edge(edge, q_mm: float, along_mm: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """A cube lying flat on the platform, centre q_mm from the edge (edge frame -> world)."""
    T_edge_cube = np.eye(4)
    T_edge_cube[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T_edge_cube[:3, 3] = np.array([q_mm, along_mm, W_MM / 2]) * 1e-3
    return edge.T_world_edge @ T_edge_cube


def test_edge_frame_of_the_default_scene_by_hand() -> None:
    edge = platform_edge(SceneConfig())
    # platform centre (0.55, 0.15), size (0.24, 0.16, 0.10), edge on the -y face
    np.testing.assert_allclose(edge.T_world_edge[:3, 3], [0.55, 0.07, 0.10], atol=1e-12)
    np.testing.assert_allclose(edge.T_world_edge[:3, 0], [0, 1, 0], atol=1e-12)  # into platform
    np.testing.assert_allclose(edge.T_world_edge[:3, 1], [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(edge.T_world_edge[:3, 2], [0, 0, 1], atol=1e-12)
    assert edge.length_m == pytest.approx(0.24) and edge.top_size_m == (0.16, 0.24)


@pytest.mark.parametrize("side", ["-x", "+x", "-y", "+y"])
def test_edge_frame_matches_the_simulated_worlds_edge(side: str) -> None:
    scene = SceneConfig(platform=PlatformConfig((0.5, 0.1), (0.2, 0.3, 0.08), side))
    edge = platform_edge(scene)
    # SimWorld.platform_edge only reads the config: the simulator's own definition of the edge
    a, b = SimWorld.platform_edge(SimpleNamespace(config=scene))
    np.testing.assert_allclose(edge.T_world_edge[:3, 3], 0.5 * (a + b), atol=1e-12)
    direction = (b - a) / np.linalg.norm(b - a)
    assert abs(direction @ edge.T_world_edge[:3, 1]) == pytest.approx(1.0)
    assert edge.length_m == pytest.approx(np.linalg.norm(b - a))
    # E x points into the platform: a point 1 cm along it lies over the platform's footprint
    inside = edge.to_world(np.array([0.01, 0.0, 0.0]))
    assert abs(inside[0] - 0.5) < 0.1 and abs(inside[1] - 0.1) < 0.15
    assert np.linalg.det(edge.T_world_edge[:3, :3]) == pytest.approx(1.0)


def test_vertical_action_hand_pose_by_hand() -> None:
    edge = platform_edge(SceneConfig())
    T = hand_pose(edge, [20.0, 40.0, 0.0])
    np.testing.assert_allclose(T[:3, 3], [0.55, 0.09, 0.14], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)  # approach straight down
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-12)  # state x: away from the edge
    np.testing.assert_allclose(T[:3, 1], [1, 0, 0], atol=1e-12)  # closing axis along the edge
    T2 = hand_pose(edge, [20.0, 40.0, 0.0], along_edge_mm=10.0)
    np.testing.assert_allclose(T2[:3, 3] - T[:3, 3], [-0.01, 0, 0], atol=1e-12)
    with pytest.raises(ValueError, match="a:"):
        hand_pose(edge, [1.0, np.nan, 0.0])


def test_regrasp_of_a_flat_cube_follows_the_papers_geometric_model() -> None:
    """Paper 000 V.A: x' = (q-d) cos a + (z-w/2) sin a, y' = (q-d) sin a - (z-w/2) cos a and
    theta' = gamma(alpha) for a cube lying flat, q from the edge; measured here with
    perception.state's definition of s."""
    rng = np.random.default_rng(11)
    edge = platform_edge(SceneConfig())
    space = ActionSpace()
    for _ in range(200):
        q = rng.uniform(5.0, 60.0)
        d, z, alpha = space.sample(rng)
        alpha = float(np.clip(alpha, 1e-3, math.pi / 2 - 1e-3))
        if abs(alpha - math.pi / 4) < 1e-3:
            continue
        T_hand = hand_pose(edge, [d, z, alpha], along_edge_mm=7.0)
        s = regrasp_state(T_hand, cube_on_edge(edge, q, along_mm=7.0))
        x_ref = (q - d) * math.cos(alpha) + (z - W_MM / 2) * math.sin(alpha)
        y_ref = (q - d) * math.sin(alpha) - (z - W_MM / 2) * math.cos(alpha)
        gamma = alpha if alpha <= math.pi / 4 else alpha - math.pi / 2
        assert s.x_mm == pytest.approx(x_ref, abs=1e-9)
        assert s.y_mm == pytest.approx(y_ref, abs=1e-9)
        assert s.theta_rad == pytest.approx(gamma, abs=1e-9)
        assert s.in_plane and s.offset_closing_mm == pytest.approx(0.0, abs=1e-9)


def test_place_pose_drops_the_cube_at_the_papers_q() -> None:
    """At the place pose (d = c, fixed height h, alpha = pi/2) a cube held at s = (x, y, 0)
    hangs with its centre c + y from the edge (the geometric model's q at theta = 0) and
    h - x above the platform."""
    edge = platform_edge(SceneConfig())
    place = PlacePose(d_mm=30.0, height_mm=60.0)
    T_hand = place.pose(edge)
    for x, y in [(0.0, 0.0), (5.0, -8.0), (-3.0, 12.0)]:
        T_hand_cube = np.eye(4)
        # state x = hand x, state y = -hand z (perception.state)
        T_hand_cube[:3, 3] = np.array([x, 0.0, -y]) * 1e-3
        s = regrasp_state(T_hand, T_hand @ T_hand_cube)
        assert (s.x_mm, s.y_mm) == pytest.approx((x, y), abs=1e-9)
        p_edge = edge.to_edge((T_hand @ T_hand_cube)[:3, 3]) * 1e3
        assert p_edge[0] == pytest.approx(30.0 + y, abs=1e-9)
        assert p_edge[2] == pytest.approx(60.0 - x, abs=1e-9)
    np.testing.assert_allclose(T_hand[:3, 2], -edge.T_world_edge[:3, 0], atol=1e-12)


def test_action_of_hand_inverts_hand_pose() -> None:
    rng = np.random.default_rng(3)
    edge = platform_edge(SceneConfig(platform=PlatformConfig(edge_side="+x")))
    for a in ActionSpace().sample(rng, 50):
        along = float(rng.uniform(-50, 50))
        back, along_back = action_of_hand(edge, hand_pose(edge, a, along_edge_mm=along))
        np.testing.assert_allclose(back, a, atol=1e-9)
        assert along_back == pytest.approx(along, abs=1e-9)


def test_platform_state_by_hand() -> None:
    edge = platform_edge(SceneConfig())
    st = platform_state(edge, cube_on_edge(edge, 30.0, along_mm=-12.0, yaw=0.3))
    assert (st.x_mm, st.y_mm, st.theta_rad) == pytest.approx((30.0, -12.0, 0.3), abs=1e-9)
    assert st.height_mm == pytest.approx(25.0) and st.flat
    st = platform_state(edge, cube_on_edge(edge, 10.0, yaw=1.0))
    assert st.theta_rad == pytest.approx(1.0 - math.pi / 2, abs=1e-9)
    tilted = cube_on_edge(edge, 10.0)
    tilted[:3, :3] = tilted[:3, :3] @ Rotation.from_euler("x", math.radians(30)).as_matrix()
    st = platform_state(edge, tilted)
    assert not st.flat and st.tilt_rad == pytest.approx(math.radians(30), abs=1e-9)
    # the world x coordinate of the default scene's edge frame: E x = world +y from y = 0.07
    T = np.eye(4)
    T[:3, 3] = [0.50, 0.07 + 0.042, 0.125]
    st = platform_state(edge, T)
    assert (st.x_mm, st.y_mm) == pytest.approx((42.0, 50.0), abs=1e-9)


def test_action_sampling_is_uniform_over_the_ranges() -> None:
    space = ActionSpace(d_mm=(-10.0, 50.0), z_mm=(20.0, 45.0), alpha_rad=(0.0, math.pi / 2))
    a = space.sample(np.random.default_rng(0), 20000)
    assert a.shape == (20000, 3)
    for k, (lo, hi) in enumerate([space.d_mm, space.z_mm, space.alpha_rad]):
        assert lo <= a[:, k].min() and a[:, k].max() <= hi
        assert stats.kstest(a[:, k], stats.uniform(lo, hi - lo).cdf).pvalue > 1e-3
    assert space.sample(np.random.default_rng(0)).shape == (3,)
    np.testing.assert_array_equal(space.sample(np.random.default_rng(4), 5),
                                  space.sample(np.random.default_rng(4), 5))
    assert space.contains([0.0, 30.0, 1.0]) and not space.contains([60.0, 30.0, 1.0])
    with pytest.raises(ValueError, match="z_mm"):
        ActionSpace(z_mm=(50.0, 10.0))


def test_platform_pick_samples_around_the_measured_pose() -> None:
    edge = platform_edge(SceneConfig())
    state = platform_state(edge, cube_on_edge(edge, 35.0))
    rng = np.random.default_rng(2)
    space = ActionSpace()
    a = np.array([sample_platform_pick(rng, state, space, d_spread_mm=20.0) for _ in range(4000)])
    assert a[:, 0].min() >= 15.0 and a[:, 0].max() <= 55.0
    assert a[:, 0].mean() == pytest.approx(35.0, abs=0.6)
    assert a[:, 1].min() >= space.z_mm[0] and a[:, 1].max() <= space.z_mm[1]
    # both sides of |d - q| <= g occur for a grasp tolerance g inside the spread
    near = np.abs(a[:, 0] - 35.0) <= 10.0
    assert 0.35 < near.mean() < 0.65
    with pytest.raises(ValueError, match="d_spread_mm"):
        sample_platform_pick(rng, state, space, d_spread_mm=-1.0)


def test_top_down_grasp_centres_the_cube_in_plane() -> None:
    for yaw in (0.0, 0.2, -0.7, 1.3):
        T_cube = np.eye(4)
        T_cube[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
        T_cube[:3, 3] = [0.45, -0.2, 0.025]
        T_hand = top_down_grasp(T_cube)
        np.testing.assert_allclose(T_hand[:3, 2], [0, 0, -1], atol=1e-12)
        s = regrasp_state(T_hand, T_cube)
        assert s.in_plane and s.tilt_rad == pytest.approx(0.0, abs=1e-6)  # arccos near 1
        assert (s.x_mm, s.y_mm, s.theta_rad) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
        hand_yaw = math.atan2(T_hand[1, 0], T_hand[0, 0])
        assert hand_yaw == pytest.approx(float(fold_theta(yaw)), abs=1e-9)


def test_crop_boxes_hold_what_they_should() -> None:
    scene = SceneConfig()
    lo, hi = queue_roi(scene.cubes)
    for x, y in scene.cubes.positions():
        assert np.all(lo <= [x, y, 0.025]) and np.all([x, y, 0.025] <= hi)
    edge = platform_edge(scene)
    lo, hi = platform_roi(edge, cube_size_m=0.05)
    for q, along in [(0.0, 0.0), (150.0, 110.0), (80.0, -115.0)]:
        p = cube_on_edge(edge, q, along)[:3, 3]
        assert np.all(lo <= p) and np.all(p <= hi)
        assert on_platform(edge, cube_on_edge(edge, q, along), cube_size_mm=50.0)
    table_cube = cube_on_edge(edge, -100.0)
    table_cube[2, 3] = 0.025
    assert not np.all(lo <= table_cube[:3, 3])
    assert not on_platform(edge, table_cube, cube_size_mm=50.0)
