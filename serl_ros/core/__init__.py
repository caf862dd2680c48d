"""The SERL-OS-EF algorithm, free of ROS: TD3, buffers, sampling, experience filter, OPM, GO,
the PPO operator selector and the environments. Nothing in this package may import rclpy."""
