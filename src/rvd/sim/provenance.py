"""Who commanded each step, and every call that changed the run (ROS-free; the plant keeps one).

rclpy's messages carry no sender, so the plant learns who commanded a step from what the run
says about itself (D70):

* the controller's **step status** of that stamp (``/rvd/controller/status`` with ``h``; its
  ``name`` is the node's): the controller that answered it;
* failing that (a controller that publishes no step status), the **graph**: the one node that
  publishes ``/rvd/wrench_cmd`` when the step was decided, or the one of them whose counters say
  it is active (a lifecycle publisher stays in the graph while inactive);
* else ``unknown``; and from the first step two different wrenches answered (a second source:
  the step statuses and the graph may both be an impostor's), ``unknown`` for every step.

A change of commander between two steps is a **hand-over** (step, time, from, to). Every
state-changing call the controllers and the estimator report (their ``state_calls`` counters:
``~/enable``, ``~/reset``, lifecycle transitions) and every lifecycle transition event the plant
hears while the loop runs is recorded with its step, and so is a new process of a peer's name (its
``instance``, ``host:pid``: a restart). A run with any of these is *altered*: it
never ends with a plain success (exit code 6, rvd.base.exitcodes.ALTERED).

A transition event carries no time of its own (rcl leaves its ``timestamp`` at 0), and a reliable
event published before the plant's reader matched can reach it by retransmission after the loop has
started. So an event of the start-up path (:data:`START_UP`, one step along it) is *late*, kept in
``lifecycle_json`` with ``"late": true`` and no change of the run, when its node answered the
handshake (its step status of stamp 0, or the graph naming it the one publisher of the first wrench
taken: it was active before the loop ran), was never heard restarted (a new process of its name) and
had not been heard leaving ``active`` by the event's step. Everything else is a change: a node that
became active during the run, whatever it answered since, and every event after a departure (D89).
Decided at the record on all the evidence heard: a status can arrive after the events.
"""
from __future__ import annotations

import json

import numpy as np

UNKNOWN, FROM_STATUS, FROM_GRAPH = 0, 1, 2
#: a lifecycle node's path from its creation to ``active`` (rcl publishes one event per step of it)
START_UP = ("unconfigured", "configuring", "inactive", "activating", "active")
NOBODY, UNKNOWN_NODE = -2, -1       # commanded_by of a step no wrench decided / of an unknown source


def intrusion_values(found) -> dict:
    """The status keys of a run's intrusions (``found``: (node, topic) pairs): how many, and who on which
    topic (the first 1000 characters); every node's guard and the plant's run use it."""
    found = list(found)
    return {"intrusions": len(found), "intruders": ", ".join(sorted({f"{n} on {t}" for n, t in found}))[:1000]}


def fqn(name: str) -> str:
    """A bare node name (a status's) as ``/name``, the graph's fully qualified form (a node in a
    namespace should name itself in full)."""
    return name if name.startswith("/") else "/" + name


class Provenance:
    """Per step: the commanding node's index in :attr:`names` (-1 unknown) and how it was learnt."""

    def __init__(self, steps: int, period_ns: int):
        self.K, self.T_ns = int(steps), int(period_ns)
        self.names: list[str] = []
        self.by_status = np.full(steps + 1, -1, dtype=np.int16)     # by stamp index
        self.by_graph = np.full(steps, -1, dtype=np.int16)          # by step, when it was decided
        self.peers: dict[str, dict] = {}                            # node -> its latest counters
        self._calls_seen: dict[str, int] = {}
        self.calls: list[dict] = []            # state-changing calls reported while the loop ran
        self.lifecycle: list[dict] = []        # transition events heard while the loop ran
        self._first_left: dict[str, int] = {}  # node -> the step it was first heard leaving active, while running
        self._restarted: set[str] = set()      # nodes heard restarted (a new process of the name) while running
        self._first_decided = -1               # the first step a wrench decided (the handshake's answer)
        self.other_source_statuses = 0         # a second node's step status for a stamp
        self.disputed_from = -1                # the first step two sources answered (-1: none)

    def index(self, name: str) -> int:
        """The node's index in :attr:`names`."""
        name = fqn(name)
        if name not in self.names:
            self.names.append(name)
        return self.names.index(name)

    # --- evidence -------------------------------------------------------------------------------
    def step_status(self, stamp_ns: int, name: str) -> None:
        """A controller's step status of ``stamp_ns`` (taken by the plant's run)."""
        i, rem = divmod(int(stamp_ns), self.T_ns)
        if rem or not 0 <= i <= self.K or not name:
            return
        j = self.index(name)
        if self.by_status[i] < 0:
            self.by_status[i] = j
        elif self.by_status[i] != j:
            self.other_source_statuses += 1

    def decided(self, k: int, publishers: list[str]) -> None:
        """Step k was decided by a wrench taken while ``publishers`` (one entry per endpoint) published
        /rvd/wrench_cmd: the one publisher, or the one of several distinct nodes whose counters say it
        is active; two endpoints of one name (an impostor, or a restart not yet gone), or one whose node
        the graph has not named yet (""), tell nothing."""
        if 0 <= k < self.K and self._first_decided < 0:
            self._first_decided = int(k)
        if not 0 <= k < self.K or not all(publishers):
            return                           # "": an endpoint the graph cannot name yet tells nothing
        names = [fqn(n) for n in publishers]
        if len(names) > 1 and len(set(names)) == len(names):
            names = [n for n in names if self.peers.get(n, {}).get("lifecycle_state") == "active"]
        if len(names) == 1:
            self.by_graph[k] = self.index(names[0])

    def dispute(self, k: int) -> None:
        """Two different wrenches answered step k: from k on, nobody's evidence is enough."""
        if 0 <= k and (self.disputed_from < 0 or k < self.disputed_from):
            self.disputed_from = int(k)

    def counters(self, name: str, values: dict, k: int, t_s: float, running: bool) -> None:
        """A peer's counters (a controller's, or the estimator's): its state-changing calls, and a
        new process of its name (``instance``: a restart, a new adaptive state), are noted."""
        name = fqn(name)
        before = self.peers.get(name)
        self.peers[name] = dict(values)
        try:
            n = int(values.get("state_calls", 0))
        except ValueError:
            return
        seen = self._calls_seen.get(name)
        self._calls_seen[name] = n
        if not running or before is None:
            return
        if values.get("instance", "") != before.get("instance", ""):
            self._restarted.add(name)                # a new process: its start-up is no late echo
            self.calls.append({"node": name, "calls": n, "last": f"restarted (process {values.get('instance', '?')}, "
                               f"was {before.get('instance', '?')})", "step": int(k), "t_s": float(t_s)})
        elif seen is not None and n > seen:
            self.calls.append({"node": name, "calls": n - seen, "last": str(values.get("last_state_call", "")),
                               "step": int(k), "t_s": float(t_s)})

    def transition(self, node: str, start: str, goal: str, k: int, t_s: float, running: bool) -> None:
        """A lifecycle transition event of ``node`` (heard on its ``~/transition_event``), recorded while the
        loop runs; whether it is a late echo of the start-up is decided at the record (:meth:`_mark_late`)."""
        if running:
            name = fqn(node)
            if start == "active":
                self._first_left.setdefault(name, int(k))
            self.lifecycle.append({"node": name, "from": start, "to": goal, "step": int(k), "t_s": float(t_s)})

    def _commanded_the_first_step(self, name: str) -> bool:
        """It answered the handshake (its step status of stamp 0, or the graph's one publisher of the first wrench
        taken): it was active before the loop ran."""
        if name not in self.names or self.disputed_from == 0:
            return False
        j = self.names.index(name)
        k0 = self._first_decided
        return bool(self.by_status[0] == j or (k0 >= 0 and self.by_graph[k0] == j))

    def _mark_late(self) -> None:
        """Each start-up event's ``late`` (module docstring): from a node that answered the handshake, was never
        restarted and had not left ``active`` by the event's step. Decided on all the evidence heard so far: a
        status can arrive after the events (its reader can match later)."""
        for e in self.lifecycle:
            name, k = e["node"], e["step"]
            late = (_along_start_up(e["from"], e["to"]) and name not in self._restarted
                    and self._first_left.get(name, k + 1) > k and self._commanded_the_first_step(name))
            if late:
                e["late"] = True
            else:
                e.pop("late", None)

    # --- the record -----------------------------------------------------------------------------
    def commanders(self, n: int, applied) -> tuple[np.ndarray, np.ndarray]:
        """(commanding node index per step, how it was learnt) for the first n steps; ``applied``:
        a bool per step, True where a wrench was taken (the others were nobody's)."""
        applied = np.asarray(applied, dtype=bool)[:n]
        status, graph = self.by_status[:n], self.by_graph[:n]
        by = np.where(status >= 0, status, np.where(graph >= 0, graph, UNKNOWN_NODE)).astype(np.int16)
        src = np.where(status >= 0, FROM_STATUS, np.where(graph >= 0, FROM_GRAPH, UNKNOWN)).astype(np.int8)
        if self.disputed_from >= 0:
            by[self.disputed_from:], src[self.disputed_from:] = UNKNOWN_NODE, UNKNOWN
        by[~applied], src[~applied] = NOBODY, UNKNOWN
        return by, src

    def handovers(self, by: np.ndarray) -> list[dict]:
        """Each change of commander between two steps someone commanded (unknown and nobody skipped)."""
        known = np.nonzero(by >= 0)[0]
        change = known[1:][by[known[1:]] != by[known[:-1]]]
        return [{"step": int(k), "t_s": int(k) * self.T_ns / 1e9, "from": self.names[by[known[known < k][-1]]],
                 "to": self.names[by[k]]} for k in change]

    def status_values(self, n: int, applied) -> dict:
        """For the plant's status: the commander of the latest step, hand-overs and alterations so far."""
        by, _ = self.commanders(n, applied)
        known = by[by >= 0]
        altered = self.altered(by)
        out = {"commanded_by": self.names[known[-1]] if known.size else "", "handovers": len(self.handovers(by))}
        if altered:
            out["altered"] = "; ".join(altered)
        return out

    def shares(self, by: np.ndarray) -> list[dict]:
        n = max(len(by), 1)
        out = []
        for j, name in enumerate(self.names):    # every node heard, in index order (commanded_by)
            steps = np.nonzero(by == j)[0]
            entry = {"node": name, "steps": int(steps.size), "share": steps.size / n}
            if steps.size:
                entry.update(first_step=int(steps[0]), last_step=int(steps[-1]))
            out.append(entry)
        for j, label in ((UNKNOWN_NODE, "unknown"), (NOBODY, "none (no wrench taken)")):
            count = int(np.sum(by == j))
            if count:
                out.append({"node": label, "steps": count, "share": count / n})
        return out

    def altered(self, by: np.ndarray) -> list[str]:
        """Why the run is no plain success: hand-overs, state-changing calls, lifecycle transitions."""
        self._mark_late()
        why = [f"hand-over at step {h['step']} (t = {h['t_s']:g} s): {h['from']} -> {h['to']}"
               for h in self.handovers(by)]
        why += [f"{c['node']}: {c['last'] or 'a state-changing call'} (step {c['step']})" for c in self.calls]
        why += [f"{e['node']}: {e['from']} -> {e['to']} (step {e['step']})" for e in self.lifecycle
                if not e.get("late")]
        return why

    def results(self, n: int, applied) -> dict:
        by, src = self.commanders(n, applied)
        self._mark_late()
        return {"commanded_by": by, "commanded_by_source": src, "controllers_json": json.dumps(self.shares(by)),
                "handovers_json": json.dumps(self.handovers(by)), "state_calls_json": json.dumps(self.calls),
                "lifecycle_json": json.dumps(self.lifecycle), "peers_by_node_json": json.dumps(self.peers),
                "altered_json": json.dumps(self.altered(by)), "other_source_statuses": self.other_source_statuses,
                "disputed_from_step": self.disputed_from}


def _along_start_up(start: str, goal: str) -> bool:
    """One step along :data:`START_UP` (``inactive -> activating``, ...)."""
    return start in START_UP[:-1] and goal == START_UP[START_UP.index(start) + 1]
