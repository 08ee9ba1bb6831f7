"""Composable node classes by executable name, for running several nodes in one process."""

from __future__ import annotations

import importlib

from rclpy.node import Node

NODE_CLASSES = {
    "bag_recorder": "regrasp_cell.nodes.bag_recorder:BagRecorder",
    "bag_replay": "regrasp_cell.nodes.bag_replay:BagReplay",
    "live_view": "regrasp_cell.nodes.live_view:LiveView",
    "demo_campaign": "regrasp_cell.nodes.demo_campaign:DemoCampaign",
    "sim_world": "regrasp_cell.nodes.sim_world:SimWorldNode",
    "robot_driver": "regrasp_cell.nodes.robot_driver:RobotDriver",
    "gripper_driver": "regrasp_cell.nodes.gripper_driver:GripperDriver",
    "depth_camera": "regrasp_cell.nodes.depth_camera:DepthCamera",
    "tactile_hand_driver": "regrasp_cell.nodes.tactile_hand_driver:TactileHandDriver",
    "pick_demo": "regrasp_cell.nodes.pick_demo:PickDemo",
    "pose_estimator": "regrasp_cell.nodes.pose_estimator:PoseEstimatorNode",
    "grasp_density_server": "regrasp_cell.nodes.grasp_density_server:GraspDensityServer",
    "grasp_drop_runner": "regrasp_cell.nodes.grasp_drop_runner:GraspDropRunner",
    "regrasp_model_server": "regrasp_cell.nodes.regrasp_model_server:RegraspModelServer",
    "box_grasp_planner": "regrasp_cell.nodes.box_grasp_planner:BoxGraspPlanner",
    "expert_grasp_runner": "regrasp_cell.nodes.expert_grasp_runner:ExpertGraspRunner",
    "demonstration_recorder": "regrasp_cell.nodes.demonstration_recorder:DemonstrationRecorder",
    "haptic_explorer": "regrasp_cell.nodes.haptic_explorer:HapticExplorer",
    "haptic_runner": "regrasp_cell.nodes.haptic_runner:HapticRunner",
    "regrasp_runner": "regrasp_cell.nodes.regrasp_runner:RegraspRunner",
    "regrasp_planner": "regrasp_cell.nodes.regrasp_planner:RegraspPlanner",
    "regrasp_goal_runner": "regrasp_cell.nodes.regrasp_goal_runner:RegraspGoalRunner",
    "regrasp_fake_cell": "regrasp_cell.testing.fake_cell:FakeCellNode",
}


def node_class(executable: str) -> type[Node]:
    """The rclpy Node subclass behind an executable name."""
    try:
        module_name, class_name = NODE_CLASSES[executable].split(":")
    except KeyError:
        known = ", ".join(sorted(NODE_CLASSES))
        raise ValueError(f"unknown node executable {executable!r}; known: {known}") from None
    return getattr(importlib.import_module(module_name), class_name)
