"""The simulator's modules import each other without a circle (read from their sources)."""

from __future__ import annotations

import ast
from pathlib import Path

import regrasp_cell.sim

PACKAGE = "regrasp_cell.sim"
SIM_DIR = Path(regrasp_cell.sim.__file__).parent


def sim_imports(path: Path) -> set[str]:
    """The sim modules a source file imports anywhere (top level, in functions, under
    TYPE_CHECKING): ``from regrasp_cell.sim import meshes`` names regrasp_cell.sim.meshes."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        found |= {n for n in names if n.startswith(PACKAGE + ".")
                  and (SIM_DIR / f"{n.rsplit('.', 1)[1]}.py").is_file()}
    return found


def import_graph() -> dict[str, set[str]]:
    return {f"{PACKAGE}.{path.stem}": sim_imports(path)
            for path in sorted(SIM_DIR.glob("*.py")) if path.stem != "__init__"}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every import path that comes back to where it started, found by depth-first search."""
    found: list[list[str]] = []

    def visit(path: list[str]) -> None:
        for target in sorted(graph.get(path[-1], ())):
            if target == path[0]:
                found.append([*path, target])
            elif target not in path and target > path[0]:  # each circle once, from its least
                visit([*path, target])

    for start in sorted(graph):
        visit([start])
    return found


def test_the_search_finds_a_circle_through_a_type_checking_import(tmp_path):
    (tmp_path / "world.py").write_text("def build():\n    from regrasp_cell.sim.robot import A\n")
    (tmp_path / "robot.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
        "    from regrasp_cell.sim.world import SimWorld\n")
    assert sim_imports(tmp_path / "robot.py") == {"regrasp_cell.sim.world"}
    graph = {f"{PACKAGE}.{p.stem}": set() for p in tmp_path.glob("*.py")}
    graph[f"{PACKAGE}.world"] = {f"{PACKAGE}.robot"}
    graph[f"{PACKAGE}.robot"] = {f"{PACKAGE}.world"}
    assert circles(graph) == [[f"{PACKAGE}.robot", f"{PACKAGE}.world", f"{PACKAGE}.robot"]]


def test_no_sim_module_imports_one_that_imports_it_back():
    graph = import_graph()
    assert f"{PACKAGE}.cell" in graph and f"{PACKAGE}.world" in graph["regrasp_cell.sim.cell"]
    assert circles(graph) == []


def test_physics_is_a_leaf_and_the_parts_do_not_import_the_world_or_the_cell():
    graph = import_graph()
    assert graph[f"{PACKAGE}.physics"] <= {f"{PACKAGE}.errors"}
    for part in ("robot", "gripper", "camera", "tactile_hand"):
        assert f"{PACKAGE}.physics" in graph[f"{PACKAGE}.{part}"]
        assert not graph[f"{PACKAGE}.{part}"] & {f"{PACKAGE}.world", f"{PACKAGE}.cell"}
