"""The progress of a run on the launcher's console, from the plant's log (ROS-free).

``plant_sim`` logs its progress record (:mod:`rvd.sim.progress_record`: one JSON line, defined
once) every 2 s of wall time and at the end; the launcher's :class:`rvd.system.launcher.LogEcho`
hands each log line to :meth:`RunProgress.line`, which drives one :class:`rvd.base.progress.Progress`
(a tqdm bar on a terminal, plain lines otherwise): simulated time of the duration, the
real-time factor, and the watchdog, timeout and refusal counters.
"""
from __future__ import annotations

from rvd.base.progress import Progress
from rvd.sim.progress_record import parse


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
        t, wall = v["t_s"], v["wall_s"]
        info = {"phase": v["phase"]}
        if wall > 0:
            info["x real time"] = f"{t / wall:.1f}"
        for key in ("watchdog_trips", "timeouts", "refused", "intrusions"):
            if v[key]:
                info[key.replace("_", " ")] = str(v[key])
        if v["watchdog_active"]:
            info["WATCHDOG"] = "zero wrench"
        self.bar.set(t, **info)
        return True

    def close(self) -> None:
        self.bar.close()
