"""The phases of the plant's run, as a state machine: states, events and the only transitions allowed.

``plant_sim`` holds one :class:`PlantPhases`; every change of phase is an event fired here, and
an event the machine does not allow from the current phase raises (a defect, never a silent
jump). docs/plant.md draws the machine (:func:`mermaid`, checked against that page by the suite).

* ``discovery``: the plant waits until every endpoint of the run is matched (the estimator, the
  controller, the recorders);
* ``handshake``: it publishes step 0 every 0.5 s until the wrench stamped 0 arrives;
* ``running``: lockstep or realtime stepping;
* ``ending``: the run is over (completed, diverged, intruded, no controller, controller lost);
  the plant waits up to 1 s for the controller's last statuses;
* ``ended``: results written, the process exits with the run's code.
"""
from __future__ import annotations

from enum import Enum


class Phase(str, Enum):
    DISCOVERY = "discovery"
    HANDSHAKE = "handshake"
    RUNNING = "running"
    ENDING = "ending"
    ENDED = "ended"


class Event(str, Enum):
    MATCHED = "matched"              # every endpoint of the run matched
    ANSWERED = "answered"            # the wrench stamped 0 arrived
    END = "end"                      # completed, diverged, intruded, no controller, controller lost
    DRAINED = "drained"              # the controller's last statuses are in (or 1 s passed)
    INTERRUPTED = "interrupted"      # SIGINT / SIGTERM: results of the steps done, then exit


#: (from, event) -> to: every transition there is.
TRANSITIONS = {
    (Phase.DISCOVERY, Event.MATCHED): Phase.HANDSHAKE,
    (Phase.HANDSHAKE, Event.ANSWERED): Phase.RUNNING,
    (Phase.DISCOVERY, Event.END): Phase.ENDING,
    (Phase.HANDSHAKE, Event.END): Phase.ENDING,
    (Phase.RUNNING, Event.END): Phase.ENDING,
    (Phase.ENDING, Event.DRAINED): Phase.ENDED,
    (Phase.DISCOVERY, Event.INTERRUPTED): Phase.ENDED,
    (Phase.HANDSHAKE, Event.INTERRUPTED): Phase.ENDED,
    (Phase.RUNNING, Event.INTERRUPTED): Phase.ENDED,
    (Phase.ENDING, Event.INTERRUPTED): Phase.ENDED,
}


class TransitionError(RuntimeError):
    """An event the machine does not allow in the current phase."""


class PlantPhases:
    """The current phase and its history (phase, event) of one run."""

    def __init__(self):
        self.phase = Phase.DISCOVERY
        self.history: list[tuple[Phase, Event, Phase]] = []

    def fire(self, event: Event) -> Phase:
        """Take ``event``: the new phase; TransitionError if it is not allowed now."""
        to = TRANSITIONS.get((self.phase, event))
        if to is None:
            raise TransitionError(f"event {event.value} in phase {self.phase.value}: no such transition")
        self.history.append((self.phase, event, to))
        self.phase = to
        return to

    def can(self, event: Event) -> bool:
        return (self.phase, event) in TRANSITIONS

    @property
    def starting(self) -> bool:
        """Before the loop runs: discovery or handshake."""
        return self.phase in (Phase.DISCOVERY, Phase.HANDSHAKE)

    @property
    def takes_commands(self) -> bool:
        """A wrench may decide a step: the handshake's answer, or a running step's."""
        return self.phase in (Phase.HANDSHAKE, Phase.RUNNING)

    @property
    def over(self) -> bool:
        return self.phase in (Phase.ENDING, Phase.ENDED)


def mermaid() -> str:
    """The machine as a Mermaid state diagram (docs/plant.md holds this text, checked by the suite)."""
    lines = ["stateDiagram-v2", f"    [*] --> {Phase.DISCOVERY.value}"]
    for (a, event), b in TRANSITIONS.items():
        lines.append(f"    {a.value} --> {b.value}: {event.value}")
    lines.append(f"    {Phase.ENDED.value} --> [*]")
    return "\n".join(lines)
