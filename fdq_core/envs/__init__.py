"""Small reference environments for tests and the core demo (no ROS needed)."""
