"""Topic names, frame ids and QoS of the rvd wire interface (docs/interfaces.md)."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# --- topics ------------------------------------------------------------------
CLOCK_TOPIC = '/clock'                        # rosgraph_msgs/Clock, plant -> all
TARGET_TOPIC = '/rvd/target/odom'             # nav_msgs/Odometry, plant -> controller
TRUTH_TOPIC = '/rvd/relative/truth'           # nav_msgs/Odometry, plant -> estimator
ESTIMATE_TOPIC = '/rvd/relative/estimate'     # nav_msgs/Odometry, estimator -> controller
WRENCH_TOPIC = '/rvd/wrench_cmd'              # geometry_msgs/WrenchStamped, controller -> plant
STATUS_TOPIC = '/rvd/controller/status'       # diagnostic_msgs/DiagnosticArray, controller -> all
PLANT_STATUS_TOPIC = '/rvd/plant/status'       # diagnostic_msgs/DiagnosticArray, plant -> all

# --- frames ------------------------------------------------------------------
ECI_FRAME = 'eci'                  # Earth-centred inertial
LVLH_FRAME = 'target_lvlh'         # target body = LVLH: x radial, z orbit normal, y = z x x
BODY_FRAME = 'pursuer_body'        # pursuer body frame, origin at its CoM

# --- QoS ---------------------------------------------------------------------
#: The loop topics (target, truth, estimate, wrench, status).
LOOP_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=10, durability=DurabilityPolicy.VOLATILE)
#: /clock: reliable keep_last 1 volatile. A reliable writer also serves the best-effort
#: depth-1 reader that rclpy/rclcpp time sources create (ClockQoS), and reliable recorders.
CLOCK_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                       depth=1, durability=DurabilityPolicy.VOLATILE)
