"""ftc_ros: adaptive actuator-failure compensation on ROS 2.

The numerics live in :mod:`ftc_ros.core` (numpy/scipy/numba, no rclpy); the
ROS 2 nodes in :mod:`ftc_ros.nodes` are thin adapters around them.
"""

__version__ = '0.1.0'
