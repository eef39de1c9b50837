<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rvd_ros</name>
  <version>0.1.0</version>
  <description>
    ROS 2 layer of the rvd rendezvous-and-docking prototype: the plant simulator (publishes /clock,
    lockstep or real time), a pass-through state estimator and the robust adaptive backstepping
    RBFNN controller, as thin rclpy nodes over the ROS-free rvd library. Standard messages only.
  </description>
  <maintainer email="rvd@example.com">rvd</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- The maths is the ROS-free Python package rvd (pip install -e <repo>), not a rosdep key. -->
  <!-- the launch file only; nothing else imports launch -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
