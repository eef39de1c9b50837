"""Node ``adaptive_controller``: answers each relative estimate with the controller's wrench, an
adapter around :class:`rvd.sim.controller_session.ControllerSession` (the rules: decoding,
admission, pairing with the target of the same stamp, the law, the actuator limits).

A managed (lifecycle) node: ``unconfigured`` -> configure -> ``inactive`` -> activate ->
``active`` (and deactivate, cleanup, shutdown), through the standard ``~/change_state``
service or ``~/enable`` (std_srvs/SetBool: true = configure if needed and activate, false =
deactivate); the state is the lifecycle node's own. ``auto_activate`` (default true) configures
and activates it at start-up. Only an active node computes and publishes; an inactive one keeps
the latest estimate and the target odometries, so that on activation it answers at once the
estimate the plant is waiting for (a handover between controllers without stopping the plant).
Activation and ``~/reset`` (std_srvs/Trigger, a new run of the plant) start the adaptive law
afresh (Ŵ = 0, Θ̂ = 0); no message ever does.

Each answer goes out on ``/rvd/wrench_cmd`` with the estimate's stamp, then its step status on
``/rvd/controller/status``; the counters status (no ``h``) goes out when the counters change
(at most every 0.1 s), at least every 1 s, and with the answer to the final state.
"""

from __future__ import annotations

import copy
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos_overriding_options import QoSOverridingOptions
from rvd.params.nodes import CONTROLLER_PARAMETERS, guard_config
from rvd.params.scenario import ConfigError
from rvd.sim.controller_session import COUNTER_KEYS, STEP_KEYS, ControllerSession
from rvd.wire.cdr import DiagnosticWriter
from rvd.wire.names import ESTIMATE_TOPIC, STATUS_TOPIC, TARGET_TOPIC, WRENCH_TOPIC
from std_srvs.srv import SetBool, Trigger

from .graph_guard import GraphGuard
from .interfaces import LOOP_QOS
from .params import read_parameters
from .rclpy_private import lifecycle_state
from .runtime import callback_errors, guarded, log, run, taken
from .status import set_stamp

OK_LEVEL = DiagnosticStatus.OK[0]

COUNTER_STATUS_PERIOD_S = (0.1, 1.0)  # counters status: at most every 0.1 s on change, every 1 s
ANSWERING = ('active', 'activating')  # lifecycle states in which estimates are answered


class _Log:
    def __init__(self, node):
        self._node = node

    def warning(self, text):
        self._node.get_logger().warning(text)

    def error(self, text):
        self._node.get_logger().error(text)


class AdaptiveController(LifecycleNode):
    """Thin lifecycle shell around :class:`rvd.sim.controller_session.ControllerSession`."""

    def __init__(self):
        super().__init__('adaptive_controller')
        self.cfg, p = read_parameters(self, CONTROLLER_PARAMETERS)
        self.exit_code = None
        self.s = ControllerSession(self.cfg, guard_config(p), _Log(self))
        self.s.warm_up()  # compile before subscribing: the first answer must not be late
        self._publish_status = p['publish_status']
        self._inactive_latest = None  # raw estimate received while inactive
        self._subs = []
        self._pub_wrench = self._pub_status = None
        self._configure_error = ''
        self._t_counters = 0.0
        self._counters_mark = None
        # the step status goes out every step: CDR bytes (rvd.wire.cdr.DiagnosticWriter)
        self._step_status = DiagnosticWriter(self.get_name(), 'pursuer', STEP_KEYS)
        self._step_text = f'{self.s.ctrl.variant}, gains ({self.cfg.controller.gains})'
        self._counters, self._counters_kv = self._status_message(COUNTER_KEYS)
        self.graph = GraphGuard(self, p, lambda _i: self._publish_counters(force=True))
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/reset', self._on_reset)
        if p['auto_activate']:
            self._starting = True  # its own start-up: logged as INFO, counted all the same
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ConfigError(f'configure failed: {self._configure_error}')
            self.trigger_activate()
            self._starting = False
        else:
            self.get_logger().info(
                'unconfigured (auto_activate false): waiting for configure/activate '
                f'(~/change_state) or {self.get_fully_qualified_name()}/enable'
            )

    def _status_message(self, keys):
        """A pre-built DiagnosticArray and its KeyValues by key, for the counters status (its
        strings are rewritten for every one; the step status is CDR bytes, DiagnosticWriter)."""
        kv = {k: KeyValue(key=k, value='') for k in keys}
        st = DiagnosticStatus(
            level=DiagnosticStatus.OK, name=self.get_name(), hardware_id='pursuer',
            message='counters', values=list(kv.values()))
        return DiagnosticArray(status=[st]), kv

    # --- lifecycle --------------------------------------------------------------------------
    @property
    def lifecycle_state(self) -> str:
        return lifecycle_state(self)

    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            # subscriptions first: the plant starts once it sees the wrench publisher
            self._subs = [
                self.create_subscription(Odometry, TARGET_TOPIC,
                                         guarded(self, self._on_target, 'target'), LOOP_QOS,
                                         raw=True),
                # a copy: qos_overrides rewrite the profile they are given
                self.create_subscription(
                    Odometry, ESTIMATE_TOPIC, guarded(self, self._on_estimate, 'estimate'),
                    copy.copy(LOOP_QOS), raw=True,
                    qos_overriding_options=QoSOverridingOptions.with_default_policies()),
                # anyone's wrenches: an incoming controller answers no step already decided
                self.create_subscription(WrenchStamped, WRENCH_TOPIC, self.s.heard_wrench,
                                         LOOP_QOS, raw=True),
            ]
            self._pub_status = self.create_lifecycle_publisher(
                DiagnosticArray, STATUS_TOPIC, LOOP_QOS)
            self._pub_wrench = self.create_lifecycle_publisher(
                WrenchStamped, WRENCH_TOPIC, LOOP_QOS)
        except Exception as exc:  # noqa: BLE001 - e.g. an invalid qos_overrides value
            self._configure_error = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'configure failed: {self._configure_error}')
            self._destroy_entities()
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(
            f'configured: controller {self.s.ctrl.variant}, gains ({self.cfg.controller.gains}), '
            f'{self.cfg.network.nodes} RBF nodes')
        self._called('configure', 'inactive')
        return super().on_configure(state)

    def on_activate(self, state) -> TransitionCallbackReturn:
        self.s.forget_run()
        ret = super().on_activate(state)  # enables the lifecycle publishers
        self._called('activate', 'active')
        latest, self._inactive_latest = self._inactive_latest, None
        if latest is not None and self.s.answerable_on_activation(latest):
            self.s.replayed()
            self._on_estimate(latest)  # the estimate the plant may be waiting for now
        return ret

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._called('deactivate', 'inactive')
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._destroy_entities()
        self._called('cleanup', 'unconfigured')
        return super().on_cleanup(state)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._destroy_entities()
        self._called('shutdown', 'finalized')
        return TransitionCallbackReturn.SUCCESS

    def _called(self, what: str, state: str) -> None:
        """A state-changing call taken: a WARN with its time, and the counters status at once (the
        plant and the bag record it)."""
        rec = self.s.call(what, self._now_ns(), state)
        text = f'{what} at t = {rec["t_s"]:g} s: {state} (state-changing call)'
        if getattr(self, '_starting', False):
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self._publish_counters(force=True)

    def _destroy_entities(self) -> None:
        for s in self._subs:
            self.destroy_subscription(s)
        self._subs = []
        for pub in (self._pub_wrench, self._pub_status):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        self._pub_wrench = self._pub_status = None
        self._inactive_latest = None
        self.s.reset()

    def _on_enable(self, request, response):
        """~/enable: true = configure (if unconfigured) and activate; false = deactivate."""
        try:
            if request.data:
                if self.lifecycle_state == 'unconfigured':
                    self.trigger_configure()
                if self.lifecycle_state == 'inactive':
                    self.trigger_activate()
            elif self.lifecycle_state == 'active':
                self.trigger_deactivate()
        except Exception as exc:  # noqa: BLE001 - report, do not die
            response.message = f'{type(exc).__name__}: {exc}'
        response.success = (self.lifecycle_state == 'active') == bool(request.data)
        response.message = response.message or self.lifecycle_state
        return response

    def _on_reset(self, request, response):
        """~/reset: a new run of the plant follows: the adaptive law starts afresh."""
        self.s.reset()
        self._called('~/reset', 'the adaptive law afresh')
        response.success, response.message = True, 'reset'
        return response

    # --- callbacks ------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_target(self, data) -> None:
        answering = self.lifecycle_state in ANSWERING
        self._publish(self.s.take_target(data, self._now_ns(), answering))

    def _on_estimate(self, data) -> None:
        if self.lifecycle_state not in ANSWERING:
            self.s.inactive()
            self._inactive_latest = data
            return
        self._publish(self.s.take_estimate(data, self._now_ns()))
        self._publish_counters()  # a refusal shows at once (rate-limited)

    def _publish(self, answers) -> None:
        for a in answers:
            self._pub_wrench.publish(a.wrench)
            if a.step_values is None or not self._publish_status:
                continue  # a repeat: the same wrench again, no second status
            values = [repr(a.step_values[k]) for k in STEP_KEYS]
            self._pub_status.publish(
                self._step_status.encode(a.stamp_ns, OK_LEVEL, self._step_text, values))
            self._publish_counters(force=self.s.is_final(a.stamp_ns))  # the final answer: totals

    # --- status ---------------------------------------------------------------------------
    def counters(self) -> dict:
        return self.s.counters({**taken(self), 'callback_errors': callback_errors(self),
                                'intrusions': len(self.graph.intrusions),
                                'lifecycle_state': self.lifecycle_state})

    def _publish_counters(self, force: bool = False) -> None:
        """The counters status (no h: the plant keeps it as this node's counters)."""
        if self._pub_status is None or not self._publish_status:
            return
        now = time.monotonic()
        mark = self.s.mark(callback_errors(self), len(self.graph.intrusions))
        quiet, every = COUNTER_STATUS_PERIOD_S
        since = now - self._t_counters
        if not (force or since >= every or (mark != self._counters_mark and since >= quiet)):
            return
        self._t_counters, self._counters_mark = now, mark
        st = self._counters
        set_stamp(st.header.stamp, self._now_ns())
        kv = self._counters_kv
        for key, v in self.counters().items():
            kv[key].value = repr(v) if isinstance(v, float) else str(v)
        refused = mark[0] + mark[1]
        status = st.status[0]
        status.level = DiagnosticStatus.WARN if (refused or mark[7]) else DiagnosticStatus.OK
        status.message = (f'intruded: {self.graph.intrusions[-1].text()}' if self.graph.intrusions
                          else f'{refused} inputs refused' if refused else 'counters')
        self._pub_status.publish(st)

    def close(self, interrupted: bool) -> None:
        log(self, self.s.summary())


def main(args=None) -> int:
    sys.exit(run(AdaptiveController, 'adaptive_controller', args))


if __name__ == '__main__':
    main()
