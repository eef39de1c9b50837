"""Node ``adaptive_controller``: answers each relative estimate with the controller's wrench.

Subscribes ``/rvd/target/odom`` and ``/rvd/relative/estimate``; for an estimate
stamped t it takes the target odometry of the same stamp (waiting for it if it
has not arrived: the two topics are not ordered), computes
``u = ctrl.compute(t, x, target)`` with ``rvd.backstepping`` (t = stamp in s),
and publishes ``/rvd/wrench_cmd`` with the estimate's stamp, then
``/rvd/controller/status``. An estimate whose stamp was already answered (the
plant repeats step 0 until the loop is up) gets the same wrench again without a
second evaluation, so the adaptive state advances once per stamp. An estimate
older than the last one answered means the plant was restarted: the controller
is reset (Ŵ = 0, Θ̂ = 0) and answers the new run.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from rvd.backstepping import DIAG_FIELDS, make_controller
from rvd.orbit import KeplerOrbit, TargetState

from .conversions import (FrameError, WrenchEncoder, ns_to_seconds, relative_state_fields,
                          relative_state_from_cdr, relative_state_from_fields, set_stamp, target_from_cdr)
from .interfaces import ESTIMATE_TOPIC, LOOP_QOS, STATUS_TOPIC, TARGET_TOPIC, WRENCH_TOPIC
from .params import CONTROLLER_PARAMETERS, read_parameters
from .runtime import log, run

TARGET_BUFFER = 32           # target odometries kept for matching stamps
STATUS_KEYS = tuple(DIAG_FIELDS) + ('compute_time_s',)


class AdaptiveController(Node):
    """Thin shell around :class:`rvd.backstepping.BacksteppingController`."""

    def __init__(self):
        super().__init__('adaptive_controller')
        self.cfg, p = read_parameters(self, CONTROLLER_PARAMETERS)
        self.exit_code = None
        self.ctrl = make_controller(self.cfg)
        self.mu = float(self.cfg.orbit.mu_m3ps2)
        self._warm_up()
        self._targets: dict[int, TargetState] = {}
        self._pending = None                      # (stamp, x) waiting for its target
        self._last_stamp = -1
        self._last_wrench = b''
        self.answered = self.repeated = self.rejected = 0
        self._wrench = WrenchEncoder()
        self._status = self._status_message() if p['publish_status'] else None
        # subscriptions first: the plant starts once it sees the wrench publisher
        self.create_subscription(Odometry, TARGET_TOPIC, self._on_target, LOOP_QOS, raw=True)
        self.create_subscription(Odometry, ESTIMATE_TOPIC, self._on_estimate, LOOP_QOS, raw=True)
        self._pub_status = self.create_publisher(DiagnosticArray, STATUS_TOPIC, LOOP_QOS)
        self._pub_wrench = self.create_publisher(WrenchStamped, WRENCH_TOPIC, LOOP_QOS)
        self.get_logger().info(f'controller {self.ctrl.variant}, gains ({self.cfg.controller.gains}), '
                               f'{self.cfg.network.nodes} RBF nodes; waiting for estimates')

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
        self.ctrl.reset()

    def _status_message(self) -> DiagnosticArray:
        """One pre-built DiagnosticArray; its KeyValue strings are rewritten for every answer."""
        self._kv = [KeyValue(key=k, value='') for k in STATUS_KEYS]
        st = DiagnosticStatus(level=DiagnosticStatus.OK, name='adaptive_controller',
                              message=f'{self.ctrl.variant}, gains ({self.cfg.controller.gains})',
                              hardware_id='pursuer', values=self._kv)
        return DiagnosticArray(status=[st])

    # --- callbacks ------------------------------------------------------------
    def _on_target(self, data: bytes) -> None:
        try:
            stamp, tgt = target_from_cdr(data, self.mu)
        except FrameError as exc:
            self.rejected += 1
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            return
        targets = self._targets
        if targets and stamp < next(reversed(targets)):
            targets.clear()                           # time went back: a new run
        targets[stamp] = tgt
        if len(targets) > TARGET_BUFFER:
            del targets[next(iter(targets))]
        pending = self._pending
        if pending is not None and pending[0] == stamp:
            self._pending = None
            self._answer(stamp, pending[1], tgt)

    def _on_estimate(self, data: bytes) -> None:
        try:
            stamp, x = relative_state_from_cdr(data)
        except FrameError as exc:
            self.rejected += 1
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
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
        if not np.isfinite(x).all():
            self.rejected += 1
            self.get_logger().error('non-finite estimate: not answered', throttle_duration_sec=5.0)
            return
        tgt = self._targets.get(stamp)
        if tgt is None:
            self._pending = (stamp, x)
        else:
            self._answer(stamp, x, tgt)

    def _answer(self, stamp: int, x: np.ndarray, tgt: TargetState) -> None:
        t0 = time.perf_counter()
        u = self.ctrl.compute(ns_to_seconds(stamp), x, tgt)
        dt = time.perf_counter() - t0
        data = self._wrench.encode(stamp, u)
        self._pub_wrench.publish(data)
        self._last_stamp = stamp
        self._last_wrench = data
        self.answered += 1
        if self._status is not None:
            set_stamp(self._status.header.stamp, stamp)
            kv = self._kv
            for i, v in enumerate(self.ctrl.diag.tolist()):
                kv[i].value = repr(v)
            if self.ctrl.variant == 'nominal':
                kv[0].value = 'nan'                  # no switching function: h undefined
            kv[-1].value = repr(dt)
            self._pub_status.publish(self._status)

    def close(self, interrupted: bool) -> None:
        log(self, f'answered {self.answered} estimates ({self.repeated} repeated, {self.rejected} rejected)')


def main(args=None) -> int:
    sys.exit(run(AdaptiveController, 'adaptive_controller', args))


if __name__ == '__main__':
    main()
