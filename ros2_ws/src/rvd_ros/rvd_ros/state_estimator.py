"""Node ``state_estimator``: ``/rvd/relative/truth`` -> ``/rvd/relative/estimate``, with an error model.

By default (every ``estimator.*`` parameter zero) the bytes of each truth message are
republished as they are (same stamp, frames and numbers): the controller sees the true
relative state of the stamp it answers, and lockstep equals the in-process loop.

With ``estimator.*`` set, each truth sample goes through :class:`rvd.estimation.EstimatorModel`
(seeded noise on position, attitude, velocity and rate; constant biases; a fixed transport
delay; random dropout). The delay is counted on the plant's stamps: the sample stamped t_k is
published, with its own stamp, right after the truth of the first stamp >= t_k + delay arrives
(the delay acts in whole control periods, rounded up; the plant's ``command_lag_s`` must be the
same delay in lockstep). Dropped samples are never published. A repeated truth stamp (the
plant's start-up handshake) republishes what that stamp released, without drawing new noise; a
truth stamp older than the last one (a new run of the plant) restarts the model (same seed).

The estimate publisher takes ``qos_overrides./rvd/relative/estimate.publisher.*`` (e.g.
``reliability: best_effort``, then the controller's subscription must be best effort too).
"""
from __future__ import annotations

import copy
import sys

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions

from rvd.config import ConfigError
from rvd.estimation import EstimatorModel

from .conversions import FrameError, RelativeStateEncoder, ns_to_seconds, relative_state_from_cdr
from .interfaces import ESTIMATE_TOPIC, LOOP_QOS, TRUTH_TOPIC
from .params import ESTIMATOR_PARAMETERS, estimator_config, read_parameters
from .runtime import log, run


class StateEstimator(Node):
    """Truth in, estimate out: a byte pass-through, or the error model of rvd.estimation."""

    def __init__(self):
        super().__init__('state_estimator')
        self.cfg, p = read_parameters(self, ESTIMATOR_PARAMETERS)  # validated like every node
        self.exit_code = None
        self.model = EstimatorModel(estimator_config(p))
        try:
            # a copy: qos_overrides rewrite the profile they are given
            self._pub = self.create_publisher(Odometry, ESTIMATE_TOPIC, copy.copy(LOOP_QOS),
                                              qos_overriding_options=QoSOverridingOptions.with_default_policies())
        except Exception as exc:  # noqa: BLE001 - an invalid qos_overrides value
            raise ConfigError(f'qos_overrides.{ESTIMATE_TOPIC}.publisher: {exc}') from exc
        self.active = self.model.cfg.active()
        self._encoder = RelativeStateEncoder()
        self._last_stamp = -1
        self._released: list[bytes] = []          # what the last truth stamp released
        self.received = self.repeats = self.rejected = 0
        self.create_subscription(Odometry, TRUTH_TOPIC, self._on_truth if self.active else self._pub.publish,
                                 LOOP_QOS, raw=True)
        if self.active:
            self.get_logger().info(f'error model: {self.model.cfg}')

    def _on_truth(self, data: bytes) -> None:
        try:
            stamp, x = relative_state_from_cdr(data)
        except (FrameError, ValueError) as exc:
            self.rejected += 1
            self.get_logger().error(f'truth refused: {exc}', throttle_duration_sec=5.0)
            return
        if stamp == self._last_stamp:             # the plant's handshake repeats a step
            self.repeats += 1
            for out in self._released:
                self._pub.publish(out)
            return
        if stamp < self._last_stamp:
            self.get_logger().warning(f'truth stamp {ns_to_seconds(stamp)} s is before the last one: new run, '
                                      'error model restarted')
            self.model.reset()
        self._last_stamp = stamp
        self.received += 1
        self.model.push(stamp, x, stamp)
        self._released = [self._encoder.encode(s, y) for s, y in self.model.pop_ready(stamp)]
        for out in self._released:
            self._pub.publish(out)

    def close(self, interrupted: bool) -> None:
        if self.active:
            log(self, f'{self.received} truth samples: {self.model.passed} published, {self.model.dropped} dropped, '
                      f'{len(self.model.queue)} still delayed; {self.repeats} repeats, {self.rejected} refused')


def main(args=None) -> int:
    sys.exit(run(StateEstimator, 'state_estimator', args))


if __name__ == '__main__':
    main()
