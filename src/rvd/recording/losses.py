"""Counting what a reader of a bag skipped, per topic and reason, with an example of each."""
from __future__ import annotations

from collections import Counter

from rvd.wire import codec

#: Reasons a recorded message is skipped by the readers (docs/recordings.md lists them): what the
#: storage could not vouch for, then the codec's own refusals (the nodes' reasons, one set).
REASONS = {
    "chunk_crc_mismatch": "in a chunk whose CRC does not match (values unverified)",
    "chunk_damaged": "in a chunk that does not decompress or parse",
    "unknown_channel": "on a channel no record defines",
    **codec.REASONS,
}


class Losses:
    """Skipped messages per (topic, reason), and the first detail text of each pair."""

    def __init__(self) -> None:
        self.counts: Counter[tuple[str, str]] = Counter()
        self.details: dict[tuple[str, str], str] = {}

    def add(self, topic: str, reason: str, n: int = 1, detail: str = "") -> None:
        """Count ``n`` skipped messages of ``topic`` for ``reason`` (one of :data:`REASONS`)."""
        if reason not in REASONS:
            raise ValueError(f"unknown reason {reason!r} (one of {', '.join(REASONS)})")
        if n <= 0:
            return
        self.counts[(topic, reason)] += n
        if detail:
            self.details.setdefault((topic, reason), detail)

    def update(self, other: Losses) -> None:
        """Add everything counted by ``other``."""
        for (topic, reason), n in other.counts.items():
            self.add(topic, reason, n, other.details.get((topic, reason), ""))

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def __bool__(self) -> bool:
        return bool(self.counts)

    def by_topic(self) -> dict[str, dict[str, int]]:
        """``{topic: {reason: count}}``, sorted (JSON-ready)."""
        out: dict[str, dict[str, int]] = {}
        for (topic, reason), n in sorted(self.counts.items()):
            out.setdefault(topic, {})[reason] = n
        return out

    def lines(self) -> list[str]:
        """One line per (topic, reason): count, reason and the first detail."""
        out = []
        for (topic, reason), n in sorted(self.counts.items()):
            detail = self.details.get((topic, reason))
            out.append(f"{topic}: {n} skipped, {reason}" + (f" (e.g. {detail})" if detail else ""))
        return out

    def summary(self) -> str:
        """``N messages skipped: topic reason n, ...`` or ``nothing skipped``."""
        if not self.counts:
            return "nothing skipped"
        parts = ", ".join(f"{t} {r} {n}" for (t, r), n in sorted(self.counts.items()))
        return f"{self.total} messages skipped: {parts}"


__all__ = ["Losses", "REASONS"]
