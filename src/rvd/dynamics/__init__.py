"""The physics (ROS-free): attitude kinematics, the target's orbit, the relative dynamics, the plant."""
