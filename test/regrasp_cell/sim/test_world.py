"""SimWorld: fixed-rate stepping, sim time, hooks, isolation, objects, faults."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from regrasp_cell.sim.cell import build_cell
from regrasp_cell.sim.errors import UnknownObjectError
from regrasp_cell.sim.scene import CubeQueueConfig, SceneConfig

G = 9.81


def bare_config(**kw) -> SceneConfig:
    """No robot, no cameras: pure physics scenes."""
    base = {"cameras": (), "with_robot": False}
    base.update(kw)
    return SceneConfig(**base)


@pytest.fixture
def world():
    w = build_cell(bare_config(), seed=3)
    yield w
    w.close()


def test_free_fall_matches_the_fixed_step_integrator():
    """A dropped cube follows pybullet's semi-implicit Euler at dt = 1/240 s and ~g t^2 / 2."""
    w = build_cell(bare_config(cubes=CubeQueueConfig(count=0), platform=None), seed=0)
    w.world.spawn("cube", (0.3, 0.0, 2.0), name="c")
    for bid in [w.world.body_id("c")]:
        p.changeDynamics(bid, -1, linearDamping=0.0, angularDamping=0.0,
                         physicsClientId=w.physics.client_id)
    n = 120
    w.physics.step(n)
    z = w.world.pose("c")[0][2]
    dt = 1.0 / 240.0
    # semi-implicit Euler: v_k = -g k dt, z_n = z_0 - g dt^2 n (n + 1) / 2
    assert z == pytest.approx(2.0 - G * dt * dt * n * (n + 1) / 2, abs=1e-6)
    t = n * dt
    assert z == pytest.approx(2.0 - 0.5 * G * t * t, abs=0.5 * G * dt * t + 1e-6)
    w.close()


def test_two_worlds_do_not_interfere():
    a = build_cell(bare_config(), seed=1)
    b = build_cell(bare_config(), seed=1)
    assert a.physics.client_id != b.physics.client_id
    a.world.spawn("cube", (0.3, 0.3, 0.5), name="falling")
    b_before = b.world.ground_truth_poses()
    a.physics.step(240)
    assert a.world.pose("falling")[0][2] < 0.1
    assert "falling" not in b.world.object_names
    for name, (pos, q) in b.world.ground_truth_poses().items():
        np.testing.assert_array_equal(pos, b_before[name][0])
        np.testing.assert_array_equal(q, b_before[name][1])
    assert b.physics.time_ns == 0
    a.close()
    b.physics.step(10)
    b.close()


def test_scene_has_table_platform_and_cube_queue(world):
    names = world.world.object_names
    assert names[:2] == ["table", "platform"]
    cubes = [n for n in names if n.startswith("cube_")]
    assert len(cubes) == world.world.config.cubes.count
    world.physics.step(120)
    size = world.world.hidden.object_size_m
    for name, (x, y) in zip(cubes, world.world.config.cubes.positions(), strict=True):
        pos, _ = world.world.pose(name)
        np.testing.assert_allclose(pos, [x, y, size / 2], atol=5e-4)
        aabb = p.getAABB(world.world.body_id(name), physicsClientId=world.physics.client_id)
        np.testing.assert_allclose(np.subtract(aabb[1], aabb[0]), size, atol=2e-3)
    a, b = world.world.platform_edge()
    pl = world.world.config.platform
    assert a[2] == b[2] == pytest.approx(pl.size[2])
    assert np.linalg.norm(b - a) == pytest.approx(pl.size[0])
    assert a[1] == pytest.approx(pl.center_xy[1] - pl.size[1] / 2)
    # the edge lies on the platform's AABB
    lo, hi = p.getAABB(world.world.body_id("platform"), physicsClientId=world.physics.client_id)
    assert lo[1] == pytest.approx(a[1], abs=1e-3) and hi[2] == pytest.approx(a[2], abs=1e-3)


def test_spawn_remove_and_unknown_names(world):
    name = world.world.spawn("cube", (0.6, -0.3, 0.2), (0, 0, 0.3826834, 0.9238795), size_m=0.04)
    assert name == "cube_3" and name in world.world.object_names
    aabb = p.getAABB(world.world.body_id(name), physicsClientId=world.physics.client_id)
    assert aabb[1][2] - aabb[0][2] == pytest.approx(0.04, abs=2e-3)
    pos, q = world.world.pose(name)
    np.testing.assert_allclose(pos, [0.6, -0.3, 0.2], atol=1e-9)
    assert abs(np.dot(q, [0, 0, 0.3826834, 0.9238795])) == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ValueError, match="already used"):
        world.world.spawn("cube", (0, 0, 1), name=name)
    with pytest.raises(ValueError, match="position"):
        world.world.spawn("cube", (0, math.nan, 1))
    world.world.remove(name)
    assert name not in world.world.object_names
    with pytest.raises(UnknownObjectError):
        world.world.remove(name)
    with pytest.raises(UnknownObjectError):
        world.world.pose("no_such_thing")
    with pytest.raises(UnknownObjectError):
        world.world.spawn("definitely_not_in_any_catalog", (0.5, 0.0, 0.1))
    assert "definitely_not_in_any_catalog_0" not in world.world.object_names


def test_reset_restores_initial_state(world):
    before = world.world.ground_truth_poses()
    world.world.nudge("cube_0", (0.05, 0.0, 0.0))
    world.world.spawn("cube", (0.3, 0.3, 0.3), name="extra")
    world.physics.step(100)
    world.reset()
    assert world.physics.time_ns == 0 and "extra" not in world.world.object_names
    after = world.world.ground_truth_poses()
    assert set(after) == set(before)
    for n in before:
        np.testing.assert_allclose(after[n][0], before[n][0], atol=1e-12)


def test_nudge_displaces_by_the_given_vector(world):
    world.physics.step(60)
    pos0, _ = world.world.pose("cube_1")
    d = np.array([0.012, -0.007, 0.0])
    pos1, q1 = world.world.nudge("cube_1", d)
    np.testing.assert_allclose(pos1 - pos0, d, atol=1e-7)
    # a quarter turn about z
    quarter_turn = (0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    _, q2 = world.world.nudge("cube_1", (0, 0, 0), quarter_turn)
    ang = 2 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))
    assert ang == pytest.approx(math.pi / 2, abs=1e-6)
    with pytest.raises(ValueError):
        world.world.nudge("cube_1", (0, 0))


def test_ground_truth_pose_is_the_model_frame_not_the_com():
    """A body whose centre of mass is offset from its frame reports the frame's pose."""
    w = build_cell(bare_config(platform=None, cubes=CubeQueueConfig(count=0)), seed=0)
    cid = w.physics.client_id
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.02] * 3, physicsClientId=cid)
    body = p.createMultiBody(0.1, col, basePosition=[0.5, 0.1, 0.3],
                             baseInertialFramePosition=[0.0, 0.0, 0.01], physicsClientId=cid)
    from regrasp_cell.sim.world import ObjectRecord

    w.world._objects["odd"] = ObjectRecord("odd", "odd", body, False)
    pos, _ = w.world.pose("odd")
    np.testing.assert_allclose(pos, [0.5, 0.1, 0.3], atol=1e-9)
    w.world.set_pose("odd", (0.4, 0.0, 0.2), (0, 0, 0, 1))
    np.testing.assert_allclose(w.world.pose("odd")[0], [0.4, 0.0, 0.2], atol=1e-9)
    com = p.getBasePositionAndOrientation(body, physicsClientId=cid)[0]
    np.testing.assert_allclose(com, [0.4, 0.0, 0.21], atol=1e-9)
    w.close()


def test_bad_arguments_raise_value_errors(world):
    with pytest.raises(ValueError, match="n must be"):
        world.physics.step(-1)
    with pytest.raises(ValueError, match="seed"):
        world.reset(seed=-4)
    with pytest.raises(ValueError, match="time_step_hz"):
        build_cell(bare_config(time_step_hz=0))
    with pytest.raises(ValueError, match="count"):
        world.world.inject_gripper_ignore(0)


def test_scene_config_round_trips_through_plain_data():
    import json

    from regrasp_cell.sim.scene import scene_config_from_dict, scene_config_to_dict

    cfg = SceneConfig()
    d = json.loads(json.dumps(scene_config_to_dict(cfg)))
    assert scene_config_from_dict(d) == cfg
    d["cubes"]["count"] = 5
    d["platform"] = None
    d["cameras"] = d["cameras"][:2]
    cfg2 = scene_config_from_dict(d)
    assert cfg2.cubes.count == 5 and cfg2.platform is None and len(cfg2.cameras) == 2
    with pytest.raises(ValueError, match="unknown"):
        scene_config_from_dict({"tabel": {}})
    with pytest.raises(ValueError, match="unknown"):
        scene_config_from_dict({"cubes": {"colour": "red"}})
    bad = scene_config_to_dict(cfg)
    bad["cameras"][1]["name"] = bad["cameras"][0]["name"]
    with pytest.raises(ValueError, match="unique"):
        scene_config_from_dict(bad)


def test_resting_objects_sleep_and_every_teleport_or_removal_wakes_them():
    world = build_cell(bare_config(), seed=3, sleep_threshold=1e-6)
    try:
        lower = world.world.spawn("cube", (0.6, -0.3, 0.025), size_m=0.05, name="lower")
        upper = world.world.spawn("cube", (0.6, -0.3, 0.076), size_m=0.05, name="upper")
        probe = world.world.spawn("cube", (0.3, 0.3, 0.025), size_m=0.05, name="probe")
        world.physics.step(240 * 3)  # 2 s at rest puts a body to sleep
        z_upper = world.world.pose(upper)[0][2]
        # asleep: lifted behind the world's back (no wake), the probe hangs in the air
        body = world.world.body_id(probe)
        _, q = p.getBasePositionAndOrientation(body, physicsClientId=world.physics.client_id)
        p.resetBasePositionAndOrientation(body, [0.3, 0.3, 0.2], q,
                                          physicsClientId=world.physics.client_id)
        world.physics.step(120)
        assert world.world.pose(probe)[0][2] == pytest.approx(0.2, abs=1e-6)
        # the world's own teleport wakes it: it falls back to the table
        world.world.set_pose(probe, (0.3, 0.3, 0.2), q)
        world.physics.step(240)
        assert world.world.pose(probe)[0][2] < 0.03
        world.physics.step(240 * 3)  # all asleep again
        world.world.remove(lower)  # the upper cube slept on it: it must fall
        world.physics.step(240)
        assert world.world.pose(upper)[0][2] < z_upper - 0.04
        with pytest.raises(ValueError, match="sleep_threshold"):
            build_cell(bare_config(), seed=3, sleep_threshold=-1.0)
    finally:
        world.close()


