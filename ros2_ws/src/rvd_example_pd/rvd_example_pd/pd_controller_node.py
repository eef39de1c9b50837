"""ROS 2 node ``pd_controller``: answers each relative estimate with a PD wrench.

Subscribes ``/rvd/relative/estimate`` and ``/rvd/target/odom`` (nav_msgs/Odometry), publishes
``/rvd/wrench_cmd`` (geometry_msgs/WrenchStamped, frame ``pursuer_body``) stamped with the
stamp of the estimate it answers: the plant runs in lockstep and waits for exactly that
stamp. QoS reliable, keep_last 10, volatile on all three topics. The law is
:mod:`rvd_example_pd.pd_law`; its parameters are ROS parameters (``config/pd.yaml``).

It follows the rules of docs/interfaces.md, "Writing a third-party controller", and nothing
else of rvd: each estimate is answered with the target odometry of **its own stamp**; an
estimate whose target has not arrived waits for it (the two topics are not ordered with respect
to each other; at most 16 wait). Messages are taken as bytes and deserialized here; bytes that
are no message of the type (truncated, random, oversized), other frame ids (estimate
``target_lvlh`` / ``pursuer_body``, target ``eci`` / ``target_lvlh``) and non-finite numbers are
refused and counted, never allowed to stop the node. A repeated estimate gets the same wrench
(the law has no state). It never publishes a non-finite wrench: a result that is not finite is
refused (counted in ``held``), the step is left to the plant's timeout rule.
"""

from __future__ import annotations

import sys
from collections import OrderedDict

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from .pd_law import PDParams, TargetRates, pd_wrench

# The wire interface as docs/interfaces.md states it: this package depends on no rvd code on
# purpose (a third-party controller), so it keeps its own copy of the names
# (tests/test_example_pd.py checks them).
ESTIMATE_TOPIC = '/rvd/relative/estimate'
TARGET_TOPIC = '/rvd/target/odom'
WRENCH_TOPIC = '/rvd/wrench_cmd'
BODY_FRAME = 'pursuer_body'
LVLH_FRAME = 'target_lvlh'
ECI_FRAME = 'eci'
QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    durability=DurabilityPolicy.VOLATILE,
)
_TARGET_BUFFER = 256  # target odometries kept for matching stamps
_PENDING = 16  # estimates waiting for the target of their stamp
_MAX_BYTES = 4096  # an Odometry is about 0.7 kB


def _stamp_key(stamp) -> tuple:
    return (int(stamp.sec), int(stamp.nanosec))


def target_from_msg(msg: Odometry) -> TargetRates:
    """r_t = |pose.position|, r_dot = twist.linear.x, nu_dot = twist.angular.z of
    ``/rvd/target/odom``."""
    p, lin, ang = msg.pose.pose.position, msg.twist.twist.linear, msg.twist.twist.angular
    return TargetRates.from_odometry((p.x, p.y, p.z), (lin.x, lin.y, lin.z), (ang.x, ang.y, ang.z))


def wrench_from_estimate(
    msg: Odometry, target: TargetRates | None, params: PDParams
) -> np.ndarray:
    """The wrench (6,) answering one ``/rvd/relative/estimate``; ValueError if not finite."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    return pd_wrench(
        (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), (v.x, v.y, v.z), (w.x, w.y, w.z), target, params
    )


def wrench_msg(stamp, u) -> WrenchStamped:
    """WrenchStamped in ``pursuer_body`` with the given stamp; u = [f, tau] (6,)."""
    out = WrenchStamped()
    out.header.stamp = stamp
    out.header.frame_id = BODY_FRAME
    f, t = out.wrench.force, out.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = (float(a) for a in u)
    return out


class PDControllerNode(Node):
    """Thin rclpy shell around :func:`pd_law.pd_wrench`."""

    def __init__(self, **kwargs):
        super().__init__('pd_controller', **kwargs)
        defaults = PDParams()
        for name in PDParams.names():
            value = getattr(defaults, name)
            self.declare_parameter(
                name, [float(x) for x in value] if isinstance(value, list) else value
            )
        self.params = self._params_from(self._current())  # raises on bad start-up values
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._targets: OrderedDict = OrderedDict()  # stamp -> TargetRates
        self._pending: OrderedDict = OrderedDict()  # stamp -> estimate waiting for its target
        self.answered = 0
        self.held = 0
        self.refused = 0
        self.unanswered_no_target = 0
        self._pub = self.create_publisher(WrenchStamped, WRENCH_TOPIC, QOS)
        self.create_subscription(Odometry, TARGET_TOPIC, self._raw(self._on_target), QOS, raw=True)
        self.create_subscription(
            Odometry, ESTIMATE_TOPIC, self._raw(self._on_estimate), QOS, raw=True
        )
        self.get_logger().info(
            f'pd_controller: kp_r={self.params.kp_r} kd_r={self.params.kd_r} '
            f'kp_sigma={self.params.kp_sigma} '
            f'kd_omega={self.params.kd_omega} m_hat={self.params.mass_hat_kg} '
            f'use_sim_time={self.get_parameter("use_sim_time").value}'
        )

    # --- parameters
    def _current(self) -> dict:
        return {name: self.get_parameter(name).value for name in PDParams.names()}

    @staticmethod
    def _params_from(values: dict) -> PDParams:
        vals = dict(values)
        vals['inertia_hat_kgm2'] = [float(x) for x in vals['inertia_hat_kgm2']]
        for name in (
            'kp_r',
            'kd_r',
            'kp_sigma',
            'kd_omega',
            'mass_hat_kg',
            'mu_m3ps2',
            'max_force_N',
            'max_torque_Nm',
        ):
            if isinstance(vals[name], int) and not isinstance(vals[name], bool):
                vals[name] = float(vals[name])
        return PDParams(**vals)

    def _on_set_parameters(self, changed) -> SetParametersResult:
        values = self._current()
        for p in changed:
            if p.name in values:
                values[p.name] = p.value
        try:
            new = self._params_from(values)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.params = new
        return SetParametersResult(successful=True)

    # --- callbacks
    def _raw(self, callback):
        """A callback on raw bytes: deserialized here, refused (counted) when they are not an
        Odometry."""

        def on_bytes(data):
            try:
                if len(data) > _MAX_BYTES:
                    raise ValueError(f'{len(data)} bytes')
                msg = deserialize_message(bytes(data), Odometry)
            except Exception as exc:  # noqa: BLE001 - hostile bytes: refuse, never die
                self.refused += 1
                self.get_logger().warning(
                    f'undecodable message refused ({self.refused} so far): {exc}',
                    throttle_duration_sec=5.0,
                )
                return
            callback(msg)

        return on_bytes

    def _refuse(self, what: str) -> None:
        self.refused += 1
        self.get_logger().warning(
            f'{what} refused ({self.refused} so far)', throttle_duration_sec=5.0
        )

    def _on_target(self, msg: Odometry) -> None:
        if (msg.header.frame_id, msg.child_frame_id) != (ECI_FRAME, LVLH_FRAME):
            self._refuse(f'target in frames {msg.header.frame_id!r} / {msg.child_frame_id!r}')
            return
        tgt = target_from_msg(msg)
        if not (np.isfinite([tgt.r_t, tgt.r_dot, tgt.nu_dot]).all() and tgt.r_t > 0.0):
            self._refuse('non-finite target odometry')
            return
        key = _stamp_key(msg.header.stamp)
        self._targets[key] = tgt
        while len(self._targets) > _TARGET_BUFFER:
            self._targets.popitem(last=False)
        waiting = self._pending.pop(key, None)
        if waiting is not None:
            self._answer(waiting, tgt)

    def _on_estimate(self, msg: Odometry) -> None:
        if (msg.header.frame_id, msg.child_frame_id) != (LVLH_FRAME, BODY_FRAME):
            self._refuse(f'estimate in frames {msg.header.frame_id!r} / {msg.child_frame_id!r}')
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        v, w = msg.twist.twist.linear, msg.twist.twist.angular
        numbers = (p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z, w.x, w.y, w.z)
        if not np.isfinite(numbers).all():
            self._refuse('non-finite estimate')
            return
        key = _stamp_key(msg.header.stamp)
        target = self._targets.get(key)
        if target is not None:
            self._answer(msg, target)
            return
        self._pending[key] = msg  # answered when the target of its stamp arrives
        while len(self._pending) > _PENDING:
            self._pending.popitem(last=False)
            self.unanswered_no_target += 1

    def _answer(self, msg: Odometry, target: TargetRates) -> None:
        for old in [k for k in self._pending if k < _stamp_key(msg.header.stamp)]:
            del self._pending[old]  # older ones can no longer be answered in order
            self.unanswered_no_target += 1
        try:
            u = wrench_from_estimate(msg, target, self.params)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            self.held += 1
            self.get_logger().warning(
                f'no wrench for this estimate: {exc}', throttle_duration_sec=5.0
            )
            return
        self._pub.publish(wrench_msg(msg.header.stamp, u))
        self.answered += 1


def _sim_time_given(argv) -> bool:
    return any('use_sim_time' in a for a in argv)


def main(args=None) -> int:
    argv = sys.argv if args is None else args
    rclpy.init(args=argv)
    node = None
    try:
        # use_sim_time defaults to true (the plant publishes /clock); an explicit
        # ``-p use_sim_time:=false`` on the command line wins.
        overrides = (
            [] if _sim_time_given(argv) else [Parameter('use_sim_time', Parameter.Type.BOOL, True)]
        )
        node = PDControllerNode(parameter_overrides=overrides)
        # SingleThreadedExecutor: rclpy 7.1.6's experimental EventsExecutor (faster per round trip)
        # was measured here to ignore SIGINT/SIGTERM and spin a core at 100 %.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok():
            try:
                executor.spin_once(timeout_sec=0.25)
            except (KeyboardInterrupt, ExternalShutdownException):
                raise
            except Exception as exc:  # noqa: BLE001 - one bad message or callback must not stop the controller
                node.get_logger().error(
                    f'callback failed, going on: {type(exc).__name__}: {exc}',
                    throttle_duration_sec=5.0,
                )
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
