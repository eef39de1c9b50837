"""The rclpy QoS profiles of the wire interface (the names, types and QoS numbers are
rvd.wire's)."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rvd.wire import names as wire


def qos_profile(spec: dict) -> QoSProfile:
    """An rclpy QoSProfile from rvd.wire's plain description of one."""
    return QoSProfile(
        reliability=ReliabilityPolicy[spec["reliability"].upper()],
        history=HistoryPolicy[spec["history"].upper()],
        depth=int(spec["depth"]),
        durability=DurabilityPolicy[spec["durability"].upper()],
    )


#: The loop topics (target, truth, estimate, wrench, statuses).
LOOP_QOS = qos_profile(wire.LOOP_QOS)
#: /clock.
CLOCK_QOS = qos_profile(wire.CLOCK_QOS)
