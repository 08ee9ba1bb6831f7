"""ament_python package `regrasp_cell`: cells, drivers, perception and model servers."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "regrasp_cell"

# Every node and command-line tool; `make setup` also installs a `lib/regrasp_cell/<name>`
# wrapper for each so that `ros2 run regrasp_cell <name>` finds it in a pip-installed venv.
EXECUTABLES = {
    "cell": "regrasp_cell.ros.cell:main",
    "regrasp_report": "regrasp_cell.regrasp.report_cli:main",
    "regrasp_goal_report": "regrasp_cell.regrasp.goal_report:main",
    "bag_recorder": "regrasp_cell.nodes.bag_recorder:main",
    "bag_replay": "regrasp_cell.nodes.bag_replay:main",
    "live_view": "regrasp_cell.nodes.live_view:main",
    "demo_campaign": "regrasp_cell.nodes.demo_campaign:main",
    "sim_world": "regrasp_cell.nodes.sim_world:main",
    "robot_driver": "regrasp_cell.nodes.robot_driver:main",
    "gripper_driver": "regrasp_cell.nodes.gripper_driver:main",
    "depth_camera": "regrasp_cell.nodes.depth_camera:main",
    "tactile_hand_driver": "regrasp_cell.nodes.tactile_hand_driver:main",
    "pick_demo": "regrasp_cell.nodes.pick_demo:main",
    "pose_estimator": "regrasp_cell.nodes.pose_estimator:main",
    "grasp_density_server": "regrasp_cell.nodes.grasp_density_server:main",
    "grasp_drop_runner": "regrasp_cell.nodes.grasp_drop_runner:main",
    "grasp_drop_report": "grasp_density.grasp_drop_report:main",
    "regrasp_model_server": "regrasp_cell.nodes.regrasp_model_server:main",
    "regrasp_planner": "regrasp_cell.nodes.regrasp_planner:main",
    "box_grasp_planner": "regrasp_cell.nodes.box_grasp_planner:main",
    "expert_grasp_runner": "regrasp_cell.nodes.expert_grasp_runner:main",
    "demonstration_recorder": "regrasp_cell.nodes.demonstration_recorder:main",
    "expert_demonstrate": "box_grasping.cli:main",
    "expert_demos_from_bags": "box_grasping.demo_bags:main",
    "expert_grasp_report": "box_grasping.report:main",
    "haptic_explorer": "regrasp_cell.nodes.haptic_explorer:main",
    "haptic_runner": "regrasp_cell.nodes.haptic_runner:main",
    "haptic_report": "haptic_explore.report_cli:main",
    "regrasp_runner": "regrasp_cell.nodes.regrasp_runner:main",
    "regrasp_goal_runner": "regrasp_cell.nodes.regrasp_goal_runner:main",
    "regrasp_fake_cell": "regrasp_cell.testing.fake_cell:main",
}


def _tree(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing `folder` under share/<package>/, keeping sub-folders."""
    entries: dict[str, list[str]] = {}
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            entries.setdefault(f"share/{PACKAGE}/{path.parent}", []).append(str(path))
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(
        include=["regrasp_cell*", "grasp_density*", "box_grasping*", "haptic_explore*"]
    ),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *_tree("config"),
        *_tree("launch"),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Regrasp Cell Engineering",
    maintainer_email="engineering@regrasp-cell.dev",
    description="Autonomous grasp data-collection cells on ROS 2",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{name} = {path}" for name, path in EXECUTABLES.items()]},
)
