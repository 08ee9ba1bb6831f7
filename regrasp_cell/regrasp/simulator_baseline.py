"""Paper 000, V.B: the simulator baseline. The nominal (non-randomized) pybullet world replays a
trial: the cube is put in the hand at state s, placed from the fixed place pose, regrasped with
action a and lifted; grasped and s' are read from the simulator's own state. A platform trial
(Table I, second row) is replayed from the measured platform pose: the cube is put flat on the
platform there and picked with the trial's action.

It shares the cell's geometry (regrasp_cell.regrasp.task) and motion sequence with the trial
runner, but not the hidden "real world" parameters: like the paper's VREP model, it only knows
the nominal cube, friction and gripper.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from regrasp_cell.geometry import lifted, retreat
from regrasp_cell.perception.state import regrasp_state
from regrasp_cell.sim.cell import build_cell
from regrasp_cell.sim.robot import FINGER_JOINTS
from regrasp_cell.sim.scene import SceneConfig

from .dataset import IN_HAND, PLATFORM
from .task import PlacePose, hand_pose, platform_edge

MM = 1e-3


def hand_cube_pose(s: np.ndarray) -> np.ndarray:
    """Cube pose in the hand for in-hand state s = (x_mm, y_mm, theta_rad): the inverse of
    `regrasp_state` (state x = hand +x, state y = hand -z, theta about hand +y)."""
    x_mm, y_mm, theta = (float(v) for v in s)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.0, theta, 0.0]).as_matrix()
    T[:3, 3] = [x_mm * MM, 0.0, -y_mm * MM]
    return T


def _pose_matrix(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    T[:3, 3] = position
    return T


@dataclass
class SimulatorBaseline:
    """Replays (s, a) in the nominal world; `predict` fits `validation.SimulatorPredict`."""

    scene: SceneConfig = field(default_factory=lambda: SceneConfig(cameras=[]))
    place: PlacePose = field(default_factory=PlacePose)
    approach_mm: float = 60.0
    lift_mm: float = 80.0
    grip_force_N: float = 20.0
    settle_s: float = 0.5
    move_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        self.cell = build_cell(self.scene, nominal=True, seed=0)
        self.world = self.cell.world
        self.edge = platform_edge(self.scene)
        self.cube = "cube_0"
        for name in list(self.world.object_names):
            if name.startswith("cube_") and name != self.cube:
                self.world.remove(name)
        # every replay starts from this physics state; what restoreState does not hold still
        # lets a replay depend slightly on the one before it (s' up to ~0.5 mm in 3 of 60
        # trials, grasped rarely), so a report's replays are reproducible in its own order
        self._initial_state = p.saveState(physicsClientId=self.world.client_id)

    def _move(self, T: np.ndarray) -> bool:
        robot = self.cell.arm
        orientation = Rotation.from_matrix(T[:3, :3]).as_quat()
        handle = robot.move_to_pose(T[:3, 3], orientation, timeout_s=self.move_timeout_s)
        robot.execute(handle)
        return handle.code.name == "SUCCEEDED"

    def _gripper(self, close: bool) -> None:
        gripper = self.cell.gripper
        handle = gripper.close(force_N=self.grip_force_N) if close else gripper.open()
        self.cell.physics.run_until(lambda: handle.done, 5.0)

    def replay(self, s: np.ndarray, a: np.ndarray) -> tuple[bool, np.ndarray]:
        """(grasped, s') of one trial; s' is NaN when not grasped."""
        world, robot = self.world, self.cell.arm
        robot.cancel()
        p.restoreState(self._initial_state, physicsClientId=world.client_id)
        T_place = self.place.pose(self.edge)
        solution = robot.inverse_kinematics(
            T_place[:3, 3], Rotation.from_matrix(T_place[:3, :3]).as_quat()
        )
        robot.set_joint_positions(solution.q)
        T_cube = T_place @ hand_cube_pose(s)
        world.set_pose(self.cube, T_cube[:3, 3], Rotation.from_matrix(T_cube[:3, :3]).as_quat())
        # fingers set on the cube's faces before gravity acts, then the grip force applied
        for joint in FINGER_JOINTS:
            p.resetJointState(robot.body_id, joint, self.scene.cubes.size_m / 2,
                              physicsClientId=world.client_id)
        self._gripper(close=True)
        self._gripper(close=False)
        self.cell.physics.step_for(self.settle_s)
        if not self._move(retreat(T_place, self.approach_mm * MM)):
            return False, np.full(3, np.nan)
        T_grasp = hand_pose(self.edge, a, along_edge_mm=self.place.along_edge_mm)
        if not self._move(retreat(T_grasp, self.approach_mm * MM)):
            return False, np.full(3, np.nan)
        return self._grasp_and_lift(T_grasp)

    def replay_platform(self, s: np.ndarray, a: np.ndarray) -> tuple[bool, np.ndarray]:
        """(grasped, s') of a platform trial: platform state s = (x_mm from the edge, y_mm
        along it, theta_rad yaw), the cube flat on the platform; the hand comes from the
        approach pose of action a (at the cube's y along the edge, as the runner does)."""
        world, robot = self.world, self.cell.arm
        robot.cancel()
        p.restoreState(self._initial_state, physicsClientId=world.client_id)
        x_mm, y_mm, theta = (float(v) for v in s)
        T_edge_cube = np.eye(4)
        T_edge_cube[:3, :3] = Rotation.from_rotvec([0.0, 0.0, theta]).as_matrix()
        T_edge_cube[:3, 3] = [x_mm * MM, y_mm * MM, 0.5 * self.scene.cubes.size_m]
        T_cube = self.edge.T_world_edge @ T_edge_cube
        world.set_pose(self.cube, T_cube[:3, 3], Rotation.from_matrix(T_cube[:3, :3]).as_quat())
        T_grasp = hand_pose(self.edge, a, along_edge_mm=y_mm)
        T_approach = retreat(T_grasp, self.approach_mm * MM)
        solution = robot.inverse_kinematics(
            T_approach[:3, 3], Rotation.from_matrix(T_approach[:3, :3]).as_quat()
        )
        robot.set_joint_positions(solution.q)
        self._gripper(close=False)
        self.cell.physics.step_for(self.settle_s)
        return self._grasp_and_lift(T_grasp)

    def _grasp_and_lift(self, T_grasp: np.ndarray) -> tuple[bool, np.ndarray]:
        world, robot = self.world, self.cell.arm
        if not self._move(T_grasp):
            return False, np.full(3, np.nan)
        self._gripper(close=True)
        self._move(lifted(T_grasp, self.lift_mm * MM))
        if not self.cell.gripper.object_held():
            return False, np.full(3, np.nan)
        position, quat = robot.tool_pose()
        cube_position, cube_quat = world.pose(self.cube)
        state = regrasp_state(_pose_matrix(position, quat), _pose_matrix(cube_position, cube_quat))
        if not state.in_plane:
            return False, np.full(3, np.nan)
        return True, state.as_array()

    def predict(
        self, condition: int, s: np.ndarray, a: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Grasped (0/1) and s' for each (s, a) row of the condition (in hand or platform)."""
        if condition not in (IN_HAND, PLATFORM):
            raise ValueError(f"condition: expected {IN_HAND} (in hand) or {PLATFORM} (platform), "
                             f"got {condition!r}")
        replay = self.replay if condition == IN_HAND else self.replay_platform
        grasped = np.zeros(len(s))
        s_next = np.full((len(s), 3), np.nan)
        for k in range(len(s)):
            ok, state = replay(s[k], a[k])
            grasped[k] = float(ok)
            s_next[k] = state
        return grasped, s_next

    def close(self) -> None:
        self.cell.close()


