"""Thin rclpy nodes: parameters in, a core call, messages out. One node per module."""
