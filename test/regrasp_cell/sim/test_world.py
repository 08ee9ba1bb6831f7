"""SimWorld: fixed-rate stepping, sim time, hooks, isolation, objects, faults."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from regrasp_cell.sim.errors import UnknownObjectError
from regrasp_cell.sim.scene import CubeQueueConfig, SceneConfig
from regrasp_cell.sim.world import SimWorld

G = 9.81


def bare_config(**kw) -> SceneConfig:
    """No robot, no cameras: pure physics scenes."""
    base = {"cameras": (), "with_robot": False}
    base.update(kw)
    return SceneConfig(**base)


@pytest.fixture
def world():
    w = SimWorld(bare_config(), seed=3)
    yield w
    w.close()


def test_sim_time_advances_exactly_at_240_hz(world):
    assert world.time_ns == 0 and world.time_s == 0.0
    world.step(7)
    assert world.time_ns == 7 * 1_000_000_000 // 240
    world.step(233)
    assert world.step_count == 240
    assert world.time_ns == 1_000_000_000
    assert world.time_s == 1.0
    world.step_for(2.5)
    assert world.time_ns == 3_500_000_000
    params = p.getPhysicsEngineParameters(physicsClientId=world.client_id)
    assert params["fixedTimeStep"] == pytest.approx(1.0 / 240.0, abs=1e-12)


def test_free_fall_matches_the_fixed_step_integrator():
    """A dropped cube follows pybullet's semi-implicit Euler at dt = 1/240 s and ~g t^2 / 2."""
    w = SimWorld(bare_config(cubes=CubeQueueConfig(count=0), platform=None), seed=0)
    w.spawn("cube", (0.3, 0.0, 2.0), name="c")
    for bid in [w.body_id("c")]:
        p.changeDynamics(bid, -1, linearDamping=0.0, angularDamping=0.0,
                         physicsClientId=w.client_id)
    n = 120
    w.step(n)
    z = w.pose("c")[0][2]
    dt = 1.0 / 240.0
    # semi-implicit Euler: v_k = -g k dt, z_n = z_0 - g dt^2 n (n + 1) / 2
    assert z == pytest.approx(2.0 - G * dt * dt * n * (n + 1) / 2, abs=1e-6)
    t = n * dt
    assert z == pytest.approx(2.0 - 0.5 * G * t * t, abs=0.5 * G * dt * t + 1e-6)
    w.close()


def test_step_hooks_run_once_per_step_before_physics(world):
    calls = []

    def a(w):
        calls.append(("a", w.step_count))

    def b(w):
        calls.append(("b", w.step_count))

    ha = world.add_step_hook(a, "a")
    world.add_step_hook(b, "b")
    world.step(3)
    assert calls == [("a", 0), ("b", 0), ("a", 1), ("b", 1), ("a", 2), ("b", 2)]
    world.remove_step_hook(ha)
    world.step(1)
    assert calls[-1] == ("b", 3) and len(calls) == 7
    with pytest.raises(ValueError, match="callable"):
        world.add_step_hook(3)


def test_two_worlds_do_not_interfere():
    a = SimWorld(bare_config(), seed=1)
    b = SimWorld(bare_config(), seed=1)
    assert a.client_id != b.client_id
    a.spawn("cube", (0.3, 0.3, 0.5), name="falling")
    b_before = b.ground_truth_poses()
    a.step(240)
    assert a.pose("falling")[0][2] < 0.1
    assert "falling" not in b.object_names
    for name, (pos, q) in b.ground_truth_poses().items():
        np.testing.assert_array_equal(pos, b_before[name][0])
        np.testing.assert_array_equal(q, b_before[name][1])
    assert b.time_ns == 0
    a.close()
    b.step(10)
    b.close()


def test_scene_has_table_platform_and_cube_queue(world):
    names = world.object_names
    assert names[:2] == ["table", "platform"]
    cubes = [n for n in names if n.startswith("cube_")]
    assert len(cubes) == world.config.cubes.count
    world.step(120)
    size = world.hidden.object_size_m
    for name, (x, y) in zip(cubes, world.config.cubes.positions(), strict=True):
        pos, _ = world.pose(name)
        np.testing.assert_allclose(pos, [x, y, size / 2], atol=5e-4)
        aabb = p.getAABB(world.body_id(name), physicsClientId=world.client_id)
        np.testing.assert_allclose(np.subtract(aabb[1], aabb[0]), size, atol=2e-3)
    a, b = world.platform_edge()
    pl = world.config.platform
    assert a[2] == b[2] == pytest.approx(pl.size[2])
    assert np.linalg.norm(b - a) == pytest.approx(pl.size[0])
    assert a[1] == pytest.approx(pl.center_xy[1] - pl.size[1] / 2)
    # the edge lies on the platform's AABB
    lo, hi = p.getAABB(world.body_id("platform"), physicsClientId=world.client_id)
    assert lo[1] == pytest.approx(a[1], abs=1e-3) and hi[2] == pytest.approx(a[2], abs=1e-3)


def test_spawn_remove_and_unknown_names(world):
    name = world.spawn("cube", (0.6, -0.3, 0.2), (0, 0, 0.3826834, 0.9238795), size_m=0.04)
    assert name == "cube_3" and name in world.object_names
    aabb = p.getAABB(world.body_id(name), physicsClientId=world.client_id)
    assert aabb[1][2] - aabb[0][2] == pytest.approx(0.04, abs=2e-3)
    pos, q = world.pose(name)
    np.testing.assert_allclose(pos, [0.6, -0.3, 0.2], atol=1e-9)
    assert abs(np.dot(q, [0, 0, 0.3826834, 0.9238795])) == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ValueError, match="already used"):
        world.spawn("cube", (0, 0, 1), name=name)
    with pytest.raises(ValueError, match="position"):
        world.spawn("cube", (0, math.nan, 1))
    world.remove(name)
    assert name not in world.object_names
    with pytest.raises(UnknownObjectError):
        world.remove(name)
    with pytest.raises(UnknownObjectError):
        world.pose("no_such_thing")
    with pytest.raises(UnknownObjectError):
        world.spawn("definitely_not_in_any_catalog", (0.5, 0.0, 0.1))
    assert "definitely_not_in_any_catalog_0" not in world.object_names


def test_reset_restores_initial_state(world):
    before = world.ground_truth_poses()
    world.nudge("cube_0", (0.05, 0.0, 0.0))
    world.spawn("cube", (0.3, 0.3, 0.3), name="extra")
    world.step(100)
    world.reset()
    assert world.time_ns == 0 and "extra" not in world.object_names
    after = world.ground_truth_poses()
    assert set(after) == set(before)
    for n in before:
        np.testing.assert_allclose(after[n][0], before[n][0], atol=1e-12)


def test_nudge_displaces_by_the_given_vector(world):
    world.step(60)
    pos0, _ = world.pose("cube_1")
    d = np.array([0.012, -0.007, 0.0])
    pos1, q1 = world.nudge("cube_1", d)
    np.testing.assert_allclose(pos1 - pos0, d, atol=1e-7)
    # a quarter turn about z
    _, q2 = world.nudge("cube_1", (0, 0, 0), (0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)))
    ang = 2 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))
    assert ang == pytest.approx(math.pi / 2, abs=1e-6)
    with pytest.raises(ValueError):
        world.nudge("cube_1", (0, 0))


def test_ground_truth_pose_is_the_model_frame_not_the_com():
    """A body whose centre of mass is offset from its frame reports the frame's pose."""
    w = SimWorld(bare_config(platform=None, cubes=CubeQueueConfig(count=0)), seed=0)
    cid = w.client_id
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.02] * 3, physicsClientId=cid)
    body = p.createMultiBody(0.1, col, basePosition=[0.5, 0.1, 0.3],
                             baseInertialFramePosition=[0.0, 0.0, 0.01], physicsClientId=cid)
    from regrasp_cell.sim.world import ObjectRecord

    w._objects["odd"] = ObjectRecord("odd", "odd", body, False)
    pos, _ = w.pose("odd")
    np.testing.assert_allclose(pos, [0.5, 0.1, 0.3], atol=1e-9)
    w.set_pose("odd", (0.4, 0.0, 0.2), (0, 0, 0, 1))
    np.testing.assert_allclose(w.pose("odd")[0], [0.4, 0.0, 0.2], atol=1e-9)
    com = p.getBasePositionAndOrientation(body, physicsClientId=cid)[0]
    np.testing.assert_allclose(com, [0.4, 0.0, 0.21], atol=1e-9)
    w.close()


def test_bad_arguments_raise_value_errors(world):
    with pytest.raises(ValueError, match="n must be"):
        world.step(-1)
    with pytest.raises(ValueError, match="seed"):
        world.reset(seed=-4)
    with pytest.raises(ValueError, match="time_step_hz"):
        SimWorld(bare_config(time_step_hz=0))
    with pytest.raises(ValueError, match="count"):
        world.inject_gripper_ignore(0)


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
    world = SimWorld(bare_config(), seed=3, sleep_threshold=1e-6)
    try:
        lower = world.spawn("cube", (0.6, -0.3, 0.025), size_m=0.05, name="lower")
        upper = world.spawn("cube", (0.6, -0.3, 0.076), size_m=0.05, name="upper")
        probe = world.spawn("cube", (0.3, 0.3, 0.025), size_m=0.05, name="probe")
        world.step(240 * 3)  # 2 s at rest puts a body to sleep
        z_upper = world.pose(upper)[0][2]
        # asleep: lifted behind the world's back (no wake), the probe hangs in the air
        body = world.body_id(probe)
        _, q = p.getBasePositionAndOrientation(body, physicsClientId=world.client_id)
        p.resetBasePositionAndOrientation(body, [0.3, 0.3, 0.2], q,
                                          physicsClientId=world.client_id)
        world.step(120)
        assert world.pose(probe)[0][2] == pytest.approx(0.2, abs=1e-6)
        # the world's own teleport wakes it: it falls back to the table
        world.set_pose(probe, (0.3, 0.3, 0.2), q)
        world.step(240)
        assert world.pose(probe)[0][2] < 0.03
        world.step(240 * 3)  # all asleep again
        world.remove(lower)  # the upper cube slept on it: it must fall
        world.step(240)
        assert world.pose(upper)[0][2] < z_upper - 0.04
        with pytest.raises(ValueError, match="sleep_threshold"):
            SimWorld(bare_config(), seed=3, sleep_threshold=-1.0)
    finally:
        world.close()


def test_tick_ends_after_the_step_that_signals_an_event(world):
    def hook(w):
        if w.step_count == 5:
            w.signal_event()

    world.add_step_hook(hook, "event at step 5")
    assert world.tick(12) == 6  # steps 0..5: the event is in step 5's hooks, physics runs
    assert world.step_count == 6
    assert world.tick(12) == 12  # no event: a full tick
    world.signal_event()  # outside a tick: does not shorten the next one
    assert world.tick(4) == 4
    world.step(30)  # step() is exact, events or not
    assert world.step_count == 52
    with pytest.raises(ValueError, match="max_steps"):
        world.tick(0)


def test_event_hooks_run_once_after_a_tick_that_an_event_ended(world):
    after = []
    handle = world.add_event_hook(lambda w: after.append(w.step_count), "after")
    world.add_step_hook(lambda w: w.step_count in (3, 20, 50) and w.signal_event(), "events")
    world.tick(10)
    world.tick(10)  # no event in steps 4..13
    world.step(30)  # step() runs no event hooks (the event at step 20)
    world.tick(10)  # the event at step 50
    assert after == [4, 51]
    world.remove_event_hook(handle)
    world.step(2)
    world.add_step_hook(lambda w: w.signal_event(), "always")
    world.tick(10)
    assert after == [4, 51]
    with pytest.raises(ValueError, match="callable"):
        world.add_event_hook(None)
