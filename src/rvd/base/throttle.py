"""Throttled warnings that say what they left out: at most one line per kind every few seconds, and
the next line of that kind says how many were suppressed meanwhile (nothing is silently dropped)."""
from __future__ import annotations

import time
from collections import Counter


class Throttle:
    """``throttle(key, text)`` -> the text to log now (with the count suppressed since the last
    one of ``key``), or None (suppressed, counted). :meth:`pending` gives the counts not yet said."""

    def __init__(self, period_s: float = 5.0, clock=time.monotonic):
        self.period_s, self._clock = float(period_s), clock
        self._last: dict[str, float] = {}
        self._held: Counter[str] = Counter()
        self.suppressed: Counter[str] = Counter()      # over the whole run, per key

    def __call__(self, key: str, text: str) -> str | None:
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._held[key] += 1
            self.suppressed[key] += 1
            return None
        self._last[key] = now
        held = self._held.pop(key, 0)
        return text + (f" ({held} more like it suppressed in the last {now - last:.0f} s)" if held else "")

    def pending(self) -> dict[str, int]:
        """Lines suppressed since the last one logged of each key (say them at the end)."""
        return {k: n for k, n in self._held.items() if n}
