"""Plain CDR (XCDR1) encoding of the few fixed-layout messages the loop exchanges.

The nodes publish pre-serialized bytes and take raw bytes (``raw=True``) to skip
rclpy's per-message Python object conversion; the bytes on the wire are exactly
what ``rclpy.serialization.serialize_message`` gives (tests check both ways).
Layout rules used: a 4-byte encapsulation header (``00 01 00 00`` = CDR little
endian, ``00 00 00 00`` = big endian), then the body, every primitive aligned to
its size counted from the body start; a string is a uint32 length (with the
terminating NUL), the bytes and the NUL.

Frame ids are variable-length, so offsets of the numbers are computed from the
received strings, never assumed. Anything not plain CDR (XCDR2 encapsulations)
raises :class:`CdrError`; callers then fall back to ``deserialize_message``.
"""
from __future__ import annotations

import struct

CDR_LE = b'\x00\x01\x00\x00'
_BODY = 4                                  # offset of the body in the buffer
ODOM_DOUBLES = 3 + 4 + 36 + 3 + 3 + 36     # position, orientation, covariance, linear, angular, covariance


class CdrError(ValueError):
    """The bytes are not plain CDR of the expected message."""


def _align(off: int, n: int) -> int:
    """Absolute offset ``off`` rounded up to an n-byte boundary of the body."""
    return off + (-(off - _BODY)) % n


def _endian(data) -> str:
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise CdrError(f'not a plain CDR encapsulation: {bytes(data[:4]).hex()}')
    return '<' if data[1] == 1 else '>'


def _string_bytes(s: str, off: int) -> tuple[bytes, int]:
    """Encoded string at absolute offset ``off`` (aligned 4) and the offset after it."""
    raw = s.encode('utf-8') + b'\x00'
    start = _align(off, 4)
    return b'\x00' * (start - off) + struct.pack('<I', len(raw)) + raw, start + 4 + len(raw)


def _read_string(data, off: int, e: str) -> tuple[str, int]:
    off = _align(off, 4)
    (n,) = struct.unpack_from(e + 'I', data, off)
    end = off + 4 + n
    if n < 1 or end > len(data):
        raise CdrError('string runs past the end of the message')
    return bytes(data[off + 4:end - 1]).decode('utf-8'), end


def _header_bytes(frame_id: str) -> bytes:
    """Encapsulation, a zero stamp and ``frame_id``: the std_msgs/Header prefix of a message."""
    s, _ = _string_bytes(frame_id, _BODY + 8)
    return CDR_LE + b'\x00' * 8 + s


def read_header(data) -> tuple[int, str, int, str]:
    """(stamp [ns], frame_id, offset after the header, endianness) of a message starting with a Header."""
    e = _endian(data)
    sec, nsec = struct.unpack_from(e + 'iI', data, _BODY)
    frame, off = _read_string(data, _BODY + 8, e)
    return sec * 1_000_000_000 + nsec, frame, off, e


def read_stamp(data) -> int:
    """Header stamp [ns] of a message starting with a std_msgs/Header (4 + 8 bytes read)."""
    e = _endian(data)
    sec, nsec = struct.unpack_from(e + 'iI', data, _BODY)
    return sec * 1_000_000_000 + nsec


def _split_ns(ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return sec, nsec


# --- nav_msgs/Odometry -----------------------------------------------------------

class OdometryWriter:
    """Pre-built nav_msgs/Odometry bytes; :meth:`encode` fills stamp, pose and twist.

    Covariances stay zero. One buffer is reused; each call returns a fresh ``bytes``.
    """

    def __init__(self, frame_id: str, child_frame_id: str):
        head = _header_bytes(frame_id)
        child, off = _string_bytes(child_frame_id, len(head))
        self._pos = _align(off, 8)
        self._lin = self._pos + 8 * (3 + 4 + 36)
        size = self._pos + 8 * ODOM_DOUBLES
        self._buf = bytearray(size)
        prefix = head + child
        self._buf[:len(prefix)] = prefix

    def encode(self, stamp_ns: int, position, orientation, linear, angular) -> bytes:
        """position (3,), orientation [x, y, z, w], linear (3,), angular (3,) -> CDR bytes."""
        b = self._buf
        struct.pack_into('<iI', b, _BODY, *_split_ns(stamp_ns))
        struct.pack_into('<7d', b, self._pos, position[0], position[1], position[2],
                         orientation[0], orientation[1], orientation[2], orientation[3])
        struct.pack_into('<6d', b, self._lin, linear[0], linear[1], linear[2], angular[0], angular[1], angular[2])
        return bytes(b)


def decode_odometry(data):
    """CDR Odometry -> (stamp [ns], frame_id, child_frame_id, 13 floats).

    The floats are position (3), orientation [x, y, z, w] (4), twist linear (3),
    twist angular (3); covariances are skipped.
    """
    stamp, frame, off, e = read_header(data)
    child, off = _read_string(data, off, e)
    pos = _align(off, 8)
    if pos + 8 * ODOM_DOUBLES > len(data):
        raise CdrError('Odometry message too short')
    pose = struct.unpack_from(e + '7d', data, pos)
    twist = struct.unpack_from(e + '6d', data, pos + 8 * 43)
    return stamp, frame, child, pose + twist


# --- geometry_msgs/WrenchStamped --------------------------------------------------

class WrenchWriter:
    """Pre-built geometry_msgs/WrenchStamped bytes; :meth:`encode` fills stamp, force and torque."""

    def __init__(self, frame_id: str):
        head = _header_bytes(frame_id)
        self._off = _align(len(head), 8)
        self._buf = bytearray(self._off + 48)
        self._buf[:len(head)] = head

    def encode(self, stamp_ns: int, u) -> bytes:
        """u = [f (3), tau (3)] -> CDR bytes."""
        b = self._buf
        struct.pack_into('<iI', b, _BODY, *_split_ns(stamp_ns))
        struct.pack_into('<6d', b, self._off, u[0], u[1], u[2], u[3], u[4], u[5])
        return bytes(b)


def decode_wrench(data):
    """CDR WrenchStamped -> (stamp [ns], frame_id, (fx, fy, fz, tx, ty, tz))."""
    stamp, frame, off, e = read_header(data)
    off = _align(off, 8)
    if off + 48 > len(data):
        raise CdrError('WrenchStamped message too short')
    return stamp, frame, struct.unpack_from(e + '6d', data, off)


# --- rosgraph_msgs/Clock ----------------------------------------------------------

def encode_clock(stamp_ns: int) -> bytes:
    """rosgraph_msgs/Clock of the time ``stamp_ns`` [ns]."""
    return CDR_LE + struct.pack('<iI', *_split_ns(stamp_ns))


# --- diagnostic_msgs/DiagnosticArray ----------------------------------------------

def decode_diagnostic_values(data) -> tuple[int, dict]:
    """(stamp [ns], {key: value}) of the first DiagnosticStatus of a CDR DiagnosticArray."""
    stamp, _, off, e = read_header(data)
    off = _align(off, 4)
    (count,) = struct.unpack_from(e + 'I', data, off)
    off += 4
    if count < 1:
        return stamp, {}
    off += 1                                   # level (octet)
    for _ in range(3):                         # name, message, hardware_id
        _, off = _read_string(data, off, e)
    off = _align(off, 4)
    (nv,) = struct.unpack_from(e + 'I', data, off)
    off += 4
    values = {}
    for _ in range(nv):
        key, off = _read_string(data, off, e)
        val, off = _read_string(data, off, e)
        values[key] = val
    return stamp, values
