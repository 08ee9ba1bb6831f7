"""The regrasp state s = (x, y, theta) of the cube in the hand frame (paper 000, Fig. 3).

Hand frame (the Panda TCP convention, the point midway between the fingertips):
    hand +y is the closing axis (the fingers move along +-y), hand +z is the approach axis
    (from the palm towards the fingertips), hand +x = y x z.
State plane: the plane of the finger pads, normal to the closing axis, where the cube can
slide and pivot between the fingertips. Its axes are
    state x = hand +x,
    state y = hand -z (from the fingertips back towards the palm; paper 000's regrasp model
              has y' = -(z - w/2) for a hand at height z above the platform),
so (state x, state y, hand y) is right-handed and theta is the cube's rotation about hand +y,
counter-clockwise from state x towards state y, folded into [-pi/4, pi/4) by the cube's
90 deg symmetry. x and y are in mm, theta in rad (paper 000 units).
A cube whose nearest face normal is tilted from the closing axis by more than a tolerance is an
out-of-plane grasp, which paper 000 counts as "not grasped".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .symmetry import _as_pose


def fold_theta(theta_rad: float | np.ndarray) -> float | np.ndarray:
    """Fold an in-plane angle into [-pi/4, pi/4) using the cube's 90 deg symmetry."""
    t = np.asarray(theta_rad, dtype=float)
    out = np.mod(t + np.pi / 4.0, np.pi / 2.0) - np.pi / 4.0
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class RegraspState:
    """Planar in-hand pose of the cube, plus what the planar model throws away."""

    x_mm: float
    y_mm: float
    theta_rad: float
    offset_closing_mm: float
    tilt_rad: float
    in_plane: bool

    def as_array(self) -> np.ndarray:
        """s = [x_mm, y_mm, theta_rad]."""
        return np.array([self.x_mm, self.y_mm, self.theta_rad])


def regrasp_state(
    T_world_hand: np.ndarray,
    T_world_cube: np.ndarray,
    *,
    tilt_tolerance_rad: float = np.deg2rad(10.0),
) -> RegraspState:
    """s = (x_mm, y_mm, theta_rad) of the cube centre and in-plane angle in the hand frame.

    ``tilt_tolerance_rad`` bounds the angle between the closing axis and the cube face normal
    nearest to it; beyond it ``in_plane`` is False (an out-of-plane grasp).
    """
    Th = _as_pose(T_world_hand, "T_world_hand")
    Tc = _as_pose(T_world_cube, "T_world_cube")
    if not tilt_tolerance_rad >= 0.0:
        raise ValueError(f"tilt_tolerance_rad: expected >= 0, got {tilt_tolerance_rad}")
    T_hand_cube = np.linalg.inv(Th) @ Tc
    p = T_hand_cube[:3, 3] * 1000.0
    R = T_hand_cube[:3, :3]
    # columns of R are the cube's axes in the hand frame; row 1 their closing-axis components
    k = int(np.argmax(np.abs(R[1, :])))
    tilt = float(np.arccos(np.clip(abs(R[1, k]), 0.0, 1.0)))
    other = R[:, (k + 1) % 3]
    # in-plane direction of another cube axis, in state coordinates (x = hand x, y = -hand z)
    theta = float(fold_theta(np.arctan2(-other[2], other[0])))
    return RegraspState(
        x_mm=float(p[0]),
        y_mm=float(-p[2]),
        theta_rad=theta,
        offset_closing_mm=float(p[1]),
        tilt_rad=tilt,
        in_plane=bool(tilt <= tilt_tolerance_rad),
    )
