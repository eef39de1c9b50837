"""Conversions between rvd's arrays and the wire messages (docs/interfaces.md).

Relative state x (12,) = [r, sigma, v, omega] (rvd.plant): r [m] in pursuer_body
(pb) components, sigma the MRP of pb relative to target_lvlh (tb), v [m/s] the
inertial relative velocity in pb components, omega [rad/s] the rate of pb
relative to tb in pb components. On ``/rvd/relative/*`` (nav_msgs/Odometry,
frame target_lvlh, child pursuer_body):

* pose.position = R^T r, the position in tb components (R = mrp_to_dcm(sigma) maps tb -> pb);
* pose.orientation = mrp_to_quat(sigma) = [x, y, z, w] of pb relative to tb;
* twist.linear = v, twist.angular = omega, both in pb components.

Target on ``/rvd/target/odom`` (frame eci, child target_lvlh): position = r_eci,
orientation = quaternion of tb relative to eci (rotation matrix C_lvlh<-eci^T),
twist in tb: linear = [r_dot, r_t nu_dot, 0] (= C_lvlh<-eci V_t), angular = [0, 0, nu_dot].

Time on the wire is integer nanoseconds (header stamps); seconds are ns / 1e9.
Each conversion comes twice: on message objects (clear, for other nodes and
tests) and on CDR bytes (:mod:`rvd_ros.cdr`, what the nodes use in the loop).
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message

from rvd.wire import (NS_PER_S, ns_to_seconds, relative_state_fields, relative_state_from_fields,  # noqa: F401
                      seconds_to_ns, target_fields, target_from_fields)

from . import cdr
from .interfaces import BODY_FRAME, ECI_FRAME, LVLH_FRAME


class FrameError(ValueError):
    """A message carries frame ids other than the interface's."""


# --- time ------------------------------------------------------------------------

def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def set_stamp(stamp, ns: int) -> None:
    """Write integer nanoseconds into a builtin_interfaces/Time."""
    stamp.sec, stamp.nanosec = divmod(int(ns), NS_PER_S)


# --- message objects (the numbers <-> fields part is rvd.wire) ------------------------ -----------------------------------------------------------------

def _fill_odometry(msg: Odometry, stamp_ns, frame, child, position, orientation, linear, angular) -> Odometry:
    set_stamp(msg.header.stamp, stamp_ns)
    msg.header.frame_id = frame
    msg.child_frame_id = child
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = (float(a) for a in position)
    q.x, q.y, q.z, q.w = (float(a) for a in orientation)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z = (float(a) for a in linear)
    ang.x, ang.y, ang.z = (float(a) for a in angular)
    return msg


def _odometry_fields(msg: Odometry):
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    return (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), (lin.x, lin.y, lin.z), (ang.x, ang.y, ang.z)


def _check_frames(kind, frame, child, want_frame, want_child):
    if frame != want_frame or child != want_child:
        raise FrameError(f'{kind}: expected frame_id {want_frame!r} / child_frame_id {want_child!r}, '
                         f'got {frame!r} / {child!r}')


def relative_state_msg(stamp_ns: int, x) -> Odometry:
    """``/rvd/relative/truth`` or ``/rvd/relative/estimate`` message of the state x."""
    return _fill_odometry(Odometry(), stamp_ns, LVLH_FRAME, BODY_FRAME, *relative_state_fields(x))


def relative_state_from_msg(msg: Odometry):
    """(stamp [ns], x (12,)) of a relative-state Odometry; FrameError on other frame ids."""
    _check_frames('relative state', msg.header.frame_id, msg.child_frame_id, LVLH_FRAME, BODY_FRAME)
    return stamp_to_ns(msg.header.stamp), relative_state_from_fields(*_odometry_fields(msg))


def target_msg(stamp_ns: int, r_eci, v_eci) -> Odometry:
    """``/rvd/target/odom`` message of the target's ECI state."""
    return _fill_odometry(Odometry(), stamp_ns, ECI_FRAME, LVLH_FRAME, *target_fields(r_eci, v_eci))


def target_from_msg(msg: Odometry, mu: float):
    """(stamp [ns], TargetState) of a target Odometry; FrameError on other frame ids."""
    _check_frames('target', msg.header.frame_id, msg.child_frame_id, ECI_FRAME, LVLH_FRAME)
    pos, _, lin, ang = _odometry_fields(msg)
    return stamp_to_ns(msg.header.stamp), target_from_fields(pos, lin, ang, mu)


def wrench_msg(stamp_ns: int, u) -> WrenchStamped:
    """``/rvd/wrench_cmd`` message: u = [f (N), tau (N m)] in pursuer_body."""
    msg = WrenchStamped()
    set_stamp(msg.header.stamp, stamp_ns)
    msg.header.frame_id = BODY_FRAME
    f, t = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = (float(a) for a in u)
    return msg


def wrench_from_msg(msg: WrenchStamped):
    """(stamp [ns], u (6,)); FrameError unless frame_id is pursuer_body."""
    if msg.header.frame_id != BODY_FRAME:
        raise FrameError(f'wrench: expected frame_id {BODY_FRAME!r}, got {msg.header.frame_id!r}')
    f, t = msg.wrench.force, msg.wrench.torque
    return stamp_to_ns(msg.header.stamp), np.array([f.x, f.y, f.z, t.x, t.y, t.z])


# --- CDR bytes (the nodes' fast path) -----------------------------------------------

class RelativeStateEncoder:
    """x -> CDR bytes of the relative-state Odometry (one pre-built buffer)."""

    def __init__(self):
        self._w = cdr.OdometryWriter(LVLH_FRAME, BODY_FRAME)

    def encode(self, stamp_ns: int, x) -> bytes:
        return self._w.encode(stamp_ns, *relative_state_fields(x))


class TargetEncoder:
    """Target ECI state -> CDR bytes of the target Odometry."""

    def __init__(self):
        self._w = cdr.OdometryWriter(ECI_FRAME, LVLH_FRAME)

    def encode(self, stamp_ns: int, r_eci, v_eci) -> bytes:
        return self._w.encode(stamp_ns, *target_fields(r_eci, v_eci))


class WrenchEncoder:
    """u -> CDR bytes of the WrenchStamped in pursuer_body."""

    def __init__(self):
        self._w = cdr.WrenchWriter(BODY_FRAME)

    def encode(self, stamp_ns: int, u) -> bytes:
        return self._w.encode(stamp_ns, u)


def relative_state_from_cdr(data):
    """(stamp [ns], x (12,)) of CDR Odometry bytes; FrameError on other frame ids."""
    try:
        stamp, frame, child, v = cdr.decode_odometry(data)
    except cdr.CdrError:
        return relative_state_from_msg(deserialize_message(bytes(data), Odometry))
    _check_frames('relative state', frame, child, LVLH_FRAME, BODY_FRAME)
    return stamp, relative_state_from_fields(v[0:3], v[3:7], v[7:10], v[10:13])


def target_from_cdr(data, mu: float):
    """(stamp [ns], TargetState) of CDR Odometry bytes; FrameError on other frame ids."""
    try:
        stamp, frame, child, v = cdr.decode_odometry(data)
    except cdr.CdrError:
        return target_from_msg(deserialize_message(bytes(data), Odometry), mu)
    _check_frames('target', frame, child, ECI_FRAME, LVLH_FRAME)
    return stamp, target_from_fields(v[0:3], v[7:10], v[10:13], mu)


def wrench_from_cdr(data):
    """(stamp [ns], u (6,)) of CDR WrenchStamped bytes; FrameError unless frame_id is pursuer_body."""
    try:
        stamp, frame, u = cdr.decode_wrench(data)
    except cdr.CdrError:
        return wrench_from_msg(deserialize_message(bytes(data), WrenchStamped))
    if frame != BODY_FRAME:
        raise FrameError(f'wrench: expected frame_id {BODY_FRAME!r}, got {frame!r}')
    return stamp, np.array(u)
