"""Who commanded each step (rvd.sim.provenance), ROS-free: the evidence and the record it gives.

The DDS side (a real hand-over, a real impostor, real service callers) is in test_ros_swap and
test_ros_authority; here each rule of the record is checked on its own, including the cases where
it cannot tell (unknown) and where nobody commanded (no wrench taken).
"""
from __future__ import annotations

import json

import numpy as np

from rvd.sim.provenance import FROM_GRAPH, FROM_STATUS, NOBODY, UNKNOWN, UNKNOWN_NODE, Provenance

T_NS = 100_000_000


def test_step_status_names_the_commander_and_a_change_is_a_handover():
    p = Provenance(10, T_NS)
    for k in range(10):
        p.step_status(k * T_NS, "a" if k < 6 else "/b")
    by, src = p.commanders(10, np.ones(10, bool))
    assert list(by) == [0] * 6 + [1] * 4 and set(src) == {FROM_STATUS}
    assert p.handovers(by) == [{"step": 6, "t_s": 0.6, "from": "/a", "to": "/b"}]
    shares = p.shares(by)
    assert [(s["node"], s["steps"], s["first_step"], s["last_step"]) for s in shares] == [
        ("/a", 6, 0, 5), ("/b", 4, 6, 9)]
    assert any("hand-over at step 6" in w for w in p.altered(by))


def test_the_graph_is_second_evidence_and_several_publishers_are_unknown():
    p = Provenance(4, T_NS)
    p.decided(0, ["/pd"])                          # one publisher: it
    p.decided(1, ["/pd", "/rogue"])                # two, nobody says it is active: cannot tell
    p.counters("/pd", {"lifecycle_state": "active"}, 2, 0.2, True)
    p.counters("/rogue", {"lifecycle_state": "inactive"}, 2, 0.2, True)
    p.decided(2, ["/pd", "/rogue"])                # two, one active: the active one
    applied = np.array([True, True, True, False])  # step 3: no wrench taken (watchdog)
    by, src = p.commanders(4, applied)
    assert list(by) == [0, UNKNOWN_NODE, 0, NOBODY]
    assert list(src) == [FROM_GRAPH, UNKNOWN, FROM_GRAPH, UNKNOWN]
    labels = {s["node"]: s["steps"] for s in p.shares(by)}
    assert labels == {"/pd": 2, "unknown": 1, "none (no wrench taken)": 1}   # only commanders are indexed
    assert sum(labels.values()) == 4
    assert p.handovers(by) == [] and p.altered(by) == []


def test_a_status_from_a_second_node_for_an_answered_stamp_is_counted_never_taken():
    p = Provenance(3, T_NS)
    p.step_status(T_NS, "/a")
    p.step_status(T_NS, "/impostor")
    p.step_status(T_NS + 1, "/a")                  # not a step's stamp: ignored
    assert p.other_source_statuses == 1 and p.by_status[1] == 0


def test_state_changing_calls_while_running_alter_the_run_and_start_up_does_not():
    p = Provenance(5, T_NS)
    p.counters("adaptive_controller", {"state_calls": "2", "last_state_call": "activate"}, 0, 0.0, False)
    p.counters("adaptive_controller", {"state_calls": "2"}, 1, 0.1, True)      # none new
    assert p.calls == []
    p.counters("adaptive_controller", {"state_calls": "3", "last_state_call": "reset at t = 0.3 s"}, 3, 0.3, True)
    p.transition("adaptive_controller", "active", "deactivating", 4, 0.4, True)
    p.transition("adaptive_controller", "inactive", "activating", 0, 0.0, False)  # before the loop: not kept
    by, _ = p.commanders(5, np.zeros(5, bool))
    why = p.altered(by)
    assert why == ["/adaptive_controller: reset at t = 0.3 s (step 3)",
                   "/adaptive_controller: active -> deactivating (step 4)"]
    r = p.results(5, np.zeros(5, bool))
    assert json.loads(r["altered_json"]) == why
    assert json.loads(r["peers_by_node_json"])["/adaptive_controller"]["state_calls"] == "3"


def test_two_endpoints_of_one_name_tell_nothing_and_a_conflict_disputes_every_later_step():
    p = Provenance(6, T_NS)
    p.decided(0, ["/adaptive_controller"])
    p.decided(1, ["/adaptive_controller", "/adaptive_controller"])    # an impostor of its name, or a restart
    for k in range(6):
        p.step_status(k * T_NS, "adaptive_controller")             # the statuses claim every step
    p.dispute(3)                                                    # two different wrenches for step 3
    p.dispute(4)                                                    # a later one changes nothing
    by, src = p.commanders(6, np.ones(6, bool))
    assert list(by[:3]) == [0, 0, 0] and list(by[3:]) == [UNKNOWN_NODE] * 3 and set(src[3:]) == {UNKNOWN}
    assert p.by_graph[1] == -1
    assert p.results(6, np.ones(6, bool))["disputed_from_step"] == 3


def test_a_new_process_of_a_peers_name_is_a_restart_and_alters_the_run():
    p = Provenance(5, T_NS)
    p.counters("adaptive_controller", {"state_calls": "2", "instance": "bench:100"}, 1, 0.1, True)
    p.counters("adaptive_controller", {"state_calls": "2", "instance": "bench:100"}, 2, 0.2, True)
    assert p.calls == []
    p.counters("adaptive_controller", {"state_calls": "2", "instance": "bench:200"}, 3, 0.3, True)
    assert [c["last"] for c in p.calls] == ["restarted (process bench:200, was bench:100)"]
    assert p.altered(p.commanders(5, np.zeros(5, bool))[0])


def test_an_endpoint_the_graph_cannot_name_yet_tells_no_steps_commander():
    """During discovery the graph may show a publisher before its node's name (the guard records it as ""):
    such a step is unknown, never credited to a placeholder name, and no hand-over follows from it."""
    p = Provenance(4, 100_000_000)
    p.decided(0, [""])
    p.decided(1, ["/pd_controller", ""])
    p.decided(2, ["/pd_controller"])
    p.decided(3, ["/pd_controller"])
    by, src = p.commanders(4, np.ones(4, bool))
    assert list(by[:2]) == [UNKNOWN_NODE, UNKNOWN_NODE] and list(src[:2]) == [UNKNOWN, UNKNOWN]
    assert [p.names[j] for j in by[2:]] == ["/pd_controller"] * 2
    assert p.handovers(by) == [] and p.names == ["/pd_controller"]


def test_late_start_up_events_of_a_node_heard_active_are_kept_and_alter_nothing():
    """A run seen in a campaign: the controller's start-up events (published before the loop) reached the
    plant by retransmission at step 17, after 17 step statuses of its own; they are late, no change (D89).
    Leaving active, and every event after it, is a change; so is a start-up path of a node that did not answer the
    handshake."""
    p = Provenance(40, T_NS)
    for k in range(17):
        p.step_status(k * T_NS, "adaptive_controller")
    for a, b in (("unconfigured", "configuring"), ("configuring", "inactive"), ("inactive", "activating"),
                 ("activating", "active")):
        p.transition("adaptive_controller", a, b, 17, 1.7, True)
    p.transition("other_controller", "inactive", "activating", 18, 1.8, True)     # never heard active
    by, _ = p.commanders(40, np.zeros(40, bool))
    assert p.altered(by) == ["/other_controller: inactive -> activating (step 18)"]
    events = json.loads(p.results(40, np.zeros(40, bool))["lifecycle_json"])
    assert [e.get("late", False) for e in events] == [True] * 4 + [False]
    for a, b, k in (("active", "deactivating", 20), ("deactivating", "inactive", 20), ("inactive", "activating", 30),
                    ("activating", "active", 30)):
        p.transition("adaptive_controller", a, b, k, k / 10, True)
    assert p.altered(by)[1:] == ["/adaptive_controller: active -> deactivating (step 20)",
                                 "/adaptive_controller: deactivating -> inactive (step 20)",
                                 "/adaptive_controller: inactive -> activating (step 30)",
                                 "/adaptive_controller: activating -> active (step 30)"]
    p.step_status(19 * T_NS, "adaptive_controller")         # a status sent before it left: proves nothing
    p.counters("adaptive_controller", {"lifecycle_state": "active"}, 31, 3.1, True)   # nor counters, after it left
    p.transition("adaptive_controller", "inactive", "activating", 32, 3.2, True)
    assert len(p.altered(by)) == 6
    p.step_status(33 * T_NS, "adaptive_controller")         # active again, answering a later stamp:
    p.transition("adaptive_controller", "inactive", "activating", 34, 3.4, True)      # after a departure, a change
    assert len(p.altered(by)) == 7


def test_a_restarted_node_s_start_up_is_a_change_never_a_late_echo():
    """The same name, a new process (its counters' instance): its start-up events during the loop alter the run,
    though the old process was heard active (D89)."""
    p = Provenance(40, T_NS)
    p.counters("adaptive_controller", {"state_calls": "2", "instance": "bench:100", "lifecycle_state": "active"},
               0, 0.0, True)
    p.step_status(0, "adaptive_controller")
    p.counters("adaptive_controller", {"state_calls": "2", "instance": "bench:200", "lifecycle_state": "active"},
               10, 1.0, True)
    p.transition("adaptive_controller", "inactive", "activating", 11, 1.1, True)
    by, _ = p.commanders(40, np.zeros(40, bool))
    assert p.altered(by)[-1] == "/adaptive_controller: inactive -> activating (step 11)"
    assert not json.loads(p.results(40, np.zeros(40, bool))["lifecycle_json"])[0].get("late")


def test_steps_its_wrench_decided_prove_a_node_active_before_any_status():
    """A 10-step campaign run: the plant's status reader matched after the loop's topics, so no step status or
    counters came before the controller's start-up events (step 7); the graph named it the one publisher of the
    wrenches of steps 0-6, which its lifecycle publisher sends only when active: it answered the handshake, the
    events are late (D89). After a departure nothing is."""
    p = Provenance(10, T_NS)
    for k in range(7):
        p.decided(k, ["adaptive_controller"])
    for a, b in (("configuring", "inactive"), ("inactive", "activating"), ("activating", "active")):
        p.transition("adaptive_controller", a, b, 7, 0.7, True)
    p.transition("other_controller", "inactive", "activating", 7, 0.7, True)       # decided nothing
    by, _ = p.commanders(10, np.ones(10, bool))
    assert p.altered(by) == ["/other_controller: inactive -> activating (step 7)"]
    p.transition("adaptive_controller", "active", "deactivating", 8, 0.8, True)
    p.decided(8, ["adaptive_controller"])           # the graph's last look: after the departure it proves nothing
    p.transition("adaptive_controller", "inactive", "activating", 9, 0.9, True)
    assert p.altered(by)[-2:] == ["/adaptive_controller: active -> deactivating (step 8)",
                                  "/adaptive_controller: inactive -> activating (step 9)"]


def test_evidence_heard_after_the_start_up_events_makes_them_late_at_the_record():
    """A campaign run: the four start-up events heard at step 1, the step status of stamp 0 only after them (both
    retransmitted once the readers matched). At the record the events are late: the node commanded step 0, before
    step 1, and never left active (D89). A node that left active before its events, or commanded nothing
    before them, stays a change."""
    p = Provenance(10, T_NS)
    for a, b in (("unconfigured", "configuring"), ("configuring", "inactive"), ("inactive", "activating"),
                 ("activating", "active")):
        p.transition("adaptive_controller", a, b, 1, 0.1, True)
    by, _ = p.commanders(10, np.ones(10, bool))
    assert len(p.altered(by)) == 4                          # nothing says yet that it was active before step 1
    p.step_status(0, "adaptive_controller")
    p.step_status(T_NS, "adaptive_controller")
    by, _ = p.commanders(10, np.ones(10, bool))
    assert p.altered(by) == []
    assert all(e["late"] for e in json.loads(p.results(10, np.ones(10, bool))["lifecycle_json"]))
    p.transition("adaptive_controller", "active", "deactivating", 5, 0.5, True)
    p.transition("adaptive_controller", "inactive", "activating", 6, 0.6, True)    # after leaving: a change
    p.transition("other", "inactive", "activating", 2, 0.2, True)
    p.step_status(2 * T_NS, "other")                                   # commanded step 2 after it, not before
    by, _ = p.commanders(10, np.ones(10, bool))
    assert [w.split(" (")[0] for w in p.altered(by) if not w.startswith("hand-over")] == [
        "/adaptive_controller: active -> deactivating", "/adaptive_controller: inactive -> activating",
        "/other: inactive -> activating"]


def test_a_controller_activated_during_the_run_is_a_change_whatever_it_answered():
    """Only a node that answered the handshake (stamp 0) was active before the loop: a controller activated at step
    20 with a command lag answers stamp 18 (its status, heard before or after its events), and one whose events
    come a step after its first answer: both are changes (D89), beside the hand-over."""
    p = Provenance(40, T_NS)
    for k in range(16):
        p.step_status(k * T_NS, "a")
    p.transition("b", "inactive", "activating", 20, 2.0, True)
    p.transition("b", "activating", "active", 20, 2.0, True)
    p.step_status(18 * T_NS, "b")
    p.step_status(20 * T_NS, "c")
    p.transition("c", "inactive", "activating", 21, 2.1, True)
    by, _ = p.commanders(40, np.ones(40, bool))
    assert [w for w in p.altered(by) if not w.startswith("hand-over")] == [
        "/b: inactive -> activating (step 20)", "/b: activating -> active (step 20)",
        "/c: inactive -> activating (step 21)"]


def test_a_restart_heard_after_its_start_up_events_is_still_a_change():
    """The new process's start-up events come before its first counters (a lifecycle publisher): heard at step 10,
    the new instance at step 12. None of them is late (D89), and the restart is a call of its own."""
    p = Provenance(40, T_NS)
    p.counters("adaptive_controller", {"state_calls": "2", "instance": "bench:100"}, 0, 0.0, True)
    p.step_status(0, "adaptive_controller")
    for a, b in (("unconfigured", "configuring"), ("configuring", "inactive"), ("inactive", "activating"),
                 ("activating", "active")):
        p.transition("adaptive_controller", a, b, 10, 1.0, True)
    by, _ = p.commanders(40, np.ones(40, bool))
    assert p.altered(by) == []                          # so far: echoes of the start-up
    p.counters("adaptive_controller", {"state_calls": "2", "instance": "bench:200"}, 12, 1.2, True)
    altered = p.altered(by)
    assert len(altered) == 5 and "restarted (process bench:200" in altered[0], altered
    assert not any(e.get("late") for e in json.loads(p.results(40, np.ones(40, bool))["lifecycle_json"]))


def test_no_evidence_after_a_dispute_from_the_first_step():
    """Two different wrenches for step 0: nobody's evidence is enough from there (commanders), nor for lateness."""
    p = Provenance(10, T_NS)
    p.step_status(0, "adaptive_controller")
    p.decided(0, ["adaptive_controller"])
    p.dispute(0)
    p.transition("adaptive_controller", "inactive", "activating", 3, 0.3, True)
    by, _ = p.commanders(10, np.ones(10, bool))
    assert p.altered(by) == ["/adaptive_controller: inactive -> activating (step 3)"]
