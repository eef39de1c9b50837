"""The realtime loop"s statistics (ROS-free; ``plant_sim`` shows them on ``/rvd/plant/status``).

:class:`LoopStats` measures the wall-clock discipline of the realtime loop: the interval between
consecutive ticks of the step timer against the nominal period T / speed_factor (period jitter),
the timer slots missed because a tick came a whole period or more late (overruns: the
simulation then falls behind the wall clock, ``behind_s``), and the time spent inside a tick.
The command watchdog itself is ROS-free (:class:`rvd.sim.stepping.CommandWatchdog`).
"""

from __future__ import annotations

import math


class LoopStats:
    """Period jitter, overruns and tick compute time of a timer of nominal period
    ``period_s`` [s]."""

    def __init__(self, period_s: float):
        self.period_ns = int(round(period_s * 1e9))
        self.ticks = 0
        self.overruns = 0  # timer slots missed (a tick >= 1.5 periods after the previous one)
        self.jitter_max_s = 0.0  # largest |interval - period| [s]
        self._jitter_sq = 0.0
        self.window_jitter_max_s = 0.0  # the same since the last status
        self.compute_max_s = 0.0  # longest time spent in a tick [s]
        self._compute_sum = 0.0
        self._t0 = None  # first tick [ns]
        self._last = None
        self.last_interval_s = math.nan

    def tick(self, now_ns: int) -> float:
        """A tick of the timer at ``now_ns`` (monotonic); returns its interval from the previous
        one [s]."""
        if self._last is None:
            self.start(now_ns)
            return math.nan
        dt = now_ns - self._last
        self._last = now_ns
        self.ticks += 1
        jitter = (dt - self.period_ns) / 1e9
        self._jitter_sq += jitter * jitter
        a = abs(jitter)
        self.jitter_max_s = max(self.jitter_max_s, a)
        self.window_jitter_max_s = max(self.window_jitter_max_s, a)
        if dt * 2 >= 3 * self.period_ns:
            self.overruns += int(round(dt / self.period_ns)) - 1
        self.last_interval_s = dt / 1e9
        return dt / 1e9

    def done(self, compute_s: float) -> None:
        """The tick"s work took ``compute_s`` [s]."""
        self.compute_max_s = max(self.compute_max_s, compute_s)
        self._compute_sum += compute_s

    @property
    def jitter_rms_s(self) -> float:
        return math.sqrt(self._jitter_sq / self.ticks) if self.ticks else math.nan

    @property
    def compute_mean_s(self) -> float:
        return self._compute_sum / self.ticks if self.ticks else math.nan

    def start(self, now_ns: int) -> None:
        """The timer was started at ``now_ns``: the first tick is due one period later."""
        self._t0 = self._last = now_ns

    def behind_s(self, now_ns: int) -> float:
        """How far the simulated time lags the wall clock since the start [s of wall time]."""
        if self._t0 is None:
            return 0.0
        return (now_ns - self._t0 - self.ticks * self.period_ns) / 1e9

    def values(self, now_ns: int) -> dict:
        out = {
            "period_nominal_s": self.period_ns / 1e9,
            "period_last_s": self.last_interval_s,
            "jitter_rms_s": self.jitter_rms_s,
            "jitter_max_s": self.jitter_max_s,
            "jitter_max_window_s": self.window_jitter_max_s,
            "overruns": self.overruns,
            "tick_compute_mean_s": self.compute_mean_s,
            "tick_compute_max_s": self.compute_max_s,
            "behind_s": self.behind_s(now_ns),
        }
        self.window_jitter_max_s = 0.0
        return out
