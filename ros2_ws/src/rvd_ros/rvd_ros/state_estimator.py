"""Node ``state_estimator``: ``/rvd/relative/truth`` -> ``/rvd/relative/estimate``, with an error
model.

By default (every ``estimator.*`` parameter zero) each valid truth message is republished as it
is (same bytes: stamp, frames and numbers): the controller sees the true relative state of the
stamp it answers, and lockstep equals the in-process loop.

With ``estimator.*`` set, each truth sample goes through :class:`rvd.sim.estimator.EstimatorModel`
(seeded noise on position, attitude, velocity and rate; constant biases; a fixed transport
delay; random dropout). The delay is counted on the plant's stamps: the sample stamped t_k is
published, with its own stamp, right after the truth of the first stamp >= t_k + delay arrives
(the plant's ``command_lag_s`` must be the same delay in lockstep). Dropped samples are never
published.

Every truth message is checked first (decodable, frames ``target_lvlh`` / ``pursuer_body``,
finite, a rotation, not stamped more than 1 s ahead of the node's /clock). The same stamp again
with the same bytes (the plant's start-up handshake,
a retransmission) republishes what that stamp released, without drawing new noise; the same
stamp with other bytes (a second truth source) or an older stamp is refused and counted — no
message resets the model: ``~/reset`` (std_srvs/Trigger) does, for a new run of the plant.
Counters go out on ``/rvd/estimator/status`` every ``status_period_s``.

The estimate publisher takes ``qos_overrides./rvd/relative/estimate.publisher.*`` (e.g.
``reliability: best_effort``, then the controller's subscription must be best effort too).
"""

from __future__ import annotations

import copy
import sys

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from rvd.base.instance import process_instance
from rvd.base.refusals import Refusals
from rvd.params.nodes import ESTIMATOR_PARAMETERS, estimator_config
from rvd.params.scenario import ConfigError
from rvd.sim.estimator import EstimatorModel
from rvd.sim.safety import stamp_age_reason
from rvd.wire.codec import RelativeStateEncoder, WireError, check_relative_state
from rvd.wire.fields import relative_state_from_fields
from rvd.wire.names import ESTIMATE_TOPIC, ESTIMATOR_STATUS_TOPIC, TRUTH_TOPIC, ns_to_seconds
from std_srvs.srv import Trigger

from .graph_guard import GraphGuard
from .interfaces import LOOP_QOS
from .params import read_parameters
from .runtime import callback_errors, guarded, log, run, taken
from .status import ERROR, OK, WARN, status_message

#: A truth stamped further ahead of the node's (sim) clock than this is refused: the plant
#: publishes /clock of a step before its truth, so only another source can be ahead (it would
#: make every real truth "backwards").
MAX_FUTURE_S = 1.0


class StateEstimator(Node):
    """Truth in, estimate out: a checked byte pass-through, or the error model of
    rvd.sim.estimator."""

    def __init__(self):
        super().__init__('state_estimator')
        self.cfg, p = read_parameters(self, ESTIMATOR_PARAMETERS)  # validated like every node
        self.exit_code = None
        self.model = EstimatorModel(estimator_config(p))
        try:
            # a copy: qos_overrides rewrite the profile they are given
            self._pub = self.create_publisher(
                Odometry,
                ESTIMATE_TOPIC,
                copy.copy(LOOP_QOS),
                qos_overriding_options=QoSOverridingOptions.with_default_policies(),
            )
        except Exception as exc:  # noqa: BLE001 - an invalid qos_overrides value
            raise ConfigError(f'qos_overrides.{ESTIMATE_TOPIC}.publisher: {exc}') from exc
        self.active = self.model.cfg.active()
        self._encoder = RelativeStateEncoder()
        self._last_stamp = -1
        self._last_bytes = b''
        self._released: list[bytes] = []  # what the last truth stamp released
        self.refusals = Refusals()
        self.received = self.repeats = self.published = 0
        self.state_calls: list[str] = []
        self.instance = process_instance()
        self._pub_status = self.create_publisher(DiagnosticArray, ESTIMATOR_STATUS_TOPIC, LOOP_QOS)
        self.guard = GraphGuard(self, p, lambda _i: self._publish_status())
        self.create_subscription(
            Odometry, TRUTH_TOPIC, guarded(self, self._on_truth, 'truth'), LOOP_QOS, raw=True
        )
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_timer(
            p['status_period_s'],
            self._publish_status,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        if self.active:
            self.get_logger().info(f'error model: {self.model.cfg}')

    def _on_truth(self, data) -> None:
        try:
            stamp, v = check_relative_state(data)
        except WireError as exc:
            self._refuse(exc.reason, str(exc))
            return
        data = bytes(data)
        if stamp_age_reason(stamp, self.get_clock().now().nanoseconds, float("inf"), MAX_FUTURE_S):
            self._refuse(
                'future',
                f'truth stamped {ns_to_seconds(stamp)} s, ahead of the clock '
                f'({ns_to_seconds(self.get_clock().now().nanoseconds)} s)',
            )
            return
        if stamp == self._last_stamp:
            if data != self._last_bytes:
                self._refuse(
                    'conflict',
                    f'a second, different truth for t = {ns_to_seconds(stamp)} s (a second '
                    'truth source?)',
                )
                return
            self.repeats += 1  # the plant repeats a step: the same answer again
            self._publish(self._released)
            return
        if stamp < self._last_stamp:
            self._refuse(
                'backwards',
                f'truth stamp {ns_to_seconds(stamp)} s is before the last one '
                f'({ns_to_seconds(self._last_stamp)} s); a new run is announced by ~/reset',
            )
            return
        self._last_stamp, self._last_bytes = stamp, data
        self.received += 1
        if not self.active:
            self._released = [data]  # the pass-through: the truth's own bytes
        else:
            x = relative_state_from_fields(v[0:3], v[3:7], v[7:10], v[10:13])
            self.model.push(stamp, x, stamp)
            self._released = [self._encoder.encode(s, y) for s, y in self.model.pop_ready(stamp)]
        self._publish(self._released)

    def _publish(self, messages) -> None:
        for out in messages:
            self._pub.publish(out)
            self.published += 1

    def _refuse(self, reason: str, text: str) -> None:
        if self.refusals.count(reason, text):
            self.get_logger().warning(f'truth refused ({reason}): {text}')

    def _on_reset(self, request, response):
        """~/reset: a new run of the plant follows (the model restarts with its seed)."""
        self.model.reset()
        self._last_stamp, self._last_bytes, self._released = -1, b'', []
        t_s = self.get_clock().now().nanoseconds / 1e9
        self.state_calls.append(f'~/reset at t = {t_s:g} s')
        self.get_logger().warning(
            f'~/reset at t = {t_s:g} s: the error model from its seed (state-changing call)')
        self._publish_status()
        response.success, response.message = True, 'reset'
        return response

    def counters(self) -> dict:
        out = {
            **taken(self),  # taken_truth = received + repeats + refused_truth_total
            'received': self.received,
            'published': self.published,
            'repeats': self.repeats,
            'dropped': self.model.dropped,
            'delayed': len(self.model.queue),
            'error_model': self.active,
        }
        out.update(self.refusals.values('refused_truth_'))
        out.update(instance=self.instance, state_calls=len(self.state_calls),
                   last_state_call=self.state_calls[-1] if self.state_calls else '')
        out.update(self.guard.status_values())
        out['callback_errors'] = callback_errors(self)
        return out

    def _publish_status(self) -> None:
        values = self.counters()
        level = ERROR if self.guard.intrusions else (WARN if self.refusals.total else OK)
        text = (
            f'intruded: {self.guard.intrusions[0].text()}'
            if self.guard.intrusions
            else f'{self.received} truths, {self.published} estimates'
        )
        stamp = self._last_stamp if self._last_stamp >= 0 else self.get_clock().now().nanoseconds
        self._pub_status.publish(
            status_message(stamp, level, self.get_name(), 'navigation', text, values)
        )

    def close(self, interrupted: bool) -> None:
        c = self.counters()
        log(
            self,
            f'{self.received} truth samples: {self.published} estimates published, '
            f'{self.model.dropped} dropped, '
            f'{c["delayed"]} still delayed; {self.repeats} repeats; '
            f'refused {self.refusals.summary()}',
        )


def main(args=None) -> int:
    sys.exit(run(StateEstimator, 'state_estimator', args))


if __name__ == '__main__':
    main()
