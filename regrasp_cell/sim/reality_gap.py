"""A declared reality gap: what a real cell has and the simulator baseline leaves out.

The gap is written down before any run (config/reality_gap.yaml, each value with its source)
and is a world option, off by default. One campaign draws one :class:`RealityGap` from the
campaign's seed: a fixed calibration error of the platform's pose and of each camera's
extrinsics (the cell keeps believing the nominal poses of the scene config), a per-camera
depth offset and flying pixels at depth edges (time-of-flight sensor effects beside the
scene's axial noise and quantisation), a per-cube offset of the centre of mass and the
torsional friction of the finger pads' contact patch. ``to_dict`` is what the bags record.

A declared :class:`CalibrationCheck` is the lab's acceptance test of the camera calibration: a
drawn set of camera errors whose views of known check points disagree by more than its bound is
rejected and drawn again from the same seeded stream, as a lab recalibrates a rig that fails it.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from regrasp_cell.sim.scene import yaml_parameter

GAP_STREAM = 0x6A9
"""Second word of the gap's seeds, so no draw equals another stream of the same seed."""
PROPOSAL_BATCH = 16384
"""Camera-error proposals drawn and checked at once by the acceptance check (a fixed batch, so
the accepted draw depends on the seed only)."""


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
class CalibrationCheck:
    """The acceptance test of a camera calibration with a known object (no rendering).

    Each check point (world, m: where the lab puts its known object) is located by every
    camera as its calibration places it: the point seen from the camera's true pose, its depth
    off by the camera's offset, put in the world through the calibrated pose. The calibration
    passes when, at every point, the cameras' placements lie within ``max_disagreement_m`` of
    each other (largest pairwise distance); otherwise the camera errors are drawn again, at
    most ``max_redraws`` times.
    """

    max_disagreement_m: float
    check_points_m: tuple[tuple[float, float, float], ...]
    max_redraws: int = 1000

    def __post_init__(self) -> None:
        if not (_nonnegative("acceptance.max_disagreement_m", self.max_disagreement_m) > 0):
            raise ValueError("reality_gap.acceptance.max_disagreement_m must be > 0, got "
                             f"{self.max_disagreement_m!r}")
        try:
            points = np.asarray(self.check_points_m, dtype=float)
        except (TypeError, ValueError):
            points = np.zeros(0)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or not np.all(
                np.isfinite(points)):
            raise ValueError("reality_gap.acceptance.check_points_m must be a non-empty list of "
                             f"finite (x, y, z) points, got {self.check_points_m!r}")
        object.__setattr__(self, "check_points_m",
                           tuple(tuple(float(v) for v in row) for row in points))
        if isinstance(self.max_redraws, bool) or not isinstance(self.max_redraws, int) or (
                self.max_redraws < 0):
            raise ValueError("reality_gap.acceptance.max_redraws must be an int >= 0, got "
                             f"{self.max_redraws!r}")

    def placements(self, translation_m: np.ndarray, rotvec_rad: np.ndarray,
                   depth_bias_m: np.ndarray, calibrated: np.ndarray) -> np.ndarray:
        """Where the cameras' calibrations place the check points, for a batch of draws:
        errors (n, cameras, 3), (n, cameras, 3), (n, cameras); calibrated T_world_camera
        (cameras, 4, 4); placements (n, cameras, points, 3)."""
        from scipy.spatial.transform import Rotation

        n, m = depth_bias_m.shape
        points = np.asarray(self.check_points_m)
        R = Rotation.from_rotvec(rotvec_rad.reshape(-1, 3)).as_matrix().reshape(n, m, 3, 3)
        Rc, tc = calibrated[:, :3, :3], calibrated[:, :3, 3]
        R_true = Rc @ R
        eye_true = tc + (Rc @ translation_m[..., None])[..., 0]
        # optical-frame coordinates from the true pose; z is the depth the camera reports
        local = (points[None, None] - eye_true[:, :, None]) @ R_true
        local = local * ((local[..., 2:] + depth_bias_m[..., None, None]) / local[..., 2:])
        return local @ np.swapaxes(Rc, 1, 2) + tc[None, :, None]

    def disagreements(self, placed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per draw: the largest pairwise distance between two cameras' placements of a check
        point (what the check judges) and the largest distance of a placement from the point
        (recorded)."""
        m = placed.shape[1]
        spread = np.zeros(placed.shape[0])
        for i in range(m):
            for j in range(i + 1, m):
                spread = np.maximum(spread, np.linalg.norm(placed[:, i] - placed[:, j],
                                                           axis=-1).max(axis=-1))
        off = (np.linalg.norm(placed - np.asarray(self.check_points_m), axis=-1).max(axis=(1, 2))
               if m else np.zeros(placed.shape[0]))
        return spread, off

    def judge(self, cameras: Mapping[str, CameraError],
              calibrated_poses: Mapping[str, np.ndarray], rejected_draws: int = 0) -> (
            CheckResult):
        """The check's verdict on one draw of the camera errors."""
        errors = list(cameras.values())
        placed = self.placements(
            np.array([[e.translation_m for e in errors]]).reshape(1, -1, 3),
            np.array([[e.rotvec_rad for e in errors]]).reshape(1, -1, 3),
            np.array([[e.depth_bias_m for e in errors]]).reshape(1, -1),
            _calibrated(list(cameras), calibrated_poses))
        spread, off = self.disagreements(placed)
        return CheckResult(float(spread[0]), float(off[0]), rejected_draws,
                           bool(spread[0] <= self.max_disagreement_m))


def _calibrated(names: list[str], poses: Mapping[str, np.ndarray]) -> np.ndarray:
    missing = [n for n in names if n not in poses]
    if missing:
        raise ValueError(f"reality_gap.acceptance: no calibrated pose for cameras {missing!r}")
    return np.array([np.asarray(poses[n], dtype=float) for n in names]).reshape(-1, 4, 4)


@dataclass(frozen=True)
class CheckResult:
    """The calibration check on one draw: the cameras' largest pairwise disagreement at a
    check point, the largest distance of a placement from the point's truth (recorded, not
    judged), how many draws before it were rejected, and the verdict."""

    disagreement_m: float
    max_error_m: float
    rejected_draws: int
    accepted: bool


@dataclass(frozen=True)
class RealityGapConfig:
    """The declared gap: the distributions a campaign's :class:`RealityGap` is drawn from;
    ``scale`` multiplies every standard deviation and size (sensitivity studies, 1 = declared)."""

    calibration: CalibrationGap = dataclasses.field(default_factory=CalibrationGap)
    depth: DepthGap = dataclasses.field(default_factory=DepthGap)
    contact: ContactGap = dataclasses.field(default_factory=ContactGap)
    scale: float = 1.0
    acceptance: CalibrationCheck | None = None
    """The calibration acceptance check; None: every draw is accepted."""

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

    def draw(self, seed: int, camera_names: list[str],
             calibrated_poses: Mapping[str, np.ndarray] | None = None) -> RealityGap:
        """The campaign's fixed errors, drawn from ``seed`` (one draw per camera, in order).

        With an ``acceptance`` check the camera errors are drawn again from the same stream
        while the check rejects them (``calibrated_poses``: each camera's calibrated
        T_world_camera); the platform's error is drawn once (its calibration is another one).
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"reality_gap seed must be a non-negative int, got {seed!r}")
        rng = np.random.default_rng([int(seed), GAP_STREAM])
        c, k = self.calibration, self.scale
        platform = (*(rng.normal(0.0, k * c.platform_xy_sigma_m, 2)),
                    float(rng.normal(0.0, k * c.platform_z_sigma_m)),
                    float(rng.normal(0.0, math.radians(k * c.platform_yaw_sigma_deg))))
        if self.acceptance is None:
            cameras = {}
            for name in camera_names:
                t = rng.normal(0.0, k * c.camera_translation_sigma_m, 3)
                r = rng.normal(0.0, math.radians(k * c.camera_rotation_sigma_deg), 3)
                b = float(rng.normal(0.0, k * self.depth.bias_sigma_m))
                cameras[name] = CameraError(tuple(float(v) for v in t),
                                            tuple(float(v) for v in r), b)
            check = None
        else:
            cameras, check = self._accepted_cameras(rng, camera_names, calibrated_poses or {})
        return RealityGap(config=self, seed=int(seed),
                          platform_offset=tuple(float(v) for v in platform), cameras=cameras,
                          check=check)

    def _accepted_cameras(self, rng: np.random.Generator, names: list[str],
                          poses: Mapping[str, np.ndarray]) -> tuple[
            dict[str, CameraError], CheckResult]:
        """The first draw of the camera errors that passes the acceptance check: proposals
        come in full batches of PROPOSAL_BATCH from ``rng`` (vectorised), so proposal i is a
        function of the seed and i alone; the first accepted one in order is taken."""
        assert self.acceptance is not None
        check, c, k = self.acceptance, self.calibration, self.scale
        calibrated, m = _calibrated(names, poses), len(names)
        if m == 0:
            return {}, CheckResult(0.0, 0.0, 0, True)
        total, done = 1 + check.max_redraws, 0
        while done < total:
            n = PROPOSAL_BATCH
            t = rng.normal(0.0, k * c.camera_translation_sigma_m, (n, m, 3))
            r = rng.normal(0.0, math.radians(k * c.camera_rotation_sigma_deg), (n, m, 3))
            b = rng.normal(0.0, k * self.depth.bias_sigma_m, (n, m))
            spread, off = check.disagreements(check.placements(t, r, b, calibrated))
            passed = np.flatnonzero(spread[:total - done] <= check.max_disagreement_m)
            if len(passed):
                i = int(passed[0])
                cameras = {name: CameraError(tuple(float(v) for v in t[i, j]),
                                             tuple(float(v) for v in r[i, j]), float(b[i, j]))
                           for j, name in enumerate(names)}
                return cameras, CheckResult(float(spread[i]), float(off[i]), done + i, True)
            done += n
        raise ValueError(
            f"reality_gap.acceptance: no camera calibration passed the check in {total} draws "
            f"(max_disagreement_m {check.max_disagreement_m}, max_redraws "
            f"{check.max_redraws}): the declared camera errors rarely give views that agree "
            "within the bound")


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
    check: CheckResult | None = None
    """The calibration check's verdict on these camera errors (None: no check declared)."""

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
        config = dataclasses.asdict(self.config)
        if config["acceptance"] is not None:  # plain lists, as a bag's JSON reads back
            config["acceptance"]["check_points_m"] = [
                list(point) for point in config["acceptance"]["check_points_m"]]
        return {
            "seed": self.seed,
            "config": config,
            "platform_offset_m_rad": list(self.platform_offset),
            "cameras": {n: {"translation_m": list(e.translation_m),
                            "rotvec_rad": list(e.rotvec_rad), "depth_bias_m": e.depth_bias_m}
                        for n, e in self.cameras.items()},
            **({} if self.check is None else
               {"calibration_check": dataclasses.asdict(self.check)}),
        }


_PARTS = {"calibration": CalibrationGap, "depth": DepthGap, "contact": ContactGap}


def _acceptance_from_dict(d: object) -> CalibrationCheck | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ValueError(f"reality_gap.acceptance must be a mapping, got {d!r}")
    names = {f.name for f in dataclasses.fields(CalibrationCheck)}
    bad = set(d) - names
    if bad:
        raise ValueError(f"reality_gap.acceptance has unknown fields {sorted(bad)!r}")
    missing = {"max_disagreement_m", "check_points_m"} - set(d)
    if missing:
        raise ValueError(f"reality_gap.acceptance needs the fields {sorted(missing)!r}")
    try:
        return CalibrationCheck(**d)
    except TypeError as error:
        raise ValueError(f"reality_gap.acceptance: {error}") from None


def reality_gap_from_dict(d: object) -> RealityGapConfig:
    """The declared gap from plain data (a YAML mapping); ValueError names a bad field."""
    if not isinstance(d, dict):
        raise ValueError(f"reality_gap must be a mapping, got {d!r}")
    unknown = set(d) - {*_PARTS, "scale", "acceptance"}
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
    kw["acceptance"] = _acceptance_from_dict(d.get("acceptance"))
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
