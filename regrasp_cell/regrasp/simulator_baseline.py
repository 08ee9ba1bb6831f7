"""Paper 000, V.B: the simulator baseline. A pybullet world built from catalog information
only replays a trial: the cube is put in the hand at state s, placed from the fixed place pose,
regrasped with action a and lifted; grasped and s' are read from the simulator's own state. A
platform trial (Table I, second row) is replayed from the measured platform pose: the cube is put
flat on the platform there and picked with the trial's action.

It shares the cell's geometry (regrasp_cell.regrasp.task: the platform and table where the
scene config, the cell's calibration, puts them) and motion sequence with the trial runner. Its
physical parameters come from a catalog file (config/simulator_catalog.yaml: nominal cube size,
a handbook density and handbook friction pairs, the commanded grip force), as the paper's VREP
model did; nothing is read from the simulated world's generator, its hidden parameters or its
scene defaults for the cube and the frictions.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p
import yaml
from scipy.spatial.transform import Rotation

from regrasp_cell.geometry import lifted, retreat
from regrasp_cell.perception.state import regrasp_state
from regrasp_cell.sim.cell import SimCell, build_cell
from regrasp_cell.sim.robot import FINGER_JOINTS
from regrasp_cell.sim.scene import (
    CubeQueueConfig,
    PlatformConfig,
    SceneConfig,
    TableConfig,
)

from .dataset import IN_HAND, PLATFORM
from .task import PlacePose, hand_pose, platform_edge

CATALOG_FILE = "simulator_catalog.yaml"
CATALOG_DIRS = (Path(__file__).resolve().parents[2] / "config",
                Path(sys.prefix) / "share" / "regrasp_cell" / "config")
"""Where the catalog is looked up: the source tree, then the install."""


@dataclass(frozen=True)
class SimulatorCatalog:
    """What the baseline knows of the cube, the contacts and the gripper (SI units; the
    frictions are Coulomb coefficients of the contact pairs)."""

    cube_size_m: float
    cube_density_kg_m3: float
    cube_finger_friction: float
    cube_platform_friction: float
    cube_table_friction: float
    cube_spinning_friction: float
    grip_force_N: float

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                    math.isfinite(value) and value >= 0):
                raise ValueError(f"simulator_catalog.{f.name} must be a finite number >= 0, "
                                 f"got {value!r}")
        for name in ("cube_size_m", "cube_density_kg_m3", "cube_finger_friction"):
            if getattr(self, name) <= 0:
                raise ValueError(f"simulator_catalog.{name} must be > 0, got "
                                 f"{getattr(self, name)!r}")

    @classmethod
    def load(cls, path: Path | str | None = None) -> SimulatorCatalog:
        """The catalog file (default: config/simulator_catalog.yaml); ValueError names a bad
        or missing field."""
        if path is None:
            path = next((d / CATALOG_FILE for d in CATALOG_DIRS if (d / CATALOG_FILE).is_file()),
                        CATALOG_DIRS[0] / CATALOG_FILE)
        data = yaml.safe_load(Path(path).read_text())
        if isinstance(data, dict) and set(data) == {"simulator_catalog"}:
            data = data["simulator_catalog"]
        if not isinstance(data, dict):
            raise ValueError(f"simulator catalog {path}: expected a mapping, got {data!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        missing, unknown = names - set(data), set(data) - names
        if missing or unknown:
            raise ValueError(f"simulator catalog {path}: missing fields {sorted(missing)!r}, "
                             f"unknown fields {sorted(unknown)!r}")
        return cls(**data)

    def scene(self, cell: SceneConfig, finger_friction: float) -> SceneConfig:
        """The baseline's scene: the cell's calibrated geometry (platform, table, queue
        position, robot base, physics rate) with the catalog's cube and frictions, no cameras.
        Bullet multiplies the two bodies' lateral frictions, so the cube gets the cube-finger
        pair over the URDF pads' ``finger_friction`` and the others theirs over the cube's."""
        mu_cube = self.cube_finger_friction / finger_friction
        platform = None
        if cell.platform is not None:
            pl = cell.platform
            platform = PlatformConfig(center_xy=pl.center_xy, size=pl.size,
                                      edge_side=pl.edge_side,
                                      lateral_friction=self.cube_platform_friction / mu_cube)
        t = cell.table
        return SceneConfig(
            time_step_hz=cell.time_step_hz, gravity=cell.gravity,
            solver_iterations=cell.solver_iterations, robot_base_xyz=cell.robot_base_xyz,
            table=TableConfig(center_xy=t.center_xy, size=t.size, foam_depth_m=t.foam_depth_m,
                              lateral_friction=self.cube_table_friction / mu_cube),
            platform=platform,
            cubes=CubeQueueConfig(count=1, size_m=self.cube_size_m,
                                  density_kg_m3=self.cube_density_kg_m3,
                                  lateral_friction=mu_cube,
                                  spinning_friction=self.cube_spinning_friction,
                                  first_xy=cell.cubes.first_xy),
            cameras=(),
        )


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
    """Replays (s, a) in the catalog world; `predict` fits `validation.SimulatorPredict`.

    ``scene`` gives only the cell's calibrated geometry; ``catalog`` (default: the catalog
    file) everything physical."""

    scene: SceneConfig = field(default_factory=lambda: SceneConfig(cameras=()))
    catalog: SimulatorCatalog = field(default_factory=SimulatorCatalog.load)
    place: PlacePose = field(default_factory=PlacePose)
    approach_mm: float = 60.0
    lift_mm: float = 80.0
    settle_s: float = 0.5
    move_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        self.grip_force_N = self.catalog.grip_force_N
        self.cell = self._build_cell()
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

    def _build_cell(self) -> SimCell:
        """The catalog world: the URDF pads' friction is read from a bare arm first, so the
        cube's coefficient makes the catalog's cube-finger pair."""
        probe = build_cell(SceneConfig(cameras=(), platform=None, cubes=CubeQueueConfig(count=0)),
                           nominal=True, seed=0)
        assert probe.arm is not None
        finger_friction = p.getDynamicsInfo(probe.arm.body_id, FINGER_JOINTS[0],
                                            physicsClientId=probe.physics.client_id)[1]
        probe.close()
        self.world_scene = self.catalog.scene(self.scene, finger_friction)
        return build_cell(self.world_scene, nominal=True, seed=0)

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
            p.resetJointState(robot.body_id, joint, self.catalog.cube_size_m / 2,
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
        T_edge_cube[:3, 3] = [x_mm * MM, y_mm * MM, 0.5 * self.catalog.cube_size_m]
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


