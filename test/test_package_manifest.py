"""package.xml declares every runtime dependency the code imports, by its rosdep key, and
requirements.txt pins the ones rosdep has no key for (the pip path)."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SOURCES = ["regrasp_cell", "grasp_density", "box_grasping", "haptic_explore", "launch"]
OWN = {"regrasp_cell", "grasp_density", "box_grasping", "haptic_explore", "cell_launch"}
ROSDEP_KEY = {  # import name -> key (ROS packages by name, libraries from rosdep/python.yaml)
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
    "sklearn": "python3-sklearn", "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm",
    "pybullet": "python3-pybullet-pip", "pybullet_data": "python3-pybullet-pip",
    "open3d": "python3-open3d-pip", "statsmodels": "python3-statsmodels",
}
PIP_ONLY = {"rosbags": "rosbags", "mcap": "mcap", "mcap_ros2": "mcap-ros2-support",
            "threadpoolctl": "threadpoolctl", "ray": "ray", "foxglove": "foxglove-sdk",
            "numba": "numba"}
"""Imports without a rosdep key, and their requirements.txt names."""


def imported_top_level() -> set[str]:
    names: set[str] = set()
    for folder in SOURCES:
        for path in (REPO / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names.update(alias.name.split(".")[0] for alias in node.names)
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names.add(node.module.split(".")[0])
    return names - OWN - set(sys.stdlib_module_names)


def declared() -> dict[str, set[str]]:
    root = ElementTree.parse(REPO / "package.xml").getroot()
    kinds: dict[str, set[str]] = {}
    for element in root:
        if isinstance(element.tag, str) and element.tag.endswith("depend"):
            kinds.setdefault(element.tag, set()).add(element.text.strip())
    return kinds


def test_every_imported_dependency_is_declared_with_its_rosdep_key_or_pinned() -> None:
    runtime = declared()["depend"] | declared()["exec_depend"]
    pinned = {re.split(r"[=<>]", line)[0].strip().lower()
              for line in (REPO / "requirements.txt").read_text().splitlines() if line.strip()}
    missing = []
    for name in sorted(imported_top_level()):
        if name in PIP_ONLY:
            if PIP_ONLY[name] not in pinned:
                missing.append(f"{name}: not pinned in requirements.txt")
        elif ROSDEP_KEY.get(name, name) not in runtime:
            missing.append(f"{name}: no <depend> or <exec_depend> {ROSDEP_KEY.get(name, name)}")
    assert not missing, missing


def test_every_declared_library_key_is_used() -> None:
    runtime = declared()["depend"] | declared()["exec_depend"]
    used = {ROSDEP_KEY.get(name, name) for name in imported_top_level()}
    assert {k for k in runtime if k.startswith("python3-")} <= used
    assert declared()["test_depend"] == {"python3-pytest"}
