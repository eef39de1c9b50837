"""The progress of a run on the launcher's console, from the plant's log (ROS-free).

``plant_sim`` logs a line ``progress: phase=running t_s=12.300 duration_s=200 wall_s=0.14 ...``
every 2 s of wall time (key=value pairs); the launcher's :class:`rvd.system.launcher.LogEcho`
hands each such line to :meth:`RunProgress.line`, which drives one :class:`rvd.base.progress.Progress`
(a tqdm bar on a terminal, plain lines otherwise): simulated time of the duration, the
real-time factor, and the watchdog, timeout and refusal counters.
"""
from __future__ import annotations

import re

from rvd.base.progress import Progress

_LINE = re.compile(r"\]: progress: (.*)$")
_PAIR = re.compile(r"(\w+)=(\S+)")


def parse(line: str) -> dict | None:
    """The key=value pairs of a plant progress log line (None for any other line)."""
    m = _LINE.search(line)
    return dict(_PAIR.findall(m.group(1))) if m else None


class RunProgress:
    """One Progress for a run of ``duration_s`` simulated seconds, fed with the plant's progress lines."""

    def __init__(self, duration_s: float, desc: str = "run", **kw):
        self.bar = Progress(duration_s, desc, "s simulated", fmt=lambda v: f"{v:.1f}", **kw)
        self.seen = 0

    def line(self, text: str) -> bool:
        """Feed one log line; True when it was a progress line."""
        v = parse(text)
        if v is None:
            return False
        self.seen += 1
        try:
            t, wall = float(v.get("t_s", 0)), float(v.get("wall_s", 0))
        except ValueError:
            return True
        info = {"phase": v.get("phase", "?")}
        if wall > 0:
            info["x real time"] = f"{t / wall:.1f}"
        for key in ("watchdog_trips", "timeouts", "refused", "intrusions"):
            if v.get(key, "0") != "0":
                info[key.replace("_", " ")] = v[key]
        if v.get("watchdog_active") == "true":
            info["WATCHDOG"] = "zero wrench"
        self.bar.set(t, **info)
        return True

    def close(self) -> None:
        self.bar.close()
