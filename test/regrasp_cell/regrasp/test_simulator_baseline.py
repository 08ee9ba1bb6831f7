"""The nominal-simulator baseline (paper 000, V.B) replays trials in the cell's geometry."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
import yaml
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.state import regrasp_state
from regrasp_cell.regrasp.dataset import PLATFORM
from regrasp_cell.regrasp.geometric import GeometricModel
from regrasp_cell.regrasp.simulator_baseline import (
    CATALOG_DIRS,
    CATALOG_FILE,
    SimulatorBaseline,
    SimulatorCatalog,
    hand_cube_pose,
)
from regrasp_cell.sim.robot import FINGER_JOINTS
from regrasp_cell.sim.scene import CubeQueueConfig, RandomizationConfig, SceneConfig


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


def test_the_baseline_module_does_not_touch_the_world_generator() -> None:
    # the baseline knows the cell as a catalog does: no import of the randomization, no use of
    # the hidden parameters or their nominal values
    import ast
    import inspect

    import regrasp_cell.regrasp.simulator_baseline as module

    tree = ast.parse(inspect.getsource(module))
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    imported |= {a.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                 for a in node.names}
    assert not any("randomization" in name for name in imported)
    names = {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}
    names |= {node.attr for node in ast.walk(tree) if isinstance(node, ast.Attribute)}
    forbidden = {"randomization", "hidden", "nominal_hidden_params", "sample_hidden_params",
                 "HiddenParams", "RandomizationConfig", "reality_gap"}
    assert not names & forbidden


def test_the_baseline_world_is_the_catalog(baseline) -> None:
    catalog = SimulatorCatalog.load()
    cid = baseline.world.client_id
    cube = p.getDynamicsInfo(baseline.world.body_id("cube_0"), -1, physicsClientId=cid)
    pad = p.getDynamicsInfo(baseline.cell.arm.body_id, FINGER_JOINTS[0], physicsClientId=cid)
    platform = p.getDynamicsInfo(baseline.world.body_id("platform"), -1, physicsClientId=cid)
    assert cube[0] == pytest.approx(catalog.cube_density_kg_m3 * catalog.cube_size_m**3)
    assert cube[1] * pad[1] == pytest.approx(catalog.cube_finger_friction)
    assert cube[1] * platform[1] == pytest.approx(catalog.cube_platform_friction)
    assert baseline.grip_force_N == catalog.grip_force_N


def test_the_scene_gives_the_baseline_geometry_only() -> None:
    # a scene whose cube, frictions and randomization are far off builds the same physics
    odd = SceneConfig(cameras=(), cubes=CubeQueueConfig(size_m=0.06, density_kg_m3=900.0,
                                                        lateral_friction=0.95),
                      randomization=RandomizationConfig(object_friction_scale=(2.0, 3.0)))
    sim = SimulatorBaseline(scene=odd)
    try:
        cid = sim.world.client_id
        cube = p.getDynamicsInfo(sim.world.body_id("cube_0"), -1, physicsClientId=cid)
        catalog = SimulatorCatalog.load()
        assert cube[0] == pytest.approx(catalog.cube_density_kg_m3 * catalog.cube_size_m**3)
        assert cube[1] == pytest.approx(sim.world_scene.cubes.lateral_friction)
        assert sim.world_scene.cubes.size_m == catalog.cube_size_m
    finally:
        sim.close()


def test_a_bad_catalog_names_the_field(tmp_path) -> None:
    good = yaml.safe_load((CATALOG_DIRS[0] / CATALOG_FILE).read_text())["simulator_catalog"]
    path = tmp_path / "catalog.yaml"
    path.write_text(yaml.safe_dump({"simulator_catalog": {**good, "cube_size_m": -1.0}}))
    with pytest.raises(ValueError, match="cube_size_m"):
        SimulatorCatalog.load(path)
    path.write_text(yaml.safe_dump({k: v for k, v in good.items() if k != "grip_force_N"}))
    with pytest.raises(ValueError, match="grip_force_N"):
        SimulatorCatalog.load(path)
