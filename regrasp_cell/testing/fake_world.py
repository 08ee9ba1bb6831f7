"""A kinematic stand-in for the regrasp cell's world, for trial-logic and runner tests.

`FakeWorld` holds cubes and one hand: moves are instant, a closing gripper takes the free cube
nearest to the fingers (within `grasp_radius_m`; twice that for a scripted "grasp"), a cube
released over the platform lands flat on it, elsewhere on the table. What happens at a close
near the platform can be scripted (`regrasp_script`: "grasp", "drop", "fall", "tilt"), and pose
estimates can be scripted to fail (`estimate_failures["hand" | "platform" | "queue"]`: that many
next estimates whose crop box holds the hand / lies over the platform / elsewhere answer
POOR_FITNESS) or to be off (`hand_estimate_errors_m`: hand-frame offsets of the next in-hand
estimates), a held cube can slip out right after an in-hand estimate
(`slip_after_hand_estimate`), and the cube in play nudged (`nudge`; `FakeWorldPorts.nudges` at
the next trial starts). Ground truth is exact; estimates add seeded noise, so tests can tell
measured from true values. No ROS: `fake_ports` wraps it as campaign ports, `fake_cell` as ROS
drivers.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from regrasp_cell.campaign import EstimateFailure
from regrasp_cell.geometry import top_down_hand
from regrasp_cell.regrasp.task import PlatformEdge, on_platform, platform_edge
from regrasp_cell.sim.scene import SceneConfig

REGRASP_SCRIPT = ("grasp", "drop", "fall", "tilt")
"""Scripted outcomes of a close near the platform: held in plane, left on the platform,
knocked off the platform, held tilted out of plane."""


def _yaw_matrix(yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    return T


@dataclass
class FakeWorld:
    """Kinematic cubes, a hand and scripted outcomes (no physics)."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    grasp_radius_m: float = 0.045
    noise_m: float = 0.0005
    seed: int = 0
    initial_cubes: int | None = None
    # what an estimate of a box with no cube answers: NO_CLUSTER (some surface noise in it) or
    # NO_POINTS (none), as the real estimator does by chance
    empty_box_failure: EstimateFailure = EstimateFailure.NO_CLUSTER

    def __post_init__(self) -> None:
        self.edge: PlatformEdge = platform_edge(self.scene)
        self.rng = np.random.default_rng(self.seed)
        self.cubes: dict[str, np.ndarray] = {}
        self.held: str | None = None
        self.T_hand_cube = np.eye(4)
        self.T_world_hand = top_down_hand([0.4, 0.0, 0.4])
        self.gap_m = 0.08
        self.regrasp_script: deque[str] = deque()
        self.close_timeouts = 0  # the next n closes report TIMEOUT (fingers still creeping)
        self.estimate_failures: dict[str, int] = {"hand": 0, "platform": 0, "queue": 0}
        self.hand_estimate_errors_m: deque[np.ndarray] = deque()
        self.slip_after_hand_estimate: int | None = None  # 1-based count of in-hand estimates
        self.spawned = 0
        self.estimate_log: list[str] = []
        self.estimate_hands: list[np.ndarray] = []
        self.estimates = 0
        self.moves = 0
        count = self.scene.cubes.count if self.initial_cubes is None else self.initial_cubes
        for xy in self.scene.cubes.positions()[:count]:
            self.spawn("cube", self._queue_pose(xy))

    @property
    def w(self) -> float:
        return self.scene.cubes.size_m

    def _queue_pose(self, xy: tuple[float, float]) -> np.ndarray:
        T = _yaw_matrix(self.scene.cubes.yaw_rad)
        T[:3, 3] = [xy[0], xy[1], 0.5 * self.w]
        return T

    def spawn(self, kind: str, T_world_cube: np.ndarray, name: str = "") -> str:
        if kind != "cube":
            raise ValueError(f"kind: the fake world has only cubes, got {kind!r}")
        name = name or f"cube_{self.spawned}"
        if name in self.cubes:
            raise ValueError(f"name: {name!r} exists already")
        self.spawned += 1
        self.cubes[name] = np.array(T_world_cube, dtype=float)
        return name

    def remove(self, name: str) -> None:
        if name not in self.cubes:
            raise ValueError(f"name: no object {name!r}")
        if name == self.held:
            self.held = None
        del self.cubes[name]

    def cube_pose(self, name: str) -> np.ndarray:
        if name == self.held:
            return self.T_world_hand @ self.T_hand_cube
        return self.cubes[name]

    def poses(self) -> dict[str, np.ndarray]:
        return {name: self.cube_pose(name) for name in self.cubes}

    def nudge(self, displacement_m: np.ndarray) -> str | None:
        """Displace the cube in play by `displacement_m` (world frame): the held one (it slides
        in the hand), else the free one nearest the platform edge, as sim_world's nudge; its
        name, None without a cube."""
        d = np.asarray(displacement_m, dtype=float)
        if self.held is not None:
            self.T_hand_cube[:3, 3] += self.T_world_hand[:3, :3].T @ d
            return self.held
        if not self.cubes:
            return None
        middle = self.edge.to_world(np.array([0.0, 0.0, 0.0]))
        name = min(self.cubes, key=lambda n: float(np.linalg.norm(self.cubes[n][:3, 3] - middle)))
        self.cubes[name][:3, 3] += d
        return name

    def move(self, T_world_hand: np.ndarray) -> None:
        self.T_world_hand = np.array(T_world_hand, dtype=float)
        self.moves += 1

    def _near_platform(self) -> bool:
        p = self.edge.to_edge(self.T_world_hand[:3, 3])
        return bool(p[2] < 0.15 and -0.08 < p[0] < self.edge.top_size_m[0])

    def _nearest_free(self) -> tuple[str | None, float]:
        best, dist = None, math.inf
        for name, T in self.cubes.items():
            if name == self.held:
                continue
            d = float(np.linalg.norm(T[:3, 3] - self.T_world_hand[:3, 3]))
            if d < dist:
                best, dist = name, d
        return best, dist

    def _take(self, name: str, tilt_rad: float = 0.0) -> None:
        """Hold `name` where it is, turned so a face normal lies on the closing axis."""
        T_hand_cube = np.linalg.inv(self.T_world_hand) @ self.cubes[name]
        R = T_hand_cube[:3, :3]
        k = int(np.argmax(np.abs(R[1, :])))
        other = R[:, (k + 1) % 3]
        theta = math.atan2(other[0], other[2])
        snapped = Rotation.from_euler("y", theta) * Rotation.from_euler("x", tilt_rad)
        T_hand_cube[:3, :3] = snapped.as_matrix()
        self.T_hand_cube = T_hand_cube
        self.held = name
        self.gap_m = self.w

    def _land(self, name: str, T_world_cube: np.ndarray) -> None:
        """Put a free cube flat on the platform (if above it) or on the table."""
        p = T_world_cube[:3, 3]
        R = T_world_cube[:3, :3]
        k = int(np.argmax(np.abs(R[2, :])))
        other = R[:, (k + 1) % 3]
        T = _yaw_matrix(math.atan2(other[1], other[0]))
        T[:3, 3] = [p[0], p[1], 0.5 * self.w]
        above = self.edge.to_edge(p)
        depth, length = self.edge.top_size_m
        if 0.0 <= above[0] <= depth and abs(above[1]) <= 0.5 * length and above[2] > 0:
            T[2, 3] = self.edge.T_world_edge[2, 3] + 0.5 * self.w
        self.cubes[name] = T

    def _fall_off(self, name: str) -> None:
        """Knock a cube off the platform onto the table, outside the platform (and the queue)."""
        T = _yaw_matrix(0.3)
        T[:3, 3] = self.edge.to_world(np.array([-0.12, 0.0, 0.0]))
        T[2, 3] = 0.5 * self.w
        self.cubes[name] = T

    def open(self) -> None:
        if self.held is not None:
            name, T = self.held, self.cube_pose(self.held)
            self.held = None
            self._land(name, T)
        self.gap_m = 0.08

    def close(self) -> bool:
        """Close the fingers; True when a cube is held afterwards."""
        if self.held is not None:
            return True
        name, dist = self._nearest_free()
        scripted = self.regrasp_script.popleft() if (
            self.regrasp_script and self._near_platform()
        ) else None
        if scripted is not None and scripted not in REGRASP_SCRIPT:
            raise ValueError(f"regrasp_script: expected one of {REGRASP_SCRIPT}, got {scripted!r}")
        if name is None:
            self.gap_m = 0.0
            return False
        if scripted == "fall":
            self._fall_off(name)
        reach = 2.0 * self.grasp_radius_m if scripted else self.grasp_radius_m
        if scripted in ("drop", "fall") or dist > reach:
            self.gap_m = 0.0
            return False
        self._take(name, math.radians(35.0) if scripted == "tilt" else 0.0)
        return True

    def estimate(self, roi: tuple[np.ndarray, np.ndarray] | None
                 ) -> tuple[np.ndarray | None, EstimateFailure]:
        """(noisy T_world_cube, failure code) of the cube in the crop box nearest its centre."""
        self.estimates += 1
        region = self.region(roi)
        self.estimate_log.append(region)
        self.estimate_hands.append(np.array(self.T_world_hand))
        if self.estimate_failures.get(region, 0) > 0:
            self.estimate_failures[region] -= 1
            return None, EstimateFailure.POOR_FITNESS
        found = []
        for T in self.poses().values():
            p = T[:3, 3]
            if roi is None or (np.all(p >= roi[0]) and np.all(p <= roi[1])):
                centre = p if roi is None else 0.5 * (roi[0] + roi[1])
                found.append((float(np.linalg.norm(p - centre)), T))
        if not found:
            return None, self.empty_box_failure
        T = np.array(min(found, key=lambda f: f[0])[1])
        T[:3, 3] += self.rng.normal(0.0, self.noise_m, 3)
        T[:3, :3] = Rotation.from_rotvec(self.rng.normal(0.0, 0.004, 3)).as_matrix() @ T[:3, :3]
        if region == "hand":
            if self.hand_estimate_errors_m:
                T[:3, 3] += self.T_world_hand[:3, :3] @ self.hand_estimate_errors_m.popleft()
            if (self.held is not None
                    and self.estimate_log.count("hand") == self.slip_after_hand_estimate):
                name, T_cube = self.held, self.cube_pose(self.held)
                self.held, self.gap_m = None, 0.0
                self._land(name, T_cube)
        return T, EstimateFailure.NONE

    def region(self, roi: tuple[np.ndarray, np.ndarray] | None) -> str:
        """Which part of the cell a crop box looks at: "hand", "platform" or "queue"."""
        if roi is None:
            return "queue"
        hand = self.T_world_hand[:3, 3]
        if np.all(hand >= roi[0]) and np.all(hand <= roi[1]):
            return "hand"
        centre = self.edge.to_edge(0.5 * (roi[0] + roi[1]))
        depth, length = self.edge.top_size_m
        return "platform" if 0 <= centre[0] <= depth and abs(centre[1]) <= length else "queue"

    def cube_on_platform(self, name: str) -> bool:
        return on_platform(self.edge, self.cube_pose(name), cube_size_mm=self.w * 1000.0)
