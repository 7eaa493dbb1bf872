"""deepgrasp_ros: deep learning grasp detection (Lenz, Lee, Saxena) as a ROS 2 node suite.

`deepgrasp_ros.core` and `deepgrasp_ros.sim` never import rclpy; `deepgrasp_ros.nodes` are the thin ROS wrappers.
"""
__version__ = '0.1.0'
