"""ROS 2 layer of rvd: thin rclpy nodes over the ROS-free library
(interfaces: docs/interfaces.md)."""
