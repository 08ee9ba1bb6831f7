"""The simulated cell put together: physics, world, Panda arm and gripper, cameras, tactile hand.

:func:`build_cell` is the one place these parts are built, in a fixed order (the order in which
pybullet gives out body ids): the scene's objects, the arm, its gripper, the cameras, the
tactile hand. :meth:`SimCell.reset` rebuilds them in the same order; :meth:`SimCell.nominal_copy`
is the simulator baseline's twin of a cell. The parts depend on :mod:`regrasp_cell.sim.physics`
and read the world through small protocols, so only this module knows all of them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pybullet as p

from regrasp_cell.sim.camera import CameraRig
from regrasp_cell.sim.gripper import PandaGripper
from regrasp_cell.sim.physics import Physics
from regrasp_cell.sim.randomization import HiddenParams
from regrasp_cell.sim.reality_gap import RealityGap
from regrasp_cell.sim.robot import FINGER_JOINTS, PandaArm
from regrasp_cell.sim.scene import SceneConfig
from regrasp_cell.sim.tactile_hand import TactileHand
from regrasp_cell.sim.world import SimWorld

HAND_POSE_LEN = 7
"""A tactile hand pose: x y z (m), then the quaternion qx qy qz qw."""
COPY_FINGER_SPEED_M_S = 0.1
"""Gap speed of the finger motors of a nominal copy (the gripper's default opening speed)."""


class SimCell:
    """The parts of one simulated cell; ``arm``, ``gripper``, ``cameras`` and ``hand`` are None
    when the scene has none (``with_robot``, ``cameras``, no hand pose)."""

    def __init__(self, physics: Physics, world: SimWorld,
                 hand_pose: Sequence[float] | None) -> None:
        self.physics = physics
        self.world = world
        self.hand_pose = None if hand_pose is None else tuple(float(v) for v in hand_pose)
        cfg = world.config
        self.arm = PandaArm(physics, world) if cfg.with_robot else None
        self.gripper = PandaGripper(physics, world, self.arm) if self.arm is not None else None
        self._attach_arm()
        self.cameras = (CameraRig(physics, world, cfg.cameras, world.reality_gap)
                        if cfg.cameras else None)
        self.hand = self._build_hand()

    def _attach_arm(self) -> None:
        if self.arm is not None:
            self.world.robot_body_id = self.arm.body_id
            gap = self.world.reality_gap
            if gap is not None and gap.pad_torsion_m > 0:
                self._set_pad_torsion(gap.pad_torsion_m)

    def _set_pad_torsion(self, torsion_m: float) -> None:
        """Give the finger pads the spinning friction whose combination with the nominal cube
        is ``torsion_m``: Bullet combines s_pad mu_cube + s_cube mu_pad
        (btManifoldResult::calculateCombinedSpinningFriction)."""
        assert self.arm is not None
        cubes, cid = self.world.config.cubes, self.physics.client_id
        for link in FINGER_JOINTS:
            mu_pad = p.getDynamicsInfo(self.arm.body_id, link, physicsClientId=cid)[1]
            pad = max(0.0, (torsion_m - cubes.spinning_friction * mu_pad)
                      / cubes.lateral_friction)
            p.changeDynamics(self.arm.body_id, link, spinningFriction=pad, physicsClientId=cid)

    def _build_hand(self) -> TactileHand | None:
        if self.hand_pose is None:
            return None
        return TactileHand(self.physics, self.hand_pose[:3], self.hand_pose[3:])

    def reset(self, seed: int | None = None, *, nominal: bool | None = None) -> HiddenParams:
        """Rebuild the cell at t = 0 (see :meth:`SimWorld.reset`); moves and gripper commands
        that were running end canceled, the tactile hand is a new one at its pose."""
        hidden = self.world.reset(seed, nominal=nominal)
        if self.arm is not None and self.gripper is not None:
            self.arm.load()
            self.gripper.load()
            self._attach_arm()
        if self.cameras is not None:
            self.cameras.reset()
        self.hand = self._build_hand()
        return hidden

    def rerandomize(self, seed: int) -> HiddenParams:
        """The next trial's hidden parameters, applied in place (:meth:`SimWorld.rerandomize`),
        the cameras' noise reseeded with them."""
        hidden = self.world.rerandomize(seed)
        if self.cameras is not None:
            self.cameras.reseed(hidden.noise_seed)
        return hidden

    def nominal_copy(self) -> SimCell:
        """A new cell with the nominal parameters, in this cell's current state.

        Same config, objects (by name and kind) at the same poses, arm and fingers at the same
        joint angles, at rest: the simulator baseline that does not know the hidden parameters.
        """
        twin = build_cell(self.world.config, nominal=True)
        world = self.world
        for name in list(twin.world.object_names):
            if name not in world.object_names:
                twin.world.remove(name)
        for name in world.object_names:
            pos, q = world.pose(name)
            if name not in twin.world.object_names:
                twin.world.spawn(world.object_record(name).kind, pos, q, name=name)
            twin.world.set_pose(name, pos, q)
        if (self.arm is not None and self.gripper is not None and twin.arm is not None
                and twin.gripper is not None):
            twin.arm.set_joint_positions(self.arm.joint_positions())
            g = self.gripper.finger_positions()
            for j, v in zip(FINGER_JOINTS, g, strict=True):
                p.resetJointState(twin.arm.body_id, j, float(v), 0.0,
                                  physicsClientId=twin.physics.client_id)
            twin.gripper.drive(float(np.sum(g)), self.gripper.open_force_N,
                               COPY_FINGER_SPEED_M_S)
        return twin

    def close(self) -> None:
        """Disconnect the arm's kinematic twin and the physics client."""
        if self.arm is not None:
            self.arm.close()
        self.physics.close()

    def __enter__(self) -> SimCell:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def build_cell(
    config: SceneConfig | None = None,
    *,
    seed: int | None = 0,
    nominal: bool = False,
    hidden: HiddenParams | None = None,
    sleep_threshold: float = 0.0,
    hand_pose: Sequence[float] | None = None,
    reality_gap: RealityGap | None = None,
) -> SimCell:
    """A simulated cell of ``config`` (default: SceneConfig()); ``seed``, ``nominal``,
    ``hidden``, ``sleep_threshold`` and ``reality_gap`` as :class:`SimWorld` takes them (the
    cameras see through the gap too), the tactile hand at ``hand_pose`` (x y z qx qy qz qw,
    world; None: no hand)."""
    config = config if config is not None else SceneConfig()
    if hand_pose is not None:
        pose = np.asarray(hand_pose, float).reshape(-1)
        if pose.shape != (HAND_POSE_LEN,) or not np.all(np.isfinite(pose)):
            raise ValueError(
                f"hand_pose must be {HAND_POSE_LEN} finite numbers, got {hand_pose!r}")
    config.validate()
    physics = Physics(config.time_step_hz, solver_iterations=config.solver_iterations,
                      gravity_m_s2=config.gravity)
    try:
        world = SimWorld(physics, config, seed=seed, nominal=nominal, hidden=hidden,
                         sleep_threshold=sleep_threshold, reality_gap=reality_gap)
        return SimCell(physics, world, hand_pose)
    except Exception:
        physics.close()
        raise
