"""Test doubles of the grasp-and-drop cell's ports: no ROS, no physics.

`FakeDropWorld` holds the dropped objects and one hand, with the interface the common fakes of
`fake_ports` act on (`FakeArm`, `FakeGripper`, `FakeEstimator`, `FakeWorldPorts`): a spawned
object lands flat on the floor, a close takes the nearest object within `grasp_radius_m`
(or what `close_script` says), a move with `slips` left drops the held object, estimates
answer the scripted `estimate_failures` first. The cell's own services are faked here too:
the density server (`FakeDensityServer`: grasps just above the object, seeded densities),
the box planner, the recorder's index, the reachability check and the point cameras.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from grasp_density.grasp_drop.trials import (
    DemoGrasps,
    FitAnswer,
    FitRequest,
    GraspSample,
    ServerAnswer,
)
from regrasp_cell.campaign import EstimateFailure, PointCapture
from regrasp_cell.geometry import top_down_hand

REST_Z_M = 0.01  # height of a resting object's frame above the floor
OPEN_GAP_M = 0.08
HELD_GAP_M = 0.012  # finger gap on a held object
GRASP_HEIGHT_M = 0.02  # the fake density's grasps: this far above the object's frame
FIT_CONSTANT = 1e-6  # the C the fake fit reports


def _flat(x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x_m, y_m, REST_Z_M]
    return T


@dataclass
class FakeDropWorld:
    """Objects on a floor and one hand (no physics)."""

    seed: int = 0
    grasp_radius_m: float = 0.05
    noise_m: float = 0.0005

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.objects: dict[str, np.ndarray] = {}
        self.held: str | None = None
        self.T_world_hand = top_down_hand([0.0, 0.45, 0.45])
        self.gap_m = OPEN_GAP_M
        self.spawned = 0
        self.close_script: deque[bool] = deque()  # the next closes hold (True) or miss
        self.slips = 0  # the next this many moves with an object in hand drop it
        self.estimate_failures: deque[EstimateFailure] = deque()
        self.moves = 0

    def spawn(self, kind: str, T_world_object: np.ndarray) -> str:
        name = f"{kind}_{self.spawned}"
        self.spawned += 1
        yaw = float(np.arctan2(T_world_object[1, 0], T_world_object[0, 0]))
        self.objects[name] = _flat(T_world_object[0, 3], T_world_object[1, 3], yaw)
        return name

    def remove(self, name: str) -> None:
        if name not in self.objects:
            raise ValueError(f"name: no object {name!r}")
        if name == self.held:
            self.held = None
        del self.objects[name]

    def poses(self) -> dict[str, np.ndarray]:
        return {name: np.array(T) for name, T in self.objects.items()}

    def _let_go(self) -> None:
        if self.held is not None:
            p = self.T_world_hand[:3, 3]
            self.objects[self.held] = _flat(p[0], p[1], 0.0)
            self.held = None

    def move(self, T_world_hand: np.ndarray) -> None:
        self.T_world_hand = np.array(T_world_hand, dtype=float)
        self.moves += 1
        if self.held is not None and self.slips > 0:
            self.slips -= 1
            self._let_go()
            self.gap_m = 0.0
        elif self.held is not None:
            self.objects[self.held] = np.array(self.T_world_hand)

    def open(self) -> None:
        self._let_go()
        self.gap_m = OPEN_GAP_M

    def close(self) -> bool:
        if self.held is not None:
            return True
        hand = self.T_world_hand[:3, 3]
        near = sorted((float(np.linalg.norm(T[:3, 3] - hand)), n) for n, T in self.objects.items())
        scripted = self.close_script.popleft() if self.close_script else None
        takes = near and (scripted if scripted is not None else near[0][0] <= self.grasp_radius_m)
        if not takes:
            self.gap_m = 0.0
            return False
        self.held, self.gap_m = near[0][1], HELD_GAP_M
        return True

    def estimate(self, roi: tuple[np.ndarray, np.ndarray] | None
                 ) -> tuple[np.ndarray | None, EstimateFailure]:
        """(noisy T_world_object, failure) of the object nearest the crop box's centre."""
        if self.estimate_failures:
            return None, self.estimate_failures.popleft()
        inside = [T for n, T in self.objects.items() if n != self.held and (
            roi is None or bool(np.all(T[:3, 3] >= roi[0]) and np.all(T[:3, 3] <= roi[1])))]
        if not inside:
            return None, EstimateFailure.NO_CLUSTER
        centre = np.zeros(3) if roi is None else 0.5 * (roi[0] + roi[1])
        T = np.array(min(inside, key=lambda T: float(np.linalg.norm(T[:3, 3] - centre))))
        T[:3, 3] += self.rng.normal(0.0, self.noise_m, 3)
        return T, EstimateFailure.NONE


class FakePointCameras:
    """A few points on each object and a floor grid; `failures` next captures fail, `empty`
    next ones succeed with no points (a capture that did not happen)."""

    def __init__(self, world: FakeDropWorld) -> None:
        self.world = world
        self.failures = 0
        self.empty = 0

    async def capture_points(self, what: str) -> PointCapture:
        await asyncio.sleep(0)
        if self.failures > 0:
            self.failures -= 1
            return PointCapture(False, "scripted: camera frame lost", np.empty((0, 3)))
        if self.empty > 0:
            self.empty -= 1
            return PointCapture(True, "", np.empty((0, 3)))
        xs, ys = np.meshgrid(np.linspace(0.2, 0.8, 7), np.linspace(-0.3, 0.4, 8))
        floor = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
        objects = [T[:3, 3] + np.array([dx, 0.0, 0.0])
                   for T in self.world.objects.values() for dx in (-0.02, 0.0, 0.02)]
        return PointCapture(True, "", np.vstack([floor, *objects]) if objects else floor)


class FakeReachability:
    """Every pose reachable, unless `unreachable` next checks answer all unreachable."""

    def __init__(self) -> None:
        self.unreachable = 0
        self.asked: list[int] = []  # poses per check

    async def reachable(self, poses: Sequence[np.ndarray], what: str) -> list[bool]:
        await asyncio.sleep(0)
        self.asked.append(len(poses))
        ok = self.unreachable <= 0
        self.unreachable -= 1
        return [ok] * len(poses)


@dataclass
class FakeDensityServer:
    """Densities by name; samples are top-down grasps just above the object."""

    seed: int = 0
    saved: dict[str, str] = field(default_factory=dict)  # name -> how it was made
    calls: list[tuple[str, str]] = field(default_factory=list)  # (service, name)
    fits: list[FitRequest] = field(default_factory=list)
    samples: list[GraspSample] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    async def load(self, name: str, path: str, what: str) -> ServerAnswer:
        self.calls.append(("load", name))
        return ServerAnswer(name in self.saved, "loaded" if name in self.saved else "no file")

    async def set_initial(self, name: str, object_points_m: np.ndarray,
                          T_world_object: np.ndarray, n_particles: int,
                          what: str) -> ServerAnswer:
        self.calls.append(("set_initial", name))
        self.saved[name] = f"initial of {len(object_points_m)} points"
        return ServerAnswer(True, f"{n_particles} particles")

    async def set_particles(self, name: str, grasps: Any, T_world_object: np.ndarray,
                            what: str) -> ServerAnswer:
        self.calls.append(("set_particles", name))
        self.saved[name] = f"particles of {len(grasps)} grasps"
        return ServerAnswer(True, f"{len(grasps)} particles")

    async def fit(self, request: FitRequest, what: str) -> FitAnswer:
        self.calls.append(("fit", request.name))
        self.fits.append(request)
        self.saved[request.name] = f"fit from {request.source}"
        return FitAnswer(True, "fitted", FIT_CONSTANT)

    async def sample(self, name: str, n: int, T_world_object: np.ndarray,
                     sort_by_density: bool, what: str) -> GraspSample:
        self.calls.append(("sample", name))
        if name not in self.saved:
            return GraspSample(False, f"object: no density {name!r}", ())
        densities = self.rng.uniform(0.1, 1.0, n)
        if sort_by_density:
            densities = np.sort(densities)[::-1]
        grasps = tuple((T_world_object @ top_down_hand([0.0, 0.0, GRASP_HEIGHT_M],
                                                       float(self.rng.uniform(-1, 1))), float(d))
                       for d in densities)
        sample = GraspSample(True, "", grasps)
        self.samples.append(sample)
        return sample


@dataclass
class FakeDemoPlanner:
    """`grasps` top-down grasps at the object points' centre (none: no plan)."""

    grasps: int = 4

    async def plan(self, object_points_m: np.ndarray, environment_points_m: np.ndarray,
                   what: str) -> DemoGrasps:
        await asyncio.sleep(0)
        centre = object_points_m.mean(axis=0) if len(object_points_m) else np.zeros(3)
        poses = [top_down_hand(centre, 0.3 * k) for k in range(self.grasps)]
        return DemoGrasps(f"{self.grasps} grasps" if poses else "no box", len(poses), poses)


@dataclass
class FakeRecorderIndex:
    """The recorded outcomes a resumed campaign finds; the closed-trials wait answers `closes`."""

    recorded: list[str] = field(default_factory=list)
    closes: bool = True
    waited_for: list[int] = field(default_factory=list)

    async def outcomes(self, what: str) -> list[str]:
        await asyncio.sleep(0)
        return list(self.recorded)

    async def wait_closed(self, next_trial_id: int, timeout_s: float) -> bool:
        await asyncio.sleep(0)
        self.waited_for.append(next_trial_id)
        return self.closes
