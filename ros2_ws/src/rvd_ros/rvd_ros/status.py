"""The ``diagnostic_msgs/DiagnosticArray`` statuses every node of the run publishes
(docs/interfaces.md).

One ``DiagnosticStatus``: ``name`` the node, ``hardware_id`` what it stands for, ``level`` OK /
WARN / ERROR, a one-line ``message`` and ``values`` as strings (floats as ``repr`` so they parse
back exactly, booleans ``true``/``false``).
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rvd.wire.names import NS_PER_S

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def set_stamp(stamp, ns: int) -> None:
    """Write integer nanoseconds into a builtin_interfaces/Time."""
    stamp.sec, stamp.nanosec = divmod(int(ns), NS_PER_S)


def text(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def status_message(
    stamp_ns: int, level, name: str, hardware_id: str, message: str, values: dict
) -> DiagnosticArray:
    """A DiagnosticArray of one status with ``values`` as strings (``level``: OK / WARN / ERROR or
    the library's 0 / 1 / 2)."""
    if isinstance(level, int):
        level = bytes([level])
    msg = DiagnosticArray()
    set_stamp(msg.header.stamp, stamp_ns)
    msg.status = [
        DiagnosticStatus(
            level=level,
            name=name,
            message=message,
            hardware_id=hardware_id,
            values=[KeyValue(key=k, value=text(v)) for k, v in values.items()],
        )
    ]
    return msg
