"""Protocol plan, common random disturbances and the probe frame of a detection."""

import numpy as np
import pytest

from haptic_explore.detection import ObjectDetection
from haptic_explore.protocol import (
    disturbance_rng,
    draw_placement,
    probe_frame,
    protocol_runs,
)


def test_runs_are_run_major_with_unique_seeds():
    plan = protocol_runs(["bottle", "pipe_joint", "printed_shape"], ["grid", "bo", "ubo"], 5, 3)
    assert len(plan) == 45
    assert [p.index for p in plan] == list(range(45))
    assert len({p.seed for p in plan}) == 45 and plan[0].seed == 3000
    # every object and method gets run 0 before any gets run 1
    assert {(p.object, p.method) for p in plan[:9]} == {
        (o, m) for o in ("bottle", "pipe_joint", "printed_shape") for m in ("grid", "bo", "ubo")}
    assert all(p.run == 0 for p in plan[:9]) and all(p.run == 4 for p in plan[36:])
    with pytest.raises(ValueError, match="methods"):
        protocol_runs(["bottle"], ["random"], 1, 0)
    with pytest.raises(ValueError, match="runs"):
        protocol_runs(["bottle"], ["bo"], -1, 0)


def test_disturbances_are_seeded_and_shared_by_the_methods():
    a = draw_placement(disturbance_rng(0, 1, 2, 1), object_sigma_m=0.005, yaw_sigma_rad=0.05,
                       hand_sigma_m=0.005)
    b = draw_placement(disturbance_rng(0, 1, 2, 1), object_sigma_m=0.005, yaw_sigma_rad=0.05,
                       hand_sigma_m=0.005)
    c = draw_placement(disturbance_rng(0, 1, 3, 1), object_sigma_m=0.005, yaw_sigma_rad=0.05,
                       hand_sigma_m=0.005)
    np.testing.assert_array_equal(a.hand_m, b.hand_m)
    assert a.object_dyaw_rad == b.object_dyaw_rad
    assert not np.allclose(a.hand_m, c.hand_m)
    # the spread is the configured one
    rng = disturbance_rng(0, 0, 0, 1)
    hands = np.array([draw_placement(rng, object_sigma_m=0.0, yaw_sigma_rad=0.0,
                                     hand_sigma_m=0.004).hand_m for _ in range(4000)])
    assert hands.std(axis=0) == pytest.approx([0.004, 0.004], rel=0.05)
    with pytest.raises(ValueError, match="hand_sigma_m"):
        draw_placement(rng, object_sigma_m=0.0, yaw_sigma_rad=0.0, hand_sigma_m=-1.0)


def _detection(yaw: float) -> ObjectDetection:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return ObjectDetection(
        plane=np.array([0.0, 0.0, 1.0, 0.0]), R_cloud_box=R, origin=np.zeros(3),
        box_min=np.array([-0.03, -0.05, 0.0]), box_max=np.array([0.03, 0.05, 0.19]),
        midpoint=np.array([0.45, 0.01, 0.095]), extent=np.array([0.06, 0.10, 0.19]),
        top=0.19, midpoint_height=0.095, points=np.zeros((0, 3)), n_plane_inliers=0)


def test_probe_frame_maps_probes_to_palm_positions_and_back():
    f = probe_frame(_detection(0.0), close_z=0.22, safe_height_m=0.06, along_fraction=0.8,
                    across_half_m=0.02)
    np.testing.assert_allclose(f.bounds, [[-0.04, 0.04], [-0.02, 0.02]])
    # along is the box's second axis (world y here), across the grip axis (world x)
    np.testing.assert_allclose(f.palm_position([0.03, -0.01]), [0.44, 0.04, 0.22])
    np.testing.assert_allclose(f.palm_position([0.0, 0.0], above=True), [0.45, 0.01, 0.28])
    g = probe_frame(_detection(0.3), close_z=0.22, safe_height_m=0.06, along_fraction=1.0,
                    across_half_m=0.02)
    x = np.array([0.021, -0.013])
    np.testing.assert_allclose(g.to_probe(g.palm_position(x)[:2]), x, atol=1e-12)
    with pytest.raises(ValueError, match="across_half_m"):
        probe_frame(_detection(0.0), close_z=0.2, safe_height_m=0.06, along_fraction=1.0,
                    across_half_m=0.0)
