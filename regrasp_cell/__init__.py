"""Autonomous grasp data-collection cells on ROS 2: drivers, perception, runners, recording."""
