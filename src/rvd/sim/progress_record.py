"""The plant's progress record: one JSON line in its log, defined once (written by ``plant_sim``,
read by the launcher's progress display, :class:`rvd.system.run_progress.RunProgress`).

A line holds :data:`PREFIX` and then a JSON object with the keys of :data:`KEYS`; anything else
in the log is never parsed for progress.
"""
from __future__ import annotations

import json
import math

PREFIX = "rvd-progress "
#: key -> type of the value
KEYS = {"phase": str, "t_s": float, "duration_s": float, "wall_s": float, "timeouts": int,
        "watchdog_trips": int, "watchdog_active": bool, "refused": int, "intrusions": int}


def line(record: dict) -> str:
    """The log line of ``record`` (exactly the keys of :data:`KEYS`)."""
    if set(record) != set(KEYS):
        raise ValueError(f"a progress record has the keys {sorted(KEYS)}, not {sorted(record)}")
    return PREFIX + json.dumps({k: record[k] for k in KEYS}, separators=(",", ":"))


def parse(text: str) -> dict | None:
    """The record of a log line, or None (not a progress line, or not a well-formed one)."""
    i = text.find(PREFIX)
    if i < 0:
        return None
    try:
        rec = json.loads(text[i + len(PREFIX):].strip())
    except ValueError:
        return None
    if not isinstance(rec, dict) or set(rec) != set(KEYS):
        return None
    for k, tp in KEYS.items():
        v = rec[k]
        ok = isinstance(v, tp) if tp is not float else isinstance(v, (int, float)) and not isinstance(v, bool)
        if not ok or (tp is int and isinstance(v, bool)) or (tp is float and not math.isfinite(v)):
            return None
    return rec
