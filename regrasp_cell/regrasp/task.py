"""Geometry of the place-and-pick regrasp task (paper 000, III.A and Fig. 1).

Platform-edge frame E (from the cell's static calibration, the scene config):
    origin on the midpoint of the platform's straight top edge,
    E x = horizontal, perpendicular to the edge, pointing into the platform (distance from edge),
    E z = world up, E y = E z x E x (along the edge).
An action a = (d_mm, z_mm, alpha_rad) puts the hand centre (TCP) at distance d from the edge
and height z above the platform top, rotated by alpha about the closing axis. The hand frame
(see regrasp_cell.perception.state) has its closing axis hand +y = -E y and, in E coordinates,
    hand x = ( cos a, 0, -sin a ),   hand z = ( -sin a, 0, -cos a ),
which is the orientation for which paper 000's geometric model (V.A) holds:
x' = (q - d) cos a + (z - w/2) sin a and y' = (q - d) sin a - (z - w/2) cos a for a cube lying
flat with its centre at distance q from the edge. alpha = 0 is a vertical top-down grasp;
alpha = pi/2 holds the hand's state-y axis horizontal (pointing into the platform), the pose the
cube is placed from (Fig. 1), so that the cube pivots over its corner onto the platform.
Units: mm and rad for the paper's quantities, m for poses in the world (SI).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from regrasp_cell.geometry import top_down_hand
from regrasp_cell.perception.state import fold_theta
from regrasp_cell.sim.scene import CubeQueueConfig, SceneConfig

MM = 1e-3


def _finite_triplet(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    return arr


def _range(name: str, value: tuple[float, float]) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"{name}: expected finite (low, high) with low <= high, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class PlatformEdge:
    """The platform-edge frame E in the world: `T_world_edge` (4x4, m) and the edge length."""

    T_world_edge: np.ndarray
    length_m: float
    top_size_m: tuple[float, float]  # platform top extent (along E x, along E y)

    def to_world(self, p_edge_m: np.ndarray) -> np.ndarray:
        p = np.asarray(p_edge_m, dtype=float)
        return p @ self.T_world_edge[:3, :3].T + self.T_world_edge[:3, 3]

    def to_edge(self, p_world_m: np.ndarray) -> np.ndarray:
        p = np.asarray(p_world_m, dtype=float) - self.T_world_edge[:3, 3]
        return p @ self.T_world_edge[:3, :3]


def platform_edge(scene: SceneConfig) -> PlatformEdge:
    """The edge frame of the scene's platform (static calibration of the cell)."""
    pl = scene.platform
    if pl is None:
        raise ValueError("scene.platform: the regrasp task needs a platform, got None")
    pl.validate()
    cx, cy = pl.center_xy
    sx, sy, sz = pl.size
    sign = -1.0 if pl.edge_side[0] == "-" else 1.0
    axis = 0 if pl.edge_side[1] == "x" else 1
    origin = np.array([cx, cy, sz])
    origin[axis] += sign * 0.5 * (sx, sy)[axis]
    ex = np.zeros(3)
    ex[axis] = -sign
    ez = np.array([0.0, 0.0, 1.0])
    ey = np.cross(ez, ex)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = ex, ey, ez, origin
    length, depth = (sy, sx) if axis == 0 else (sx, sy)
    return PlatformEdge(T, float(length), (float(depth), float(length)))


def rotation_edge_hand(alpha_rad: float) -> np.ndarray:
    """Hand orientation in E for the action angle alpha (columns: hand x, y, z)."""
    c, s = math.cos(alpha_rad), math.sin(alpha_rad)
    return np.array([[c, 0.0, -s], [0.0, -1.0, 0.0], [-s, 0.0, -c]])


def hand_pose(edge: PlatformEdge, a: object, *, along_edge_mm: float = 0.0) -> np.ndarray:
    """T_world_hand of the regrasp action a = (d_mm, z_mm, alpha_rad).

    `along_edge_mm` places the hand along the edge (E y), e.g. at the cube's position there.
    """
    d_mm, z_mm, alpha = _finite_triplet("a", a)
    if not math.isfinite(along_edge_mm):
        raise ValueError(f"along_edge_mm: expected a finite number, got {along_edge_mm!r}")
    T_edge_hand = np.eye(4)
    T_edge_hand[:3, :3] = rotation_edge_hand(alpha)
    T_edge_hand[:3, 3] = np.array([d_mm, along_edge_mm, z_mm]) * MM
    return edge.T_world_edge @ T_edge_hand


def action_of_hand(edge: PlatformEdge, T_world_hand: np.ndarray) -> tuple[np.ndarray, float]:
    """Inverse of `hand_pose` for a hand whose closing axis is along -E y: (a, along_edge_mm)."""
    T = np.linalg.inv(edge.T_world_edge) @ np.asarray(T_world_hand, dtype=float)
    R = T[:3, :3]
    alpha = math.atan2(-R[0, 2], -R[2, 2])
    p = T[:3, 3] / MM
    return np.array([p[0], p[2], alpha]), float(p[1])


@dataclass(frozen=True)
class ActionSpace:
    """Ranges of the regrasp action a = (d_mm, z_mm, alpha_rad), sampled uniformly (IV)."""

    d_mm: tuple[float, float] = (0.0, 60.0)
    z_mm: tuple[float, float] = (15.0, 60.0)
    alpha_rad: tuple[float, float] = (0.0, math.pi / 2)

    def __post_init__(self) -> None:
        for name in ("d_mm", "z_mm", "alpha_rad"):
            object.__setattr__(self, name, _range(name, getattr(self, name)))

    @property
    def low(self) -> np.ndarray:
        return np.array([self.d_mm[0], self.z_mm[0], self.alpha_rad[0]])

    @property
    def high(self) -> np.ndarray:
        return np.array([self.d_mm[1], self.z_mm[1], self.alpha_rad[1]])

    def sample(self, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
        """One action (3,) or n actions (n, 3), uniform over the box."""
        size = 3 if n is None else (n, 3)
        return rng.uniform(self.low, self.high, size=size)

    def contains(self, a: object) -> bool:
        arr = np.asarray(a, dtype=float)
        return bool(np.all(arr >= self.low - 1e-12) and np.all(arr <= self.high + 1e-12))


@dataclass(frozen=True)
class PlacePose:
    """Where the hand releases the cube (Fig. 1): d, fixed height and angle relative to the edge.

    `d_mm` is the geometric model's c (hand centre to edge when placing).
    """

    d_mm: float = 30.0
    height_mm: float = 60.0
    alpha_rad: float = math.pi / 2
    along_edge_mm: float = 0.0

    def action(self) -> np.ndarray:
        return np.array([self.d_mm, self.height_mm, self.alpha_rad])

    def pose(self, edge: PlatformEdge) -> np.ndarray:
        return hand_pose(edge, self.action(), along_edge_mm=self.along_edge_mm)


@dataclass(frozen=True)
class PlatformState:
    """Cube on the platform relative to the edge (platform condition of Table I).

    x_mm: distance of the cube centre from the edge (E x, the geometric model's q),
    y_mm: position along the edge (E y), theta_rad: yaw about E z folded into [-pi/4, pi/4),
    height_mm: centre height above the platform top, tilt_rad: angle of the cube axis nearest
    to vertical from vertical; `flat` when it lies on a face.
    """

    x_mm: float
    y_mm: float
    theta_rad: float
    height_mm: float
    tilt_rad: float
    flat: bool

    def as_array(self) -> np.ndarray:
        return np.array([self.x_mm, self.y_mm, self.theta_rad])


def platform_state(
    edge: PlatformEdge,
    T_world_cube: np.ndarray,
    *,
    tilt_tolerance_rad: float = math.radians(10.0),
) -> PlatformState:
    """The measured platform pose of the cube in the edge frame (mm, rad)."""
    T = np.asarray(T_world_cube, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_world_cube: expected a finite 4x4 matrix, got shape {T.shape}")
    T_edge_cube = np.linalg.inv(edge.T_world_edge) @ T
    R = T_edge_cube[:3, :3]
    k = int(np.argmax(np.abs(R[2, :])))
    tilt = math.acos(min(1.0, abs(float(R[2, k]))))
    other = R[:, (k + 1) % 3]
    theta = float(fold_theta(math.atan2(other[1], other[0])))
    p = T_edge_cube[:3, 3] / MM
    return PlatformState(
        float(p[0]), float(p[1]), theta, float(p[2]), tilt, bool(tilt <= tilt_tolerance_rad)
    )


def on_platform(edge: PlatformEdge, T_world_cube: np.ndarray, *, cube_size_mm: float,
                margin_mm: float = 10.0) -> bool:
    """Whether a cube centre lies above the platform top (resting on it, not fallen off)."""
    p = edge.to_edge(np.asarray(T_world_cube, dtype=float)[:3, 3]) / MM
    depth_mm, length_mm = (v / MM for v in edge.top_size_m)
    return bool(
        -margin_mm <= p[0] <= depth_mm + margin_mm
        and abs(p[1]) <= 0.5 * length_mm + margin_mm
        and 0.0 < p[2] <= cube_size_mm + margin_mm
    )


def sample_platform_pick(
    rng: np.random.Generator,
    state: PlatformState,
    space: ActionSpace,
    *,
    d_spread_mm: float,
) -> np.ndarray:
    """Pick action for a cube on the platform: d uniform within +-d_spread_mm of the measured
    distance from the edge (so that both outcomes occur), z and alpha uniform over the space."""
    if not (math.isfinite(d_spread_mm) and d_spread_mm >= 0):
        raise ValueError(f"d_spread_mm: expected a finite number >= 0, got {d_spread_mm!r}")
    d = rng.uniform(state.x_mm - d_spread_mm, state.x_mm + d_spread_mm)
    z = rng.uniform(*space.z_mm)
    alpha = rng.uniform(*space.alpha_rad)
    return np.array([d, z, alpha])


def top_down_grasp(T_world_cube: np.ndarray) -> np.ndarray:
    """Top-down T_world_hand at the cube centre, closing across the cube face nearest to the
    world x-y direction that keeps the hand yaw in [-pi/4, pi/4) (queue picks)."""
    T = np.asarray(T_world_cube, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_world_cube: expected a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    k = int(np.argmax(np.abs(R[2, :])))
    other = R[:, (k + 1) % 3]
    return top_down_hand(T[:3, 3], float(fold_theta(math.atan2(other[1], other[0]))))


def queue_roi(cubes: CubeQueueConfig, *, margin_m: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """World crop box (min, max) over the cube queue on the table."""
    xy = np.array(cubes.positions() or [cubes.first_xy])
    half = 0.5 * cubes.size_m + margin_m
    lo = np.array([xy[:, 0].min() - half, xy[:, 1].min() - half, 0.005])
    hi = np.array([xy[:, 0].max() + half, xy[:, 1].max() + half, cubes.size_m + margin_m])
    return lo, hi


def platform_roi(
    edge: PlatformEdge, *, cube_size_m: float, margin_m: float = 0.04
) -> tuple[np.ndarray, np.ndarray]:
    """World crop box (min, max) over the platform top, up to a cube's height above it."""
    depth, length = edge.top_size_m
    corners = np.array(
        [[x, y, z] for x in (-margin_m, depth + margin_m)
         for y in (-0.5 * length - margin_m, 0.5 * length + margin_m)
         for z in (0.003, cube_size_m + margin_m)]
    )
    world = edge.to_world(corners)
    return world.min(axis=0), world.max(axis=0)


def hand_roi(T_world_hand: np.ndarray, *, half_m: float = 0.09) -> tuple[np.ndarray, np.ndarray]:
    """World crop box around the hand for in-hand estimates."""
    c = np.asarray(T_world_hand, dtype=float)[:3, 3]
    return c - half_m, c + half_m
