"""Node ``state_estimator``: passes ``/rvd/relative/truth`` to ``/rvd/relative/estimate`` unchanged.

The placeholder of a navigation filter: the bytes of each truth message are
republished as they are (same stamp, frames and numbers), so the controller
sees the true relative state of the stamp it answers.
"""
from __future__ import annotations

import sys

from nav_msgs.msg import Odometry
from rclpy.node import Node

from .interfaces import ESTIMATE_TOPIC, LOOP_QOS, TRUTH_TOPIC
from .params import ESTIMATOR_PARAMETERS, read_parameters
from .runtime import run


class StateEstimator(Node):
    """Truth in, estimate out, one message per message (raw CDR bytes, no decoding)."""

    def __init__(self):
        super().__init__('state_estimator')
        self.cfg, _ = read_parameters(self, ESTIMATOR_PARAMETERS)  # validated like every node
        self.exit_code = None
        pub = self.create_publisher(Odometry, ESTIMATE_TOPIC, LOOP_QOS)
        self.create_subscription(Odometry, TRUTH_TOPIC, pub.publish, LOOP_QOS, raw=True)

    def close(self, interrupted: bool) -> None:
        pass


def main(args=None) -> int:
    sys.exit(run(StateEstimator, 'state_estimator', args))


if __name__ == '__main__':
    main()
