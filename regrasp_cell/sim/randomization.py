"""Per-trial hidden parameters of the simulated "real world".

A campaign draws one :class:`HiddenParams` per trial from a seed, records ``to_dict()`` and can
rebuild the same world later with ``HiddenParams.from_dict``. The nominal parameters (no
randomization, no actuation noise) are what a simulator baseline is allowed to assume.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from regrasp_cell.sim.scene import CameraNoiseConfig, SceneConfig


@dataclass(frozen=True)
class HiddenParams:
    """Physical and sensor parameters a trial runner never sees (SI units).

    The ``object_*`` absolute values are the wooden cube's; catalog objects get the same
    trial's ``object_*_scale`` factors applied to their catalog values.
    """

    seed: int | None
    object_lateral_friction: float
    object_spinning_friction: float
    platform_lateral_friction: float
    table_lateral_friction: float
    object_mass_kg: float
    object_size_m: float
    object_friction_scale: float
    object_mass_scale: float
    object_size_scale: float
    gripper_force_scale: float
    actuation_sigma_m: float
    camera_sigma_a_m: float
    camera_sigma_b_per_m: float
    camera_z_ref_m: float
    camera_dropout: float
    camera_grazing_dropout_deg: float | None
    camera_quantization_m: float
    noise_seed: int
    nominal: bool

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HiddenParams:
        names = {f.name for f in dataclasses.fields(cls)}
        missing = names - set(d)
        if missing:
            raise ValueError(f"hidden params dict lacks fields {sorted(missing)!r}")
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"hidden params dict has unknown fields {sorted(unknown)!r}")
        return cls(**{k: d[k] for k in names})

    def camera_noise(self) -> CameraNoiseConfig:
        return CameraNoiseConfig(
            sigma_a_m=self.camera_sigma_a_m,
            sigma_b_per_m=self.camera_sigma_b_per_m,
            z_ref_m=self.camera_z_ref_m,
            dropout=self.camera_dropout,
            grazing_dropout_deg=self.camera_grazing_dropout_deg,
            quantization_m=self.camera_quantization_m,
        )


def nominal_hidden_params(config: SceneConfig, *, noise_seed: int = 0) -> HiddenParams:
    """The scene's nominal values: what the config says, and a perfectly repeatable arm."""
    n = config.camera_noise
    return HiddenParams(
        seed=None,
        object_lateral_friction=config.cubes.lateral_friction,
        object_spinning_friction=config.cubes.spinning_friction,
        platform_lateral_friction=(
            config.platform.lateral_friction if config.platform is not None else 0.0
        ),
        table_lateral_friction=config.table.lateral_friction,
        object_mass_kg=config.cubes.mass_kg,
        object_size_m=config.cubes.size_m,
        object_friction_scale=1.0,
        object_mass_scale=1.0,
        object_size_scale=1.0,
        gripper_force_scale=1.0,
        actuation_sigma_m=0.0,
        camera_sigma_a_m=n.sigma_a_m,
        camera_sigma_b_per_m=n.sigma_b_per_m,
        camera_z_ref_m=n.z_ref_m,
        camera_dropout=n.dropout,
        camera_grazing_dropout_deg=n.grazing_dropout_deg,
        camera_quantization_m=n.quantization_m,
        noise_seed=int(noise_seed),
        nominal=True,
    )


def sample_hidden_params(config: SceneConfig, seed: int) -> HiddenParams:
    """Draw one trial's hidden parameters from ``config.randomization`` with ``seed``."""
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    config.randomization.validate()
    r = config.randomization
    rng = np.random.default_rng(int(seed))
    nom = nominal_hidden_params(config)

    def u(bounds: tuple[float, float]) -> float:
        return float(rng.uniform(bounds[0], bounds[1]))

    f_obj = u(r.object_friction_scale)
    f_plat = u(r.platform_friction_scale)
    m_scale = u(r.object_mass_scale)
    size = nom.object_size_m + u((-r.object_size_tolerance_m, r.object_size_tolerance_m))
    grip = u(r.gripper_force_scale)
    act = u(r.actuation_sigma_m)
    cam = u(r.camera_sigma_scale)
    drop = u(r.camera_dropout)
    noise_seed = int(rng.integers(0, 2**31 - 1))
    # mass follows the drawn size at the drawn density (a larger cube of the same wood is heavier)
    mass = nom.object_mass_kg * m_scale * (size / nom.object_size_m) ** 3
    if not math.isfinite(mass) or mass <= 0:
        raise ValueError(f"randomization produced a non-positive mass {mass!r}")
    return dataclasses.replace(
        nom,
        seed=int(seed),
        object_lateral_friction=nom.object_lateral_friction * f_obj,
        object_spinning_friction=nom.object_spinning_friction * f_obj,
        platform_lateral_friction=nom.platform_lateral_friction * f_plat,
        object_mass_kg=mass,
        object_size_m=size,
        object_friction_scale=f_obj,
        object_mass_scale=m_scale,
        object_size_scale=size / nom.object_size_m,
        gripper_force_scale=grip,
        actuation_sigma_m=act,
        camera_sigma_a_m=nom.camera_sigma_a_m * cam,
        camera_sigma_b_per_m=nom.camera_sigma_b_per_m * cam,
        camera_dropout=drop,
        noise_seed=noise_seed,
        nominal=False,
    )
