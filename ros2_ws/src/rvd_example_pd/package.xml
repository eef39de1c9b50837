<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rvd_example_pd</name>
  <version>0.1.0</version>
  <description>
    Example third-party rendezvous controller: a PD law with orbital and gyroscopic feedforward,
    written only against the rvd wire interface (nav_msgs/Odometry in, geometry_msgs/WrenchStamped
    out). Swap it in for the adaptive controller of rvd_ros.
  </description>
  <maintainer email="rvd@example.com">rvd</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
