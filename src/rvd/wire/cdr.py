"""Plain CDR (XCDR1) encoding and decoding of the few fixed-layout messages the loop exchanges.

ROS-free. The nodes publish pre-serialized bytes and take raw bytes (``raw=True``): rclpy's
per-message Python conversion costs more than the rest of a loop step (docs/benchmarks.md,
"codec"), and decoding here, without ROS, lets every decoder be fuzzed in process. The bytes
are exactly what ``rclpy.serialization.serialize_message`` gives (tests check both ways), except
the padding of a DiagnosticArray, which rclpy leaves uninitialised and :class:`DiagnosticWriter` zeroes
(rclpy reads both as the same message; tests/test_codec.py).

Layout: a 4-byte encapsulation header (``00 01 00 00`` CDR little endian, ``00 00 00 00`` big
endian), then the body, every primitive aligned to its size counted from the body start; a
string is a uint32 length (with the terminating NUL), the bytes and the NUL.

Every decoder treats its input as hostile: whatever the bytes (truncated, random, oversized,
an other encapsulation), it returns the numbers or raises :class:`WireError` with a short
``reason`` (``malformed``, ``oversized``, ``unsupported_encoding``) — never another exception.
"""
from __future__ import annotations

import struct

from rvd.wire.names import MAX_MESSAGE_BYTES

CDR_LE = b"\x00\x01\x00\x00"
_BODY = 4                                  # offset of the body in the buffer
ODOM_DOUBLES = 3 + 4 + 36 + 3 + 3 + 36     # position, orientation, covariance, linear, angular, covariance
_TRAILING = 8                              # padding bytes a serializer may add at the end
_MAX_STATUSES = 64                         # per DiagnosticArray
_MAX_VALUES = 4096                         # key/values per DiagnosticStatus


class WireError(ValueError):
    """The bytes are not a usable message; ``reason`` says why in one word (counted by the nodes)."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


def _align(off: int, n: int) -> int:
    """Absolute offset ``off`` rounded up to an n-byte boundary of the body."""
    return off + (-(off - _BODY)) % n


def _endian(data, type_name: str) -> str:
    limit = MAX_MESSAGE_BYTES[type_name]
    if len(data) > limit:
        raise WireError("oversized", f"{type_name}: {len(data)} bytes, more than the {limit} accepted")
    if len(data) < 4:
        raise WireError("malformed", f"{type_name}: {len(data)} bytes, no encapsulation header")
    if data[0] != 0 or data[1] not in (0, 1) or data[2] != 0 or data[3] != 0:
        if data[0] == 0 and data[1] in (6, 7, 8, 9, 10, 11):
            raise WireError("unsupported_encoding", f"{type_name}: XCDR2 encapsulation {bytes(data[:4]).hex()}")
        raise WireError("malformed", f"{type_name}: not a CDR encapsulation: {bytes(data[:4]).hex()}")
    return "<" if data[1] == 1 else ">"


def _unpack(fmt: str, data, off: int, what: str):
    try:
        return struct.unpack_from(fmt, data, off)
    except struct.error:
        raise WireError("malformed", f"{what}: truncated at byte {off} of {len(data)}") from None


def _string_bytes(s: str, off: int) -> tuple[bytes, int]:
    """Encoded string at absolute offset ``off`` (aligned 4) and the offset after it."""
    start = _align(off, 4)
    piece = _unpadded(_piece(s.encode("utf-8")))
    return b"\x00" * (start - off) + piece, start + len(piece)


def _read_string(data, off: int, e: str, what: str) -> tuple[str, int]:
    (text,), end = _read_strings(data, off, e, 1, what)
    return text, end


def _header_bytes(frame_id: str) -> bytes:
    """Encapsulation, a zero stamp and ``frame_id``: the std_msgs/Header prefix of a message."""
    s, _ = _string_bytes(frame_id, _BODY + 8)
    return CDR_LE + b"\x00" * 8 + s


def _read_header(data, type_name: str) -> tuple[int, str, int, str]:
    """(stamp [ns], frame_id, offset after the header, endianness) of a message starting with a Header."""
    e = _endian(data, type_name)
    sec, nsec = _unpack(e + "iI", data, _BODY, type_name)
    if nsec >= 1_000_000_000:
        raise WireError("malformed", f"{type_name}: header stamp nanosec {nsec} >= 1e9")
    frame, off = _read_string(data, _BODY + 8, e, type_name)
    return sec * 1_000_000_000 + nsec, frame, off, e


def _check_end(data, end: int, type_name: str) -> None:
    if end > len(data):
        raise WireError("malformed", f"{type_name}: {len(data)} bytes, too short (needs {end})")
    if len(data) > end + _TRAILING:
        raise WireError("malformed", f"{type_name}: {len(data) - end} bytes after the message")


def _split_ns(ns: int) -> tuple[int, int]:
    return divmod(int(ns), 1_000_000_000)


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
        self._buf = bytearray(self._pos + 8 * ODOM_DOUBLES)
        prefix = head + child
        self._buf[:len(prefix)] = prefix

    def encode(self, stamp_ns: int, position, orientation, linear, angular) -> bytes:
        """position (3,), orientation [x, y, z, w], linear (3,), angular (3,) -> CDR bytes."""
        b = self._buf
        struct.pack_into("<iI", b, _BODY, *_split_ns(stamp_ns))
        struct.pack_into("<7d", b, self._pos, position[0], position[1], position[2],
                         orientation[0], orientation[1], orientation[2], orientation[3])
        struct.pack_into("<6d", b, self._lin, linear[0], linear[1], linear[2], angular[0], angular[1], angular[2])
        return bytes(b)


def decode_odometry(data):
    """CDR Odometry -> (stamp [ns], frame_id, child_frame_id, 13 floats); WireError for anything else.

    The floats are position (3), orientation [x, y, z, w] (4), twist linear (3), twist angular
    (3); covariances are skipped.
    """
    t = "nav_msgs/msg/Odometry"
    stamp, frame, off, e = _read_header(data, t)
    child, off = _read_string(data, off, e, t)
    pos = _align(off, 8)
    _check_end(data, pos + 8 * ODOM_DOUBLES, t)
    pose = struct.unpack_from(e + "7d", data, pos)
    twist = struct.unpack_from(e + "6d", data, pos + 8 * 43)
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
        struct.pack_into("<iI", b, _BODY, *_split_ns(stamp_ns))
        struct.pack_into("<6d", b, self._off, u[0], u[1], u[2], u[3], u[4], u[5])
        return bytes(b)


def decode_wrench(data):
    """CDR WrenchStamped -> (stamp [ns], frame_id, (fx, fy, fz, tx, ty, tz)); WireError for anything else."""
    t = "geometry_msgs/msg/WrenchStamped"
    stamp, frame, off, e = _read_header(data, t)
    off = _align(off, 8)
    _check_end(data, off + 48, t)
    return stamp, frame, struct.unpack_from(e + "6d", data, off)


# --- rosgraph_msgs/Clock ----------------------------------------------------------

def encode_clock(stamp_ns: int) -> bytes:
    """rosgraph_msgs/Clock of the time ``stamp_ns`` [ns]."""
    return CDR_LE + struct.pack("<iI", *_split_ns(stamp_ns))


def decode_clock(data) -> int:
    """CDR Clock -> time [ns]; WireError for anything else."""
    t = "rosgraph_msgs/msg/Clock"
    e = _endian(data, t)
    _check_end(data, _BODY + 8, t)
    sec, nsec = struct.unpack_from(e + "iI", data, _BODY)
    if nsec >= 1_000_000_000:
        raise WireError("malformed", f"{t}: nanosec {nsec} >= 1e9")
    return sec * 1_000_000_000 + nsec


# --- diagnostic_msgs/DiagnosticArray ----------------------------------------------

def decode_diagnostic_values(data) -> tuple[int, dict]:
    """(stamp [ns], {key: value}) of the first DiagnosticStatus of a CDR DiagnosticArray."""
    stamp, _, values = decode_diagnostic(data)
    return stamp, values


def decode_diagnostic(data) -> tuple[int, str, dict]:
    """(stamp [ns], name, {key: value}) of the first DiagnosticStatus of a CDR DiagnosticArray
    (name: the status's ``name``, the node that sent it by the interface's convention)."""
    t = "diagnostic_msgs/msg/DiagnosticArray"
    stamp, _, off, e = _read_header(data, t)
    off = _align(off, 4)
    (count,) = _unpack(e + "I", data, off, t)
    off += 4
    if count > _MAX_STATUSES:
        raise WireError("malformed", f"{t}: {count} statuses")
    if count < 1:
        return stamp, "", {}
    _unpack("B", data, off, t)                 # level (octet)
    off += 1
    name, off = _read_string(data, off, e, t)
    for _ in range(2):                         # message, hardware_id
        _, off = _read_string(data, off, e, t)
    off = _align(off, 4)
    (nv,) = _unpack(e + "I", data, off, t)
    off += 4
    if nv > _MAX_VALUES or 8 * nv > len(data) - off:
        raise WireError("malformed", f"{t}: {nv} key/values cannot fit in {len(data)} bytes")
    strings, _ = _read_strings(data, off, e, 2 * nv, t)
    return stamp, name, dict(zip(strings[0::2], strings[1::2]))


_U32 = {"<": struct.Struct("<I").unpack_from, ">": struct.Struct(">I").unpack_from}


def _read_strings(data, off: int, e: str, count: int, what: str) -> tuple[list[str], int]:
    """``count`` consecutive CDR strings from ``off`` and the offset after them: every string's checks
    (aligned, in the message, its NUL, UTF-8), in one loop (a step
    status has 56: 66 us a status with a _read_string per string, as before, 38 us with this; timeit,
    20,000 each, medians of 5, interleaved)."""
    raw = data if isinstance(data, bytes) else bytes(data)
    size = len(raw)
    u32 = _U32[e]
    out = []
    for _ in range(count):
        off += (-(off - _BODY)) % 4                  # _align(off, 4), inline: 56 strings a step status
        if off + 4 > size:
            raise WireError("malformed", f"{what}: truncated at byte {off} of {size}")
        (n,) = u32(raw, off)
        end = off + 4 + n
        if n < 1 or end > size:
            raise WireError("malformed", f"{what}: a string of {n} bytes runs past the end of the message")
        if raw[end - 1] != 0:
            raise WireError("malformed", f"{what}: a string without its terminating NUL")
        out.append(raw[off + 4:end - 1])
        off = end
    try:
        return [b.decode("utf-8") for b in out], off
    except UnicodeDecodeError:
        raise WireError("malformed", f"{what}: a string that is not UTF-8") from None


class DiagnosticWriter:
    """CDR DiagnosticArray of one DiagnosticStatus (``name``, ``hardware_id``, fixed ``keys``): what
    ``rclpy.serialization.deserialize_message`` reads back as that message, of the length
    ``serialize_message`` gives (its padding bytes are not initialised; these are zeros; tests check).

    The controller's step status goes out every step: its 28 strings set in a prebuilt rclpy message
    and ``serialize_message`` cost 44 us a status on this machine, these bytes 13 us (timeit, 20,000
    of each, medians of 5, interleaved in one script; the values' strings made beforehand in both).
    """

    def __init__(self, name: str, hardware_id: str, keys):
        self._name, self._hw = _piece(name.encode("utf-8")), _piece(hardware_id.encode("utf-8"))
        self._keys = [_piece(k.encode("utf-8")) for k in keys]
        self._count = struct.pack("<I", len(self._keys))

    def encode(self, stamp_ns: int, level: int, message: str, values) -> bytes:
        """``values``: the strings of the keys, in their order (no NUL in any: a CDR string ends there)."""
        parts = [CDR_LE, struct.pack("<iIIIIB", *_split_ns(stamp_ns), 1, 0, 1, int(level) & 0xFF), b"\x00\x00\x00",
                 self._name, _piece(message.encode("utf-8")), self._hw, self._count]
        for key, value in zip(self._keys, values, strict=True):
            parts.append(key)
            parts.append(_piece(value.encode("utf-8")))
        parts[-1] = _unpadded(parts[-1])            # no padding at the end of the message
        return b"".join(parts)


_TAILS = tuple(b"\x00" + b"\x00" * (-n % 4) for n in range(4))    # the NUL and the padding to 4


def _unpadded(piece: bytes) -> bytes:
    """A :func:`_piece` without the padding after it (what follows it needs none, or aligns itself)."""
    return piece[:len(piece) - (-struct.unpack_from("<I", piece)[0] % 4)]


def _piece(raw: bytes) -> bytes:
    """A CDR string starting 4-aligned (uint32 length with the NUL, bytes, NUL), padded to 4 after it."""
    n = len(raw) + 1
    return struct.pack("<I", n) + raw + _TAILS[n & 3]
