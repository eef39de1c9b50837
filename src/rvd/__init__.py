"""Robust adaptive backstepping RBFNN control for spacecraft rendezvous and docking (ROS-free)."""
__version__ = "0.1.0"
