"""darkhole_ros: dark-hole digging by PWP+EFC and reinforcement learning, as ROS 2 nodes."""

__version__ = "0.1.0"
