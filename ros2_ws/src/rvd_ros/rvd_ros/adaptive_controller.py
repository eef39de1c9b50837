"""Node ``adaptive_controller``: answers each relative estimate with the controller's wrench.

A managed (lifecycle) node: ``unconfigured`` -> configure -> ``inactive`` -> activate ->
``active`` (and deactivate, cleanup, shutdown), through the standard ``~/change_state``
service or ``~/enable`` (std_srvs/SetBool: true = configure if needed and activate, false =
deactivate). ``auto_activate`` (default true) configures and activates it at start-up. Only an
active node computes and publishes; an inactive one keeps the latest estimate and the target
odometries, so that on activation it answers at once the estimate the plant is waiting for (a
handover between controllers without stopping the plant). Activation and ``~/reset``
(std_srvs/Trigger, a new run of the plant) start the adaptive law afresh (Ŵ = 0, Θ̂ = 0); no
message ever does.

Active: each estimate is checked (decodable; :class:`rvd.sim.safety.StateGuard`: finite, frames,
fresh against the node's sim clock, in range, a unit quaternion), refused with a counted reason
otherwise, never answered. An accepted estimate stamped t waits (up to 16 of them) for the
target odometry of the same stamp (the two topics are not ordered), then ``u = ctrl.compute(t,
x, target)``, clipped with ``rvd.sim.safety.saturate`` to ``scenario.actuator`` (as the in-process
loop does; a non-finite output becomes 0 on that axis, is counted, and resets the controller),
is published on ``/rvd/wrench_cmd`` with the estimate's stamp, then ``/rvd/controller/status``.

Stamps: the same stamp with the same numbers again (the plant repeats a step) gets the same
wrench without a second evaluation, so the adaptive state advances once per stamp; the same
stamp with other numbers (``conflict``) or an older stamp (``backwards``) is evidence of a
second source: refused and counted. A refused estimate is reported by a status without the
per-step keys (at most every 0.1 s).
"""

from __future__ import annotations

import copy
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos_overriding_options import QoSOverridingOptions
from rvd.base.refusals import Refusals
from rvd.control.backstepping import DIAG_FIELDS, make_controller
from rvd.dynamics.orbit import KeplerOrbit, TargetState
from rvd.params.nodes import CONTROLLER_PARAMETERS, guard_config
from rvd.params.scenario import ConfigError
from rvd.sim.pairing import Pairing
from rvd.sim.safety import EstimateAdmission, StateGuard, saturate, stamp_age_reason
from rvd.wire.codec import WireError, WrenchEncoder, decode_odometry, decode_target
from rvd.wire.fields import relative_state_fields, relative_state_from_fields
from rvd.wire.names import ESTIMATE_TOPIC, STATUS_TOPIC, TARGET_TOPIC, WRENCH_TOPIC, ns_to_seconds
from std_srvs.srv import SetBool, Trigger

from .graph_guard import GraphGuard
from .interfaces import LOOP_QOS
from .params import read_parameters
from .runtime import callback_errors, guarded, log, run, taken
from .status import set_stamp

STEP_KEYS = tuple(DIAG_FIELDS) + ('compute_time_s',)
ESTIMATE_REASONS = StateGuard.REASONS + (
    'malformed',
    'oversized',
    'unsupported_encoding',
    'conflict',
    'backwards',
)
TARGET_REASONS = (
    'malformed',
    'oversized',
    'unsupported_encoding',
    'wrong_frame',
    'non_finite',
    'not_an_orbit',
    'conflict',
    'backwards',
    'future',
)
# a target further ahead of the node's clock is another source's (it would block the real ones)
TARGET_MAX_FUTURE_S = 1.0
COUNTER_KEYS = (
    ('answered', 'repeated', 'accepted', 'taken_estimate', 'new_estimates', 'waiting_repeats')
    + ('inactive_estimates', 'taken_target', 'new_targets', 'repeated_targets')
    + tuple(f'refused_{r}' for r in ESTIMATE_REASONS)
    + ('refused_total', 'missed_estimates', 'unanswered_no_target')
    + tuple(f'refused_target_{r}' for r in TARGET_REASONS)
    + (
        'rejected_targets',
        'saturated_steps',
        'saturated_fraction',
        'non_finite_outputs',
        'callback_errors',
        'intrusions',
        'lifecycle_state',
    )
)
COUNTER_STATUS_PERIOD_S = (
    0.1,
    1.0,
)  # the counters status: at most every 0.1 s when they changed, at least every 1 s


class AdaptiveController(LifecycleNode):
    """Thin lifecycle shell around :class:`rvd.control.backstepping.BacksteppingController`."""

    def __init__(self):
        super().__init__('adaptive_controller')
        self.cfg, p = read_parameters(self, CONTROLLER_PARAMETERS)
        self.exit_code = None
        self.admission = EstimateAdmission(guard_config(p))
        self.limits = self.cfg.actuator.limits()
        self.ctrl = make_controller(self.cfg)
        self.mu = float(self.cfg.orbit.mu_m3ps2)
        self.T_ns = int(round(self.cfg.timing.control_period_s * 1e9))
        self._warm_up()
        self._publish_status = p['publish_status']
        self._state = 'unconfigured'
        self.pairing = Pairing()  # each estimate with the target of its stamp (rvd.sim.pairing)
        self._inactive_latest = None  # raw estimate received while inactive
        self._active = False
        self._subs = []
        self._pub_wrench = self._pub_status = None
        self._configure_error = ''
        self.decode_refusals = Refusals()
        self.target_refusals = Refusals()
        self._log_limit = Refusals()
        self.answered = self.repeated = self.missed = 0
        # every estimate taken is one of: inactive, refused, repeated, waiting repeat, new; every
        # target one of: refused, repeated, new (taken_* = their sum, docs/interfaces.md)
        self.inactive_estimates = self.waiting_repeats = self.new_estimates = 0
        self.saturated_steps = self.non_finite_outputs = 0
        self._t_counters = 0.0
        self._counters_mark = None
        self.K_ns = self.T_ns * self.cfg.timing.steps
        self._wrench = WrenchEncoder()
        self._status, self._status_kv = self._status_message(STEP_KEYS, DiagnosticStatus.OK)
        self._counters, self._counters_kv = self._status_message(COUNTER_KEYS, DiagnosticStatus.OK)
        self.graph = GraphGuard(self, p, lambda _i: self._publish_counters(force=True))
        self._forget_run()
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/reset', self._on_reset)
        if p['auto_activate']:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ConfigError(f'configure failed: {self._configure_error}')
            self.trigger_activate()
        else:
            self.get_logger().info(
                'unconfigured (auto_activate false): waiting for configure/activate '
                f'(~/change_state) or {self.get_fully_qualified_name()}/enable'
            )

    def _warm_up(self) -> None:
        """Compile the numba kernels before subscribing (the first answer must not be late)."""
        orbit = KeplerOrbit.from_config(self.cfg.orbit)
        tgt = TargetState.from_eci(*orbit.eci_state(0.0), orbit.mu)
        ic = self.cfg.initial_state
        x = np.concatenate([ic.r_m, ic.sigma, ic.v_mps, ic.omega_radps]).astype(float)
        x = relative_state_from_fields(*relative_state_fields(x))
        T = self.cfg.timing.control_period_s
        self.ctrl.compute(0.0, x, tgt)
        self.ctrl.compute(T, x, tgt)
        saturate(np.zeros(6), self.limits)
        self.ctrl.reset()

    def _status_message(self, keys, level):
        """A pre-built DiagnosticArray and its KeyValues by key; the strings are rewritten for
        every status."""
        kv = {k: KeyValue(key=k, value='') for k in keys}
        st = DiagnosticStatus(
            level=level,
            name=self.get_name(),
            message=f'{self.ctrl.variant}, gains ({self.cfg.controller.gains})',
            hardware_id='pursuer',
            values=list(kv.values()),
        )
        return DiagnosticArray(status=[st]), kv

    def _forget_run(self) -> None:
        """A new run: Ŵ = 0, Θ̂ = 0, no stamp answered yet, nothing pending."""
        self.ctrl.reset()
        self.admission.reset()
        self._last_wrench = b''
        self.pairing.forget_pending()

    # --- lifecycle --------------------------------------------------------------------
    @property
    def lifecycle_state(self) -> str:
        return self._state

    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            # subscriptions first: the plant starts once it sees the wrench publisher
            self._subs = [
                self.create_subscription(
                    Odometry,
                    TARGET_TOPIC,
                    guarded(self, self._on_target, 'target'),
                    LOOP_QOS,
                    raw=True,
                ),
                # a copy: qos_overrides rewrite the profile they are given
                self.create_subscription(
                    Odometry,
                    ESTIMATE_TOPIC,
                    guarded(self, self._on_estimate, 'estimate'),
                    copy.copy(LOOP_QOS),
                    raw=True,
                    qos_overriding_options=QoSOverridingOptions.with_default_policies(),
                ),
            ]
            self._pub_status = self.create_lifecycle_publisher(
                DiagnosticArray, STATUS_TOPIC, LOOP_QOS
            )
            self._pub_wrench = self.create_lifecycle_publisher(
                WrenchStamped, WRENCH_TOPIC, LOOP_QOS
            )
        except Exception as exc:  # noqa: BLE001 - e.g. an invalid qos_overrides value
            self._configure_error = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'configure failed: {self._configure_error}')
            self._destroy_entities()
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(
            f'configured: controller {self.ctrl.variant}, gains ({self.cfg.controller.gains}), '
            f'{self.cfg.network.nodes} RBF nodes'
        )
        ret = super().on_configure(state)
        if ret == TransitionCallbackReturn.SUCCESS:
            self._state = 'inactive'
        return ret

    def on_activate(self, state) -> TransitionCallbackReturn:
        self._forget_run()
        ret = super().on_activate(state)  # enables the lifecycle publishers
        self._active = True
        self._state = 'active'
        self.get_logger().info('active: answering estimates')
        latest, self._inactive_latest = self._inactive_latest, None
        if latest is not None:
            self.inactive_estimates -= 1  # taken once: its outcome is now the answer's
            self._on_estimate(latest)  # the estimate the plant may be waiting for now
        return ret

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._active = False
        self._state = 'inactive'
        self.get_logger().info('inactive: publishing nothing')
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._destroy_entities()
        self._state = 'unconfigured'
        return super().on_cleanup(state)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._active = False
        self._destroy_entities()
        self._state = 'finalized'
        return TransitionCallbackReturn.SUCCESS

    def _destroy_entities(self) -> None:
        for s in self._subs:
            self.destroy_subscription(s)
        self._subs = []
        for pub in (self._pub_wrench, self._pub_status):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        self._pub_wrench = self._pub_status = None
        self._inactive_latest = None
        self.pairing.reset()

    def _on_enable(self, request, response):
        """~/enable: true = configure (if unconfigured) and activate; false = deactivate."""
        try:
            if request.data:
                if self._state == 'unconfigured':
                    self.trigger_configure()
                if self._state == 'inactive':
                    self.trigger_activate()
            elif self._state == 'active':
                self.trigger_deactivate()
        except Exception as exc:  # noqa: BLE001 - report, do not die
            response.message = f'{type(exc).__name__}: {exc}'
        response.success = (self._state == 'active') == bool(request.data)
        response.message = response.message or self._state
        return response

    def _on_reset(self, request, response):
        """~/reset: a new run of the plant follows: the adaptive law starts afresh."""
        self._forget_run()
        self.pairing.reset()
        self.get_logger().info('reset: adaptive state cleared, ready for a new run')
        response.success, response.message = True, 'reset'
        return response

    # --- callbacks ------------------------------------------------------------
    def _on_target(self, data) -> None:
        try:
            stamp, tgt = decode_target(data, self.mu)
        except WireError as exc:
            self._refuse_target(exc.reason, str(exc))
            return
        now = self.get_clock().now().nanoseconds
        if stamp_age_reason(stamp, now, float('inf'), TARGET_MAX_FUTURE_S):
            self._refuse_target(
                'future', f'target stamped {ns_to_seconds(stamp)} s, ahead of the clock'
            )
            return
        verdict, pair = self.pairing.target(stamp, tuple(tgt.as_array()), tgt)
        if verdict in ('conflict', 'backwards'):
            self._refuse_target(verdict, f'target stamped {ns_to_seconds(stamp)} s: {verdict}')
        elif pair is not None and self._active:
            self._answer(*pair)

    def _refuse_target(self, reason: str, text: str) -> None:
        if self.target_refusals.count(reason, text):
            self.get_logger().warning(f'target refused ({reason}): {text}')

    def _on_estimate(self, data) -> None:
        if not self._active:
            self.inactive_estimates += 1
            self._inactive_latest = data
            return
        try:
            stamp, frame, child, v = decode_odometry(data)
        except WireError as exc:
            self.decode_refusals.count(exc.reason)
            self._refused(exc.reason, f'undecodable estimate refused: {exc}')
            return
        verdict = self.admission.admit(stamp, frame, child, v, self.get_clock().now().nanoseconds)
        if verdict == 'repeat':
            self.repeated += 1
            self._pub_wrench.publish(self._last_wrench)
            return
        if verdict != 'new':
            self._refused(
                verdict,
                f'estimate t = {ns_to_seconds(stamp)} s refused: {verdict}'
                + {
                    'conflict': ' (a second, different estimate of the stamp answered last: '
                    'a second source?)',
                    'backwards': ' (older than the last one answered; a new run is announced '
                    'by ~/reset or a lifecycle activation)',
                }.get(verdict, ''),
            )
            return
        x = relative_state_from_fields(v[0:3], v[3:7], v[7:10], v[10:13])
        verdict, pair = self.pairing.estimate(stamp, tuple(v), (v, x))
        if verdict == 'conflict':
            self.admission.refusals.count('conflict')
            self._refused(
                'conflict',
                f'a second, different estimate for t = {ns_to_seconds(stamp)} s: refused',
            )
            return
        if verdict == 'waiting_repeat':
            self.waiting_repeats += 1  # the same estimate again, still waiting for its target
            return
        self.new_estimates += 1
        if pair is not None:
            self._answer(*pair)

    def _refused(self, reason: str, text: str) -> None:
        """Log at a limited rate (one line per reason every 5 s); the counters status says it."""
        if self._log_limit.count(reason):
            self.get_logger().warning(text)
        self._publish_counters()

    def _answer(self, stamp: int, estimate, tgt: TargetState) -> None:
        fields, x = estimate
        self.pairing.answered(stamp)  # older waiting ones can no longer be answered in order
        t0 = time.perf_counter()
        u_raw = self.ctrl.compute(ns_to_seconds(stamp), x, tgt)
        dt = time.perf_counter() - t0
        u, saturated = saturate(u_raw, self.limits)  # as rvd.sim.closed_loop.run_closed_loop
        if saturated.any():
            self.saturated_steps += 1
        diag = self.ctrl.diag.tolist()
        if not np.isfinite(u_raw).all():
            self.non_finite_outputs += 1
            self.get_logger().error(
                f'non-finite controller output at t = {ns_to_seconds(stamp)} s: '
                'those axes set to 0, controller reset',
                throttle_duration_sec=5.0,
            )
            self.ctrl.reset()
        data = self._wrench.encode(stamp, u)
        self._pub_wrench.publish(data)
        last = self.admission.last_stamp
        if last >= 0:
            gap, rem = divmod(stamp - last, self.T_ns)
            if rem == 0 and gap > 1:
                self.missed += gap - 1
        self.admission.answered(stamp, fields)
        self._last_wrench = data
        self.answered += 1
        if self._publish_status:
            st = self._status
            set_stamp(st.header.stamp, stamp)
            kv = self._status_kv
            for key, v in zip(DIAG_FIELDS, diag):
                kv[key].value = repr(v)
            if self.ctrl.variant == 'nominal':
                kv['h'].value = 'nan'  # no switching function: h undefined
            kv['compute_time_s'].value = repr(dt)
            self._pub_status.publish(st)
            self._publish_counters(
                force=stamp >= self.K_ns
            )  # the final state's answer: the final counters

    # --- status -----------------------------------------------------------------
    def counters(self) -> dict:
        g = self.admission.guard
        taken_counts = taken(self)
        counts = self.admission.refusals.counts + self.decode_refusals.counts
        refused = {f'refused_{r}': counts.get(r, 0) for r in ESTIMATE_REASONS}
        target = {
            f'refused_target_{r}': self.target_refusals.counts.get(r, 0) for r in TARGET_REASONS
        }
        return {
            'answered': self.answered,
            'repeated': self.repeated,
            'accepted': g.accepted,
            'taken_estimate': taken_counts.get('taken_estimate', 0),
            'new_estimates': self.new_estimates,
            'waiting_repeats': self.waiting_repeats,
            'inactive_estimates': self.inactive_estimates,
            'taken_target': taken_counts.get('taken_target', 0),
            'new_targets': self.pairing.new_targets,
            'repeated_targets': self.pairing.repeated_targets,
            **refused,
            'refused_total': sum(refused.values()),
            'missed_estimates': self.missed,
            'unanswered_no_target': self.pairing.unanswered_no_target,
            **target,
            'rejected_targets': sum(target.values()),
            'saturated_steps': self.saturated_steps,
            'saturated_fraction': self.saturated_steps / self.answered if self.answered else 0.0,
            'non_finite_outputs': self.non_finite_outputs,
            'callback_errors': callback_errors(self),
            'intrusions': len(self.graph.intrusions),
            'lifecycle_state': self._state,
        }

    def _mark(self) -> tuple:
        """What changes when something goes wrong (not the answers themselves)."""
        return (
            self.admission.refusals.total + self.decode_refusals.total,
            self.target_refusals.total,
            self.pairing.unanswered_no_target,
            self.missed,
            self.non_finite_outputs,
            self.saturated_steps,
            callback_errors(self),
            len(self.graph.intrusions),
        )

    def _publish_counters(self, force: bool = False) -> None:
        """The counters status (no h: the plant keeps it as this node's counters): when they
        changed, at most every 0.1 s; at least every 1 s; at once when ``force`` (an intrusion,
        the final state)."""
        if self._pub_status is None or not self._publish_status:
            return
        now = time.monotonic()
        mark = self._mark()
        quiet, every = COUNTER_STATUS_PERIOD_S
        since = now - self._t_counters
        if not (force or since >= every or (mark != self._counters_mark and since >= quiet)):
            return
        self._t_counters, self._counters_mark = now, mark
        st = self._counters
        set_stamp(st.header.stamp, self.get_clock().now().nanoseconds)
        kv = self._counters_kv
        for key, v in self.counters().items():
            kv[key].value = repr(v) if isinstance(v, float) else str(v)
        refused = mark[0] + mark[1]
        status = st.status[0]
        status.level = DiagnosticStatus.WARN if (refused or mark[7]) else DiagnosticStatus.OK
        status.message = (
            f'intruded: {self.graph.intrusions[-1].text()}'
            if self.graph.intrusions
            else f'{refused} inputs refused'
            if refused
            else 'counters'
        )
        self._pub_status.publish(st)

    def close(self, interrupted: bool) -> None:
        c = self.counters()
        refused = {
            k[8:]: v
            for k, v in c.items()
            if k.startswith('refused_') and v and k != 'refused_total'
        }
        log(
            self,
            f'answered {self.answered} estimates ({self.repeated} repeated, '
            f'refused {c["refused_total"]}'
            f'{" " + str(refused) if refused else ""}, missed {self.missed}, '
            f'saturated {self.saturated_steps}, '
            f'non-finite outputs {self.non_finite_outputs})',
        )


def main(args=None) -> int:
    sys.exit(run(AdaptiveController, 'adaptive_controller', args))


if __name__ == '__main__':
    main()
