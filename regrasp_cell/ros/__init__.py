"""ROS 2 conventions shared by every node: parameters, QoS, service answers, main loop, cells.

This subpackage is the only place besides `regrasp_cell.nodes` that imports rclpy.
"""
