"""The simulated cell (pybullet, no rclpy): world, arm, grippers, cameras, objects."""
