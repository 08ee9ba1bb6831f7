"""Shared body of the launch files: a cell file's nodes as launch_ros Node actions.

Only for full ROS 2 installs (the launch packages are not on PyPI); the `cell` command starts
the same executables with the same parameter files in the venv.
"""

from pathlib import Path

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import EmitEvent, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch_ros.actions import Node


def cell_launch_description(cell: str) -> LaunchDescription:
    config = Path(get_package_share_directory("regrasp_cell")) / "config"
    spec = yaml.safe_load((config / f"{cell}.cell.yaml").read_text())
    parameters = [str(config / name) for name in spec.get("parameters", [])]
    actions = []
    for entry in spec["nodes"]:
        entry = {"executable": entry} if isinstance(entry, str) else entry
        node = Node(
            package="regrasp_cell",
            executable=entry["executable"],
            name=entry.get("name", entry["executable"]),
            parameters=parameters,
            output="screen",
        )
        actions.append(node)
        if entry.get("required"):
            actions.append(
                RegisterEventHandler(
                    OnProcessExit(target_action=node, on_exit=[EmitEvent(event=Shutdown())])
                )
            )
    return LaunchDescription(actions)
