"""Section 3.1 / Algorithm 1 on synthetic scenes: a table plane with a box on it."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from haptic_explore.detection import (
    SURFACE_COLLISION,
    TOO_WIDE,
    crop_workspace,
    detect_object,
    plan_approach,
)
from haptic_explore.errors import ApproachError, DetectionError

WS_MIN, WS_MAX = np.array([-0.20, -0.20, -0.05]), np.array([0.20, 0.20, 0.40])


def _box_surface(center_xy, size, step, rng):
    """Points on the top and four sides of a box standing on z = 0."""
    sx, sy, sz = size
    cx, cy = center_xy
    pts = []
    xs, ys = np.arange(-sx / 2, sx / 2 + 1e-9, step), np.arange(-sy / 2, sy / 2 + 1e-9, step)
    zs = np.arange(0.0, sz + 1e-9, step)
    pts += [[x, y, sz] for x in xs for y in ys]
    pts += [[x, s * sy / 2, z] for x in xs for z in zs for s in (-1, 1)]
    pts += [[s * sx / 2, y, z] for y in ys for z in zs for s in (-1, 1)]
    p = np.array(pts) + np.array([cx, cy, 0.0])
    return p + 0.0003 * rng.normal(size=p.shape)


def _scene(size=(0.06, 0.04, 0.10), center=(0.05, -0.03), seed=0):
    rng = np.random.default_rng(seed)
    g = np.arange(-0.3, 0.3, 0.005)
    table = np.array([[x, y, 0.0] for x in g for y in g])
    table[:, 2] += 0.0005 * rng.normal(size=table.shape[0])
    obj = _box_surface(center, size, 0.004, rng)
    # keep the table points under the box out (they are hidden)
    hidden = (np.abs(table[:, 0] - center[0]) < size[0] / 2) & (
        np.abs(table[:, 1] - center[1]) < size[1] / 2)
    clutter = rng.uniform([0.25, 0.25, 0.0], [0.35, 0.35, 0.2], (400, 3))  # outside workspace
    specks = np.array([-0.15, 0.15, 0.02]) + 0.002 * rng.normal(size=(20, 3))  # tiny noise blob
    return np.vstack([table[~hidden], obj, clutter, specks])


def test_crop_keeps_only_the_workspace():
    p = _scene()
    c = crop_workspace(p, WS_MIN, WS_MAX)
    inside = np.all((p >= WS_MIN) & (p <= WS_MAX), axis=1)
    assert c.shape[0] == inside.sum()
    assert np.all((c >= WS_MIN) & (c <= WS_MAX))


def test_box_on_table_gives_its_bounding_box_and_midpoint():
    det = detect_object(_scene(), workspace_min=WS_MIN, workspace_max=WS_MAX,
                        min_object_points=100)
    np.testing.assert_allclose(np.abs(det.plane[:3]), [0, 0, 1], atol=1e-2)
    assert det.plane[2] > 0
    np.testing.assert_allclose(det.extent, [0.06, 0.04, 0.10], atol=0.002)
    np.testing.assert_allclose(det.midpoint, [0.05, -0.03, 0.05], atol=0.002)
    assert det.top == pytest.approx(0.10, abs=0.002)
    corners = det.box_corners()
    np.testing.assert_allclose(corners.min(axis=0), [0.02, -0.05, 0.0], atol=0.002)
    np.testing.assert_allclose(corners.max(axis=0), [0.08, -0.01, 0.10], atol=0.002)
    # the noise blob and the clutter are not part of the object
    assert np.all(det.points[:, 0] > 0.0)


def test_tilted_scene_gives_the_same_box():
    R = Rotation.from_euler("xyz", [12, -8, 30], degrees=True)
    p = R.apply(_scene())
    lo, hi = np.full(3, -0.4), np.full(3, 0.5)
    det = detect_object(p, workspace_min=lo, workspace_max=hi, up=R.apply([0, 0, 1]),
                        box_x_axis=R.apply([1, 0, 0]), min_object_points=100)
    np.testing.assert_allclose(det.extent, [0.06, 0.04, 0.10], atol=0.002)
    np.testing.assert_allclose(det.midpoint, R.apply([0.05, -0.03, 0.05]), atol=0.002)


def test_approach_plan_two_steps():
    det = detect_object(_scene(), workspace_min=WS_MIN, workspace_max=WS_MAX)
    plan = plan_approach(det, grip_size_m=0.12, hand_offset_m=(0.01, -0.02, 0.03),
                         safe_height_m=0.10)
    np.testing.assert_allclose(plan.close, [0.06, -0.05, 0.13], atol=0.002)
    np.testing.assert_allclose(plan.above - plan.close, 0.10 * det.plane[:3], atol=1e-12)


def test_too_wide_and_too_flat_objects_fail_with_the_papers_messages():
    det = detect_object(_scene(), workspace_min=WS_MIN, workspace_max=WS_MAX)
    with pytest.raises(ApproachError) as e:
        plan_approach(det, grip_size_m=0.05)  # the box is 6 cm along the grip axis
    assert str(e.value) == "Object too wide to grasp" == TOO_WIDE == e.value.message
    flat = detect_object(_scene(size=(0.05, 0.05, 0.016)), workspace_min=WS_MIN,
                         workspace_max=WS_MAX, min_object_points=50)
    assert flat.extent[2] == pytest.approx(0.016, abs=0.002)
    with pytest.raises(ApproachError) as e:
        plan_approach(flat, grip_size_m=0.12, hand_offset_m=(0.0, 0.0, 0.03))
    assert str(e.value) == "Hand collision with surface" == SURFACE_COLLISION


def test_empty_table_and_tiny_objects_are_not_detected():
    rng = np.random.default_rng(1)
    g = np.arange(-0.3, 0.3, 0.005)
    table = np.array([[x, y, 0.0] for x in g for y in g])
    with pytest.raises(DetectionError):
        detect_object(table, workspace_min=WS_MIN, workspace_max=WS_MAX)
    speck = np.array([0.0, 0.0, 0.01]) + 0.002 * rng.normal(size=(30, 3))
    with pytest.raises(DetectionError, match="minimum"):
        detect_object(np.vstack([table, speck]), workspace_min=WS_MIN, workspace_max=WS_MAX,
                      min_object_points=100)
