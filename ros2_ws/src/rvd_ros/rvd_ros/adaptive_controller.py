"""Node ``adaptive_controller``: answers each relative estimate with the controller's wrench.

A managed (lifecycle) node: ``unconfigured`` -> configure -> ``inactive`` -> activate ->
``active`` (and deactivate, cleanup, shutdown), through the standard ``~/change_state``
service or the ``~/enable`` service (std_srvs/SetBool: true = configure if needed and
activate, false = deactivate). ``auto_activate`` (default true) configures and activates it
at start-up. Only an active node computes and publishes: an inactive one publishes nothing
(neither wrench nor status) but keeps the latest estimate and the target odometries, so that
on activation it answers the estimate the plant is waiting for at once (a handover between
controllers without stopping the plant). Activation starts the adaptive law afresh
(Ŵ = 0, Θ̂ = 0).

Active: subscribes ``/rvd/target/odom`` and ``/rvd/relative/estimate``; each estimate first
passes :class:`rvd.safety.StateGuard` (non-finite, wrong frames, stale or in the future
against the node's sim clock, out of range, bad quaternion: refused, counted per reason,
never answered). For an accepted estimate stamped t it takes the target odometry of the
same stamp (waiting for it if it has not arrived: the two topics are not ordered), computes
``u = ctrl.compute(t, x, target)`` with ``rvd.backstepping``, clips it with
``rvd.safety.saturate`` to ``scenario.actuator`` (as ``rvd.simulation.run_closed_loop``
does; a non-finite output becomes 0 on that axis, is counted, and resets the controller) and
publishes ``/rvd/wrench_cmd`` with the estimate's stamp, then ``/rvd/controller/status``.
A refused estimate is reported by a status without the per-step keys (at most every 0.1 s).

An estimate whose stamp was already answered (the plant repeats step 0 until the loop is up)
gets the same wrench again without a second evaluation, so the adaptive state advances once
per stamp. An estimate older than the last one answered means the plant was restarted: the
controller is reset (Ŵ = 0, Θ̂ = 0) and answers the new run.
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
from rclpy.serialization import deserialize_message
from std_srvs.srv import SetBool

from rvd.backstepping import DIAG_FIELDS, make_controller
from rvd.config import ConfigError
from rvd.orbit import KeplerOrbit, TargetState
from rvd.safety import StateGuard, saturate

from . import cdr
from .conversions import (FrameError, WrenchEncoder, ns_to_seconds, relative_state_fields,
                          relative_state_from_fields, set_stamp, stamp_to_ns, target_from_cdr)
from .interfaces import ESTIMATE_TOPIC, LOOP_QOS, STATUS_TOPIC, TARGET_TOPIC, WRENCH_TOPIC
from .params import CONTROLLER_PARAMETERS, guard_config, read_parameters
from .runtime import log, run

TARGET_BUFFER = 256          # target odometries kept for matching stamps (delayed estimates too)
STEP_KEYS = tuple(DIAG_FIELDS) + ('compute_time_s',)
COUNTER_KEYS = (('answered', 'repeated', 'accepted') + tuple(f'refused_{r}' for r in StateGuard.REASONS)
                + ('refused_malformed', 'refused_total', 'rejected_targets', 'saturated_steps', 'saturated_fraction',
                   'non_finite_outputs', 'lifecycle_state'))
REFUSAL_STATUS_PERIOD_S = 0.1


def odometry_fields(data):
    """(stamp [ns], frame_id, child_frame_id, 13 floats: position, quaternion xyzw, linear, angular)."""
    try:
        return cdr.decode_odometry(data)
    except cdr.CdrError:
        msg = deserialize_message(bytes(data), Odometry)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        return (stamp_to_ns(msg.header.stamp), msg.header.frame_id, msg.child_frame_id,
                (p.x, p.y, p.z, q.x, q.y, q.z, q.w, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z))


class AdaptiveController(LifecycleNode):
    """Thin lifecycle shell around :class:`rvd.backstepping.BacksteppingController`."""

    def __init__(self):
        super().__init__('adaptive_controller')
        self.cfg, p = read_parameters(self, CONTROLLER_PARAMETERS)
        self.exit_code = None
        self.guard = StateGuard(guard_config(p))
        self.limits = self.cfg.actuator.limits()
        self.ctrl = make_controller(self.cfg)
        self.mu = float(self.cfg.orbit.mu_m3ps2)
        self._warm_up()
        self._publish_status = p['publish_status']
        self._targets: dict[int, TargetState] = {}
        self._pending = None                      # (stamp, x) waiting for its target
        self._last_stamp = -1
        self._last_wrench = b''
        self._inactive_latest = None              # raw estimate received while inactive
        self._active = False
        self._subs = []
        self._pub_wrench = self._pub_status = None
        self._configure_error = ''
        self.answered = self.repeated = self.malformed = self.rejected_targets = 0
        self.saturated_steps = self.non_finite_outputs = 0
        self._t_refusal_status = 0.0
        self._wrench = WrenchEncoder()
        self._status, self._status_kv = self._status_message(STEP_KEYS + COUNTER_KEYS, DiagnosticStatus.OK)
        self._refusal, self._refusal_kv = self._status_message(COUNTER_KEYS, DiagnosticStatus.WARN)
        self.create_service(SetBool, '~/enable', self._on_enable)
        if p['auto_activate']:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ConfigError(f'configure failed: {self._configure_error}')
            self.trigger_activate()
        else:
            self.get_logger().info('unconfigured (auto_activate false): waiting for configure/activate '
                                   f'(~/change_state) or {self.get_fully_qualified_name()}/enable')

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
        """A pre-built DiagnosticArray and its KeyValues by key; the strings are rewritten for every status."""
        kv = {k: KeyValue(key=k, value='') for k in keys}
        st = DiagnosticStatus(level=level, name=self.get_name(),
                              message=f'{self.ctrl.variant}, gains ({self.cfg.controller.gains})',
                              hardware_id='pursuer', values=list(kv.values()))
        return DiagnosticArray(status=[st]), kv

    # --- lifecycle --------------------------------------------------------------------
    @property
    def lifecycle_state(self) -> str:
        return self._state_machine.current_state[1]

    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            # subscriptions first: the plant starts once it sees the wrench publisher
            self._subs = [
                self.create_subscription(Odometry, TARGET_TOPIC, self._on_target, LOOP_QOS, raw=True),
                # a copy: qos_overrides rewrite the profile they are given
                self.create_subscription(Odometry, ESTIMATE_TOPIC, self._on_estimate, copy.copy(LOOP_QOS),
                                         raw=True, qos_overriding_options=QoSOverridingOptions.with_default_policies()),
            ]
            self._pub_status = self.create_lifecycle_publisher(DiagnosticArray, STATUS_TOPIC, LOOP_QOS)
            self._pub_wrench = self.create_lifecycle_publisher(WrenchStamped, WRENCH_TOPIC, LOOP_QOS)
        except Exception as exc:  # noqa: BLE001 - e.g. an invalid qos_overrides value
            self._configure_error = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'configure failed: {self._configure_error}')
            self._destroy_entities()
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(f'configured: controller {self.ctrl.variant}, gains ({self.cfg.controller.gains}), '
                               f'{self.cfg.network.nodes} RBF nodes')
        return super().on_configure(state)

    def on_activate(self, state) -> TransitionCallbackReturn:
        self.ctrl.reset()
        self._last_stamp = -1
        self._last_wrench = b''
        self._pending = None
        ret = super().on_activate(state)          # enables the lifecycle publishers
        self._active = True
        self.get_logger().info('active: answering estimates')
        latest, self._inactive_latest = self._inactive_latest, None
        if latest is not None:
            self._on_estimate(latest)             # the estimate the plant may be waiting for now
        return ret

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._active = False
        self.get_logger().info('inactive: publishing nothing')
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._destroy_entities()
        return super().on_cleanup(state)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._active = False
        self._destroy_entities()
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
        self._targets.clear()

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

    # --- callbacks ------------------------------------------------------------
    def _on_target(self, data: bytes) -> None:
        try:
            stamp, tgt = target_from_cdr(data, self.mu)
            if not np.isfinite(tgt.as_array()).all():
                raise ValueError('non-finite target odometry')
        except (FrameError, ValueError, ZeroDivisionError, cdr.CdrError) as exc:
            self.rejected_targets += 1
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            return
        targets = self._targets
        if targets and stamp < next(reversed(targets)):
            targets.clear()                           # time went back: a new run
        targets[stamp] = tgt
        if len(targets) > TARGET_BUFFER:
            del targets[next(iter(targets))]
        pending = self._pending
        if pending is not None and pending[0] == stamp and self._active:
            self._pending = None
            self._answer(stamp, pending[1], tgt)

    def _on_estimate(self, data: bytes) -> None:
        if not self._active:
            self._inactive_latest = data
            return
        try:
            stamp, frame, child, v = odometry_fields(data)
        except Exception as exc:  # noqa: BLE001 - any undecodable message is refused
            self.malformed += 1
            self.get_logger().error(f'undecodable estimate refused: {exc}', throttle_duration_sec=5.0)
            self._publish_refusal()
            return
        now = self.get_clock().now().nanoseconds
        reason = self.guard.check(v[0:3], v[3:7], v[7:10], v[10:13], stamp, now, frame, child)
        if reason is not None:
            self.get_logger().warning(f'estimate t = {ns_to_seconds(stamp)} s refused: {reason}',
                                      throttle_duration_sec=5.0)
            self._publish_refusal()
            return
        if stamp == self._last_stamp:
            self.repeated += 1
            self._pub_wrench.publish(self._last_wrench)
            return
        if stamp < self._last_stamp:                  # time went back: a new run of the plant
            self.get_logger().warning(f'estimate stamp {ns_to_seconds(stamp)} s is before the last one '
                                      f'({ns_to_seconds(self._last_stamp)} s): new run, controller reset')
            self.ctrl.reset()
            self._last_stamp = -1
            self._pending = None
            for old in [k for k in self._targets if k > stamp]:
                del self._targets[old]
        x = relative_state_from_fields(v[0:3], v[3:7], v[7:10], v[10:13])
        tgt = self._targets.get(stamp)
        if tgt is None:
            self._pending = (stamp, x)
        else:
            self._answer(stamp, x, tgt)

    def _answer(self, stamp: int, x: np.ndarray, tgt: TargetState) -> None:
        t0 = time.perf_counter()
        u_raw = self.ctrl.compute(ns_to_seconds(stamp), x, tgt)
        dt = time.perf_counter() - t0
        u, saturated = saturate(u_raw, self.limits)   # exactly as rvd.simulation.run_closed_loop
        if saturated.any():
            self.saturated_steps += 1
        diag = self.ctrl.diag.tolist()
        if not np.isfinite(u_raw).all():
            self.non_finite_outputs += 1
            self.get_logger().error(f'non-finite controller output at t = {ns_to_seconds(stamp)} s: '
                                    'those axes set to 0, controller reset', throttle_duration_sec=5.0)
            self.ctrl.reset()
        data = self._wrench.encode(stamp, u)
        self._pub_wrench.publish(data)
        self._last_stamp = stamp
        self._last_wrench = data
        self.answered += 1
        if self._publish_status:
            st = self._status
            set_stamp(st.header.stamp, stamp)
            kv = self._status_kv
            for key, v in zip(DIAG_FIELDS, diag):
                kv[key].value = repr(v)
            if self.ctrl.variant == 'nominal':
                kv['h'].value = 'nan'                # no switching function: h undefined
            kv['compute_time_s'].value = repr(dt)
            self._fill_counters(kv)
            self._pub_status.publish(st)

    # --- status -----------------------------------------------------------------
    def counters(self) -> dict:
        g = self.guard
        refused = {f'refused_{r}': n for r, n in g.counts.items()}
        return {'answered': self.answered, 'repeated': self.repeated, 'accepted': g.accepted, **refused,
                'refused_malformed': self.malformed, 'refused_total': sum(g.counts.values()) + self.malformed,
                'rejected_targets': self.rejected_targets, 'saturated_steps': self.saturated_steps,
                'saturated_fraction': self.saturated_steps / self.answered if self.answered else 0.0,
                'non_finite_outputs': self.non_finite_outputs, 'lifecycle_state': self.lifecycle_state}

    def _fill_counters(self, kv: dict) -> None:
        for key, v in self.counters().items():
            kv[key].value = repr(v) if isinstance(v, float) else str(v)

    def _publish_refusal(self) -> None:
        """A status with the counters only (no h: the plant ignores it), at most every 0.1 s."""
        now = time.monotonic()
        if not self._publish_status or now - self._t_refusal_status < REFUSAL_STATUS_PERIOD_S:
            return
        self._t_refusal_status = now
        st = self._refusal
        set_stamp(st.header.stamp, self.get_clock().now().nanoseconds)
        self._fill_counters(self._refusal_kv)
        st.status[0].message = 'estimate refused'
        self._pub_status.publish(st)

    def close(self, interrupted: bool) -> None:
        c = self.counters()
        refused = {k[8:]: v for k, v in c.items() if k.startswith('refused_') and v and k != 'refused_total'}
        log(self, f'answered {self.answered} estimates ({self.repeated} repeated, refused {c["refused_total"]}'
                  f'{" " + str(refused) if refused else ""}, saturated {self.saturated_steps}, '
                  f'non-finite outputs {self.non_finite_outputs})')


def main(args=None) -> int:
    sys.exit(run(AdaptiveController, 'adaptive_controller', args))


if __name__ == '__main__':
    main()
