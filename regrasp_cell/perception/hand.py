"""Boxes around a parallel-jaw hand, to cut its points out of a cloud before estimating a held
object's pose. Hand frame as in `regrasp_cell.perception.state`: origin between the fingertips,
y the closing axis, z the approach axis (pointing away from the palm)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .cloud import Box

PANDA_FINGER_EXTENT_M = (0.025, 0.02, 0.045)
"""A Panda finger with its pad (x, y, z in the hand frame), centred `FINGER_CENTER_Z_M` along z."""
PANDA_FINGER_CENTER_Z_M = -0.015
PANDA_PALM_EXTENT_M = (0.07, 0.22, 0.07)
PANDA_PALM_CENTER_Z_M = -0.075


def hand_boxes(
    T_world_hand: np.ndarray,
    finger_gap_m: float,
    *,
    finger_extent_m: Sequence[float] = PANDA_FINGER_EXTENT_M,
    finger_center_z_m: float = PANDA_FINGER_CENTER_Z_M,
    palm_extent_m: Sequence[float] = PANDA_PALM_EXTENT_M,
    palm_center_z_m: float = PANDA_PALM_CENTER_Z_M,
) -> list[Box]:
    """The two finger boxes (inner faces `finger_gap_m` apart) and the palm box, world frame."""
    T = np.asarray(T_world_hand, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_world_hand: expected a finite 4x4 transform, got shape {T.shape}")
    if not (np.isfinite(finger_gap_m) and finger_gap_m >= 0.0):
        raise ValueError(f"finger_gap_m: expected a finite value >= 0, got {finger_gap_m!r}")
    boxes = []
    for sign in (-1.0, 1.0):
        T_hand_finger = np.eye(4)
        T_hand_finger[:3, 3] = [
            0.0,
            sign * (finger_gap_m / 2.0 + finger_extent_m[1] / 2.0),
            finger_center_z_m,
        ]
        boxes.append(Box.from_pose(T @ T_hand_finger, finger_extent_m))
    T_hand_palm = np.eye(4)
    T_hand_palm[2, 3] = palm_center_z_m
    boxes.append(Box.from_pose(T @ T_hand_palm, palm_extent_m))
    return boxes
