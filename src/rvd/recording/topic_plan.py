"""Which topics the recorder subscribes, and when (ROS-free; ``bag_recorder`` asks the graph, this decides).

Every topic of ``topics`` and every topic matching ``topic_regex`` is subscribed as soon as the
graph shows a publisher of it (its type and QoS are unknown before). The topics of
``last_topics`` (the plant's truth) wait behind a gate: it opens once every other topic of
``topics`` is subscribed and matched with all its publishers on :data:`READY_LOOKS` consecutive
looks, or after ``last_topics_timeout_s`` (0: never). ``plant_sim`` with
``wait_for_subscribers: 1`` publishes step 0 only when its truth is matched with the recorder
too, i.e. once the recorder hears everyone else: the bag then holds every message from step 0.
"""
from __future__ import annotations

import re

READY_LOOKS = 2  # consecutive graph looks with everything matched before last_topics


class TopicPlan:
    """The recorder's topics and the gate of its last topics."""

    def __init__(self, topics, regex: str, last_topics, last_topics_timeout_s: float):
        self.topics = list(dict.fromkeys(topics))
        self.regex = re.compile(regex) if regex else None
        self.last = set(last_topics)
        self.timeout_s = float(last_topics_timeout_s)
        self.gate_open = not self.last
        self._ready_looks = 0
        self._since: float | None = None
        self.ready_logged = False

    def wanted(self, topic: str) -> bool:
        return topic in self.topics or (self.regex is not None and self.regex.search(topic) is not None)

    def describe(self) -> str:
        return (", ".join(self.topics) or "-") + (f" and /{self.regex.pattern}/" if self.regex else "")

    def others(self):
        """The topics of ``topics`` that are not behind the gate."""
        return [t for t in self.topics if t not in self.last]

    def look(self, now: float, missing: list[str], waiting: bool) -> str | None:
        """One look at the graph: ``missing``, the other topics not yet subscribed and matched;
        ``waiting``, a last topic has a publisher. Returns ``opened`` or ``timed out`` when the
        gate opens now, else None."""
        if self.gate_open:
            return None
        self._ready_looks = 0 if missing else self._ready_looks + 1
        if waiting and self._since is None:
            self._since = now
        if self._ready_looks >= READY_LOOKS:
            self.gate_open = True
            return "opened"
        if self._since is not None and self.timeout_s > 0 and now - self._since > self.timeout_s:
            self.gate_open = True
            return "timed out"
        return None
