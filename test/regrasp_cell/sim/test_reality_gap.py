"""The declared reality gap: drawn per campaign, applied to platform, cameras, cubes and pads."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
import yaml
from scipy.spatial.transform import Rotation

from regrasp_cell.geometry import lifted
from regrasp_cell.perception.estimator import PoseEstimatorConfig
from regrasp_cell.regrasp.task import PlacePose, platform_edge
from regrasp_cell.sim.cell import build_cell
from regrasp_cell.sim.reality_gap import (
    CalibrationCheck,
    CalibrationGap,
    CameraError,
    ContactGap,
    DepthGap,
    RealityGap,
    RealityGapConfig,
    edge_pixels,
    load_reality_gap,
    reality_gap_from_dict,
)
from regrasp_cell.sim.robot import FINGER_JOINTS
from regrasp_cell.sim.scene import CameraNoiseConfig, SceneConfig, ring_of_cameras

CONFIG = Path(__file__).resolve().parents[3] / "config"
CLEAN = CameraNoiseConfig(sigma_a_m=0.0, sigma_b_per_m=0.0, dropout=0.0,
                          grazing_dropout_deg=None, quantization_m=0.0)
DECLARED = load_reality_gap("reality_gap.yaml", [CONFIG])
RAW = dataclasses.replace(DECLARED, acceptance=None)  # the declared errors, every draw accepted
SCENE_CAMERAS = SceneConfig().cameras
NAMES = [c.name for c in SCENE_CAMERAS]
POSES = {c.name: c.T_world_camera() for c in SCENE_CAMERAS}


def _gap_with_camera(error: CameraError, depth: DepthGap | None = None) -> RealityGap:
    config = RealityGapConfig(depth=depth or DepthGap())
    return RealityGap(config=config, seed=0, platform_offset=(0.0, 0.0, 0.0, 0.0),
                      cameras={"cam0": error})


def test_the_declared_gap_has_every_element() -> None:
    assert DECLARED is not None and DECLARED.scale == 1.0
    c, d, k = DECLARED.calibration, DECLARED.depth, DECLARED.contact
    assert 0.001 <= c.platform_xy_sigma_m <= 0.005 and 0.1 <= c.platform_yaw_sigma_deg <= 1.0
    assert 0.001 <= c.camera_translation_sigma_m <= 0.005
    assert 0.1 <= c.camera_rotation_sigma_deg <= 1.0
    assert d.bias_sigma_m > 0 and d.edge_flying and 0 < d.edge_drop_probability < 1
    assert k.cube_com_offset_sigma_m > 0 and k.pad_torsion_m > 0


def test_a_draw_is_a_function_of_the_seed_and_is_recorded() -> None:
    names = ["cam0", "cam1"]
    a, b, c = RAW.draw(3, names), RAW.draw(3, names), RAW.draw(4, names)
    assert a.to_dict() == b.to_dict() and a.to_dict() != c.to_dict()
    record = a.to_dict()
    assert record["seed"] == 3 and set(record["cameras"]) == set(names)
    assert record["config"]["calibration"]["camera_rotation_sigma_deg"] == 0.3
    assert a.cube_com_offset("cube_1") == b.cube_com_offset("cube_1")
    assert a.cube_com_offset("cube_1") != a.cube_com_offset("cube_2")
    zero = dataclasses.replace(RAW, scale=0.0).draw(3, names)
    assert zero.platform_offset == (0.0, 0.0, 0.0, 0.0)
    assert zero.camera("cam1").translation_m == (0.0, 0.0, 0.0)
    assert zero.cube_com_offset("cube_0") == (0.0, 0.0, 0.0) and zero.pad_torsion_m == 0.0


def test_drawn_errors_are_of_the_declared_size() -> None:
    names = [f"cam{k}" for k in range(4)]
    draws = [RAW.draw(seed, names) for seed in range(200)]
    xy = np.array([d.platform_offset[:2] for d in draws]).ravel()
    rot = np.array([d.camera(n).rotvec_rad for d in draws for n in names]).ravel()
    assert np.std(xy) == pytest.approx(DECLARED.calibration.platform_xy_sigma_m, rel=0.15)
    assert np.degrees(np.std(rot)) == pytest.approx(
        DECLARED.calibration.camera_rotation_sigma_deg, rel=0.15)


@pytest.mark.parametrize(("text", "field"), [
    ("calibration: {platform_xy_sigma_m: -0.001}", "calibration.platform_xy_sigma_m"),
    ("depth: {edge_drop_probability: 1.5}", "edge_drop_probability"),
    ("contact: {pad_radius: 0.01}", "pad_radius"),
    ("lens: {}", "lens"),
    ("depth: {edge_flying: 1}", "edge_flying"),
    ("acceptance: {max_disagreement_m: 0, check_points_m: [[0, 0, 0]]}", "max_disagreement_m"),
    ("acceptance: {max_disagreement_m: 0.004}", "check_points_m"),
    ("acceptance: {max_disagreement_m: 0.004, check_points_m: [[0, 0]]}", "check_points_m"),
    ("acceptance: {max_disagreement_m: 0.004, check_points_m: []}", "check_points_m"),
    ("acceptance: {max_disagreement_m: 0.004, check_points_m: [[0, 0, 0]], max_redraws: -1}",
     "max_redraws"),
    ("acceptance: {max_disagreement_m: 0.004, check_points_m: [[0, 0, 0]], target: 1}",
     "target"),
    ("acceptance: 3", "acceptance"),
])
def test_bad_gap_files_name_the_field(text: str, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        load_reality_gap(text)
    assert load_reality_gap("") is None
    with pytest.raises(ValueError, match="not found"):
        load_reality_gap("no_such_gap.yaml")


def test_edge_pixels_are_the_near_side_of_a_jump() -> None:
    z = np.full((4, 6), 1.0)
    z[:, 3:] = 1.05
    z[0, 0] = np.nan
    edge, far = edge_pixels(z, 0.02)
    expected = np.zeros((4, 6), bool)
    expected[:, 2] = True
    expected[1, 0] = expected[0, 1] = True  # next to the miss
    np.testing.assert_array_equal(edge, expected)
    assert far[2, 2] == pytest.approx(1.05)


def _one_camera_cell(gap: RealityGap | None):
    cam = ring_of_cameras(1)
    cfg = SceneConfig(cameras=cam, camera_noise=CLEAN)
    cell = build_cell(cfg, nominal=True, reality_gap=gap)
    cell.physics.step(30)
    return cell


def test_a_camera_offset_moves_the_points_by_the_error_not_the_belief() -> None:
    # rays leave from the true eye (calibrated eye + R t), points are put on the calibrated
    # one: every point is off the surface by exactly -R t
    t = (0.01, -0.005, 0.004)
    cell = _one_camera_cell(_gap_with_camera(CameraError(t, (0.0, 0.0, 0.0), 0.0)))
    try:
        frame = cell.cameras.capture("cam0")
        T = cell.world.config.cameras[0].T_world_camera()
        np.testing.assert_allclose(frame.T_world_camera, T)
        cube = cell.world.body_id("cube_0")
        mask = frame.body_ids == cube
        assert mask.sum() > 100
        center, q = cell.world.pose("cube_0")
        local = (frame.points_world[mask] + T[:3, :3] @ np.array(t) - center) @ \
            Rotation.from_quat(q).as_matrix()
        half = cell.world.hidden.object_size_m / 2
        # on the surface: the largest coordinate is the half size
        np.testing.assert_allclose(np.abs(local).max(axis=1), half, atol=2e-4)
        raw = (frame.points_world[mask] - center) @ Rotation.from_quat(q).as_matrix()
        assert np.abs(np.abs(raw).max(axis=1) - half).max() > 3e-3  # without the correction
    finally:
        cell.close()


def test_a_camera_rotation_shifts_far_points_more() -> None:
    clean, tilted = _one_camera_cell(None), _one_camera_cell(
        _gap_with_camera(CameraError((0.0, 0.0, 0.0), (math.radians(0.3), 0.0, 0.0), 0.0)))
    try:
        a, b = clean.cameras.capture("cam0"), tilted.cameras.capture("cam0")
        both = a.valid & b.valid & (a.body_ids == b.body_ids)
        # a 0.3 deg tilt: the same pixel sees another point, shifted by ~depth * 0.3 deg
        shift = np.linalg.norm(a.points_world[both] - b.points_world[both], axis=1)
        assert np.median(shift) == pytest.approx(np.median(a.depth_m[both]) *
                                                 math.radians(0.3), rel=0.5)
    finally:
        clean.close()
        tilted.close()


def test_depth_bias_and_flying_pixels() -> None:
    depth = DepthGap(edge_jump_m=0.02, edge_drop_probability=0.5, edge_flying=True)
    cell = _one_camera_cell(_gap_with_camera(CameraError((0.0,) * 3, (0.0,) * 3, 0.003), depth))
    try:
        f = cell.cameras.capture("cam0")
        edge, far = edge_pixels(f.true_depth_m, 0.02)
        inner = np.isfinite(f.true_depth_m) & ~edge & f.valid
        np.testing.assert_allclose((f.depth_m - f.true_depth_m)[inner], 0.003, atol=1e-6)
        dropped = edge & ~f.valid
        assert 0.35 < dropped.sum() / edge.sum() < 0.65
        kept = edge & f.valid & np.isfinite(far)
        offset = f.depth_m[kept] - 0.003 - f.true_depth_m[kept]
        assert np.all(offset >= -1e-5) and np.all(offset <= (far - f.true_depth_m)[kept] + 1e-5)
        assert np.median(offset) > 0.01  # mixed between near and far sides
    finally:
        cell.close()


def test_platform_cubes_and_pads_follow_the_gap() -> None:
    cfg = SceneConfig(cameras=())
    gap = DECLARED.draw(5, [])
    assert gap.check is not None and gap.check.accepted  # no camera, nothing to disagree
    cell = build_cell(cfg, seed=2, reality_gap=gap)
    try:
        w = cell.world
        pos, q = w.pose("platform")
        pl = cfg.platform
        dx, dy, dz, dyaw = gap.platform_offset
        np.testing.assert_allclose(pos, [pl.center_xy[0] + dx, pl.center_xy[1] + dy,
                                         0.5 * pl.size[2] + dz], atol=1e-9)
        assert Rotation.from_quat(q).as_euler("xyz")[2] == pytest.approx(dyaw, abs=1e-9)
        # the cell's calibration (what the runner uses) stays the scene config's
        assert platform_edge(cfg).T_world_edge[0, 3] == pytest.approx(pl.center_xy[0])
        for name in ("cube_0", "cube_2"):
            body = w.body_id(name)
            com = p.getDynamicsInfo(body, -1, physicsClientId=w.client_id)[3]
            np.testing.assert_allclose(com, gap.cube_com_offset(name), atol=1e-9)
            x, y = cfg.cubes.positions()[int(name[-1])]
            np.testing.assert_allclose(w.pose(name)[0][:2], [x, y], atol=1e-9)
        w.rerandomize(9)
        com = p.getDynamicsInfo(w.body_id("cube_0"), -1, physicsClientId=w.client_id)[3]
        np.testing.assert_allclose(com, gap.cube_com_offset("cube_0"), atol=1e-9)
        mu_pad = p.getDynamicsInfo(cell.arm.body_id, FINGER_JOINTS[0],
                                   physicsClientId=w.client_id)[1]
        spin_pad = p.getDynamicsInfo(cell.arm.body_id, FINGER_JOINTS[0],
                                     physicsClientId=w.client_id)[7]
        combined = spin_pad * cfg.cubes.lateral_friction + cfg.cubes.spinning_friction * mu_pad
        assert combined == pytest.approx(DECLARED.contact.pad_torsion_m)
        cell.reset(4)
        spin_after = p.getDynamicsInfo(cell.arm.body_id, FINGER_JOINTS[0],
                                       physicsClientId=w.client_id)[7]
        assert spin_after == pytest.approx(spin_pad)
    finally:
        cell.close()


def test_a_zero_gap_is_the_default_world() -> None:
    # the gap's code path with every error 0 renders and steps exactly as no gap
    zero = RealityGapConfig(CalibrationGap(), DepthGap(), ContactGap())
    cfg = SceneConfig()
    cells = [build_cell(cfg, seed=3), build_cell(cfg, seed=3,
                                                   reality_gap=zero.draw(1, ["cam0"]))]
    try:
        out = []
        for cell in cells:
            cell.physics.step_for(0.3)
            frames = cell.cameras.capture_all()
            out.append(([cell.world.pose(n) for n in cell.world.object_names],
                        {n: f.depth_m for n, f in frames.items()}))
        for (pa, qa), (pb, qb) in zip(out[0][0], out[1][0], strict=True):
            np.testing.assert_array_equal(pa, pb)
            np.testing.assert_array_equal(qa, qb)
        for name, depth in out[0][1].items():
            np.testing.assert_array_equal(depth, out[1][1][name])
    finally:
        for cell in cells:
            cell.close()


BASE_FINGERPRINT = "6153051413390cbde777ca0284c5445fcde13080310c1fe65008b5545945f688"
"""`_default_world_fingerprint()` computed on the code before the gap existed (commit b9bb49a,
pybullet 3.2.7, open3d 0.20.0): the default world must stay bit for bit what it was."""


def _default_world_fingerprint() -> str:
    import hashlib
    import json

    cell = build_cell(SceneConfig(), seed=7)
    try:
        h = hashlib.sha256()
        cell.physics.step_for(0.5)
        for pos, q in cell.world.ground_truth_poses().values():
            h.update(np.asarray(pos).tobytes())
            h.update(np.asarray(q).tobytes())
        for frame in cell.cameras.capture_all().values():
            h.update(np.nan_to_num(frame.depth_m, nan=-1).tobytes())
        cell.rerandomize(11)
        cell.physics.step_for(0.2)
        roi = (np.array([0.3, -0.3, 0.0]), np.array([0.6, 0.0, 0.2]))
        for frame in cell.cameras.capture_all(roi=roi).values():
            h.update(np.nan_to_num(frame.depth_m, nan=-1).tobytes())
        h.update(json.dumps(cell.world.hidden.to_dict(), sort_keys=True).encode())
        return h.hexdigest()
    finally:
        cell.close()


def test_the_default_world_is_bit_for_bit_as_before_the_gap() -> None:
    assert _default_world_fingerprint() == BASE_FINGERPRINT


# ------------------------------------------------------------------ calibration acceptance check
def _errors(**by_camera: CameraError) -> dict[str, CameraError]:
    zero = CameraError((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    return {n: by_camera.get(n, zero) for n in NAMES}


def test_the_check_rejects_a_draw_over_the_bound_and_accepts_one_under() -> None:
    check = DECLARED.acceptance
    assert check is not None and check.max_disagreement_m == pytest.approx(0.004)
    exact = check.judge(_errors(), POSES)
    assert exact.accepted and exact.disagreement_m == pytest.approx(0.0, abs=1e-12)
    # a camera off by t in its optical frame places every point off by -R t: the views
    # disagree by |t|, judged against the bound
    for size, accepted in ((0.003, True), (0.005, False)):
        one = check.judge(_errors(cam2=CameraError((0.0, size, 0.0), (0.0, 0.0, 0.0), 0.0)),
                          POSES)
        assert one.disagreement_m == pytest.approx(size, rel=1e-9)
        assert one.max_error_m == pytest.approx(size, rel=1e-9)
        assert one.accepted is accepted
    # a depth offset b moves a point along its ray by b |p| / z in the optical frame
    b = 0.003
    result = check.judge(_errors(cam1=CameraError((0.0,) * 3, (0.0,) * 3, b)), POSES)
    T = POSES["cam1"]
    local = (np.asarray(check.check_points_m) - T[:3, 3]) @ T[:3, :3]
    expected = (b * np.linalg.norm(local, axis=1) / local[:, 2]).max()
    assert result.disagreement_m == pytest.approx(expected, rel=1e-9) and expected > b
    # a rotation about the optical axis moves a point on that axis by nothing, one about
    # another axis by about depth * angle
    tilt = math.radians(0.3)
    roll = check.judge(_errors(cam0=CameraError((0.0,) * 3, (0.0, 0.0, tilt), 0.0)), POSES)
    pitch = check.judge(_errors(cam0=CameraError((0.0,) * 3, (tilt, 0.0, 0.0), 0.0)), POSES)
    depth = np.linalg.norm(np.asarray(check.check_points_m) - POSES["cam0"][:3, 3], axis=1)
    assert roll.disagreement_m < 0.3 * pitch.disagreement_m
    assert pitch.disagreement_m == pytest.approx(depth.max() * tilt, rel=0.1)
    assert not pitch.accepted  # 0.3 deg at 1 m: 5 mm


def test_seed_1000s_large_draw_is_rejected_and_redrawn() -> None:
    # the first draw of gap seed 1000 is the one of docs/reality_gap.md's validation finding
    # (cam0 10.2 mm off): the check rejects it, the accepted redraw agrees within the bound
    first = RAW.draw(1000, NAMES)
    assert np.linalg.norm(first.camera("cam0").translation_m) == pytest.approx(0.01023, abs=1e-5)
    verdict = DECLARED.acceptance.judge(first.cameras, POSES)
    assert not verdict.accepted and verdict.disagreement_m > 0.01
    gap = DECLARED.draw(1000, NAMES, POSES)
    assert gap.platform_offset == first.platform_offset  # the platform is not recalibrated
    assert gap.check is not None and gap.check.accepted and gap.check.rejected_draws > 0
    assert gap.check.disagreement_m <= DECLARED.acceptance.max_disagreement_m
    again = DECLARED.acceptance.judge(gap.cameras, POSES)
    assert again.disagreement_m == pytest.approx(gap.check.disagreement_m, rel=1e-9)
    record = gap.to_dict()["calibration_check"]
    assert record["rejected_draws"] == gap.check.rejected_draws and record["accepted"]
    assert json.loads(json.dumps(gap.to_dict())) == gap.to_dict()  # what sim_world records


def _loose(bound_m: float, max_redraws: int = 1000) -> RealityGapConfig:
    check = dataclasses.replace(DECLARED.acceptance, max_disagreement_m=bound_m,
                                max_redraws=max_redraws)
    return dataclasses.replace(DECLARED, acceptance=check)


def test_the_accepted_draw_is_a_function_of_the_seed_and_is_recorded() -> None:
    config = _loose(0.012)  # a bound some draws pass quickly, so the test is fast
    a, b, c = (config.draw(s, NAMES, POSES) for s in (3, 3, 4))
    assert a.to_dict() == b.to_dict() and a.to_dict() != c.to_dict()
    assert a.check.disagreement_m <= 0.012 and c.check.disagreement_m <= 0.012
    assert max(a.check.rejected_draws, c.check.rejected_draws) > 0  # fails often
    record = json.loads(json.dumps(a.to_dict()))  # as a bag holds it
    assert reality_gap_from_dict(record["config"]) == config
    assert record["calibration_check"]["disagreement_m"] == a.check.disagreement_m
    # scale 0: no error, accepted at once
    zero = dataclasses.replace(config, scale=0.0).draw(3, NAMES, POSES)
    assert zero.check.rejected_draws == 0 and zero.check.disagreement_m < 1e-12


def test_a_check_no_draw_passes_ends_with_a_clear_error() -> None:
    with pytest.raises(ValueError, match=r"acceptance.*2 draws.*max_redraws 1"):
        _loose(1e-7, max_redraws=1).draw(0, NAMES, POSES)
    with pytest.raises(ValueError, match=r"no calibrated pose for cameras \['cam3'\]"):
        DECLARED.draw(0, NAMES, {n: POSES[n] for n in NAMES[:3]})


def test_the_check_is_declared_from_the_cells_config() -> None:
    # the bound is the estimator's inlier distance; the check points are where the runner
    # looks at the cube in the hand and where a placed cube lies on the platform
    check = DECLARED.acceptance
    assert check.max_disagreement_m == PoseEstimatorConfig().fitness_distance_m
    runner = yaml.safe_load((CONFIG / "regrasp.yaml").read_text())[
        "regrasp_runner"]["ros__parameters"]
    assert not runner["scene"]  # the default scene, as the check points assume
    edge = platform_edge(SceneConfig())
    place = PlacePose(runner["place_d_mm"], runner["place_height_mm"],
                      runner["place_alpha_rad"], runner["place_along_edge_mm"])
    in_hand = lifted(place.pose(edge), runner["lift_mm"] * 1e-3)[:3, 3]
    on_platform = edge.to_world(np.array([runner["place_d_mm"] * 1e-3,
                                          runner["place_along_edge_mm"] * 1e-3,
                                          0.5 * SceneConfig().cubes.size_m]))
    np.testing.assert_allclose(check.check_points_m, [in_hand, on_platform], atol=1e-9)


def test_check_points_must_be_points() -> None:
    with pytest.raises(ValueError, match="check_points_m"):
        CalibrationCheck(0.004, (("a", 0.0, 0.0),))
