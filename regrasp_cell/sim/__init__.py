"""The simulated cell (pybullet, no rclpy): world, arm, grippers, cameras, objects.

Front door: `build_cell` (the world, arm, gripper, cameras and tactile hand of a scene, and
their nominal copy) and `SimCell` from `sim.cell`, `Physics` from `sim.physics`, `SceneConfig`
and `load_scene` from `sim.scene`. They load on first use (PEP 562), so that modules needing
only the scene's dataclasses (the trial logic) do not import pybullet and Open3D.
"""

from importlib import import_module
from typing import Any

_HOMES = {"build_cell": "cell", "SimCell": "cell", "Physics": "physics",
          "SceneConfig": "scene", "load_scene": "scene"}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_HOMES[name]}"), name)
