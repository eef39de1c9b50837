"""The loop's messages as bytes: rvd's numbers <-> CDR of the wire interface (docs/interfaces.md).

One codec path per message type, ROS-free: :mod:`rvd.wire.cdr` for the bytes, :mod:`rvd.wire` for
the numbers <-> fields and the frame ids. Decoders refuse with :class:`rvd.wire.cdr.WireError`,
whose ``reason`` is one of :data:`REASONS`, and never raise anything else. The nodes decode what
they take from DDS with these functions and the readers of bags decode the recorded bytes with
the very same ones (:mod:`rvd.recording.runs`), so a message refused live is refused offline,
for the same reason.
"""
from __future__ import annotations

import math

import numpy as np

from rvd.dynamics.orbit import TargetState

# the byte-level decoders are part of this module's face: every message's codec is imported from here
from rvd.wire.cdr import (  # noqa: F401
    OdometryWriter,
    WireError,
    WrenchWriter,
    decode_clock,
    decode_diagnostic,
    decode_diagnostic_values,
    decode_odometry,
    decode_wrench,
    encode_clock,
)
from rvd.wire.fields import relative_state_fields, relative_state_from_fields, target_fields, target_from_fields
from rvd.wire.names import BODY_FRAME, ECI_FRAME, LVLH_FRAME


#: Every reason a message is refused, on the wire and in a bag (one set; the nodes count them as
#: ``refused_<...>_<reason>``, the readers of bags as skipped messages).
REASONS = {
    "malformed": "bytes that are not a CDR message of the topic's type (truncated, random)",
    "oversized": "more bytes than the type's limit (rvd.wire.names.MAX_MESSAGE_BYTES)",
    "unsupported_encoding": "an encapsulation other than plain CDR (e.g. XCDR2)",
    "wrong_frame": "frame ids other than the interface's",
    "non_finite": "a number that is not finite",
    "not_a_rotation": "a zero quaternion",
    "not_an_orbit": "a target at the origin or not moving forward on its orbit",
    "bad_value": "a status value that must be a number and is not",
}


def _frames(kind: str, frame: str, child: str | None, want_frame: str, want_child: str | None) -> None:
    if frame != want_frame or child != want_child:
        got = f"{frame!r}" + (f" / {child!r}" if want_child is not None else "")
        want = f"{want_frame!r}" + (f" / {want_child!r}" if want_child is not None else "")
        raise WireError("wrong_frame", f"{kind}: frames {got}, expected {want}")


def _finite(kind: str, values) -> None:
    if not all(math.isfinite(v) for v in values):
        raise WireError("non_finite", f"{kind}: a number is not finite")


class RelativeStateEncoder:
    """x (12,) -> CDR of the relative-state Odometry (frame ``target_lvlh``, child ``pursuer_body``)."""

    def __init__(self):
        self._w = OdometryWriter(LVLH_FRAME, BODY_FRAME)

    def encode(self, stamp_ns: int, x) -> bytes:
        return self._w.encode(stamp_ns, *relative_state_fields(x))


class TargetEncoder:
    """Target ECI state -> CDR of the ``/rvd/target/odom`` Odometry (frame ``eci``, child ``target_lvlh``)."""

    def __init__(self):
        self._w = OdometryWriter(ECI_FRAME, LVLH_FRAME)

    def encode(self, stamp_ns: int, r_eci, v_eci) -> bytes:
        return self._w.encode(stamp_ns, *target_fields(r_eci, v_eci))


class WrenchEncoder:
    """u = [f (N), tau (N m)] -> CDR of the WrenchStamped in ``pursuer_body``."""

    def __init__(self):
        self._w = WrenchWriter(BODY_FRAME)

    def encode(self, stamp_ns: int, u) -> bytes:
        return self._w.encode(stamp_ns, u)


def check_relative_state(data):
    """(stamp [ns], 13 floats) of a usable relative-state Odometry: frames, finite, a rotation; WireError otherwise.

    The floats are position (3), quaternion [x, y, z, w] (4), linear (3), angular (3).
    """
    stamp, frame, child, v = decode_odometry(data)
    _frames("relative state", frame, child, LVLH_FRAME, BODY_FRAME)
    _finite("relative state", v)
    if not v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6] > 0.0:
        raise WireError("not_a_rotation", "relative state: the quaternion is zero")
    return stamp, v


def decode_relative_state(data):
    """(stamp [ns], x (12,)) of a relative-state Odometry (truth or estimate); WireError otherwise."""
    stamp, v = check_relative_state(data)
    return stamp, relative_state_from_fields(v[0:3], v[3:7], v[7:10], v[10:13])


def check_target(data):
    """(stamp [ns], 13 floats) of a usable ``/rvd/target/odom`` Odometry: frames, finite, an orbit.

    The floats are those of :func:`check_relative_state`; the target is position (0:3), twist
    linear (7:10) and angular (10:13) (:func:`rvd.wire.fields.target_from_fields`).
    """
    stamp, frame, child, v = decode_odometry(data)
    _frames("target", frame, child, ECI_FRAME, LVLH_FRAME)
    _finite("target", v)
    r = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if not (r > 0.0 and v[12] > 0.0):
        raise WireError("not_an_orbit", f"target: |r| = {r:g} m, nu_dot = {v[12]:g} rad/s")
    return stamp, v


def decode_target(data, mu: float) -> tuple[int, TargetState]:
    """(stamp [ns], TargetState) of a ``/rvd/target/odom`` Odometry; WireError otherwise."""
    stamp, v = check_target(data)
    tgt = target_from_fields(v[0:3], v[7:10], v[10:13], mu)
    if not np.isfinite(tgt.as_array()).all():
        raise WireError("not_an_orbit", "target: the orbit it implies is not finite")
    return stamp, tgt


def decode_wrench_command(data) -> tuple[int, np.ndarray]:
    """(stamp [ns], u (6,)) of a ``/rvd/wrench_cmd`` WrenchStamped (finiteness is the plant's to judge:
    :func:`rvd.sim.stepping.command_verdict`)."""
    stamp, frame, u = decode_wrench(data)
    _frames("wrench", frame, None, BODY_FRAME, None)
    return stamp, np.array(u)


def decode_applicable_wrench(data) -> tuple[int, np.ndarray]:
    """:func:`decode_wrench_command`, and refused as ``non_finite`` unless every axis is finite (what a
    reader of a bag may take as an applied wrench)."""
    stamp, u = decode_wrench_command(data)
    _finite("wrench", u)
    return stamp, u


def number(values: dict, key: str, default: str = "nan") -> float:
    """A status value as a number; WireError ``bad_value`` when it is text that is not one."""
    try:
        return float(values.get(key, default))
    except (TypeError, ValueError):
        raise WireError("bad_value", f"status {key}: {values.get(key)!r} is not a number") from None
