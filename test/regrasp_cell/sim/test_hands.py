"""The wide parallel gripper (regrasp_cell.sim.hands): its stroke on the arm, a 100 mm cube
spanned and lifted, and the stock hand unchanged."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from regrasp_cell.sim.cell import build_cell
from regrasp_cell.sim.hands import HAND_SPECS, HandKind, hand_spec, hand_urdf_path
from regrasp_cell.sim.robot import FINGER_JOINTS
from regrasp_cell.sim.scene import CubeQueueConfig, SceneConfig, scene_config_from_dict


def _cell(hand: str, cube_m: float = 0.05):
    cubes = CubeQueueConfig(count=1, size_m=cube_m)
    return build_cell(SceneConfig(cameras=(), hand=hand, cubes=cubes), seed=0, nominal=True)


def test_wide_urdf_changes_only_the_finger_travel():
    assert hand_urdf_path("panda").endswith("franka_panda/panda.urdf")
    cid = p.connect(p.DIRECT)
    try:
        stock = p.loadURDF(hand_urdf_path(HandKind.PANDA), useFixedBase=True, physicsClientId=cid)
        wide = p.loadURDF(hand_urdf_path(HandKind.PANDA_WIDE), useFixedBase=True,
                          physicsClientId=cid)
        n = p.getNumJoints(stock, physicsClientId=cid)
        assert p.getNumJoints(wide, physicsClientId=cid) == n
        for j in range(n):
            a = p.getJointInfo(stock, j, physicsClientId=cid)
            b = p.getJointInfo(wide, j, physicsClientId=cid)
            assert a[1] == b[1]
            if j in FINGER_JOINTS:
                assert (a[9], b[9]) == pytest.approx((0.04, 0.07))
            else:
                assert a[8:10] == b[8:10]
    finally:
        p.disconnect(physicsClientId=cid)


def test_unknown_hand_is_named():
    with pytest.raises(ValueError, match="hand must be one of"):
        hand_spec("softhand")
    with pytest.raises(ValueError, match="hand must be one of"):
        scene_config_from_dict({"hand": "softhand"})


@pytest.mark.parametrize(("hand", "stroke_m"), [("panda", 0.08), ("panda_wide", 0.14)])
def test_the_gripper_opens_to_its_stroke(hand, stroke_m):
    w = _cell(hand)
    try:
        g = w.gripper
        assert g.max_width_m == HAND_SPECS[HandKind(hand)].max_width_m == stroke_m
        assert g.execute(g.open()).succeeded
        assert g.gap_m() == pytest.approx(stroke_m, abs=1e-3)
        # a wider opening than the hand's stroke is refused, naming the field
        too_wide = g.open(stroke_m + 0.01)
        assert not too_wide.succeeded and "width_m" in too_wide.message
    finally:
        w.close()


def test_wide_hand_spans_and_lifts_a_100_mm_cube():
    w = _cell("panda_wide", cube_m=0.10)
    try:
        arm, g = w.arm, w.gripper
        c, _ = w.world.pose("cube_0")
        assert arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.12]), speed=0.4)).succeeded
        assert arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.02]), speed=0.15)).succeeded
        assert g.execute(g.close(force_N=40.0)).succeeded
        assert arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.15]), speed=0.2)).succeeded
        w.physics.step_for(1.0)
        cube, _ = w.world.pose("cube_0")
        assert cube[2] > c[2] + 0.10
        assert g.object_held()
        assert g.gap_m() == pytest.approx(0.10, abs=3e-3)
    finally:
        w.close()
