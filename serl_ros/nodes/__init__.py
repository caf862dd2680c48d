"""The rclpy nodes of serl_ros: one thin node per part of SERL-OS-EF (see docs/topics.md)."""
