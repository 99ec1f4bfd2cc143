"""The simulated arm without ROS: the robosuite wrapper, scripted experts and in-process rollouts.
Imports without rclpy (the study's workers and the trainer's evaluator run here)."""
