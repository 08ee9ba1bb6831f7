"""Object catalog of the simulated cells (core, no ROS).

Categories:
- "regrasp": the 50 mm wooden cube of paper 000.
- "affordance": the pan, knife and basket of paper 001 (Fig. 10), built like real ones and
  graspable by a Panda hand (opening about 80 mm) at thin parts (rim, handle, blade).
- "expert": 21 objects spanning size, shape and mass like paper 002, Table I (sizes and masses
  from the table).
- "haptic": bottle, C-shaped pipe joint and a complex 3-D printed-like shape of paper 003,
  sized for a four-finger hand.
- "unknown": pybullet_data's mug, duck, teddy and random_urdfs/000..999 (168 is broken).

Object frame (what ``getBasePositionAndOrientation`` reports, so ground truth and
:func:`object_mesh` agree): origin at the centre of mass, z up when the object rests upright
as built. Procedural objects are compounds of convex parts in one pybullet base; inertia is the
uniform-density inertia of the parts (diagonal in object axes; products of inertia, which are
small for these near-symmetric shapes, are dropped because pybullet takes a diagonal only).
"""

from __future__ import annotations

import functools
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data
from scipy.spatial.transform import Rotation

from regrasp_cell.sim import meshes as msh
from regrasp_cell.sim.errors import UnknownObjectError

CATEGORIES = ("regrasp", "affordance", "expert", "haptic", "unknown")
BROKEN_RANDOM_URDFS = frozenset({168})
WOOD_DENSITY_KG_M3 = 700.0


class UnknownCatalogObjectError(UnknownObjectError, ValueError):
    """An object name the catalog does not know (a ValueError and the sim's UnknownObjectError)."""


@dataclass(frozen=True)
class ObjectSpec:
    """Catalog entry: nominal physical properties at scale 1 (SI units)."""

    name: str
    category: str
    nominal_mass_kg: float
    dimensions_m: tuple[float, float, float]  # axis-aligned extents in the object frame
    description: str
    lateral_friction: float
    rest_height_m: float  # height of the object origin (COM) above a support plane, upright
    # (from the collision geometry; it rests there for the procedural objects, the unknown
    # ones may still roll or tip into a stable pose)
    source: str  # "procedural" or the URDF path relative to pybullet_data


@dataclass(frozen=True)
class _Procedural:
    category: str
    mass_kg: float
    description: str
    friction: float
    parts: Callable[[], list[msh.Part]]
    spinning_friction: float = 0.001
    rolling_friction: float = 0.0


def _q(axis: str, angle: float) -> tuple[float, float, float, float]:
    return tuple(Rotation.from_euler(axis, angle).as_quat())


# ---------------------------------------------------------------------------------------------
# Procedural shapes in a design frame (z = 0 on the support plane); shifted to the COM later.

def _cube() -> list[msh.Part]:
    return [msh.box(0.025, 0.025, 0.025, (0, 0, 0.025))]


def _pan(r: float = 0.10, rim_h: float = 0.035, wall: float = 0.004, bottom: float = 0.004,
         handle_len: float = 0.16, handle_w: float = 0.026, handle_t: float = 0.012
         ) -> list[msh.Part]:
    parts = [msh.cylinder(r, bottom, (0, 0, bottom / 2))]
    parts += msh.ring_of_boxes(r, wall, bottom * 0.5, rim_h, n=28)
    # Handle along +y, attached at the rim top, 12 mm thick so a Panda hand pinches it.
    z = rim_h - handle_t / 2
    parts.append(msh.box(handle_w / 2, handle_len / 2, handle_t / 2,
                       (0, r - wall + handle_len / 2, z)))
    return parts


def _knife() -> list[msh.Part]:
    # y along the knife, blade in the xy plane (lying flat), handle 18 mm thick.
    handle = msh.box(0.011, 0.055, 0.009, (0, -0.055, 0.009))
    blade = msh.hull(np.array([[-0.0125, 0, 0.005], [0.0125, 0, 0.005], [-0.0125, 0, 0.007],
                             [0.0125, 0, 0.007], [-0.004, 0.19, 0.005], [0.0125, 0.19, 0.005],
                             [-0.004, 0.19, 0.007], [0.0125, 0.19, 0.007]]))
    bolster = msh.box(0.013, 0.006, 0.0095, (0, 0.003, 0.0095))
    return [handle, bolster, blade]


def _basket() -> list[msh.Part]:
    lx, ly, h, w = 0.25, 0.18, 0.10, 0.005
    parts = [msh.box(lx / 2, ly / 2, w / 2, (0, 0, w / 2))]
    parts.append(msh.box(w / 2, ly / 2, h / 2, (lx / 2 - w / 2, 0, h / 2)))
    parts.append(msh.box(w / 2, ly / 2, h / 2, (-lx / 2 + w / 2, 0, h / 2)))
    parts.append(msh.box(lx / 2, w / 2, h / 2, (0, ly / 2 - w / 2, h / 2)))
    parts.append(msh.box(lx / 2, w / 2, h / 2, (0, -ly / 2 + w / 2, h / 2)))
    # Handle arc across the short side (yz plane) over the top, 10 x 20 mm bar.
    parts += msh.arc_of_boxes(ly / 2 - 0.005, 0.005, 0.01, 0.0, math.pi, 12, plane="yz",
                            center=(0, 0, h))
    return parts


def _vessel(r: float, h: float, wall: float = 0.003, bottom: float = 0.004,
            n: int = 24) -> list[msh.Part]:
    return [msh.cylinder(r, bottom, (0, 0, bottom / 2)),
            *msh.ring_of_boxes(r, wall, bottom * 0.5, h, n=n)]


def _side_handle(x0: float, reach: float, z0: float, z1: float, t: float = 0.006,
                 w: float = 0.012) -> list[msh.Part]:
    """A D-shaped handle on the +x side from x0 outwards by ``reach``, between heights z0..z1."""
    zc, rz = (z0 + z1) / 2, (z1 - z0) / 2
    return [msh.box(reach / 2, w / 2, t / 2, (x0 + reach / 2, 0, z1 - t / 2)),
            msh.box(reach / 2, w / 2, t / 2, (x0 + reach / 2, 0, z0 + t / 2)),
            msh.box(t / 2, w / 2, rz, (x0 + reach - t / 2, 0, zc))]


def _mug(r: float, h: float, reach: float) -> list[msh.Part]:
    return _vessel(r, h) + _side_handle(r - 0.002, reach + 0.002, 0.2 * h, 0.85 * h)


def _saucepan() -> list[msh.Part]:
    r, h = 0.0665, 0.074
    parts = _vessel(r, h, wall=0.003)
    parts.append(msh.box(0.011, 0.075, 0.006, (0, r + 0.072, h - 0.006)))
    return parts


def _drill() -> list[msh.Part]:
    return [msh.box(0.055, 0.0475, 0.03, (0, 0, 0.03)),  # battery pack 110 x 95 x 60
            msh.box(0.022, 0.019, 0.055, (0.0, 0, 0.115)),  # grip
            msh.cylinder(0.03, 0.20, (0.035, 0, 0.165), _q("y", math.pi / 2))]  # motor body


def _measuring_tape() -> list[msh.Part]:
    return [msh.box(0.0375, 0.0175, 0.0175, (0, 0, 0.0175)),
            msh.cylinder(0.0305, 0.035, (-0.007, 0, 0.0345), _q("x", math.pi / 2)),
            msh.box(0.004, 0.012, 0.012, (0.0375 - 0.004, 0, 0.04))]


def _spatula() -> list[msh.Part]:
    # Lies flat (deviation: Table I's 60 mm height is of a cranked handle; this one is straight).
    return [msh.box(0.04, 0.05, 0.0015, (0, 0.05 + 0.0, 0.0015)),
            msh.box(0.008, 0.016, 0.0015, (0, -0.01, 0.0015)),
            msh.box(0.0125, 0.09, 0.009, (0, -0.115, 0.009))]


def _spray_bottle() -> list[msh.Part]:
    return [msh.frustum(0.045, 0.042, 0.0, 0.19, ry0=0.0475, ry1=0.045),
            msh.frustum(0.03, 0.015, 0.19, 0.22),
            msh.cylinder(0.015, 0.02, (0, 0, 0.23)),
            msh.box(0.0525, 0.0175, 0.025, (0.0225, 0, 0.265)),
            msh.box(0.008, 0.008, 0.022, (0.045, 0, 0.225))]


def _tape_roll() -> list[msh.Part]:
    return msh.ring_of_boxes(0.0445, 0.018, 0.0, 0.053, n=20)


def _torch() -> list[msh.Part]:
    # Stands on its lens: head 78 mm, body 40 mm, 185 mm tall.
    return [msh.cylinder(0.039, 0.05, (0, 0, 0.025)),
            msh.frustum(0.036, 0.021, 0.05, 0.07),
            msh.cylinder(0.02, 0.115, (0, 0, 0.07 + 0.0575))]


def _fruit(rx: float, rz: float, flat: float) -> list[msh.Part]:
    """Ellipsoid with a flat cut at the bottom (rests stably), bottom on z = 0."""
    d = msh.fibonacci_sphere(300) * np.array([rx, rx, rz])
    d = d[d[:, 2] > -rz + flat]
    rim_z = -rz + flat
    rim_r = rx * math.sqrt(max(1 - (rim_z / rz) ** 2, 0))
    a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    rim = np.c_[rim_r * np.cos(a), rim_r * np.sin(a), np.full(40, rim_z)]
    pts = np.vstack([d, rim])
    pts[:, 2] -= rim_z
    return [msh.hull(pts)]


def _courgette() -> list[msh.Part]:
    # Lies on a side: 8-sided prism with tapered ends, 145 mm long, 49 mm across.
    n, r = 8, 0.0245
    a = 2 * np.pi * (np.arange(n) + 0.5) / n
    ring = np.c_[r * np.cos(a), r * np.sin(a)]
    pts = [np.c_[ring * 0.55, np.full(n, x)] for x in (-0.0725, 0.0725)]
    pts += [np.c_[ring, np.full(n, x)] for x in (-0.05, 0.05)]
    P = np.vstack(pts)[:, [2, 0, 1]]
    P[:, 2] -= P[:, 2].min()
    return [msh.hull(P)]


def _toy_blocks() -> list[msh.Part]:
    s = 0.0435 / 2
    hz = 0.0235 / 2
    parts = [msh.box(s, s, hz, (x, y, hz)) for x in (-s, s) for y in (-s, s)]
    parts.append(msh.box(s, s * 2, hz, (-s, 0, 3 * hz)))
    parts.append(msh.cylinder(s * 0.9, 2 * hz, (s, s, 3 * hz)))
    return parts


def _bottle() -> list[msh.Part]:
    # Mustard-like plastic bottle: 95 x 58 mm oval body, shoulder, cap; 190 mm tall.
    return [msh.frustum(0.0475, 0.0475, 0.0, 0.14, ry0=0.029, ry1=0.029),
            msh.frustum(0.0475, 0.02, 0.14, 0.165, ry0=0.029, ry1=0.016),
            msh.cylinder(0.0125, 0.025, (0, 0, 0.1775))]


def _pipe_joint() -> list[msh.Part]:
    # C-shaped (180 deg) elbow lying flat; tube 60 mm at one end tapering to 55 mm at the other,
    # centre-line radius 65 mm, 2 mm thread rings at both ends (flattened where they would
    # reach below the tube, so the joint lies flat on its whole bottom line).
    R, n, m = 0.065, 10, 24
    a = np.linspace(-np.pi / 2, np.pi / 2, n + 1)
    rr = np.linspace(0.030, 0.0275, n + 1)
    circ = 2 * np.pi * np.arange(m) / m
    k = 1 / math.cos(math.pi / m)
    z = np.array([0.0, 0.0, 1.0])

    def ring(i: int, r: float, along: float = 0.0) -> np.ndarray:
        radial = np.array([math.cos(a[i]), math.sin(a[i]), 0.0])
        tangent = np.array([-math.sin(a[i]), math.cos(a[i]), 0.0])
        c = R * radial + rr[i] * z + along * tangent
        pts = c + k * r * (np.outer(np.cos(circ), radial) + np.outer(np.sin(circ), z))
        pts[:, 2] = np.maximum(pts[:, 2], 0.0)
        return pts

    parts = [msh.hull(np.vstack([ring(i, rr[i]), ring(i + 1, rr[i + 1])])) for i in range(n)]
    for i, sign in ((0, 1.0), (n, -1.0)):
        rt = rr[i] + 0.002
        parts.append(msh.hull(np.vstack([ring(i, rt), ring(i, rt, 0.012 * sign)])))
    return parts


def _printed_shape() -> list[msh.Part]:
    # Dex-Net-like 3-D print, 110 x 55 mm footprint: base plate, slanted tower, wedge, boss.
    wedge = msh.hull(np.array([[-0.01, -0.0275, 0.02], [0.03, -0.0275, 0.02],
                             [-0.01, 0.0275, 0.02], [0.03, 0.0275, 0.02],
                             [-0.01, -0.0275, 0.05], [-0.01, 0.0275, 0.05]]))
    tower = msh.hull(np.array([[x, y, z] for x in (-0.055, -0.02) for y in (-0.0275, 0.0)
                             for z in (0.02, 0.065)] + [[-0.055, 0.0, 0.065],
                                                        [-0.03, 0.0, 0.065]]))
    return [msh.box(0.055, 0.0275, 0.01, (0, 0, 0.01)),
            tower, wedge,
            msh.cylinder(0.016, 0.03, (0.035, 0.0, 0.035)),
            msh.box(0.012, 0.012, 0.008, (-0.037, 0.015, 0.028), _q("z", 0.6))]


_PROCEDURAL: dict[str, _Procedural] = {
    "cube": _Procedural("regrasp", WOOD_DENSITY_KG_M3 * 0.05 ** 3,
                        "50 mm wooden cube of the regrasp cell (700 kg/m^3)", 0.6, _cube),
    "pan": _Procedural("affordance", 0.45, "pan: 200 mm disc, 35 mm rim (4 mm wall), 160 mm "
                       "handle 26 x 12 mm; y along the handle, z normal to the disc", 0.6, _pan),
    "knife": _Procedural("affordance", 0.08, "table knife lying flat: 190 mm blade (2 mm, "
                         "raised 5 mm), 110 x 22 x 18 mm handle; y along the knife", 0.6, _knife),
    "basket": _Procedural("affordance", 0.40, "open basket 250 x 180 x 100 mm, 5 mm walls, "
                          "handle arc (10 x 20 mm bar) across the short side", 0.6, _basket),
    "bowl": _Procedural("expert", 0.055, "bowl 140 x 65 mm", 0.6,
                        lambda: _vessel(0.07, 0.065)),
    "container": _Procedural("expert", 0.035, "container 115 x 48 mm", 0.6,
                             lambda: _vessel(0.0575, 0.048)),
    "cup": _Procedural("expert", 0.035, "cup 74 x 84 mm", 0.6, lambda: _vessel(0.037, 0.084)),
    "foam_brick": _Procedural("expert", 0.006, "foam brick 92 x 44 x 44 mm", 0.9,
                              lambda: [msh.box(0.046, 0.022, 0.022, (0, 0, 0.022))]),
    "juice_box": _Procedural("expert", 0.221, "juice box 60 x 38 x 80 mm", 0.5,
                             lambda: [msh.box(0.03, 0.019, 0.04, (0, 0, 0.04))]),
    "measuring_tape": _Procedural("expert", 0.189, "measuring tape 75 x 35 x 65 mm", 0.6,
                                  _measuring_tape),
    "mug": _Procedural("expert", 0.345, "mug 135 x 95 x 100 mm with a side handle", 0.6,
                       lambda: _mug(0.0475, 0.10, 0.04)),
    "pot": _Procedural("expert", 0.374, "saucepan 280 x 133 x 74 mm (133 mm pot, handle)",
                       0.6, _saucepan),
    "power_drill": _Procedural("expert", 1.19, "power drill 200 x 95 x 195 mm: battery, grip, "
                               "motor body", 0.7, _drill),
    "skillet": _Procedural("expert", 0.316, "skillet 380 x 230 x 40 mm", 0.6,
                           lambda: _pan(r=0.115, rim_h=0.04, wall=0.004, handle_len=0.15,
                                        handle_w=0.03, handle_t=0.014)),
    "screws_box": _Procedural("expert", 0.444, "screws box 125 x 55 x 90 mm", 0.5,
                              lambda: [msh.box(0.0625, 0.0275, 0.045, (0, 0, 0.045))]),
    "small_cup": _Procedural("expert", 0.107, "small cup 80 x 50 x 60 mm with a handle", 0.6,
                             lambda: _mug(0.025, 0.06, 0.03)),
    "spatula": _Procedural("expert", 0.045, "spatula 305 x 80 x 18 mm lying flat",
                           0.6, _spatula),
    "spray_bottle": _Procedural("expert", 0.927, "spray bottle 120 x 95 x 290 mm", 0.6,
                                _spray_bottle),
    "tape": _Procedural("expert", 0.062, "tape roll 89 x 53 mm (lying flat, 53 mm core)", 0.7,
                        _tape_roll),
    "tennis_ball": _Procedural("expert", 0.046, "tennis ball 71 mm", 0.8,
                               lambda: [msh.sphere(0.0355, (0, 0, 0.0355))],
                               spinning_friction=0.002, rolling_friction=0.002),
    "torch": _Procedural("expert", 0.466, "torch 185 mm, 78 mm head, standing on the lens",
                         0.6, _torch),
    "toy_apple": _Procedural("expert", 0.14, "toy apple 73 x 64 mm", 0.7,
                             lambda: _fruit(0.0365, 0.033, 0.005)),
    "toy_blocks": _Procedural("expert", 0.034, "toy blocks 87 x 87 x 47 mm (six blocks)", 0.6,
                              _toy_blocks),
    "toy_courgette": _Procedural("expert", 0.015, "toy courgette 145 x 49 mm", 0.7,
                                 _courgette),
    "toy_orange": _Procedural("expert", 0.018, "toy orange 73 mm", 0.7,
                              lambda: _fruit(0.0365, 0.0365, 0.006)),
    "bottle": _Procedural("haptic", 0.25, "mustard-like plastic bottle 95 x 58 x 190 mm",
                          0.8, _bottle),
    "pipe_joint": _Procedural("haptic", 0.15, "C-shaped pipe joint lying flat: tube 60 mm to "
                              "55 mm, 2 mm thread rings, 94 x 192 x 62 mm", 0.8, _pipe_joint),
    "printed_shape": _Procedural("haptic", 0.09, "complex 3-D printed-like shape 110 x 55 x "
                                 "65 mm (plate, slanted tower, wedge, boss)", 0.8,
                                 _printed_shape),
}

_PYBULLET_UNKNOWN = {
    "pybullet_mug": ("objects/mug.urdf", "pybullet_data mug (88 x 128 x 106 mm, 1.0 kg)"),
    "pybullet_duck": ("duck_vhacd.urdf", "pybullet_data rubber duck"),
    "pybullet_teddy": ("teddy_vhacd.urdf", "pybullet_data teddy bear"),
}
_RANDOM_PREFIX = "random_"


def _random_names() -> list[str]:
    return [f"{_RANDOM_PREFIX}{i:03d}" for i in range(1000) if i not in BROKEN_RANDOM_URDFS]


def object_names(category: str | None = None) -> list[str]:
    """Catalog names, optionally of one category ("regrasp", "affordance", "expert",
    "haptic", "unknown")."""
    if category is not None and category not in CATEGORIES:
        raise ValueError(f"category must be one of {CATEGORIES} or None, got {category!r}")
    names = [n for n, s in _PROCEDURAL.items() if category in (None, s.category)]
    if category in (None, "unknown"):
        names += list(_PYBULLET_UNKNOWN) + _random_names()
    return names


def _unknown_name(name: object) -> UnknownCatalogObjectError:
    known = [n for n in object_names() if not n.startswith(_RANDOM_PREFIX)]
    return UnknownCatalogObjectError(
        f"unknown object name {name!r}; known: {', '.join(known)}, "
        f"{_RANDOM_PREFIX}000..{_RANDOM_PREFIX}999 (except {_RANDOM_PREFIX}168)")


def _check_name(name: object) -> str:
    if not isinstance(name, str):
        raise _unknown_name(name)
    if name in _PROCEDURAL or name in _PYBULLET_UNKNOWN:
        return name
    if name.startswith(_RANDOM_PREFIX):
        tail = name[len(_RANDOM_PREFIX):]
        if len(tail) == 3 and tail.isdigit():
            if int(tail) in BROKEN_RANDOM_URDFS:
                raise UnknownCatalogObjectError(
                    f"object {name!r} (pybullet_data random_urdfs/{tail}) is broken: its mesh "
                    "has NaN vertices; pick another random_NNN")
            return name
    raise _unknown_name(name)


def _check_scale(scale: float) -> float:
    if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    return float(scale)


# ---------------------------------------------------------------------------------------------
# Procedural geometry in the object (COM) frame

@dataclass(frozen=True)
class _Geometry:
    parts: tuple[msh.Part, ...]
    inertia_per_kg: np.ndarray  # inertia about the COM at 1 kg, object axes
    vertices: np.ndarray
    triangles: np.ndarray


@functools.lru_cache(maxsize=64)
def _procedural_geometry(name: str) -> _Geometry:
    parts = _PROCEDURAL[name].parts()
    com, inertia, _ = msh.compound_mass_properties(parts, 1.0)
    shifted = tuple(p.shifted(-com) for p in parts)
    v, t = msh.parts_mesh(shifted)
    return _Geometry(shifted, inertia, v, t)


# ---------------------------------------------------------------------------------------------
# URDF-backed unknown objects

@dataclass(frozen=True)
class _UrdfInfo:
    path: str  # relative to pybullet_data
    mass_kg: float
    friction: float
    inertial_xyz: np.ndarray
    inertial_rpy: np.ndarray
    visual_file: str
    visual_scale: np.ndarray
    visual_xyz: np.ndarray
    visual_rpy: np.ndarray
    collision_file: str
    collision_scale: np.ndarray
    collision_xyz: np.ndarray
    collision_rpy: np.ndarray


def _urdf_path(name: str) -> tuple[str, str]:
    if name in _PYBULLET_UNKNOWN:
        return _PYBULLET_UNKNOWN[name]
    idx = name[len(_RANDOM_PREFIX):]
    return f"random_urdfs/{idx}/{idx}.urdf", f"pybullet_data random_urdfs/{idx} (blob)"


def _floats(text: str | None, default: Sequence[float]) -> np.ndarray:
    if not text:
        return np.asarray(default, float)
    return np.array([float(x) for x in text.split()])


@functools.lru_cache(maxsize=64)
def _urdf_info(name: str) -> _UrdfInfo:
    rel, _ = _urdf_path(name)
    root = ET.parse(os.path.join(pybullet_data.getDataPath(), rel)).getroot()
    link = root.find("link")
    inertial = link.find("inertial")
    origin = inertial.find("origin") if inertial is not None else None
    mass = float(inertial.find("mass").get("value")) if inertial is not None else 1.0
    fr = link.find("contact/lateral_friction")
    friction = float(fr.get("value")) if fr is not None else 0.5
    vis = link.find("visual")
    mesh = vis.find("geometry/mesh")
    vorigin = vis.find("origin")
    col = link.find("collision")
    cmesh = col.find("geometry/mesh")
    corigin = col.find("origin")
    return _UrdfInfo(
        rel, mass, friction,
        _floats(origin.get("xyz") if origin is not None else None, (0, 0, 0)),
        _floats(origin.get("rpy") if origin is not None else None, (0, 0, 0)),
        os.path.join(os.path.dirname(rel), mesh.get("filename")),
        _floats(mesh.get("scale"), (1, 1, 1)) * np.ones(3),
        _floats(vorigin.get("xyz") if vorigin is not None else None, (0, 0, 0)),
        _floats(vorigin.get("rpy") if vorigin is not None else None, (0, 0, 0)),
        os.path.join(os.path.dirname(rel), cmesh.get("filename")),
        _floats(cmesh.get("scale"), (1, 1, 1)) * np.ones(3),
        _floats(corigin.get("xyz") if corigin is not None else None, (0, 0, 0)),
        _floats(corigin.get("rpy") if corigin is not None else None, (0, 0, 0)))


def _read_obj(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and fan-triangulated faces of a Wavefront .obj (all groups).

    Hand-written: open3d's reader drops the polygon faces of pybullet_data's mug.
    """
    verts, tris = [], []
    with open(path, errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                idx = []
                for tok in line.split()[1:]:
                    i = int(tok.split("/")[0])
                    idx.append(i - 1 if i > 0 else len(verts) + i)
                tris += [[idx[0], idx[j], idx[j + 1]] for j in range(1, len(idx) - 1)]
    v = np.array(verts, dtype=float).reshape(-1, 3)
    t = np.array(tris, dtype=np.int64).reshape(-1, 3)
    if len(v) == 0 or len(t) == 0 or not np.isfinite(v).all():
        raise ValueError(f"mesh file {path!r} has no usable vertices")
    return v, t


def _to_object_frame(info: _UrdfInfo, v: np.ndarray, scale: np.ndarray, xyz: np.ndarray,
                     rpy: np.ndarray) -> np.ndarray:
    v = (v * scale) @ Rotation.from_euler("xyz", rpy).as_matrix().T + xyz
    R_li = Rotation.from_euler("xyz", info.inertial_rpy).as_matrix()
    return (v - info.inertial_xyz) @ R_li


@functools.lru_cache(maxsize=16)
def _urdf_mesh(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Visual mesh of a URDF object in its object (inertial) frame."""
    info = _urdf_info(name)
    v, t = _read_obj(os.path.join(pybullet_data.getDataPath(), info.visual_file))
    return _to_object_frame(info, v, info.visual_scale, info.visual_xyz, info.visual_rpy), t


@functools.lru_cache(maxsize=16)
def _urdf_collision_vertices(name: str) -> np.ndarray:
    """Collision mesh vertices (pybullet takes their convex hulls) in the object frame."""
    info = _urdf_info(name)
    v, _ = _read_obj(os.path.join(pybullet_data.getDataPath(), info.collision_file))
    return _to_object_frame(info, v, info.collision_scale, info.collision_xyz,
                            info.collision_rpy)


# ---------------------------------------------------------------------------------------------
# Public API

def object_mesh(name: str, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh (vertices (n, 3) float64 m, triangles (m, 3) int) in the object frame.

    Procedural objects: the union of their convex parts' meshes (what the collision shapes
    are). Unknown objects: their URDF's visual mesh (what a camera sees).
    """
    name = _check_name(name)
    s = _check_scale(scale)
    if name in _PROCEDURAL:
        g = _procedural_geometry(name)
        return g.vertices * s, g.triangles.copy()
    v, t = _urdf_mesh(name)
    return v * s, t.copy()


def model_points(name: str, n: int, rng: np.random.Generator, scale: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform samples of the object's outer surface and their outward unit normals
    (object frame, m), for ICP models. Faces hidden inside other parts are not sampled."""
    name = _check_name(name)
    s = _check_scale(scale)
    if not (isinstance(n, int | np.integer) and n > 0):
        raise ValueError(f"n must be a positive int, got {n!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if name in _PROCEDURAL:
        pts, nrm = msh.sample_parts_surface(_procedural_geometry(name).parts, int(n), rng)
        return pts * s, nrm
    v, t = _urdf_mesh(name)
    tri = v[t]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    ok = area > 0
    tri, cr, area = tri[ok], cr[ok], area[ok]
    idx = rng.choice(len(tri), size=int(n), p=area / area.sum())
    r1 = np.sqrt(rng.random(int(n)))
    r2 = rng.random(int(n))
    t3 = tri[idx]
    pts = ((1 - r1)[:, None] * t3[:, 0] + (r1 * (1 - r2))[:, None] * t3[:, 1]
           + (r1 * r2)[:, None] * t3[:, 2])
    return pts * s, cr[idx] / (2 * area[idx])[:, None]


@functools.lru_cache(maxsize=2048)
def _spec(name: str) -> ObjectSpec:
    v, _ = object_mesh(name)
    dims = tuple(float(x) for x in v.max(0) - v.min(0))
    rest = float(-v[:, 2].min())
    if name in _PROCEDURAL:
        e = _PROCEDURAL[name]
        return ObjectSpec(name, e.category, float(e.mass_kg), dims, e.description, e.friction,
                          rest, "procedural")
    info = _urdf_info(name)
    _, desc = _urdf_path(name)
    rest = float(-_urdf_collision_vertices(name)[:, 2].min())
    return ObjectSpec(name, "unknown", info.mass_kg, dims, desc, info.friction, rest, info.path)


def object_spec(name: str) -> ObjectSpec:
    """The catalog entry of ``name`` (raises ValueError for unknown names)."""
    return _spec(_check_name(name))


def object_inertia_diagonal(name: str, mass_kg: float, scale: float = 1.0) -> np.ndarray:
    """Principal-axis inertia (kg m^2, object axes) of a procedural object of this mass.

    pybullet's ``changeDynamics(mass=...)`` recomputes the inertia of a compound from its
    bounding box; call :func:`set_object_mass` (or pass this to ``localInertiaDiagonal``)
    after changing the mass. URDF objects scale their current inertia instead.
    """
    name = _check_name(name)
    s = _check_scale(scale)
    if name not in _PROCEDURAL:
        raise ValueError(f"object_inertia_diagonal needs a procedural object, got {name!r}")
    return np.diag(_procedural_geometry(name).inertia_per_kg) * float(mass_kg) * s * s


def set_object_mass(client_id: int, body_id: int, name: str, mass_kg: float,
                    scale: float = 1.0) -> None:
    """Change a built object's mass and keep its inertia consistent with its shape."""
    name = _check_name(name)
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise ValueError(f"mass_kg must be a positive finite number, got {mass_kg!r}")
    cid = int(client_id)
    if name in _PROCEDURAL:
        inertia = object_inertia_diagonal(name, mass_kg, scale)
    else:
        dyn = pb.getDynamicsInfo(body_id, -1, physicsClientId=cid)
        inertia = np.asarray(dyn[2]) * float(mass_kg) / dyn[0]
    pb.changeDynamics(body_id, -1, mass=float(mass_kg),
                      localInertiaDiagonal=[float(x) for x in inertia], physicsClientId=cid)


def _check_vec(label: str, value, n: int) -> list[float]:
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{label} must be {n} finite numbers, got {value!r}") from exc
    if a.shape != (n,) or not np.isfinite(a).all():
        raise ValueError(f"{label} must be {n} finite numbers, got {value!r}")
    return [float(x) for x in a]


def build_object(client_id: int, name: str, position, orientation_xyzw, *, scale: float = 1.0,
                 mass_kg: float | None = None, lateral_friction: float | None = None) -> int:
    """Create catalog object ``name`` in pybullet client ``client_id``; returns its body id.

    ``position`` / ``orientation_xyzw`` place the object frame (COM) in the world; to rest it
    upright on a plane at height z use position z + ``object_spec(name).rest_height_m * scale``.
    Mass defaults to the nominal mass times scale^3; friction to the catalog value.
    """
    name = _check_name(name)
    s = _check_scale(scale)
    pos = _check_vec("position", position, 3)
    orn = _check_vec("orientation_xyzw", orientation_xyzw, 4)
    qn = math.sqrt(sum(c * c for c in orn))
    if qn < 1e-9:
        raise ValueError(
            f"orientation_xyzw must be a non-zero quaternion, got {orientation_xyzw!r}")
    orn = [c / qn for c in orn]
    if mass_kg is not None and not (math.isfinite(mass_kg) and mass_kg > 0):
        raise ValueError(f"mass_kg must be a positive finite number or None, got {mass_kg!r}")
    if lateral_friction is not None and not (math.isfinite(lateral_friction)
                                             and lateral_friction >= 0):
        raise ValueError(f"lateral_friction must be >= 0 or None, got {lateral_friction!r}")
    cid = int(client_id)
    if name in _PROCEDURAL:
        return _build_procedural(cid, name, pos, orn, s, mass_kg, lateral_friction)
    return _build_urdf(cid, name, pos, orn, s, mass_kg, lateral_friction)


MAX_COMPOUND_SHAPES = 16  # pybullet's createCollisionShapeArray limit (more crash it)
HULL_COLLISION_MARGIN_M = 2e-4


def _collision_shape(cid: int, parts: Sequence[msh.Part]) -> int:
    """Compound collision shape: primitives and hulls, or one multi-hull .obj above 16 parts."""
    if len(parts) > MAX_COMPOUND_SHAPES:
        shape = pb.createCollisionShape(pb.GEOM_MESH, fileName=msh.write_obj(parts),
                                        physicsClientId=cid)
        if shape < 0:
            raise RuntimeError("pybullet could not create the collision shape")
        return shape
    types, radii, half, lengths, files, poss, orns = [], [], [], [], [], [], []
    for part in parts:
        radius, he, length, fname = 0.0, [0.0, 0.0, 0.0], 0.0, ""
        pos, orn = list(part.position), list(part.orientation_xyzw)
        if part.kind == "box":
            types.append(pb.GEOM_BOX)
            he = list(part.size)
        elif part.kind == "cylinder":
            types.append(pb.GEOM_CYLINDER)
            radius, length = part.size
        elif part.kind == "sphere":
            types.append(pb.GEOM_SPHERE)
            radius = part.size[0]
        else:
            types.append(pb.GEOM_MESH)
            fname = msh.write_obj([part])
            pos, orn = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]  # the file is in the object frame
        radii.append(radius)
        half.append(he)
        lengths.append(length)
        files.append(fname)
        poss.append(pos)
        orns.append(orn)
    shape = pb.createCollisionShapeArray(
        shapeTypes=types, radii=radii, halfExtents=half, lengths=lengths, fileNames=files,
        meshScales=[[1.0, 1.0, 1.0]] * len(parts), collisionFramePositions=poss,
        collisionFrameOrientations=orns, physicsClientId=cid)
    if shape < 0:
        raise RuntimeError("pybullet could not create the collision shape")
    return shape


def _visual_shape(cid: int, parts: Sequence[msh.Part], rgba: Sequence[float]) -> int:
    """One visual mesh: exactly the triangles :func:`object_mesh` returns."""
    return pb.createVisualShape(pb.GEOM_MESH, fileName=msh.write_obj(parts), rgbaColor=list(rgba),
                                physicsClientId=cid)


_COLORS = {"regrasp": (0.8, 0.6, 0.35, 1.0), "affordance": (0.3, 0.3, 0.35, 1.0),
           "expert": (0.2, 0.5, 0.8, 1.0), "haptic": (0.9, 0.8, 0.2, 1.0)}


def _build_procedural(cid: int, name: str, pos: list[float], orn: list[float], s: float,
                      mass_kg: float | None, friction: float | None) -> int:
    e = _PROCEDURAL[name]
    g = _procedural_geometry(name)
    parts = [p.scaled(s) for p in g.parts] if s != 1.0 else list(g.parts)
    mass = float(mass_kg) if mass_kg is not None else e.mass_kg * s ** 3
    col = _collision_shape(cid, parts)
    vis = _visual_shape(cid, parts, _COLORS[e.category])
    body = pb.createMultiBody(baseMass=mass, baseCollisionShapeIndex=col,
                              baseVisualShapeIndex=vis, basePosition=pos,
                              baseOrientation=orn, physicsClientId=cid)
    inertia = object_inertia_diagonal(name, mass, s)
    pb.changeDynamics(body, -1, lateralFriction=e.friction if friction is None else friction,
                      spinningFriction=e.spinning_friction, rollingFriction=e.rolling_friction,
                      localInertiaDiagonal=[float(x) for x in inertia],
                      collisionMargin=HULL_COLLISION_MARGIN_M, physicsClientId=cid)
    return body


def _build_urdf(cid: int, name: str, pos: list[float], orn: list[float], s: float,
                mass_kg: float | None, friction: float | None) -> int:
    info = _urdf_info(name)
    path = os.path.join(pybullet_data.getDataPath(), info.path)
    body = pb.loadURDF(path, pos, orn, globalScaling=s, physicsClientId=cid)
    if body < 0:
        raise RuntimeError(f"pybullet could not load {path}")
    pb.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=cid)
    dyn = pb.getDynamicsInfo(body, -1, physicsClientId=cid)
    # a little rolling resistance so round blobs come to rest as real objects do
    kw: dict = {"spinningFriction": 0.001, "rollingFriction": 0.0005}
    if mass_kg is not None:
        kw["mass"] = float(mass_kg)
        kw["localInertiaDiagonal"] = [float(x) * float(mass_kg) / dyn[0] for x in dyn[2]]
    if friction is not None:
        kw["lateralFriction"] = float(friction)
    pb.changeDynamics(body, -1, physicsClientId=cid, **kw)
    return body
