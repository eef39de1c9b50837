"""The system around the library: node parameters, the run description, DDS domains, the launcher (ROS-free)."""
