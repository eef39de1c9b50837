"""The wire interface's names (docs/interfaces.md), without ROS: one definition for nodes, launcher and tools.

Topic names, their message types, frame ids and QoS are defined here once; ``rvd_ros.interfaces``
turns the QoS into rclpy profiles, the recorder, the readers of bags and the launcher import
the names from here.

Time on the wire is integer nanoseconds.
"""
from __future__ import annotations

NS_PER_S = 1_000_000_000

# --- topics (name -> message type) ------------------------------------------------------------
CLOCK_TOPIC = "/clock"                        # rosgraph_msgs/Clock, plant -> all
TARGET_TOPIC = "/rvd/target/odom"             # nav_msgs/Odometry, plant -> controller
TRUTH_TOPIC = "/rvd/relative/truth"           # nav_msgs/Odometry, plant -> estimator
ESTIMATE_TOPIC = "/rvd/relative/estimate"     # nav_msgs/Odometry, estimator -> controller
WRENCH_TOPIC = "/rvd/wrench_cmd"              # geometry_msgs/WrenchStamped, controller -> plant
STATUS_TOPIC = "/rvd/controller/status"       # diagnostic_msgs/DiagnosticArray, controller -> all
PLANT_STATUS_TOPIC = "/rvd/plant/status"      # diagnostic_msgs/DiagnosticArray, plant -> all
ESTIMATOR_STATUS_TOPIC = "/rvd/estimator/status"  # diagnostic_msgs/DiagnosticArray, estimator -> all
RECORDER_STATUS_TOPIC = "/rvd/recorder/status"    # diagnostic_msgs/DiagnosticArray, recorder -> all
SCENE_TOPIC = "/rvd/scene"                    # visualization_msgs/MarkerArray, scene_publisher -> viewers, bags

TOPIC_TYPES = {
    CLOCK_TOPIC: "rosgraph_msgs/msg/Clock",
    TARGET_TOPIC: "nav_msgs/msg/Odometry",
    TRUTH_TOPIC: "nav_msgs/msg/Odometry",
    ESTIMATE_TOPIC: "nav_msgs/msg/Odometry",
    WRENCH_TOPIC: "geometry_msgs/msg/WrenchStamped",
    STATUS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
    PLANT_STATUS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
    ESTIMATOR_STATUS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
    RECORDER_STATUS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
    SCENE_TOPIC: "visualization_msgs/msg/MarkerArray",
}
#: The topics of the closed loop (what bag_recorder records by default, besides /^\/rvd\// matches).
LOOP_TOPICS = (CLOCK_TOPIC, TARGET_TOPIC, TRUTH_TOPIC, ESTIMATE_TOPIC, WRENCH_TOPIC, STATUS_TOPIC)
STATE_TOPICS = {"truth": TRUTH_TOPIC, "estimate": ESTIMATE_TOPIC}

# --- frames -----------------------------------------------------------------------------------
ECI_FRAME = "eci"                  # Earth-centred inertial
LVLH_FRAME = "target_lvlh"         # target body = LVLH: x radial, z orbit normal, y = z x x
BODY_FRAME = "pursuer_body"        # pursuer body frame, origin at its CoM

# --- QoS (as data; rvd_ros.interfaces builds the rclpy profiles) -------------------------------
#: The loop topics (target, truth, estimate, wrench, statuses): reliable, keep_last 10, volatile.
LOOP_QOS = {"reliability": "reliable", "history": "keep_last", "depth": 10, "durability": "volatile"}
#: /clock: reliable keep_last 1 volatile. A reliable writer also serves the best-effort depth-1
#: reader that rclpy/rclcpp time sources create (ClockQoS), and reliable recorders.
CLOCK_QOS = {"reliability": "reliable", "history": "keep_last", "depth": 1, "durability": "volatile"}

#: The largest message accepted per type [B] (a loop message is below 1 kB; a status about 2 kB).
MAX_MESSAGE_BYTES = {
    "rosgraph_msgs/msg/Clock": 64,
    "nav_msgs/msg/Odometry": 4096,
    "geometry_msgs/msg/WrenchStamped": 1024,
    "diagnostic_msgs/msg/DiagnosticArray": 65536,
    "visualization_msgs/msg/MarkerArray": 262144,     # the scene: a few boxes and arrows, a trail of points
}


def seconds_to_ns(t: float) -> int:
    """Seconds -> integer nanoseconds (rounded): how t_k = k T is stamped."""
    return int(round(float(t) * NS_PER_S))


def ns_to_seconds(ns: int) -> float:
    """Integer nanoseconds -> seconds (the t a controller is given)."""
    return int(ns) / NS_PER_S
