"""The experimental protocol of paper 003 (section 4.2 and 5) as plain data (core, no ROS).

A campaign is ``runs`` runs x ``methods`` x ``objects``; each run is one recorded trial:
detect the object, approach it, explore it with ``n_probes`` probes of one method, then lift it
``n_lifts`` times at the run's best point. Runs are ordered run-major (every object and method
gets its first run before any gets a second), so a campaign cut short is still balanced.

Seeds: the explorer of run k gets ``seed * 1000 + k``. The object placements and hand
perturbations of a run are drawn from ``(seed, object, run)`` only, the same for every method
(common random numbers: the methods face the same disturbances, so their differences are the
methods').

Probe frame: the plane-aligned box of the detection, probe coordinates (along, across) in m
from the box midpoint; ``along`` follows the box's in-plane axis perpendicular to the grip axis
(the object's length), ``across`` the grip axis (thumb to fingers), confined to a small range as
the paper's y (< +-4 cm).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # detection imports open3d, which the plan and the report do not need
    from .detection import ObjectDetection

METHODS = ("grid", "bo", "ubo")
OBJECTS = ("bottle", "pipe_joint", "printed_shape")


@dataclass(frozen=True)
class RunSpec:
    """One run of the protocol (one trial): ``index`` is its trial id."""

    index: int
    object: str
    method: str
    run: int
    seed: int


def protocol_runs(objects: tuple[str, ...] | list[str], methods: tuple[str, ...] | list[str],
                  runs: int, seed: int) -> list[RunSpec]:
    """Every run of the campaign in execution order (run-major, then object, then method)."""
    if not objects or not methods:
        raise ValueError(f"objects and methods must be non-empty, got {objects!r}, {methods!r}")
    if runs < 0:
        raise ValueError(f"runs must be >= 0, got {runs}")
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"methods: {m!r} is not one of {', '.join(METHODS)}")
    out = []
    for r in range(runs):
        for obj in objects:
            for m in methods:
                k = len(out)
                out.append(RunSpec(k, str(obj), str(m), r, int(seed) * 1000 + k))
    return out


def disturbance_rng(seed: int, object_index: int, run: int, stream: int) -> np.random.Generator:
    """The generator of one run's disturbances; ``stream`` 0 = probes, 1 = lifts."""
    return np.random.default_rng([int(seed), int(object_index), int(run), int(stream)])


@dataclass(frozen=True)
class Placement:
    """A perturbation: object (dx, dy) m and yaw rad in the world, hand (along, across) m."""

    object_dxy_m: np.ndarray
    object_dyaw_rad: float
    hand_m: np.ndarray


def draw_placement(rng: np.random.Generator, *, object_sigma_m: float, yaw_sigma_rad: float,
                   hand_sigma_m: float) -> Placement:
    """Gaussian object pose and hand placement errors (the uncertainty UBO is meant to absorb)."""
    for name, v in (("object_sigma_m", object_sigma_m), ("yaw_sigma_rad", yaw_sigma_rad),
                    ("hand_sigma_m", hand_sigma_m)):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
    return Placement(object_sigma_m * rng.standard_normal(2),
                     float(yaw_sigma_rad * rng.standard_normal()),
                     hand_sigma_m * rng.standard_normal(2))


@dataclass(frozen=True)
class ProbeFrame:
    """World geometry of the probe coordinates of one detected object.

    ``origin``: box midpoint (world, m); ``along``/``across``: unit in-plane axes; ``close_z``:
    palm height of a probe (m); ``above_z``: the safe height of the first approach step."""

    origin: np.ndarray
    along: np.ndarray
    across: np.ndarray
    close_z: float
    above_z: float
    bounds: np.ndarray  # (2, 2) [[along_lo, along_hi], [across_lo, across_hi]]

    def palm_position(self, x: np.ndarray, *, above: bool = False) -> np.ndarray:
        """World palm position (3,) of probe ``x`` = (along, across), at the close height or
        (``above``) at the safe height."""
        x = np.asarray(x, dtype=float).reshape(2)
        p = self.origin + x[0] * self.along + x[1] * self.across
        return np.array([p[0], p[1], self.above_z if above else self.close_z])

    def to_probe(self, xy_world: np.ndarray) -> np.ndarray:
        """Probe coordinates (along, across) of a world (x, y) point."""
        d = np.asarray(xy_world, dtype=float).reshape(2) - self.origin[:2]
        return np.array([d @ self.along[:2], d @ self.across[:2]])


def probe_frame(detection: ObjectDetection, *, close_z: float, safe_height_m: float,
                along_fraction: float, across_half_m: float) -> ProbeFrame:
    """The probe frame of a detection: ``along`` spans ``along_fraction`` of the box length
    (centred), ``across`` +- ``across_half_m``; the palm descends to ``close_z``."""
    if not (0 < along_fraction <= 1.5):
        raise ValueError(f"along_fraction must be in (0, 1.5], got {along_fraction}")
    if not across_half_m > 0:
        raise ValueError(f"across_half_m must be > 0, got {across_half_m}")
    if not safe_height_m >= 0:
        raise ValueError(f"safe_height_m must be >= 0, got {safe_height_m}")
    R = detection.R_cloud_box
    across, along = R[:, 0], R[:, 1]
    half = 0.5 * along_fraction * float(detection.extent[1])
    bounds = np.array([[-half, half], [-across_half_m, across_half_m]])
    mid = np.asarray(detection.midpoint, dtype=float)
    return ProbeFrame(mid, along, across, float(close_z), float(close_z + safe_height_m),
                      bounds)

