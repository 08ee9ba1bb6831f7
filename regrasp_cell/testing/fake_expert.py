"""Test doubles of the expert-grasping cell's own ports (`box_grasping.trials`): no ROS, no
physics.

Over `regrasp_cell.testing.fake_world.FakeWorld` (every object a kinematic cube; the common
fakes of `fake_ports` move its hand and fingers): `FakeTableWorld` rebuilds it and sets
objects down on the table, `FakePointCameras` renders it as a table plane and the objects'
surfaces (so the real object/table split runs on it), `FakeBoxPlanner` answers with one box
around the object cloud and a top-down grasp at its centre, `FakeReachability` with scripted
flags, `FakeOutputs` keeps what the cell publishes. Faults are scripted per fake:
`FakeTableWorld.refuse` ("reset", "spawn"), `FakePointCameras.failures` and `.hide_objects`,
`FakeBoxPlanner.refuse`, `.no_boxes`, `.grasp_offset_m`, `.timeouts`, `.bug`, and
`FakeReachability.unreachable` and `.refuse`.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from box_grasping.records import ExpertTrialRecord, Outcome
from box_grasping.trials import BoxPlan, PlannedGrasp
from regrasp_cell.campaign import PointCapture, QuatPose, StepFailed
from regrasp_cell.geometry import top_down_hand
from regrasp_cell.testing.fake_ports import FakeWorldPorts
from regrasp_cell.testing.fake_world import FakeWorld

TABLE_MIN_M = (0.3, -0.2)  # the rendered table patch (x, y, m)
TABLE_MAX_M = (0.7, 0.2)
TABLE_STEP_M = 0.008
ARM_MIN_M = (0.15, -0.1, 0.1)  # the arm's links in view: a scattered volume above the table,
ARM_MAX_M = (0.3, 0.1, 0.44)  # standing on nothing; more points than the table, as in the cell,
ARM_POINTS = 3000  # so the split's up side of the table plane is where most points are
SURFACE_STEP_M = 0.004  # spacing of the rendered object surface points
FAKE_KIND = "cube"  # the fake world's one kind: every catalog object stands in as a cube
PLAN_MS = 12.5


class FakeTableWorld(FakeWorldPorts):
    """The world's operator services, with a rebuild (all objects removed) and an upright spawn
    that lets the object settle on the table (its centre half a cube above it)."""

    def __init__(self, world: FakeWorld) -> None:
        super().__init__(world)
        self.resets: list[tuple[int, bool]] = []
        self.placed: list[tuple[str, str, np.ndarray, float]] = []

    async def reset(self, seed: int, randomize: bool, what: str) -> str:
        self._refused("reset", what)
        await asyncio.sleep(0)
        for name in list(self.world.cubes):
            self.world.remove(name)
        self.resets.append((seed, randomize))
        return json.dumps({"fake": True, "seed": seed, "randomized": randomize})

    async def spawn_at(self, kind: str, name: str, pose: QuatPose, what: str) -> str:
        self._refused("spawn", what)
        rotation = Rotation.from_quat(pose.orientation_xyzw)
        yaw_rad = float(rotation.as_euler("zyx")[0])
        self.placed.append((kind, name, np.array(pose.position_m, dtype=float), yaw_rad))
        T = np.eye(4)
        T[:3, :3] = rotation.as_matrix()
        T[:3, 3] = [pose.position_m[0], pose.position_m[1], 0.5 * self.world.w]
        try:
            return self.world.spawn(FAKE_KIND, T, name)
        except ValueError as error:
            raise StepFailed(f"{what}: {error}") from error


def _cube_surface(T_world_cube: np.ndarray, size_m: float) -> np.ndarray:
    """Points on the cube's top and four sides (the cameras do not see its bottom)."""
    h = 0.5 * size_m
    u = np.arange(-h, h + 1e-9, SURFACE_STEP_M)
    a, b = (g.ravel() for g in np.meshgrid(u, u))
    side = np.full_like(a, h)
    faces = [np.stack([a, b, side], 1), np.stack([side, a, b], 1), np.stack([-side, a, b], 1),
             np.stack([a, side, b], 1), np.stack([a, -side, b], 1)]
    local = np.concatenate(faces)
    return local @ T_world_cube[:3, :3].T + T_world_cube[:3, 3]


class FakePointCameras:
    """Renders the fake world: a table patch at z = 0, the arm's links (seeded scatter) and
    every cube's visible surface."""

    def __init__(self, world: FakeWorld) -> None:
        self.world = world
        self.failures = 0  # the next this many captures fail
        self.empty = 0  # the next this many succeed with no points (a capture not taken)
        self.hide_objects = False  # render the table only
        self.requests: list[list[str]] = []
        self._arm = np.random.default_rng(0).uniform(ARM_MIN_M, ARM_MAX_M, (ARM_POINTS, 3))

    async def capture_points(self, what: str, cameras: Sequence[str] = ()) -> PointCapture:
        self.requests.append(list(cameras))
        await asyncio.sleep(0)
        if self.failures > 0:
            self.failures -= 1
            return PointCapture(False, "scripted: camera frame lost", np.zeros((0, 3)))
        if self.empty > 0:
            self.empty -= 1
            return PointCapture(True, "", np.zeros((0, 3)))
        xs = np.arange(TABLE_MIN_M[0], TABLE_MAX_M[0], TABLE_STEP_M)
        ys = np.arange(TABLE_MIN_M[1], TABLE_MAX_M[1], TABLE_STEP_M)
        gx, gy = (g.ravel() for g in np.meshgrid(xs, ys))
        parts = [np.stack([gx, gy, np.zeros_like(gx)], 1), self._arm]
        if not self.hide_objects:
            parts += [_cube_surface(T, self.world.w) for T in self.world.poses().values()]
        return PointCapture(True, "", np.concatenate(parts))


class FakeBoxPlanner:
    """One axis-aligned box around the object cloud; the expert's grasp top-down at its
    centre (moved by `grasp_offset_m`)."""

    def __init__(self) -> None:
        self.refuse = ""  # non-empty: success=false with this message (boxes still given)
        self.no_boxes = False
        self.grasp_offset_m = np.zeros(3)
        self.timeouts = 0  # the next this many calls get no answer in time
        self.bug: Exception | None = None  # raised by the next call (a defect in a port)
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    async def plan(self, object_points: np.ndarray, environment_points: np.ndarray,
                   what: str) -> BoxPlan:
        self.calls.append((np.array(object_points), np.array(environment_points)))
        await asyncio.sleep(0)
        if self.bug is not None:
            bug, self.bug = self.bug, None
            raise bug
        if self.timeouts > 0:
            self.timeouts -= 1
            raise StepFailed(f"{what}: no answer in time (scripted)", Outcome.TIMEOUT)
        lo, hi = object_points.min(axis=0), object_points.max(axis=0)
        centre = 0.5 * (lo + hi)
        T_box = np.eye(4)
        T_box[:3, 3] = centre
        boxes = () if self.no_boxes else (T_box,)
        grasp = None
        if not self.refuse and boxes:
            grasp = PlannedGrasp(top_down_hand(centre + self.grasp_offset_m), 0, "+z", "short")
        return BoxPlan(success=grasp is not None, message=self.refuse or "fake plan",
                       plan_ms=PLAN_MS, n_boxes=len(boxes), grasp=grasp,
                       T_world_top_box=T_box if boxes else None,
                       top_box_extent_m=hi - lo if boxes else None)


class FakeReachability:
    """Reachable unless scripted: the first `unreachable` poses of each call are not."""

    def __init__(self) -> None:
        self.unreachable = 0
        self.refuse = ""
        self.calls: list[int] = []

    async def reachable(self, poses: Sequence[np.ndarray], what: str) -> list[bool]:
        self.calls.append(len(poses))
        await asyncio.sleep(0)
        if self.refuse:
            raise StepFailed(f"{what}: {self.refuse}")
        return [k >= self.unreachable for k in range(len(poses))]


@dataclass
class FakeOutputs:
    """Keeps the published records and clouds, and the error lines of the trial logic."""

    records: list[ExpertTrialRecord] = field(default_factory=list)
    clouds_sent: list[tuple[int, int]] = field(default_factory=list)  # (object, table) points
    errors: list[str] = field(default_factory=list)

    def clouds(self, object_points: np.ndarray, environment_points: np.ndarray) -> None:
        self.clouds_sent.append((len(object_points), len(environment_points)))

    def publish(self, record: ExpertTrialRecord) -> None:
        self.records.append(record)

    def error(self, message: str) -> None:
        self.errors.append(message)
