"""Shared body of the launch files: a cell file's process groups as launch actions.

A cell's launch description starts what `cell CELL --processes` starts, process for process:
a node alone in its group as that node's executable with the cell's parameter files, and a
group of several nodes (the simulated drivers, which live in sim_world's process) as
`cell CELL_FILE --group GROUP`, which reads the same files. A required process that exits, or
any process that fails, ends the launch, as it ends the cell.

`cell_processes` is the description as data and needs no launch packages (they are not on the
package index: the tests check the description in the venv); `cell_launch_description` turns
it into launch and launch_ros actions on a full ROS 2 install, with the cell's DDS profile
(config/fastdds.xml) set for every process as `cell` sets it, unless the user set one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from regrasp_cell.ros.cell import DDS_PROFILE_ENV, dds_profile, find_cell_file, load_cell

PACKAGE = "regrasp_cell"
CELL_EXECUTABLE = "cell"
CONFIG_FOLDER = "config"


@dataclass(frozen=True)
class LaunchProcess:
    """One process of a cell: a lone node (`node_name` set) or a group run by `cell --group`."""

    group: str
    executable: str
    node_name: str | None
    cell_file: Path
    parameter_files: tuple[Path, ...]
    required: bool

    def command(self) -> list[str]:
        """The process's command line with the executable by name (as `cell` runs it)."""
        if self.node_name is None:
            return [self.executable, str(self.cell_file), "--group", self.group]
        command = [self.executable, "--ros-args", "-r", f"__node:={self.node_name}"]
        for file in self.parameter_files:
            command += ["--params-file", str(file)]
        return command


def cell_processes(cell_file: Path) -> list[LaunchProcess]:
    """The processes of a cell file, one per group in the file's order (`cell --processes`)."""
    spec = load_cell(cell_file)
    groups: dict[str, list] = {}
    for node in spec.nodes:
        groups.setdefault(node.group, []).append(node)
    processes = []
    for group, members in groups.items():
        lone = len(members) == 1 and members[0].group == members[0].name
        processes.append(LaunchProcess(
            group=group,
            executable=members[0].executable if lone else CELL_EXECUTABLE,
            node_name=members[0].name if lone else None,
            cell_file=spec.path,
            parameter_files=spec.parameter_files,
            required=any(m.required for m in members),
        ))
    return processes


def installed_cell_file(cell: str) -> Path:
    """The cell file in the package's share folder of a ROS 2 install, else where `cell`
    finds it (the source tree or the venv's share folder)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        candidate = Path(get_package_share_directory(PACKAGE)) / CONFIG_FOLDER / f"{cell}.cell.yaml"
        if candidate.exists():
            return candidate
    except (ImportError, LookupError, OSError):  # not installed with ament, or no prefix path
        pass
    return find_cell_file(cell)


def _actions(process: LaunchProcess) -> list[Any]:
    from launch.actions import EmitEvent, ExecuteProcess, RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch_ros.actions import Node
    from launch_ros.substitutions import ExecutableInPackage

    if process.node_name is None:
        action = ExecuteProcess(
            cmd=[ExecutableInPackage(process.executable, PACKAGE), str(process.cell_file),
                 "--group", process.group],
            name=process.group, output="screen")
    else:
        action = Node(package=PACKAGE, executable=process.executable, name=process.node_name,
                      parameters=[str(f) for f in process.parameter_files], output="screen")

    def on_exit(event: Any, _context: Any) -> list[Any]:
        ends_cell = process.required or event.returncode != 0
        return [EmitEvent(event=Shutdown(reason=f"{process.group} exited"))] if ends_cell else []

    return [action, RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit))]


def cell_launch_description(cell: str) -> Any:
    """The LaunchDescription of config/<cell>.cell.yaml (needs the launch packages)."""
    from launch import LaunchDescription
    from launch.actions import SetEnvironmentVariable

    cell_file = installed_cell_file(cell)
    profile = os.environ.get(DDS_PROFILE_ENV, str(dds_profile(load_cell(cell_file))))
    return LaunchDescription([SetEnvironmentVariable(DDS_PROFILE_ENV, profile)]
                             + [a for p in cell_processes(cell_file) for a in _actions(p)])
