"""visualization_msgs/msg/MarkerArray as plain CDR (XCDR1, little endian) from rvd.report.scene.Marker (ROS-free).

The bytes are what rclpy's ``serialize_message`` gives for the same message (Jazzy's Marker:
header, ns, id, type, action, pose, scale, color, lifetime, frame_locked, points, colors,
texture_resource, texture, uv_coordinates, text, mesh_resource, mesh_file,
mesh_use_embedded_materials); tests decode them with mcap_ros2's and rclpy's readers. Every
marker carries the same header (stamp, frame), action ADD, lifetime 0 (forever) and no
texture, mesh or per-point colours.
"""

from __future__ import annotations

import struct

import numpy as np

from rvd.wire.cdr import CDR_LE
from rvd.wire.names import MAX_MESSAGE_BYTES, NS_PER_S

TYPE = "visualization_msgs/msg/MarkerArray"
_BODY = 4


class _Writer:
    """A growing CDR buffer; alignment counted from the body start (after the encapsulation)."""

    def __init__(self):
        self.b = bytearray(CDR_LE)

    def align(self, n: int) -> None:
        self.b += b"\x00" * ((-(len(self.b) - _BODY)) % n)

    def pack(self, align: int, fmt: str, *values) -> None:
        self.align(align)
        self.b += struct.pack("<" + fmt, *values)

    def string(self, s: str) -> None:
        raw = s.encode("utf-8") + b"\x00"
        self.pack(4, "I", len(raw))
        self.b += raw


def encode_marker_array(stamp_ns: int, frame_id: str, markers) -> bytes:
    """CDR bytes of a MarkerArray of ``markers`` (rvd.report.scene.Marker), stamped ``stamp_ns`` in ``frame_id``."""
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    w = _Writer()
    w.pack(4, "I", len(markers))
    for m in markers:
        w.pack(4, "iI", sec, nsec)
        w.string(frame_id)
        w.string(m.ns)
        w.pack(4, "iii", m.id, m.type, 0)
        w.pack(8, "10d", *m.position, *m.orientation, *m.scale)
        w.pack(4, "4f", *m.color)
        w.pack(4, "iI?", 0, 0, False)  # lifetime 0: forever; frame_locked
        pts = np.ascontiguousarray(m.points, dtype="<f8").reshape(-1, 3)
        w.pack(4, "I", len(pts))
        if len(pts):
            w.align(8)
            w.b += pts.tobytes()
        w.pack(4, "I", 0)  # colors
        w.string("")  # texture_resource
        w.pack(4, "iI", 0, 0)  # texture: header stamp, frame_id, format, data
        w.string("")
        w.string("")
        w.pack(4, "I", 0)
        w.pack(4, "I", 0)  # uv_coordinates
        w.string(m.text)
        w.string("")  # mesh_resource
        w.string("")  # mesh_file: filename, data
        w.pack(4, "I", 0)
        w.pack(1, "?", False)  # mesh_use_embedded_materials
    if len(w.b) > MAX_MESSAGE_BYTES[TYPE]:
        raise ValueError(f"{TYPE}: {len(w.b)} bytes, more than the {MAX_MESSAGE_BYTES[TYPE]} of rvd.wire")
    return bytes(w.b)
