"""The task spec and what it owns: field paths, the numpy <-> message codec, per-topic readers, and the
policy-vs-spec check. Imports without rclpy."""
