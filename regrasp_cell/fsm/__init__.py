"""Finite-state machines of the trial runners: states and transitions as data (no rclpy)."""
