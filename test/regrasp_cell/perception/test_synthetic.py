"""The synthetic scan generator's noise model, checked on a plane facing the camera."""

import numpy as np
import pytest

from regrasp_cell.perception.synthetic import (
    DepthNoise,
    PinholeCamera,
    box_mesh,
    cube_in_hand_scan,
    cube_on_table_scan,
    look_at,
    scan_scene,
)

CAM = PinholeCamera(width=160, height=120, hfov_deg=40.0)


def _plane_scan(noise, height=0.7, seed=0):
    T_table = np.eye(4)
    T_table[2, 3] = -0.005
    cams = [look_at([0, 0, height], [0, 0, 0], up=(0, 1, 0))]
    views = scan_scene([(box_mesh([2.0, 2.0, 0.01]), T_table)], cams, np.random.default_rng(seed),
                       camera=CAM, noise=noise)
    return views[0]


def test_noise_free_points_lie_on_the_surface():
    v = _plane_scan(DepthNoise(sigma_m=0.0, quantization_m=0.0, dropout=0.0))
    assert v.shape == (120, 160, 3)
    assert np.isfinite(v).all()
    assert np.abs(v[..., 2]).max() < 1e-5


def test_depth_noise_sigma_quantization_and_dropout():
    noise = DepthNoise(sigma_m=0.0015, reference_depth_m=0.7, quantization_m=0.001, dropout=0.1)
    v = _plane_scan(noise)
    ok = np.isfinite(v).all(axis=-1)
    assert ok.mean() == pytest.approx(0.9, abs=0.01)
    z = v[ok][:, 2]
    # depth 0.7 m everywhere on a plane normal to the optical axis: std = sqrt(sigma^2 + q^2/12)
    assert z.std() == pytest.approx(np.sqrt(0.0015**2 + 0.001**2 / 12), rel=0.05)
    steps = (0.7 - z) / 0.001
    assert np.abs(steps - np.round(steps)).max() < 1e-3


def test_noise_grows_with_depth_squared():
    noise = DepthNoise(sigma_m=0.0015, reference_depth_m=0.7, quantization_m=0.0, dropout=0.0)
    z = _plane_scan(noise, height=1.4)[..., 2]
    assert z.std() == pytest.approx(4 * 0.0015, rel=0.05)


def test_scenes_have_points_on_the_cube_and_fingers_as_boxes():
    rng = np.random.default_rng(5)
    s = cube_on_table_scan(rng, camera=CAM)
    assert len(s.views) == 4 and s.points.shape == (4 * 120 * 160, 3)
    p = s.points[np.isfinite(s.points).all(axis=1)]
    local = (p - s.T_world_object[:3, 3]) @ s.T_world_object[:3, :3]
    on_cube = np.all(np.abs(local) <= 0.025 + 0.005, axis=1) & (p[:, 2] > 0.005)
    assert on_cube.sum() > 200
    h = cube_in_hand_scan(rng, camera=CAM)
    assert len(h.finger_boxes) == 3 and h.T_world_hand is not None
    T_hc = np.linalg.inv(h.T_world_hand) @ h.T_world_object
    assert abs(T_hc[1, 3]) < 1e-12


def test_extrinsic_error_moves_a_view_rigidly():
    clean = _plane_scan(DepthNoise(sigma_m=0.0, quantization_m=0.0, dropout=0.0))
    moved = _plane_scan(DepthNoise(sigma_m=0.0, quantization_m=0.0, dropout=0.0,
                                   extrinsic_sigma_m=0.002, extrinsic_sigma_deg=0.5))
    a, b = clean.reshape(-1, 3), moved.reshape(-1, 3)
    d = np.linalg.norm(b - a, axis=1)
    assert d.mean() > 5e-4
    # rigid: pairwise distances are preserved
    i, j = np.arange(0, len(a), 97), np.arange(50, len(a), 97)[: len(np.arange(0, len(a), 97))]
    i = i[: len(j)]
    assert np.allclose(np.linalg.norm(a[i] - a[j], axis=1), np.linalg.norm(b[i] - b[j], axis=1),
                       atol=1e-6)
