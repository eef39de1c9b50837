"""Which target an estimate is answered with: the target odometry of its own stamp, once (ROS-free).

The estimate (``/rvd/relative/estimate``) and the target (``/rvd/target/odom``) of a step are two
topics, not ordered: either may arrive first. The rule (docs/interfaces.md, "Writing a
third-party controller", rule 2): an admitted estimate stamped t is answered with the target
stamped t, never with another one. An estimate whose target has not arrived waits (at most
``pending`` of them; an older one is given up when a newer one is answered, or when the queue
is full: ``unanswered_no_target``); targets are kept for the last ``targets`` stamps (delayed
estimates still find theirs). A second, different target for a stamp (``conflict``) or an older
stamp than the newest (``backwards``) is refused; the same one again is a repeat.

``adaptive_controller`` pairs what it takes from DDS with one :class:`Pairing`;
``rvd-replay --rerun-controller`` pairs the recorded messages, in the order they were received,
with another: the same rule, one home.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Any

TARGET_BUFFER = 256      # target odometries kept (delayed estimates too)
PENDING_ESTIMATES = 16   # admitted estimates waiting for the target of their stamp


class Pairing:
    """Estimates and targets in, (stamp, estimate, target) pairs out."""

    def __init__(self, targets: int = TARGET_BUFFER, pending: int = PENDING_ESTIMATES):
        self._max_targets, self._max_pending = int(targets), int(pending)
        self._targets: OrderedDict[int, tuple[Any, Any]] = OrderedDict()   # stamp -> (key, target)
        self._pending: OrderedDict[int, tuple[Any, Any]] = OrderedDict()   # stamp -> (key, estimate)
        self.new_targets = self.repeated_targets = 0
        self.unanswered_no_target = 0

    def reset(self) -> None:
        """A new run: nothing kept, nothing waiting (the counters stay)."""
        self._targets.clear()
        self._pending.clear()

    def forget_pending(self) -> None:
        """Estimates waiting are given up without counting (a new run of the controller's law)."""
        self._pending.clear()

    # --- targets -------------------------------------------------------------------------------
    def target(self, stamp: int, key, target) -> tuple[str, tuple | None]:
        """A target of ``stamp`` (``key``: its numbers, to tell a repeat from a conflict).

        Returns (verdict, pair): ``new`` with the waiting estimate's pair (stamp, estimate,
        target) or None, ``repeat``, ``conflict``, ``backwards`` (the last two are refusals).
        """
        known = self._targets.get(stamp)
        if known is not None:
            if known[0] != key:
                return "conflict", None
            self.repeated_targets += 1
            return "repeat", None
        if self._targets and stamp < next(reversed(self._targets)):
            return "backwards", None
        self._targets[stamp] = (key, target)
        self.new_targets += 1
        while len(self._targets) > self._max_targets:
            self._targets.popitem(last=False)
        waiting = self._pending.pop(stamp, None)
        return "new", (stamp, waiting[1], target) if waiting is not None else None

    def target_of(self, stamp: int):
        """The target kept for ``stamp``, or None."""
        known = self._targets.get(stamp)
        return None if known is None else known[1]

    # --- estimates -----------------------------------------------------------------------------
    def estimate(self, stamp: int, key, estimate) -> tuple[str, tuple | None]:
        """An admitted estimate of ``stamp`` (``key``: its numbers).

        Returns (verdict, pair): ``answer`` with (stamp, estimate, target) when its target is
        known, ``waiting`` (kept until its target arrives), ``waiting_repeat`` (the same estimate
        again while it waits), ``conflict`` (another estimate of a stamp that waits: refused).
        """
        waiting = self._pending.get(stamp)
        if waiting is not None:
            return ("waiting_repeat", None) if waiting[0] == key else ("conflict", None)
        target = self.target_of(stamp)
        if target is not None:
            return "answer", (stamp, estimate, target)
        self._pending[stamp] = (key, estimate)
        while len(self._pending) > self._max_pending:
            self._pending.popitem(last=False)
            self.unanswered_no_target += 1
        return "waiting", None

    def answered(self, stamp: int) -> None:
        """The estimate of ``stamp`` was answered: older waiting ones can no longer be, in order."""
        for old in [s for s in self._pending if s < stamp]:
            del self._pending[old]
            self.unanswered_no_target += 1

    @property
    def waiting(self) -> int:
        return len(self._pending)
