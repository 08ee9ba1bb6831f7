"""Scene configuration of the simulated cell: plain dataclasses, SI units.

The world frame has z up and its origin on the table top under the robot base. The raised
platform of paper 000 (a metal block with a straight edge the cube is placed against) and a
queue of identical 50 mm wooden cubes stand on the table.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from regrasp_cell.sim.hands import hand_spec

Vec3 = tuple[float, float, float]


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _check_range(name: str, rng: tuple[float, float]) -> None:
    lo, hi = rng
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"{name} must be a finite (low, high) with low <= high, got {rng!r}")


@dataclass(frozen=True)
class TableConfig:
    """Static table slab; its top face is the plane z = 0.

    ``foam_depth_m`` > 0 covers it with foam, as the floor of paper 001 (section 5.1: "allows
    the gripper to push slightly into the floor and grasp thin objects lying on the foam
    surface"): objects rest on z = 0, the arm and hand pass through the foam without resistance
    down to a rigid base at z = -foam_depth_m (the arm's collision reflex reports contact with
    ``foam_base``). The foam's push on the fingers and the objects' sinking are not modelled.
    """

    center_xy: tuple[float, float] = (0.45, 0.0)
    size: Vec3 = (1.3, 1.3, 0.05)
    lateral_friction: float = 0.6
    foam_depth_m: float = 0.0

    def validate(self) -> None:
        if not (math.isfinite(self.foam_depth_m) and 0.0 <= self.foam_depth_m <= 0.2):
            raise ValueError(
                f"table.foam_depth_m must be in [0, 0.2] m, got {self.foam_depth_m!r}")


@dataclass(frozen=True)
class PlatformConfig:
    """Raised platform with a straight top edge (paper 000, Fig. 1/2).

    The edge used for the regrasp is the top edge on the platform's ``edge_side`` face, one of
    ``"-x" "+x" "-y" "+y"``.
    """

    center_xy: tuple[float, float] = (0.55, 0.15)
    size: Vec3 = (0.24, 0.16, 0.10)
    edge_side: str = "-y"
    lateral_friction: float = 0.4

    def validate(self) -> None:
        if self.edge_side not in ("-x", "+x", "-y", "+y"):
            raise ValueError(
                f"platform.edge_side must be one of -x +x -y +y, got {self.edge_side!r}"
            )
        for i, s in enumerate(self.size):
            _check_positive(f"platform.size[{i}]", s)


@dataclass(frozen=True)
class CubeQueueConfig:
    """A row of identical wooden cubes on the table (paper 000's queue of fresh blocks)."""

    count: int = 3
    size_m: float = 0.05
    density_kg_m3: float = 650.0
    lateral_friction: float = 0.6
    spinning_friction: float = 0.002
    first_xy: tuple[float, float] = (0.45, -0.20)
    step_xy: tuple[float, float] = (0.0, -0.09)
    yaw_rad: float = 0.0

    @property
    def mass_kg(self) -> float:
        return self.density_kg_m3 * self.size_m**3

    def positions(self) -> list[tuple[float, float]]:
        return [
            (self.first_xy[0] + k * self.step_xy[0], self.first_xy[1] + k * self.step_xy[1])
            for k in range(self.count)
        ]


@dataclass(frozen=True)
class CameraNoiseConfig:
    """Kinect-like depth noise.

    sigma(z) = sigma_a_m + sigma_b_per_m * (z - z_ref_m)^2, the axial model Nguyen, Izadi and
    Lovell (3DIMPVT 2012) fitted to a Kinect; random per-pixel dropout with probability
    ``dropout``; extra dropout where the surface is seen at more than ``grazing_dropout_deg``
    from its normal (None: off); depth rounded to ``quantization_m`` (Kinect v2 reports mm).
    """

    sigma_a_m: float = 0.0012
    sigma_b_per_m: float = 0.0019
    z_ref_m: float = 0.4
    dropout: float = 0.02
    grazing_dropout_deg: float | None = 82.0
    quantization_m: float = 0.001

    def sigma(self, z: np.ndarray) -> np.ndarray:
        return self.sigma_a_m + self.sigma_b_per_m * (np.asarray(z) - self.z_ref_m) ** 2

    def validate(self) -> None:
        for name in ("sigma_a_m", "sigma_b_per_m", "quantization_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"camera noise {name} must be >= 0, got {v!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"camera noise dropout must be in [0, 1), got {self.dropout!r}")


@dataclass(frozen=True)
class CameraConfig:
    """A depth camera: pinhole intrinsics (pixels) and a pose looking at ``target``.

    Pixel (u, v) (column, row) looks along ((u - cx) / fx, (v - cy) / fy, 1) in the optical
    frame, the OpenCV / ROS CameraInfo convention; cx, cy default to the image centre.
    """

    name: str
    eye: Vec3
    target: Vec3
    up: Vec3 = (0.0, 0.0, 1.0)
    width: int = 320
    height: int = 240
    fx: float = 228.0
    fy: float = 228.0
    cx: float | None = None
    cy: float | None = None
    near_m: float = 0.3
    far_m: float = 4.5

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        cx = (self.width - 1) / 2.0 if self.cx is None else self.cx
        cy = (self.height - 1) / 2.0 if self.cy is None else self.cy
        return np.array([[self.fx, 0.0, cx], [0.0, self.fy, cy], [0.0, 0.0, 1.0]])

    @property
    def fov_y_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.height / (2.0 * self.fy)))

    def T_world_camera(self) -> np.ndarray:  # noqa: N802
        """Pose of the optical frame (x right, y down, z forward) in the world."""
        eye = np.asarray(self.eye, float)
        z = np.asarray(self.target, float) - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, np.asarray(self.up, float))
        if np.linalg.norm(x) < 1e-9:
            raise ValueError(f"camera {self.name!r}: up {self.up!r} is parallel to the view axis")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
        return T

    def validate(self) -> None:
        if not self.name:
            raise ValueError("camera name must be non-empty")
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v > 0):
                raise ValueError(f"camera {self.name!r} {name} must be a positive int, got {v!r}")
        for name in ("fx", "fy", "near_m", "far_m"):
            _check_positive(f"camera {self.name!r} {name}", getattr(self, name))
        if self.far_m <= self.near_m:
            raise ValueError(f"camera {self.name!r}: far_m must exceed near_m")
        if not np.all(np.isfinite(self.eye + self.target + self.up)):
            raise ValueError(f"camera {self.name!r}: eye/target/up must be finite")
        self.T_world_camera()


def ring_of_cameras(
    n: int,
    target: Vec3 = (0.5, 0.05, 0.12),
    radius_m: float = 0.9,
    height_m: float = 0.75,
    start_deg: float = 20.0,
    **camera_kwargs: float,
) -> tuple[CameraConfig, ...]:
    """``n`` cameras on a circle around ``target`` all looking at it (paper 000: four Kinects)."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    cams = []
    for k in range(n):
        a = math.radians(start_deg + 360.0 * k / n)
        eye = (target[0] + radius_m * math.cos(a), target[1] + radius_m * math.sin(a), height_m)
        cams.append(CameraConfig(name=f"cam{k}", eye=eye, target=target, **camera_kwargs))
    return tuple(cams)


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges of the per-trial hidden parameters of the simulated "real world".

    Scales multiply the nominal values of the scene; ranges are uniform (low, high).
    """

    object_friction_scale: tuple[float, float] = (0.7, 1.3)
    platform_friction_scale: tuple[float, float] = (0.7, 1.3)
    object_mass_scale: tuple[float, float] = (0.8, 1.2)
    object_size_tolerance_m: float = 0.0005
    gripper_force_scale: tuple[float, float] = (0.85, 1.15)
    actuation_sigma_m: tuple[float, float] = (0.0002, 0.0010)
    camera_sigma_scale: tuple[float, float] = (0.8, 1.25)
    camera_dropout: tuple[float, float] = (0.01, 0.05)

    def validate(self) -> None:
        for name in (
            "object_friction_scale",
            "platform_friction_scale",
            "object_mass_scale",
            "gripper_force_scale",
            "actuation_sigma_m",
            "camera_sigma_scale",
            "camera_dropout",
        ):
            _check_range(f"randomization.{name}", getattr(self, name))
        if not (self.object_size_tolerance_m >= 0):
            raise ValueError("randomization.object_size_tolerance_m must be >= 0")


@dataclass(frozen=True)
class SceneConfig:
    """Everything needed to build a world: physics, table, platform, cubes, cameras."""

    time_step_hz: int = 240
    gravity: float = -9.81
    solver_iterations: int = 50
    robot_base_xyz: Vec3 = (0.0, 0.0, 0.0)
    table: TableConfig = field(default_factory=TableConfig)
    platform: PlatformConfig | None = field(default_factory=PlatformConfig)
    cubes: CubeQueueConfig = field(default_factory=CubeQueueConfig)
    cameras: tuple[CameraConfig, ...] = field(default_factory=lambda: ring_of_cameras(4))
    camera_noise: CameraNoiseConfig = field(default_factory=CameraNoiseConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    with_robot: bool = True
    hand: str = "panda"  # regrasp_cell.sim.hands.HandKind: the gripper on the arm

    def validate(self) -> None:
        hand_spec(self.hand)
        if not (isinstance(self.time_step_hz, int) and self.time_step_hz > 0):
            raise ValueError(f"time_step_hz must be a positive int, got {self.time_step_hz!r}")
        if not (isinstance(self.solver_iterations, int) and self.solver_iterations > 0):
            raise ValueError(
                f"solver_iterations must be a positive int, got {self.solver_iterations!r}"
            )
        self.table.validate()
        if self.platform is not None:
            self.platform.validate()
        if self.cubes.count < 0:
            raise ValueError(f"cubes.count must be >= 0, got {self.cubes.count!r}")
        _check_positive("cubes.size_m", self.cubes.size_m)
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names!r}")
        for c in self.cameras:
            c.validate()
        self.camera_noise.validate()
        self.randomization.validate()


_NESTED = {
    "table": TableConfig,
    "platform": PlatformConfig,
    "cubes": CubeQueueConfig,
    "camera_noise": CameraNoiseConfig,
    "randomization": RandomizationConfig,
}


def _tuplify(v: object) -> object:
    return tuple(_tuplify(x) for x in v) if isinstance(v, list | tuple) else v


def _build(cls: type, d: dict, where: str) -> object:
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a mapping, got {d!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"{where} has unknown fields {sorted(unknown)!r}")
    return cls(**{k: _tuplify(v) for k, v in d.items()})


def scene_config_from_dict(d: dict) -> SceneConfig:
    """Build and validate a :class:`SceneConfig` from nested plain data (YAML / JSON)."""
    if not isinstance(d, dict):
        raise ValueError(f"scene config must be a mapping, got {d!r}")
    unknown = set(d) - {f.name for f in dataclasses.fields(SceneConfig)}
    if unknown:
        raise ValueError(f"scene config has unknown fields {sorted(unknown)!r}")
    kw: dict = {}
    for k, v in d.items():
        if k in _NESTED:
            kw[k] = None if (k == "platform" and v is None) else _build(_NESTED[k], v, k)
        elif k == "cameras":
            if not isinstance(v, list | tuple):
                raise ValueError(f"cameras must be a list, got {v!r}")
            kw[k] = tuple(_build(CameraConfig, c, f"cameras[{i}]") for i, c in enumerate(v))
        else:
            kw[k] = _tuplify(v)
    cfg = SceneConfig(**kw)
    cfg.validate()
    return cfg


def scene_config_to_dict(cfg: SceneConfig) -> dict:
    """Plain nested data (lists for tuples) that :func:`scene_config_from_dict` reads back."""

    def plain(v: object) -> object:
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


def yaml_parameter(text: str, name: str, search_dirs: Iterable[Path] = ()) -> Any:
    """The YAML document a parameter `name` gives, inline or as a file's path.

    One line that names an existing file, or ends in .yaml/.yml, is a path: as given, else
    relative to the first of `search_dirs` that holds it. A document whose only key is `name`
    is unwrapped (a parameter file's section). ValueError names the parameter."""
    candidate = text.strip()
    if "\n" not in candidate and (candidate.endswith((".yaml", ".yml"))
                                  or Path(candidate).is_file()):
        path = Path(candidate)
        if not path.is_absolute() and not path.exists():
            path = next((d / path for d in search_dirs if (d / path).exists()), path)
        if not path.is_file():
            raise ValueError(f"parameter '{name}': file {candidate!r} not found")
        text = path.read_text()
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f"parameter '{name}' is not valid YAML: {error}") from None
    if isinstance(data, dict) and set(data) == {name}:
        data = data[name]
    return data


def load_scene(text: str, search_dirs: Iterable[Path] = ()) -> SceneConfig:
    """The scene config from a YAML mapping or a YAML file's path ('' = the defaults; the
    rules of `yaml_parameter`). ValueError names the parameter 'scene'."""
    if not text.strip():
        return SceneConfig()
    data = yaml_parameter(text, "scene", search_dirs)
    try:
        return scene_config_from_dict(data or {})
    except (TypeError, ValueError) as error:
        raise ValueError(f"parameter 'scene': {error}") from None
