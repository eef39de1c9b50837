"""Counting what a node refused, per reason: one counter for every input a node checks.

Every message a node cannot use is refused with a short reason (``malformed``, ``oversized``,
``wrong_frame``, ``non_finite``, ``stale``, ``future``, ``conflict`` ...): counted here, shown
on the node's status as ``refused_<reason>``, logged at a limited rate by the node, and never
allowed to stop it.
"""
from __future__ import annotations

import time
from collections import Counter


class Refusals:
    """Counts per reason, plus the text of the last one of each (for the status and the console)."""

    def __init__(self, log_period_s: float = 5.0):
        self.counts: Counter[str] = Counter()
        self.last_text: dict[str, str] = {}
        self._log_period_s = log_period_s
        self._logged: dict[str, float] = {}

    def count(self, reason: str, text: str = "") -> bool:
        """Count one refusal; True when it should be logged now (first of its reason, then every log period)."""
        self.counts[reason] += 1
        if text:
            self.last_text[reason] = text
        now = time.monotonic()
        if now - self._logged.get(reason, -1e18) >= self._log_period_s:
            self._logged[reason] = now
            return True
        return False

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def values(self, prefix: str = "refused_") -> dict[str, int]:
        """``{prefix + reason: count}`` for every reason seen, and ``<prefix>total``."""
        out = {f"{prefix}{r}": n for r, n in sorted(self.counts.items())}
        out[f"{prefix}total"] = self.total
        return out

    def summary(self) -> str:
        return ", ".join(f"{r} {n}" for r, n in sorted(self.counts.items())) or "none"
