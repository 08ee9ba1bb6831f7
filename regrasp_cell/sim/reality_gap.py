"""A declared reality gap: what a real cell has and the simulator baseline leaves out.

The gap is written down before any run (config/reality_gap.yaml, each value with its source)
and is a world option, off by default. One campaign draws one :class:`RealityGap` from the
campaign's seed: a fixed calibration error of the platform's pose and of each camera's
extrinsics (the cell keeps believing the nominal poses of the scene config), a per-camera
depth offset and flying pixels at depth edges (time-of-flight sensor effects beside the
scene's axial noise and quantisation), a per-cube offset of the centre of mass and the
torsional friction of the finger pads' contact patch. ``to_dict`` is what the bags record.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from regrasp_cell.sim.scene import yaml_parameter

GAP_STREAM = 0x6A9
"""Second word of the gap's seeds, so no draw equals another stream of the same seed."""


def _nonnegative(where: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value >= 0):
        raise ValueError(f"reality_gap.{where} must be a finite number >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class CalibrationGap:
    """Standard deviations of the fixed calibration errors (per axis, Gaussian)."""

    platform_xy_sigma_m: float = 0.0
    platform_z_sigma_m: float = 0.0
    platform_yaw_sigma_deg: float = 0.0
    camera_translation_sigma_m: float = 0.0
    camera_rotation_sigma_deg: float = 0.0


@dataclass(frozen=True)
class DepthGap:
    """Depth sensor effects the scene's noise model leaves out."""

    bias_sigma_m: float = 0.0
    """Per-camera constant depth offset (a time-of-flight camera's systematic error)."""
    edge_jump_m: float = 0.02
    """A pixel whose true depth differs from a 4-neighbour's (or borders a miss) by more is on
    a depth edge."""
    edge_drop_probability: float = 0.0
    """Probability that an edge pixel has no return; the others are flying pixels."""
    edge_flying: bool = False
    """Edge pixels not dropped return a depth drawn uniformly between theirs and the farthest
    4-neighbour's (mixed pixels of a time-of-flight camera)."""


@dataclass(frozen=True)
class ContactGap:
    """Contact effects of a real cube and hand that the rigid point-contact model misses."""

    cube_com_offset_sigma_m: float = 0.0
    """Per-cube offset of the centre of mass from the cube's centre (per axis)."""
    pad_torsion_m: float = 0.0
    """Torsional friction of a finger pad's contact patch as Bullet's combined spinning
    friction (torque limit / normal force, m); 0 keeps the URDF's value."""


@dataclass(frozen=True)
class RealityGapConfig:
    """The declared gap: the distributions a campaign's :class:`RealityGap` is drawn from;
    ``scale`` multiplies every standard deviation and size (sensitivity studies, 1 = declared)."""

    calibration: CalibrationGap = dataclasses.field(default_factory=CalibrationGap)
    depth: DepthGap = dataclasses.field(default_factory=DepthGap)
    contact: ContactGap = dataclasses.field(default_factory=ContactGap)
    scale: float = 1.0

    def __post_init__(self) -> None:
        for part in ("calibration", "depth", "contact"):
            for f in dataclasses.fields(getattr(self, part)):
                value = getattr(getattr(self, part), f.name)
                if f.type == "bool" or isinstance(value, bool):
                    if not isinstance(value, bool):
                        raise ValueError(f"reality_gap.{part}.{f.name} must be a bool, "
                                         f"got {value!r}")
                    continue
                _nonnegative(f"{part}.{f.name}", value)
        if not 0.0 <= self.depth.edge_drop_probability <= 1.0:
            raise ValueError("reality_gap.depth.edge_drop_probability must be in [0, 1], got "
                             f"{self.depth.edge_drop_probability!r}")
        if self.depth.edge_jump_m <= 0:
            raise ValueError(f"reality_gap.depth.edge_jump_m must be > 0, got "
                             f"{self.depth.edge_jump_m!r}")
        _nonnegative("scale", self.scale)

    def draw(self, seed: int, camera_names: list[str]) -> RealityGap:
        """The campaign's fixed errors, drawn from ``seed`` (one draw per camera, in order)."""
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"reality_gap seed must be a non-negative int, got {seed!r}")
        rng = np.random.default_rng([int(seed), GAP_STREAM])
        c, k = self.calibration, self.scale
        platform = (*(rng.normal(0.0, k * c.platform_xy_sigma_m, 2)),
                    float(rng.normal(0.0, k * c.platform_z_sigma_m)),
                    float(rng.normal(0.0, math.radians(k * c.platform_yaw_sigma_deg))))
        cameras = {}
        for name in camera_names:
            t = rng.normal(0.0, k * c.camera_translation_sigma_m, 3)
            r = rng.normal(0.0, math.radians(k * c.camera_rotation_sigma_deg), 3)
            b = float(rng.normal(0.0, k * self.depth.bias_sigma_m))
            cameras[name] = CameraError(tuple(float(v) for v in t),
                                        tuple(float(v) for v in r), b)
        return RealityGap(config=self, seed=int(seed),
                          platform_offset=tuple(float(v) for v in platform), cameras=cameras)


@dataclass(frozen=True)
class CameraError:
    """One camera's true pose relative to its calibrated one, T_true = T_nominal @ delta with
    delta = (rotation vector ``rotvec_rad``, translation ``translation_m``) in the optical
    frame, and its constant depth offset."""

    translation_m: tuple[float, float, float]
    rotvec_rad: tuple[float, float, float]
    depth_bias_m: float

    def delta(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(self.rotvec_rad).as_matrix()
        T[:3, 3] = self.translation_m
        return T


@dataclass(frozen=True)
class RealityGap:
    """One campaign's drawn gap: the platform's true offset (dx, dy, dz m, dyaw rad, world),
    the cameras' true poses, and the rules for per-cube and per-pixel effects."""

    config: RealityGapConfig
    seed: int
    platform_offset: tuple[float, float, float, float]
    cameras: dict[str, CameraError]

    def camera(self, name: str) -> CameraError:
        return self.cameras.get(name, CameraError((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0))

    def cube_com_offset(self, name: str) -> tuple[float, float, float]:
        """The centre-of-mass offset of the physical cube ``name`` (same name, same cube)."""
        sigma = self.config.scale * self.config.contact.cube_com_offset_sigma_m
        rng = np.random.default_rng([self.seed, GAP_STREAM, zlib.crc32(name.encode())])
        return tuple(float(v) for v in rng.normal(0.0, sigma, 3))

    @property
    def pad_torsion_m(self) -> float:
        return self.config.scale * self.config.contact.pad_torsion_m

    def to_dict(self) -> dict[str, Any]:
        """What a bag records of the gap (the drawn errors and the declared config)."""
        return {
            "seed": self.seed,
            "config": dataclasses.asdict(self.config),
            "platform_offset_m_rad": list(self.platform_offset),
            "cameras": {n: {"translation_m": list(e.translation_m),
                            "rotvec_rad": list(e.rotvec_rad), "depth_bias_m": e.depth_bias_m}
                        for n, e in self.cameras.items()},
        }


_PARTS = {"calibration": CalibrationGap, "depth": DepthGap, "contact": ContactGap}


def reality_gap_from_dict(d: object) -> RealityGapConfig:
    """The declared gap from plain data (a YAML mapping); ValueError names a bad field."""
    if not isinstance(d, dict):
        raise ValueError(f"reality_gap must be a mapping, got {d!r}")
    unknown = set(d) - {*_PARTS, "scale"}
    if unknown:
        raise ValueError(f"reality_gap has unknown fields {sorted(unknown)!r}")
    kw: dict[str, Any] = {}
    for part, cls in _PARTS.items():
        sub = d.get(part, {}) or {}
        if not isinstance(sub, dict):
            raise ValueError(f"reality_gap.{part} must be a mapping, got {sub!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        bad = set(sub) - names
        if bad:
            raise ValueError(f"reality_gap.{part} has unknown fields {sorted(bad)!r}")
        kw[part] = cls(**sub)
    if "scale" in d:
        kw["scale"] = d["scale"]
    return RealityGapConfig(**kw)


def load_reality_gap(text: str, search_dirs: list[Path] | tuple[Path, ...] = ()) -> (
        RealityGapConfig | None):
    """The declared gap from a YAML file's path or a YAML mapping (`scene.yaml_parameter`'s
    rules); '' = no gap (None). ValueError names the parameter."""
    if not text.strip():
        return None
    data = yaml_parameter(text, "reality_gap", search_dirs)
    try:
        return reality_gap_from_dict(data)
    except (TypeError, ValueError) as error:
        raise ValueError(f"parameter 'reality_gap': {error}") from None


def edge_pixels(true_depth: np.ndarray, jump_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels with a return on a depth edge (a 4-neighbour farther by more than ``jump_m`` or
    a miss) and, for each pixel, the farthest 4-neighbour's depth (inf for a miss)."""
    finite = np.isfinite(true_depth)
    z = np.where(finite, true_depth, np.inf)
    padded = np.pad(z, 1, mode="edge")
    neighbours = np.stack([padded[:-2, 1:-1], padded[2:, 1:-1],
                           padded[1:-1, :-2], padded[1:-1, 2:]])
    far = neighbours.max(axis=0)
    edge = finite & (far - np.where(finite, z, 0.0) > jump_m)
    return edge, far
