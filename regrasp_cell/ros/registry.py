"""Composable node classes by executable name, for running several nodes in one process."""

from __future__ import annotations

import importlib

from rclpy.node import Node

NODE_CLASSES = {
    "bag_recorder": "regrasp_cell.nodes.bag_recorder:BagRecorder",
    "bag_replay": "regrasp_cell.nodes.bag_replay:BagReplay",
    "demo_campaign": "regrasp_cell.nodes.demo_campaign:DemoCampaign",
    "pose_estimator": "regrasp_cell.nodes.pose_estimator:PoseEstimatorNode",
    "regrasp_model_server": "regrasp_cell.nodes.regrasp_model_server:RegraspModelServer",
}


def node_class(executable: str) -> type[Node]:
    """The rclpy Node subclass behind an executable name."""
    try:
        module_name, class_name = NODE_CLASSES[executable].split(":")
    except KeyError:
        known = ", ".join(sorted(NODE_CLASSES))
        raise ValueError(f"unknown node executable {executable!r}; known: {known}") from None
    return getattr(importlib.import_module(module_name), class_name)
