"""The rclpy nodes (one file each: sim arm, behaviour, recorder, policy, trainer) and the one node
runtime they share (main, executor, spin, parameters)."""
