"""serl_ros: SERL-OS-EF evolutionary reinforcement learning as a ROS 2 (Jazzy) package.

``serl_ros.core`` holds the algorithm and never imports rclpy; ``serl_ros.nodes`` holds the thin rclpy
nodes. The version here, in ``setup.py`` and in ``package.xml`` must match (a test checks it).
"""

__version__ = "0.1.0"
