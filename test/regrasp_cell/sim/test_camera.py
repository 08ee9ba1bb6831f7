"""Depth cameras: geometry against brute-force ray casting and pybullet's renderer, noise model."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.sim.cell import SimCell, build_cell
from regrasp_cell.sim.scene import CameraConfig, CameraNoiseConfig, SceneConfig, ring_of_cameras

CLEAN = CameraNoiseConfig(sigma_a_m=0.0, sigma_b_per_m=0.0, dropout=0.0,
                          grazing_dropout_deg=None, quantization_m=0.0)


def make_world(noise: CameraNoiseConfig = CLEAN, cameras=None, robot: bool = True) -> SimCell:
    cams = ring_of_cameras(4) if cameras is None else cameras
    cfg = SceneConfig(cameras=cams, camera_noise=noise, with_robot=robot)
    return build_cell(cfg, nominal=True)


def slab_depth(eye: np.ndarray, dirs: np.ndarray, center: np.ndarray, R: np.ndarray,
               half: float) -> np.ndarray:
    """Brute-force ray / oriented-box intersection (slab method); returns t or inf."""
    o = (eye - center) @ R
    d = dirs @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / d
        t2 = (half - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmax > 0)
    return np.where(hit, tmin, np.inf)


@pytest.fixture(scope="module")
def clean_world():
    w = make_world()
    w.physics.step(60)
    yield w
    w.close()


def test_cube_pixels_lie_on_the_cube_and_match_brute_force(clean_world):
    w = clean_world
    cube = w.world.body_id("cube_0")
    center, q = w.world.pose("cube_0")
    R = Rotation.from_quat(q).as_matrix()
    half = w.world.hidden.object_size_m / 2
    frames = w.cameras.capture_all()
    total = 0
    for name, f in frames.items():
        assert f.depth_m.shape == (240, 320) and f.points_world.shape == (240, 320, 3)
        assert f.points_world.dtype == np.float32
        m = f.body_ids == cube
        total += m.sum()
        local = (f.points_world[m] - center) @ R
        np.testing.assert_allclose(np.abs(local).max(axis=1), half, atol=2e-4)
        eye, dirs, _, _ = w.cameras._rays[name]
        t = slab_depth(eye, dirs, center, R, half).reshape(f.depth_m.shape)
        np.testing.assert_allclose(f.depth_m[m], t[m], atol=2e-4)
        # pixels whose ray meets the cube but show something else must show something nearer
        other = np.isfinite(t) & ~m
        assert np.all(f.depth_m[other] < t[other] + 1e-4)
    assert total > 300


def test_a_roi_capture_renders_every_return_inside_the_box_and_little_else(clean_world):
    w = clean_world
    center, _ = w.world.pose("cube_0")
    lo, hi = center - 0.06, center + 0.06
    full = w.cameras.capture_all()
    cropped = w.cameras.capture_all(roi=(lo, hi))
    rendered = 0
    for name, f in full.items():
        c = cropped[name]
        assert c.depth_m.shape == f.depth_m.shape
        inside = np.all((f.points_world >= lo) & (f.points_world <= hi), axis=-1)
        assert inside.sum() > 50
        # the same rays: the same returns where the box is (noise-free cameras)
        np.testing.assert_array_equal(c.depth_m[inside], f.depth_m[inside])
        np.testing.assert_array_equal(c.body_ids[inside], f.body_ids[inside])
        shown = np.isfinite(c.depth_m)
        np.testing.assert_array_equal(c.depth_m[shown], f.depth_m[shown])
        assert np.all(c.body_ids[~shown & ~np.isfinite(c.true_depth_m)] == -1)
        rendered += np.isfinite(c.true_depth_m).sum()
    assert rendered < 0.1 * sum(np.isfinite(f.true_depth_m).sum() for f in full.values())
    # a box in front of a camera but out of its view renders nothing; one reaching behind it,
    # the whole image
    cam = w.world.config.cameras[0]
    T = cam.T_world_camera()
    aside = T[:3, :3] @ np.array([3.0, 0.0, 1.0]) + T[:3, 3]
    away = w.cameras.capture_all([cam.name], roi=(aside - 0.05, aside + 0.05))
    assert not np.isfinite(away[cam.name].true_depth_m).any()
    eye = np.asarray(cam.eye)
    around = w.cameras.capture_all([cam.name], roi=(eye - 0.1, eye + 0.1))
    np.testing.assert_array_equal(around[cam.name].true_depth_m, full[cam.name].true_depth_m)


def test_table_and_platform_pixels_lie_on_their_planes(clean_world):
    w = clean_world
    top = w.world.config.platform.size[2]
    f = w.cameras.capture("cam0")
    table = f.body_ids == w.world.body_id("table")
    plat = f.body_ids == w.world.body_id("platform")
    assert table.sum() > 10000 and plat.sum() > 200
    boxes = ((table, "table", w.world.config.table), (plat, "platform", w.world.config.platform))
    for mask, name, cfg in boxes:
        center, _ = w.world.pose(name)
        half = np.asarray(cfg.size) / 2
        a = np.abs(f.points_world[mask] - center)
        assert np.all(a <= half + 2e-4)  # inside the box's bounds ...
        assert np.all(np.max(a - half, axis=1) > -2e-4)  # ... and on one of its faces
    assert np.mean(np.abs(f.points_world[table][:, 2]) < 2e-4) > 0.9  # mostly the top face
    assert np.any(np.abs(f.points_world[plat][:, 2] - top) < 2e-4)
    # the organized cloud is the depth back-projected through K and T_world_camera
    T = f.T_world_camera
    cam = (f.points_world[table] - T[:3, 3]) @ T[:3, :3]
    np.testing.assert_allclose(cam[:, 2], f.depth_m[table], atol=1e-5)
    v, u = np.nonzero(table)
    np.testing.assert_allclose(f.K[0, 0] * cam[:, 0] / cam[:, 2] + f.K[0, 2], u, atol=1e-3)
    np.testing.assert_allclose(f.K[1, 1] * cam[:, 1] / cam[:, 2] + f.K[1, 2], v, atol=1e-3)


def test_depth_agrees_with_pybullet_tiny_renderer():
    """An independent renderer (OpenGL-style rasterizer) sees the same boxes at the same depth.

    ER_TINY_RENDERER samples pixel (u, v) at ((u - W/2) / f, (v - (H/2 - 1)) / f) (found by
    trying half-pixel shifts), so the ray-cast camera is given that principal point here.
    """
    base: CameraConfig = ring_of_cameras(4)[1]
    c = dataclasses.replace(base, cx=base.width / 2, cy=base.height / 2 - 1)
    w = make_world(cameras=(c,))
    w.physics.step(60)
    f = w.cameras.capture(c.name)
    view = p.computeViewMatrix(c.eye, c.target, c.up)
    proj = p.computeProjectionMatrixFOV(c.fov_y_deg, c.width / c.height, c.near_m, c.far_m)
    img = p.getCameraImage(c.width, c.height, view, proj, renderer=p.ER_TINY_RENDERER,
                           physicsClientId=w.physics.client_id)
    zbuf = np.reshape(img[3], (c.height, c.width))
    seg = np.reshape(img[4], (c.height, c.width)) & ((1 << 24) - 1)
    depth_gl = c.far_m * c.near_m / (c.far_m - (c.far_m - c.near_m) * zbuf)
    boxes = [w.world.body_id(n) for n in ("table", "platform", "cube_0", "cube_1")]
    both = np.isin(f.body_ids, boxes) & (seg == f.body_ids)
    assert both.mean() > 0.4
    diff = np.abs(depth_gl[both] - f.depth_m[both])
    assert np.median(diff) < 1e-4
    assert np.mean(diff < 1e-3) > 0.97
    # they agree on what they see (up to edge pixels)
    assert np.mean(seg[np.isin(f.body_ids, boxes)] == f.body_ids[np.isin(f.body_ids, boxes)]) > 0.95
    # the robot is drawn from visual meshes there and collision hulls here: looser agreement
    robot = (f.body_ids == w.arm.body_id) & (seg == w.arm.body_id)
    if robot.sum() > 50:
        assert np.median(np.abs(depth_gl[robot] - f.depth_m[robot])) < 0.01
    w.close()


def test_depth_noise_sigma_follows_the_configured_model():
    noise = CameraNoiseConfig(sigma_a_m=0.001, sigma_b_per_m=0.01, z_ref_m=0.4, dropout=0.0,
                              grazing_dropout_deg=None, quantization_m=0.0)
    cam = CameraConfig(name="top", eye=(0.45, 0.0, 1.6), target=(0.45, 0.0, 0.0),
                       up=(1.0, 0.0, 0.0))
    tilt = CameraConfig(name="tilt", eye=(1.3, 0.0, 0.8), target=(0.4, 0.0, 0.0))
    w = make_world(noise, cameras=(cam, tilt), robot=False)
    for f in w.cameras.capture_all().values():
        ok = np.isfinite(f.true_depth_m)
        z = f.true_depth_m[ok].astype(float)
        r = (f.depth_m[ok] - f.true_depth_m[ok]).astype(float)
        s = noise.sigma(z)
        zr = r / s
        assert abs(zr.mean()) < 0.02
        assert zr.std() == pytest.approx(1.0, abs=0.03)
        # the depth dependence: per depth bin the spread matches sigma(z) of that bin
        edges = np.quantile(z, [0, 0.25, 0.5, 0.75, 1.0])
        for lo, hi in itertools.pairwise(edges):
            b = (z >= lo) & (z < hi)
            if b.sum() > 2000:
                assert r[b].std() == pytest.approx(np.sqrt(np.mean(s[b] ** 2)), rel=0.05)
    w.close()


def test_dropout_fraction_and_quantization():
    noise = CameraNoiseConfig(sigma_a_m=0.0, sigma_b_per_m=0.0, dropout=0.12,
                              grazing_dropout_deg=None, quantization_m=0.002)
    w = make_world(noise, cameras=ring_of_cameras(2), robot=False)
    for f in w.cameras.capture_all().values():
        seen = np.isfinite(f.true_depth_m)
        dropped = seen & ~np.isfinite(f.depth_m)
        assert dropped.sum() / seen.sum() == pytest.approx(0.12, abs=0.01)
        d = f.depth_m[np.isfinite(f.depth_m)] / 0.002
        np.testing.assert_allclose(d, np.round(d), atol=1e-3)
        kept = ~dropped & seen
        assert np.max(np.abs(f.depth_m[kept] - f.true_depth_m[kept])) <= 1e-3 + 1e-6
        # dropped pixels still report what their ray hit (ground truth for tests)
        assert np.all(f.body_ids[dropped] >= 0)
        assert np.all(np.isnan(f.points_world[dropped]))
    w.close()


def test_grazing_angle_dropout_removes_oblique_surfaces():
    noise = CameraNoiseConfig(sigma_a_m=0.0, sigma_b_per_m=0.0, dropout=0.0,
                              grazing_dropout_deg=70.0, quantization_m=0.0)
    cam = CameraConfig(name="low", eye=(1.4, 0.0, 0.25), target=(0.4, 0.0, 0.0))
    w = make_world(noise, cameras=(cam,), robot=False)
    f = w.cameras.capture("low")
    table = f.body_ids == w.world.body_id("table")
    _, dirs, _, _ = w.cameras._rays["low"]
    incidence = np.degrees(np.arccos(np.abs(dirs[:, 2]) / np.linalg.norm(dirs, axis=1)))
    incidence = incidence.reshape(f.depth_m.shape)
    kept = np.isfinite(f.depth_m)
    assert not np.any(kept & table & (incidence > 70.5))
    assert np.all(kept[table & (incidence < 69.5)])
    w.close()


def test_dropped_frames_and_fused_cloud():
    w = make_world(cameras=ring_of_cameras(3), robot=False)
    w.world.inject_camera_drop("cam1")
    frames = w.cameras.capture_all()
    assert frames["cam1"] is None and frames["cam0"] is not None and frames["cam2"] is not None
    assert all(f is not None for f in w.cameras.capture_all().values())
    w.world.inject_camera_drop()
    assert all(f is None for f in w.cameras.capture_all().values())
    frames = w.cameras.capture_all()
    cloud = w.cameras.fused_cloud(frames)
    assert cloud.dtype == np.float32
    assert cloud.shape == (sum(int(f.valid.sum()) for f in frames.values()), 3)
    assert np.all(np.isfinite(cloud))
    assert w.cameras.fused_cloud({"cam0": None}).shape == (0, 3)
    with pytest.raises(KeyError):
        w.cameras.capture("nope")
    w.close()


def test_no_rendering_on_ordinary_steps(monkeypatch):
    w = make_world(cameras=ring_of_cameras(2))
    calls = []
    orig = w.cameras._build_scene
    monkeypatch.setattr(w.cameras, "_build_scene", lambda: calls.append(1) or orig())
    h = w.arm.move_to_pose((0.5, 0.0, 0.3))
    w.arm.execute(h)
    w.physics.step(100)
    assert h.succeeded and calls == []
    w.cameras.capture_all()
    assert calls == [1]  # one scene snapshot serves all views of a set
    w.close()


def test_camera_sees_the_moved_robot_and_spawned_objects():
    w = make_world(cameras=(CameraConfig(name="top", eye=(0.45, 0.0, 1.4), target=(0.45, 0, 0),
                                         up=(1.0, 0.0, 0.0)),))
    robot = w.arm.body_id
    before = (w.cameras.capture("top").body_ids == robot).sum()
    name = w.world.spawn("cube", (0.3, 0.35, 0.2), size_m=0.08)
    assert (w.cameras.capture("top").body_ids == w.world.body_id(name)).sum() > 100
    w.arm.execute(w.arm.move_to_pose((0.6, -0.25, 0.15), speed=0.5))
    after = w.cameras.capture("top")
    assert (after.body_ids == robot).sum() != before
    # the robot's fingers are seen where they are
    fingers = (after.body_ids == robot) & np.isin(after.link_ids, [9, 10])
    if fingers.any():
        tool, _ = w.arm.tool_pose()
        pts = after.points_world[fingers]
        assert np.median(np.linalg.norm(pts[:, :2] - tool[:2], axis=1)) < 0.06
    assert math.isfinite(float(np.nanmean(after.depth_m)))
    w.close()


def test_noisy_cube_cloud_lies_on_the_cube_within_the_noise():
    """Default Kinect-like noise: the cube's points are off its true surface by ~sigma(z)."""
    w = build_cell(SceneConfig(cameras=ring_of_cameras(4)), seed=4)
    w.physics.step(60)
    noise = w.cameras.noise()
    center, q = w.world.pose("cube_0")
    R = Rotation.from_quat(q).as_matrix()
    half = w.world.hidden.object_size_m / 2
    cube = w.world.body_id("cube_0")
    resid, sig = [], []
    for f in w.cameras.capture_all().values():
        m = (f.body_ids == cube) & f.valid
        local = (f.points_world[m] - center) @ R
        # distance of a point to the box surface, signed (outside positive)
        out = np.linalg.norm(np.maximum(np.abs(local) - half, 0.0), axis=1)
        inside = np.minimum(np.max(np.abs(local) - half, axis=1), 0.0)
        resid.append(out + inside)
        sig.append(noise.sigma(f.true_depth_m[m]))
    r, s = np.concatenate(resid), np.concatenate(sig)
    assert len(r) > 300
    # depth noise along a ray moves a point off the surface by at most its depth error
    assert np.mean(np.abs(r) <= 3 * s + noise.quantization_m) > 0.97
    assert np.median(np.abs(r)) < np.median(s) + noise.quantization_m
    assert np.std(r) > 0.3 * np.median(s)  # and the noise is really there
    w.close()


def test_compound_objects_are_seen_part_by_part():
    """The open basket is seen with its floor inside the walls, not as the closed hull of its
    parts (pybullet returns every part's vertices unless asked for one shape)."""
    top = CameraConfig(name="top", eye=(0.45, 0.0, 1.2), target=(0.45, 0.0, 0.0),
                       up=(1.0, 0.0, 0.0))
    w = make_world(cameras=(top,), robot=False)
    name = w.world.spawn("basket", (0.45, 0.0, 0.002))
    w.physics.step(120)
    (x, y, _), _ = w.world.pose(name)
    shot = w.cameras.capture("top")
    basket = shot.body_ids == w.world.body_id(name)
    pts = shot.points_world[basket]
    # a patch inside the walls, away from the handle across the middle
    inside = (np.abs(pts[:, 0] - x - 0.06) < 0.03) & (np.abs(pts[:, 1] - y) < 0.04)
    assert inside.sum() > 50
    floor_height = np.median(pts[inside, 2])
    assert floor_height < 0.02, f"basket seen {floor_height * 1e3:.0f} mm above the table"
    assert pts[:, 2].max() > 0.08  # and its walls up to the rim
    w.close()
