"""Hidden per-trial parameters: seeded, recorded, applied, reproducible."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pybullet as p
import pytest

from regrasp_cell.sim.cell import SimCell, build_cell
from regrasp_cell.sim.randomization import (
    HiddenParams,
    nominal_hidden_params,
    sample_hidden_params,
)
from regrasp_cell.sim.scene import CameraConfig, SceneConfig

TOP = CameraConfig(name="top", eye=(0.45, -0.2, 1.2), target=(0.45, -0.2, 0.0), up=(1, 0, 0),
                   width=160, height=120, fx=114.0, fy=114.0)


def config() -> SceneConfig:
    return SceneConfig(cameras=(TOP,))


def test_same_seed_same_parameters_different_seed_different():
    cfg = config()
    a = sample_hidden_params(cfg, 17)
    b = sample_hidden_params(cfg, 17)
    c = sample_hidden_params(cfg, 18)
    assert a == b
    da, dc = a.to_dict(), c.to_dict()
    changed = [k for k in da if da[k] != dc[k]]
    assert {"object_lateral_friction", "object_mass_kg", "object_size_m",
            "gripper_force_scale", "actuation_sigma_m", "camera_dropout"} <= set(changed)


def test_parameters_stay_in_their_ranges():
    cfg = config()
    r = cfg.randomization
    nom = nominal_hidden_params(cfg)
    draws = [sample_hidden_params(cfg, s) for s in range(200)]
    fr = np.array([d.object_lateral_friction / nom.object_lateral_friction for d in draws])
    size = np.array([d.object_size_m for d in draws])
    grip = np.array([d.gripper_force_scale for d in draws])
    drop = np.array([d.camera_dropout for d in draws])
    assert r.object_friction_scale[0] <= fr.min() and fr.max() <= r.object_friction_scale[1]
    assert np.all(np.abs(size - cfg.cubes.size_m) <= r.object_size_tolerance_m)
    assert r.gripper_force_scale[0] <= grip.min() and grip.max() <= r.gripper_force_scale[1]
    assert r.camera_dropout[0] <= drop.min() and drop.max() <= r.camera_dropout[1]
    # uniform draws: the sample mean of the scale is near the middle of its range
    assert fr.mean() == pytest.approx(np.mean(r.object_friction_scale), abs=0.05)
    # the mass is the density times the drawn volume times the drawn mass scale
    m = np.array([d.object_mass_kg for d in draws])
    scale = m / (cfg.cubes.density_kg_m3 * size**3)
    assert r.object_mass_scale[0] - 1e-12 <= scale.min() and scale.max() <= r.object_mass_scale[1]


def test_nominal_parameters_are_the_config_values():
    cfg = config()
    nom = nominal_hidden_params(cfg)
    assert nom.nominal and nom.actuation_sigma_m == 0.0 and nom.gripper_force_scale == 1.0
    assert nom.object_size_m == cfg.cubes.size_m
    assert nom.object_mass_kg == pytest.approx(650.0 * 0.05**3)
    assert nom.camera_sigma_a_m == cfg.camera_noise.sigma_a_m


def test_dict_round_trip_is_json_safe():
    h = sample_hidden_params(config(), 99)
    d = json.loads(json.dumps(h.to_dict()))
    assert HiddenParams.from_dict(d) == h
    with pytest.raises(ValueError, match="lacks"):
        HiddenParams.from_dict({k: v for k, v in d.items() if k != "object_mass_kg"})
    with pytest.raises(ValueError, match="unknown"):
        HiddenParams.from_dict({**d, "colour": 3})
    with pytest.raises(ValueError, match="seed"):
        sample_hidden_params(config(), -1)


def test_world_applies_the_hidden_parameters():
    w = build_cell(config(), seed=5)
    h = w.world.hidden
    cid, cube = w.physics.client_id, w.world.body_id("cube_0")
    dyn = p.getDynamicsInfo(cube, -1, physicsClientId=cid)
    assert dyn[0] == pytest.approx(h.object_mass_kg)
    assert dyn[1] == pytest.approx(h.object_lateral_friction)
    shape = p.getCollisionShapeData(cube, -1, physicsClientId=cid)[0]
    np.testing.assert_allclose(shape[3], [h.object_size_m] * 3, rtol=1e-6)
    plat = p.getDynamicsInfo(w.world.body_id("platform"), -1, physicsClientId=cid)
    assert plat[1] == pytest.approx(h.platform_lateral_friction)
    assert w.cameras.noise().dropout == h.camera_dropout
    w.close()


def trial(world: SimCell) -> dict[str, np.ndarray]:
    """A short scripted pick: approach, close, lift; returns what a recorder would keep."""
    arm, hand = world.arm, world.gripper
    c, _ = world.world.pose("cube_0")
    arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.08]), speed=0.4))
    arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.004]), speed=0.2))
    hand.execute(hand.close(force_N=15.0))
    arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.1]), speed=0.3))
    frame = world.cameras.capture("top")
    return {
        "cube": np.concatenate(world.world.pose("cube_0")),
        "tool": np.concatenate(world.arm.tool_pose()),
        "gap": np.array([hand.gap_m()]),
        "depth": frame.depth_m,
        "t": np.array([world.physics.time_ns]),
    }


def test_same_seed_same_outcome_and_different_seed_different():
    runs = {}
    for key, seed in (("a", 3), ("b", 3), ("c", 4)):
        w = build_cell(config(), seed=seed)
        runs[key] = trial(w)
        w.close()
    for k in runs["a"]:
        np.testing.assert_array_equal(runs["a"][k], runs["b"][k])
    assert not np.array_equal(runs["a"]["cube"], runs["c"]["cube"])
    assert not np.array_equal(runs["a"]["depth"], runs["c"]["depth"], equal_nan=True)


def test_recorded_parameters_rebuild_the_same_world_and_reset_reseeds():
    w1 = build_cell(config(), seed=8)
    out1 = trial(w1)
    rec = w1.world.hidden.to_dict()
    w2 = build_cell(config(), hidden=HiddenParams.from_dict(rec))
    out2 = trial(w2)
    for k in out1:
        np.testing.assert_array_equal(out1[k], out2[k])
    # reset with the same seed replays; a new seed draws new parameters
    w1.reset(8)
    assert w1.world.hidden == w2.world.hidden and w1.physics.time_ns == 0
    np.testing.assert_array_equal(trial(w1)["cube"], out1["cube"])
    before = w1.world.hidden
    assert w1.reset(9) != before
    w1.close()
    w2.close()


def test_nominal_world_has_nominal_physics():
    cfg = config()
    w = build_cell(cfg, nominal=True)
    assert w.world.hidden == dataclasses.replace(nominal_hidden_params(cfg), noise_seed=0)
    dyn = p.getDynamicsInfo(w.world.body_id("cube_1"), -1, physicsClientId=w.physics.client_id)
    assert dyn[0] == pytest.approx(cfg.cubes.mass_kg)
    w.close()


def test_catalog_objects_get_the_trial_scales(monkeypatch):
    """Other kinds go through objects.build_object (a stand-in here) with the hidden scales."""
    import sys
    import types

    calls = []

    def build_object(client_id, name, position, orientation_xyzw, *, scale=1.0, mass_kg=None,
                     lateral_friction=None):
        if name != "block":
            raise KeyError(name)
        calls.append(scale)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.03 * scale] * 3,
                                     physicsClientId=client_id)
        body = p.createMultiBody(0.2 if mass_kg is None else mass_kg, col,
                                 basePosition=list(position), physicsClientId=client_id)
        p.changeDynamics(body, -1, lateralFriction=0.5 if lateral_friction is None
                         else lateral_friction, physicsClientId=client_id)
        return body

    fake = types.ModuleType("regrasp_cell.sim.objects")
    fake.build_object = build_object
    monkeypatch.setitem(sys.modules, "regrasp_cell.sim.objects", fake)
    w = build_cell(SceneConfig(cameras=(), with_robot=False), seed=12)
    h = w.world.hidden
    name = w.world.spawn("block", (0.3, 0.3, 0.1))
    dyn = p.getDynamicsInfo(w.world.body_id(name), -1, physicsClientId=w.physics.client_id)
    assert calls == [pytest.approx(h.object_size_m / 0.05)]
    assert dyn[0] == pytest.approx(0.2 * h.object_mass_scale)
    assert dyn[1] == pytest.approx(0.5 * h.object_friction_scale)
    # explicit overrides win over the hidden scales
    other = w.world.spawn("block", (0.3, -0.3, 0.1), mass_kg=1.0, lateral_friction=0.9, scale=1.0)
    dyn = p.getDynamicsInfo(w.world.body_id(other), -1, physicsClientId=w.physics.client_id)
    assert dyn[0] == pytest.approx(1.0) and dyn[1] == pytest.approx(0.9) and calls[-1] == 1.0
    from regrasp_cell.sim.errors import UnknownObjectError

    with pytest.raises(UnknownObjectError):
        w.world.spawn("nonexistent", (0.3, 0.0, 0.1))
    w.close()


def test_nominal_copy_has_the_same_state_and_nominal_physics():
    w = build_cell(SceneConfig(cameras=()), seed=30)
    w.world.nudge("cube_1", (0.02, 0.01, 0.0))
    w.world.remove("cube_2")
    w.world.spawn("cube", (0.3, 0.3, 0.025), name="extra")
    w.arm.set_joint_positions(w.arm.rest_q + 0.1)
    w.physics.step(30)
    n = w.nominal_copy()
    assert n.world.hidden.nominal and n.world.hidden.actuation_sigma_m == 0.0
    assert set(n.world.object_names) == set(w.world.object_names)
    for name in w.world.object_names:
        np.testing.assert_allclose(n.world.pose(name)[0], w.world.pose(name)[0], atol=1e-9)
    np.testing.assert_allclose(n.arm.joint_positions(), w.arm.joint_positions(), atol=1e-9)
    dyn = p.getDynamicsInfo(n.world.body_id("extra"), -1, physicsClientId=n.physics.client_id)
    assert dyn[0] == pytest.approx(n.world.config.cubes.mass_kg)
    n.physics.step(10)
    w.close()
    n.close()


def test_rerandomize_changes_parameters_in_place_without_moving_anything() -> None:


    world = build_cell(seed=1)
    try:
        world.physics.step(24)
        before = {name: world.world.pose(name)[0].copy() for name in world.world.object_names}
        size_before = p.getCollisionShapeData(world.world.body_id("cube_0"), -1,
                                              physicsClientId=world.physics.client_id)[0][3]
        hidden = world.rerandomize(7)
        assert hidden == world.world.hidden and hidden.seed == 7
        info = p.getDynamicsInfo(world.world.body_id("cube_0"), -1,
                                 physicsClientId=world.physics.client_id)
        assert info[0] == pytest.approx(hidden.object_mass_kg)
        assert info[1] == pytest.approx(hidden.object_lateral_friction)
        # a solid cube's inertia: m s^2 / 6 about each axis, with the cube's own size
        side = size_before[0]
        assert info[2][0] == pytest.approx(hidden.object_mass_kg * side**2 / 6, rel=1e-6)
        for name, position in before.items():
            np.testing.assert_allclose(world.world.pose(name)[0], position, atol=1e-9)
        again = build_cell(seed=1)
        try:
            again.physics.step(24)
            assert again.rerandomize(7) == hidden
        finally:
            again.close()
        with pytest.raises(ValueError, match="seed"):
            world.rerandomize(-1)
    finally:
        world.close()
