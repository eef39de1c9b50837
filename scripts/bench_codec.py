#!/usr/bin/env python3
"""Benchmark the loop's codec: rvd.wire.codec (raw CDR) against rclpy's serializer, per control step.

    .venv/bin/python scripts/bench_codec.py [--steps 2000] [--repeats 15]

One control step of the lockstep loop moves these messages, and each node converts them:

* plant: encodes clock, target and truth; decodes the wrench and the controller's status;
* estimator: checks the truth (decode, frames, finiteness) and republishes its bytes;
* controller: decodes the estimate and the target; encodes the wrench.

Both paths do the same work from the same numbers to the same numbers (frames checked, the
controller's state rebuilt with :mod:`rvd.wire`); the rclpy path builds message objects and
calls ``rclpy.serialization.serialize_message`` / ``deserialize_message``. The two paths are
timed in alternating order (ABBA...) over ``--repeats`` rounds of ``--steps`` steps with
states along a real trajectory; printed: per-step microseconds (median and interquartile
range over rounds) and the ratio, median of the per-round ratios (docs/benchmarks.md).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock

from rvd.dynamics.orbit import KeplerOrbit
from rvd.params.scenario import ScenarioConfig
from rvd.sim.closed_loop import run_closed_loop
from rvd.wire.cdr import decode_diagnostic_values
from rvd.wire.codec import (
    RelativeStateEncoder,
    TargetEncoder,
    WrenchEncoder,
    check_relative_state,
    decode_relative_state,
    decode_target,
    decode_wrench_command,
    encode_clock,
)
from rvd.wire.fields import relative_state_fields, relative_state_from_fields, target_fields, target_from_fields
from rvd.wire.names import BODY_FRAME, ECI_FRAME, LVLH_FRAME, NS_PER_S


def _stamp(ns: int) -> Time:
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def _odometry(ns, frame, child, position, q, linear, angular) -> Odometry:
    m = Odometry()
    m.header.stamp, m.header.frame_id, m.child_frame_id = _stamp(ns), frame, child
    p, o, v, w = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear, m.twist.twist.angular
    p.x, p.y, p.z = (float(a) for a in position)
    o.x, o.y, o.z, o.w = (float(a) for a in q)
    v.x, v.y, v.z = (float(a) for a in linear)
    w.x, w.y, w.z = (float(a) for a in angular)
    return m


def _fields(m: Odometry):
    p, o, v, w = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear, m.twist.twist.angular
    return (p.x, p.y, p.z), (o.x, o.y, o.z, o.w), (v.x, v.y, v.z), (w.x, w.y, w.z)


def _ns(stamp: Time) -> int:
    return stamp.sec * NS_PER_S + stamp.nanosec


def status_bytes(ns: int, h: float) -> bytes:
    """The controller's status of one step (as adaptive_controller publishes it, serialized by rclpy)."""
    m = DiagnosticArray()
    m.header.stamp = _stamp(ns)
    m.status = [DiagnosticStatus(level=b'\x00', name='adaptive_controller', message='full, gains (29)',
                                 hardware_id='pursuer', values=[KeyValue(key='h', value=repr(h)),
                                                                KeyValue(key='compute_time_s', value='4.1e-05')])]
    return serialize_message(m)


def step_rvd(enc, ns, x, r_eci, v_eci, u, status, mu):
    """One step through rvd.wire.codec."""
    clock = encode_clock(ns)
    target = enc[1].encode(ns, r_eci, v_eci)
    truth = enc[0].encode(ns, x)
    check_relative_state(truth)                                   # estimator
    _, x_c = decode_relative_state(truth)                         # controller
    _, tgt = decode_target(target, mu)
    wrench = enc[2].encode(ns, u)
    _, u_p = decode_wrench_command(wrench)                        # plant
    _, values = decode_diagnostic_values(status)
    return clock, x_c, tgt, u_p, float(values['h'])


def step_rclpy(ns, x, r_eci, v_eci, u, status, mu):
    """The same step through message objects and rclpy's serializer."""
    clock = serialize_message(Clock(clock=_stamp(ns)))
    target = serialize_message(_odometry(ns, ECI_FRAME, LVLH_FRAME, *target_fields(r_eci, v_eci)))
    truth = serialize_message(_odometry(ns, LVLH_FRAME, BODY_FRAME, *relative_state_fields(x)))
    m = deserialize_message(truth, Odometry)                      # estimator
    if m.header.frame_id != LVLH_FRAME or m.child_frame_id != BODY_FRAME or not np.isfinite(
            np.concatenate([np.asarray(f) for f in _fields(m)])).all():
        raise ValueError('refused')
    m = deserialize_message(truth, Odometry)                      # controller
    if m.header.frame_id != LVLH_FRAME or m.child_frame_id != BODY_FRAME:
        raise ValueError('refused')
    x_c = relative_state_from_fields(*_fields(m))
    t = deserialize_message(target, Odometry)
    if t.header.frame_id != ECI_FRAME or t.child_frame_id != LVLH_FRAME:
        raise ValueError('refused')
    pos, _, lin, ang = _fields(t)
    tgt = target_from_fields(pos, lin, ang, mu)
    w = WrenchStamped()
    w.header.stamp, w.header.frame_id = _stamp(ns), BODY_FRAME
    f, tq = w.wrench.force, w.wrench.torque
    f.x, f.y, f.z, tq.x, tq.y, tq.z = (float(a) for a in u)
    wrench = serialize_message(w)
    w = deserialize_message(wrench, WrenchStamped)                # plant
    if w.header.frame_id != BODY_FRAME:
        raise ValueError('refused')
    f, tq = w.wrench.force, w.wrench.torque
    u_p = np.array([f.x, f.y, f.z, tq.x, tq.y, tq.z])
    s = deserialize_message(status, DiagnosticArray)
    values = {kv.key: kv.value for kv in s.status[0].values}
    _ns(s.header.stamp)
    return clock, x_c, tgt, u_p, float(values['h'])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--steps', type=int, default=2000, help='control steps per round')
    p.add_argument('--repeats', type=int, default=15, help='rounds (each times both paths)')
    args = p.parse_args(argv)
    cfg = ScenarioConfig().with_overrides(timing={'duration_s': args.steps * 0.1})
    run = run_closed_loop(cfg)
    mu = cfg.orbit.mu_m3ps2
    T_ns = round(cfg.timing.control_period_s * NS_PER_S)
    orbit = KeplerOrbit.from_config(cfg.orbit)
    target_eci = [orbit.eci_state(k * cfg.timing.control_period_s) for k in range(args.steps)]
    data = [(k * T_ns, run.x[k], target_eci[k][0], target_eci[k][1], run.u[k], status_bytes(k * T_ns, 0.5))
            for k in range(args.steps)]
    enc = (RelativeStateEncoder(), TargetEncoder(), WrenchEncoder())
    # the two paths agree (same numbers out), so they time the same work
    a, b = step_rvd(enc, *data[7], mu), step_rclpy(*data[7], mu)
    assert np.allclose(a[1], b[1], rtol=0, atol=1e-12) and np.array_equal(a[3], b[3]) and a[4] == b[4]
    assert np.allclose(a[2].as_array(), b[2].as_array(), rtol=1e-15)

    def time_rvd():
        t0 = time.perf_counter_ns()
        for d in data:
            step_rvd(enc, *d, mu)
        return (time.perf_counter_ns() - t0) / 1e3 / len(data)

    def time_rclpy():
        t0 = time.perf_counter_ns()
        for d in data:
            step_rclpy(*d, mu)
        return (time.perf_counter_ns() - t0) / 1e3 / len(data)

    time_rvd(), time_rclpy()                                      # warm-up
    us = {'rvd': [], 'rclpy': []}
    for i in range(args.repeats):
        order = (('rvd', time_rvd), ('rclpy', time_rclpy))
        for name, fn in (order if i % 2 == 0 else order[::-1]):
            us[name].append(fn())
    ratio = [b / a for a, b in zip(us['rvd'], us['rclpy'])]

    def stats(v):
        q1, med, q3 = np.percentile(v, [25, 50, 75])
        return {'median': round(float(med), 2), 'iqr': [round(float(q1), 2), round(float(q3), 2)]}

    print(json.dumps({'codec_step_us_rvd': stats(us['rvd']), 'codec_step_us_rclpy': stats(us['rclpy']),
                      'codec_ratio_rclpy_over_rvd': stats(ratio), 'codec_steps': args.steps,
                      'codec_repeats': args.repeats}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
