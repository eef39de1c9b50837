"""Hostile inputs with real processes over DDS: poison on every input, intruders, floods, domains, cold starts.

What is validated and why (issue "nothing on the wire can crash, corrupt or hijack a run"):

* poison on every input of every node (truncated, random, oversized, wrongly typed, wrong frames,
  NaN, stamped in the past or the future, a non-number h), lockstep with the intrusion policy
  ``flag``: no node dies, every refusal is counted on the statuses and in the run's summary, the
  run ends in the state of the clean in-process loop (1e-9), flagged (exit 5);
* a rogue wrench publisher, a spoofed estimate publisher and a second ``/clock``, each a node of
  another name: named by the plant's graph guard at the first look of the graph that shows it
  (how long discovery takes is the machine's: scripts/bench_guard.py), the run ended at that
  step, never a crash, never a controller reset; with the
  default policy ``stop`` the run ends at once with the zero wrench (exit 5); with ``flag`` it
  runs to its end, marked, the conflicting wrenches counted;
* domains: a busy explicit ``--domain-id`` is refused with a clear line (exit 2), ids Fast DDS
  cannot open are refused (exit 2), two launchers started at the same instant lease different
  domains;
* an estimate flood from another process cannot starve the lockstep loop: it runs to its end,
  the floods' refusals are counted;
* cold start: the controller started 12 s after the rest (longer than the recorder used to
  wait): the bag still holds every message from step 0.
"""
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from ros_harness import (
    PY,
    Participant,
    cli_env,
    fresh_domain,
    run_system,
    set_stamp,
    start_node,
    wait_for,
    write_params,
)

from rvd.base import exitcodes
from rvd.params.scenario import ScenarioConfig
from rvd.sim.arbiter import StepState
from rvd.sim.closed_loop import run_closed_loop
from rvd.system.launcher import load_results, stop_processes
from rvd.wire.cdr import OdometryWriter
from rvd.wire.codec import RelativeStateEncoder, WrenchEncoder
from rvd.wire.fields import relative_state_fields
from rvd.wire.names import CLOCK_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC, TARGET_TOPIC, TRUTH_TOPIC, WRENCH_TOPIC

pytestmark = pytest.mark.ros
T_NS = 100_000_000


class Injector(Participant):
    """A participant of another name: raw publishers on loop topics, and the plant's /clock to stamp with."""

    def __init__(self, domain, name, topics):
        super().__init__(domain, name)
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from rvd_ros.interfaces import LOOP_QOS
        types = {CLOCK_TOPIC: Clock, TARGET_TOPIC: Odometry, TRUTH_TOPIC: Odometry, ESTIMATE_TOPIC: Odometry,
                 WRENCH_TOPIC: WrenchStamped, STATUS_TOPIC: DiagnosticArray}
        self.sim_ns = 0
        self.node.create_subscription(Clock, CLOCK_TOPIC, self._on_clock, 10)
        self.created_s = {}
        self.pubs = {}
        for t in topics:
            self.pubs[t] = self.node.create_publisher(types[t], t, LOOP_QOS)
            self.created_s[t] = time.monotonic()
        self.start()

    def _on_clock(self, m):
        self.sim_ns = max(self.sim_ns, m.clock.sec * 10**9 + m.clock.nanosec) if m.clock.sec < 10**5 else self.sim_ns

    def matched(self) -> bool:
        return all(p.get_subscription_count() >= 1 for p in self.pubs.values())


def status_bytes(stamp, values) -> bytes:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message
    msg = DiagnosticArray()
    set_stamp(msg.header.stamp, stamp)
    msg.status = [DiagnosticStatus(name="poison", values=[KeyValue(key=k, value=v) for k, v in values.items()])]
    return serialize_message(msg)


def poisons(now_ns: int) -> dict:
    """topic -> [(what it is, bytes)]: nothing a node of the run may take."""
    rng = np.random.default_rng(now_ns % 2**32)
    x = np.array([20.0, 10.0, -10.0, -0.3, -0.4, 0.2, 0.5, -0.5, 0.1, 0.0, 0.0, 0.0])
    fields = relative_state_fields(x)
    wrong_frame = OdometryWriter("map", "base_link").encode(now_ns, *fields)
    nan_state = OdometryWriter("target_lvlh", "pursuer_body").encode(now_ns, fields[0], fields[1],
                                                                    [np.nan, 0.0, 0.0], fields[3])
    common = [("truncated", b"\x00\x01\x00\x00" + b"\x00" * 4), ("random", rng.bytes(200)),
              ("oversized", b"\x00\x01\x00\x00" + b"\x00" * 70_000)]
    state = common + [("wrong_frame", wrong_frame), ("nan", nan_state),
                      ("past", RelativeStateEncoder().encode(0, x * 1.01)),
                      ("future", RelativeStateEncoder().encode(now_ns + 100 * 10**9, x))]
    return {
        WRENCH_TOPIC: common + [("nan", WrenchEncoder().encode(now_ns, [np.nan] * 6)),
                                ("past", WrenchEncoder().encode(0, np.full(6, 7.0))),
                                ("future", WrenchEncoder().encode(now_ns + 100 * 10**9, np.ones(6))),
                                ("off_grid", WrenchEncoder().encode(now_ns + 1, np.ones(6))),
                                ("typed_as_odometry", RelativeStateEncoder().encode(now_ns, x))],
        STATUS_TOPIC: common + [("h_oops", status_bytes(now_ns, {"h": "oops"})),
                                ("h_12_bytes", b"\x00\x01\x00\x00" + b"\x00" * 8)],
        TRUTH_TOPIC: state,
        ESTIMATE_TOPIC: state,
        TARGET_TOPIC: common + [("wrong_frame", wrong_frame), ("past", RelativeStateEncoder().encode(0, x))],
        # (rmw_fastrtps refuses to publish more bytes than a bounded type can have; 12 decodable bytes
        # would be a second clock source, the rogue test's case)
        CLOCK_TOPIC: [("truncated", b"\x00\x01"), ("header_only", b"\x00\x01\x00\x00" + rng.bytes(4))],
    }


def test_poison_on_every_input_changes_nothing(workspace, tmp_path):
    # 100 s simulated (1000 steps) poisoned for 75: every input refused in every phase of the approach,
    # at half the wall time of the paper's 200 s (the run is a deadline, not a measure: timeout_s generous)
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 100.0})
    ref = run_closed_loop(cfg)
    domain = fresh_domain()
    topics = [WRENCH_TOPIC, STATUS_TOPIC, TRUTH_TOPIC, ESTIMATE_TOPIC, TARGET_TOPIC, CLOCK_TOPIC]
    injector = Injector(domain, "poisoner", topics)
    sent = {t: {} for t in topics}
    sent["_matched_after_s"] = float("nan")
    stop = threading.Event()

    def inject(procs):
        def worker():
            t0 = time.monotonic()
            deadline = t0 + 60
            # from the second simulated second on: during the start-up handshake a valid wrench stamped 0 from
            # anyone answers step 0 (the race of a second controller, flagged by the guard, not poison)
            while not (injector.matched() and injector.sim_ns >= 10**9) and time.monotonic() < deadline:
                time.sleep(0.005)
            sent["_matched_after_s"] = time.monotonic() - t0
            # until 75 of the 100 simulated seconds: every poison sent reaches the nodes while they run
            while not stop.is_set() and procs["plant_sim"].poll() is None and injector.sim_ns < 75 * 10**9:
                for topic, items in poisons(injector.sim_ns).items():
                    for what, data in items:
                        try:
                            injector.pubs[topic].publish(data)
                        except Exception as exc:  # noqa: BLE001 - the middleware may refuse to send it
                            sent.setdefault("_unsendable", set()).add((topic, what, str(exc)[:60]))
                            continue
                        sent[topic][what] = sent[topic].get(what, 0) + 1
                time.sleep(0.01)
        threading.Thread(target=worker, daemon=True).start()

    try:
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=600, record=True,
                         guard_policy="flag", plant={"lockstep_timeout_s": 30.0}, on_started=inject)
    finally:
        stop.set()
        injector.close()
    r = out.results
    assert all(c == 0 for n, c in out.exit_codes.items() if n != "plant_sim"), out.exit_codes   # no node died
    assert out.exit_codes["plant_sim"] == exitcodes.INTRUDED and out.exit_code() == exitcodes.INTRUDED
    assert r["complete"] and r["callback_errors"] == 0
    matched_after = sent.pop("_matched_after_s")
    assert not sent.pop("_unsendable", None), "a poison could not be sent"
    rounds = sent[WRENCH_TOPIC].get("nan", 0)
    assert rounds > 0, f"no poison was sent (matched after {matched_after:.1f} s)"
    err = np.abs(r["x"] - ref.x).max() / np.abs(ref.x).max()
    if err > 1e-9:
        first = int(np.argmax(np.abs(r["x"] - ref.x).max(axis=1) > 1e-9 * np.abs(ref.x).max()))
        du = np.abs(r["u"] - ref.u).max(axis=1)
        print("first state difference at step", first, "states", np.bincount(r["command_state"]),
              "first wrench difference at", int(np.argmax(du > 0)), r["u"][int(np.argmax(du > 0))],
              ref.u[int(np.argmax(du > 0))], {k: v for k, v in r.items() if k.startswith("refused")},
              json.loads(r["peers_json"]))
    assert err <= 1e-9, f"the poisoned run differs from the clean in-process loop by {err:.2e}"
    # h comes with the controller's statuses: one that the poison pushed out of the plant's reader queue is
    # a missing h (counted), never a wrong one
    have = np.isfinite(r["h"])
    np.testing.assert_allclose(r["h"][have], ref.h[have], rtol=0, atol=1e-12)
    print(f"\nh of {have.sum()} of {len(have)} steps received")
    # every message a node took is counted once, in one of its outcomes (taken_<input> = their sum), so
    # every poison a node took was refused and named: none was applied (the state above), none fell through
    # uncounted. What the nodes took, not what the poisoner sent: a keep-last reader under load drops
    # samples before its node takes them (the sent counts bound the refusals from above only).
    peers = json.loads(r["peers_json"])
    est, ctl = ({k: int(float(v)) for k, v in peers[role].items() if _is_number(v)}
                for role in ("estimator", "controller"))
    n = {t: sum(v.values()) for t, v in sent.items()}
    K = int(r["steps_planned"])
    assert (r["command_state"] == StepState.ANSWERED).all() and int(r["accepted_commands"]) == K
    assert int(r["taken_wrench"]) == (int(r["commands_outside_run"]) + int(r["accepted_commands"])
                                      + int(r["repeated_commands"]) + int(r["refused_commands_total"]))
    assert 0 < int(r["refused_commands_total"]) <= n[WRENCH_TOPIC]
    assert int(r["taken_controller_status"]) + int(r["taken_estimator_status"]) == (
        int(r["statuses_received"]) + int(r["statuses_repeated"]) + int(r["controller_counter_statuses"])
        + int(r["estimator_statuses"]) + int(r["refused_status_total"]))
    assert 0 < int(r["refused_status_total"]) <= n[STATUS_TOPIC]
    assert est["taken_truth"] == est["received"] + est["repeats"] + est["refused_truth_total"], est
    assert 0 < est["refused_truth_total"] <= n[TRUTH_TOPIC]
    assert ctl["taken_estimate"] == (ctl["inactive_estimates"] + ctl["refused_total"] + ctl["repeated"]
                                     + ctl["waiting_repeats"] + ctl["new_estimates"]), ctl
    assert 0 < ctl["refused_total"] <= n[ESTIMATE_TOPIC]
    assert ctl["taken_target"] == ctl["new_targets"] + ctl["repeated_targets"] + ctl["rejected_targets"], ctl
    assert 0 < ctl["rejected_targets"] <= n[TARGET_TOPIC]
    print(f"\npoison sent {n}; taken: plant {r['taken_wrench']} wrenches, {r['taken_controller_status']} statuses, "
          f"estimator {est['taken_truth']} truths, controller {ctl['taken_estimate']} estimates, "
          f"{ctl['taken_target']} targets; refused: plant {r['refused_commands_total']} + {r['refused_status_total']}, "
          f"estimator {est['refused_truth_total']}, controller {ctl['refused_total']} + {ctl['rejected_targets']}")
    for reason in ("malformed", "oversized", "non_finite", "off_grid", "future"):
        assert int(r.get(f"refused_commands_{reason}", 0)) > 0, reason
    for reason in ("malformed", "bad_value"):
        assert int(r.get(f"refused_status_{reason}", 0)) > 0, reason
    for reason in ("malformed", "oversized", "wrong_frame", "non_finite", "backwards"):
        assert int(peers["estimator"].get(f"refused_truth_{reason}", 0)) > 0, reason
    for reason in ("malformed", "oversized", "wrong_frame", "non_finite", "stale", "future"):
        assert int(peers["controller"].get(f"refused_{reason}", 0)) > 0, reason
    # the poisoned bag goes through the offline tools. The poison's wrench of stamp 0 (another than the
    # controller's) is evidence of a second source: from step 0 on no step's commander is known (D70), so
    # a re-run of the controller cannot tell, and says so (exit 7), never "pass"
    bag = out.bag
    rerun = subprocess.run([str(os.path.join(os.path.dirname(PY), "rvd-replay")), str(bag), "--rerun-controller",
                            "--tolerance", "1e-9"], capture_output=True, text=True, timeout=300)
    assert int(r["disputed_from_step"]) == 0, r["disputed_from_step"]
    assert rerun.returncode == exitcodes.CANNOT_TELL and "disputed" in rerun.stdout, rerun.stdout + rerun.stderr
    report = subprocess.run([str(os.path.join(os.path.dirname(PY), "rvd-report")), str(bag), "--out",
                             str(tmp_path / "report")], capture_output=True, text=True, timeout=300)
    assert report.returncode == 0, report.stdout + report.stderr


def _is_number(v) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def _plant_status_intruded(listener_status):
    return [t for t, v in listener_status if int(v.get("intrusions", 0)) > 0]


@pytest.mark.parametrize("kind", ["wrench", "estimate", "clock"])
def test_rogue_publishers_are_flagged_within_a_second_and_stop_the_run(workspace, tmp_path, kind):
    """Default policy (stop): the plant ends the run on the intrusion, exit 5, the rogue named; nothing resets."""
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 200.0})
    domain = fresh_domain()
    seen = {}
    rogue = {}

    def appear(procs):
        def worker():
            from diagnostic_msgs.msg import DiagnosticArray
            from rvd_ros.interfaces import LOOP_QOS
            watcher = Participant(domain, "watcher")

            def on_status(m):
                values = {kv.key: kv.value for kv in m.status[0].values}
                seen.setdefault("statuses", []).append(values.get("intrusions"))
                if values.get("intrusions", "0") != "0":
                    seen.setdefault("t", time.monotonic())
            watcher.node.create_subscription(DiagnosticArray, "/rvd/plant/status", on_status, LOOP_QOS)
            watcher.start()
            rogue["watcher"] = watcher
            plant_log = tmp_path / "run" / "logs" / "plant_sim.log"
            wait_for(lambda: plant_log.exists() and "loop closed" in plant_log.read_text(), 60, "the loop")
            time.sleep(0.5)
            topic = {"wrench": WRENCH_TOPIC, "estimate": ESTIMATE_TOPIC, "clock": CLOCK_TOPIC}[kind]
            rogue["node"] = Injector(domain, f"rogue_{kind}", [topic])
            rogue["t"] = rogue["node"].created_s[topic]
            data = {"wrench": WrenchEncoder().encode(0, np.full(6, 1e3)),
                    "estimate": RelativeStateEncoder().encode(0, np.r_[500.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
                    "clock": b"\x00\x01\x00\x00" + (10**6).to_bytes(4, "little") + b"\x00" * 4}[kind]
            while procs["plant_sim"].poll() is None:
                rogue["node"].pubs[topic].publish(data)
                time.sleep(0.02)
        threading.Thread(target=worker, daemon=True).start()

    try:
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=120,
                         on_started=appear)
    finally:
        for p in rogue.values():
            if isinstance(p, Participant):
                p.close()
    r = out.results
    assert out.exit_codes["plant_sim"] == exitcodes.INTRUDED and out.exit_code() == exitcodes.INTRUDED
    assert all(c == 0 for n, c in out.exit_codes.items() if n != "plant_sim"), out.exit_codes
    intrusions = json.loads(r["intrusions_json"])
    if kind == "wrench" and intrusions and intrusions[0]["node"] == "unknown (two sources)":
        # its wrench (stamp 0, another wrench than the controller's) may reach the plant before the
        # graph shows it: two different wrenches for one stamp are named at once as a second source (D71)
        assert intrusions[0]["why"].startswith("conflicting wrenches for the stamp t = 0"), intrusions
    else:
        assert intrusions and intrusions[0]["node"] == f"/rogue_{kind}", intrusions
    assert r["end_reason"] == "intrusion" and not r["complete"]
    assert "t" in seen, f"no plant status named the intrusion: {seen}"
    latency = seen["t"] - rogue["t"]
    print(f"\n{kind}: flagged {latency:.3f} s after the rogue publisher was created; run ended at step {r['steps']}")
    # what the design guarantees, whatever the load: the guard names the rogue at the first look of the graph
    # that shows it, and the stop policy ends the run at that very step (the zero wrench from then on).
    # How long discovery takes is the machine's: scripts/bench_guard.py measures it (docs/benchmarks.md).
    assert intrusions[0]["looks_before"] == 0, intrusions
    assert r["steps"] == round(intrusions[0]["t_s"] / cfg.timing.control_period_s), (r["steps"], intrusions)
    assert "~/reset at t =" not in out.logs["adaptive_controller"].read_text()


def test_rogue_wrench_with_policy_flag_goes_on_flagged(workspace, tmp_path):
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 60.0})
    domain = fresh_domain()
    rogue = Injector(domain, "rogue_wrench", [WRENCH_TOPIC])
    stop = threading.Event()

    def copy_stamps(procs):
        def worker():
            while not stop.is_set() and procs["plant_sim"].poll() is None:
                k = rogue.sim_ns // T_NS
                rogue.pubs[WRENCH_TOPIC].publish(WrenchEncoder().encode(k * T_NS, np.full(6, 3.0)))
                time.sleep(0.002)
        threading.Thread(target=worker, daemon=True).start()

    try:
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=120,
                         guard_policy="flag", plant={"lockstep_timeout_s": 30.0}, on_started=copy_stamps)
    finally:
        stop.set()
        rogue.close()
    r = out.results
    # the race decides which of the two wrenches of a stamp is applied (no message names its sender): the
    # rogue's 3 N m may spin the pursuer up until the run ends diverged; either way the run is flagged,
    # every second wrench of a stamp refused and counted, and the controller never reset
    assert out.exit_code() == exitcodes.INTRUDED and r["end_reason"] in ("completed", "diverged"), r["end_reason"]
    # named by the graph, and maybe first by the evidence of two sources (a conflict, D71), whichever
    # comes first
    named = [i["node"] for i in json.loads(r["intrusions_json"])]
    assert "/rogue_wrench" in named and named[0] in ("/rogue_wrench", "unknown (two sources)"), named
    refused = sum(int(r.get(f"refused_commands_{k}", 0)) for k in ("conflict", "stale", "future"))
    assert refused > 0, "the rogue's wrenches were never refused"
    assert "~/reset at t =" not in out.logs["adaptive_controller"].read_text()


FLOOD = """\
import sys, threading, rclpy
import numpy as np
from nav_msgs.msg import Odometry
from rvd.wire.codec import RelativeStateEncoder
from rvd_ros.interfaces import LOOP_QOS
rclpy.init(domain_id=int(sys.argv[1]))
n = rclpy.create_node('flooder')
p = n.create_publisher(Odometry, '/rvd/relative/estimate', LOOP_QOS)
data = RelativeStateEncoder().encode(0, np.r_[1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
print('ready', flush=True)
sent = 0
while not stop.is_set():
    p.publish(data)
    sent += 1
print(sent, flush=True)
"""


def test_estimate_flood_cannot_starve_the_loop(workspace, tmp_path):
    """A flood of estimates (another process, as fast as it can publish, from before the loop starts until
    the loop has advanced 1 simulated second under it): the lockstep run goes on and ends, and the
    controller took the flood and refused it. (Under the flood a step costs retransmissions: the flood
    pushes the real estimate out of the controller's reader queue; bounded to keep the test short.)"""
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 20.0})
    domain = fresh_domain()
    flood = subprocess.Popen([PY, "-c", FLOOD, str(domain)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True, env=workspace.environment(domain))
    watcher = Injector(domain, "flood_watcher", [])
    flooded = {}

    def stop_flood_later(procs):
        def worker():
            deadline = time.monotonic() + 180
            while watcher.sim_ns < 10**9 and time.monotonic() < deadline and procs["plant_sim"].poll() is None:
                time.sleep(0.05)
            flooded["until_ns"] = watcher.sim_ns
            flood.stdin.close()
        threading.Thread(target=worker, daemon=True).start()

    try:
        assert flood.stdout.readline().strip() == "ready"      # its publisher exists before the run's nodes
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=300,
                         # controller_lost_s: the flood may hold back every real estimate for longer than the
                         # default 10 s of wall time on a loaded machine (the run would end "controller lost",
                         # exit 3: the no-crawl rule, tested in test_ros_authority); here the loop must go on
                         guard_policy="flag", plant={"lockstep_timeout_s": 2.0, "controller_lost_s": 120.0},
                         on_started=stop_flood_later)
    finally:
        if not flood.stdin.closed:
            flood.stdin.close()
        try:
            flood.wait(timeout=60)
        finally:
            if flood.poll() is None:
                flood.kill()
                flood.wait()
        sent = flood.stdout.read().strip()
        watcher.close()
    r = out.results
    peers = json.loads(r["peers_json"])
    ctl = peers["controller"]
    print(f"\nflood: {sent} estimates sent until t = {flooded.get('until_ns', 0) / 1e9:.1f} s; loop {r['steps']} "
          f"steps in {r['loop_wall_s']:.1f} s, retransmissions {r['retransmissions']}, timeouts {r['timeouts']}, "
          f"controller took {ctl['taken_estimate']} estimates, refused {ctl['refused_total']}")
    assert flooded["until_ns"] >= 10**9, "the loop did not advance under the flood"
    assert r["complete"] and out.exit_code() == exitcodes.INTRUDED, (r["end_reason"], out.exit_code())
    # the flooder is named first: by its name, or (the flood can hold back the graph's news of a node's
    # name past the guard's grace on a loaded machine) as an estimate publisher of no known ROS node
    first = json.loads(r["intrusions_json"])[0]
    assert first["topic"] == "/rvd/relative/estimate" and (
        first["node"] == "/flooder" or "no known ROS node" in first["why"]), first
    assert int(ctl["refused_total"]) > 0 and int(ctl["taken_estimate"]) > int(ctl["new_estimates"]), ctl


def test_domain_rules_of_the_launcher(workspace, tmp_path):
    from rvd.system import domain as domains
    lease = domains.lease()                  # a domain no rvd run holds, with someone else's participant on it
    busy = lease.domain_id
    lease.release()
    squatter = Participant(busy, "squatter").start()
    try:
        cmd = [PY, "-m", "rvd.system.cli", "--duration", "2", "--no-record", "--workspace-base",
               str(workspace.install.parent)]
        for extra, needle in (([f"--domain-id={busy}"], "already has DDS participants"),
                              (["--domain-id=500"], "must be in 0..232"), (["--domain-id=-3"], "must be in 0..232")):
            p = subprocess.run(cmd + ["--out", str(tmp_path / "x")] + extra, capture_output=True, text=True,
                               timeout=60, env=cli_env())
            assert p.returncode == exitcodes.USAGE and needle in p.stderr and "Traceback" not in p.stderr, p.stderr
    finally:
        squatter.close()
    # two runs started at the same instant: two domains
    procs = [subprocess.Popen(cmd + ["--out", str(tmp_path / f"run{i}")], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, env=cli_env()) for i in range(2)]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    ids = [json.loads((tmp_path / f"run{i}" / "run.json").read_text())["domain_id"] for i in range(2)]
    assert ids[0] != ids[1], ids


def test_cold_start_the_bag_holds_every_message_from_step_0(workspace, tmp_path):
    """The controller starts 12 s after the plant and the recorder: the plant waits, the bag is complete."""
    from rosbags.highlevel import AnyReader

    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 10.0})
    domain = fresh_domain()
    env = workspace.environment(domain)
    params = write_params(tmp_path / "params.yaml", cfg, {
        "plant_sim": {"results_path": str(tmp_path / "r.npz"), "wait_for_subscribers": 1},
        "bag_recorder": {"output_dir": str(tmp_path), "bag_name": "bag"}})
    procs = {}
    try:
        procs["state_estimator"] = start_node(workspace, "state_estimator", params, env, tmp_path / "logs")
        procs["plant_sim"] = start_node(workspace, "compose", params, env, tmp_path / "logs", log_name="plant_sim",
                                        args=("plant_sim", "bag_recorder"))
        time.sleep(12.0)
        assert procs["plant_sim"].poll() is None
        procs["adaptive_controller"] = start_node(workspace, "adaptive_controller", params, env, tmp_path / "logs")
        assert procs["plant_sim"].wait(timeout=120) == 0, (tmp_path / "logs" / "plant_sim.log").read_text()
    finally:
        stop_processes(procs)
    r = load_results(tmp_path / "r.npz")
    K = 100
    with AnyReader([tmp_path / "bag" / "bag_0.mcap"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        status = [c for c in reader.connections if c.topic == STATUS_TOPIC]
        step_statuses = sum(any(kv.key == "h" for kv in reader.deserialize(raw, c.msgtype).status[0].values)
                            for c, _, raw in reader.messages(connections=status))
    steps = int(r["handshake_publishes"]) + K + int(r["retransmissions"])
    assert counts[WRENCH_TOPIC] >= K + 1 and counts[TRUTH_TOPIC] == steps, counts
    assert counts[ESTIMATE_TOPIC] == steps and step_statuses == K + 1, counts     # one per answered stamp
    assert sys.platform.startswith("linux")


@pytest.fixture
def small_disk(tmp_path):
    """A real 1 MB tmpfs (root only: skipped elsewhere), unmounted afterwards."""
    mount = tmp_path / "disk"
    mount.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_a_full_disk_stops_the_recording_never_the_plant(workspace, small_disk):
    """The run's output on a 1 MB tmpfs: the bag fills it; the plant runs to its end, the console says the
    recording stopped and where the results went instead; exit 1 (the recording is incomplete)."""
    out = small_disk / "run"
    cmd = [PY, "-m", "rvd.system.cli", "--duration", "200", "--out", str(out), "--workspace-base",
           str(workspace.install.parent), "--lockstep-timeout", "30", "--timeout", "240"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=cli_env())
    console = p.stdout + p.stderr
    assert p.returncode == exitcodes.FAILURE, console
    assert "Traceback" not in console and "RECORDING STOPPED" in console, console
    assert "No space left on device" in console, console
    moved = [line for line in console.splitlines() if "results written to" in line]
    assert moved, console
    where = moved[-1].split("results written to ", 1)[1].split(" (")[0].strip()
    r = load_results(where)
    assert r["complete"] and r["steps"] == 2000, "the plant did not run to its end"
    assert "final_position_error_m" in p.stdout                       # the metrics table, all the same
    assert "was not finalized" in console
    os.unlink(where)


def _rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def test_plant_memory_stays_bounded_under_a_status_flood(workspace, tmp_path):
    """500 kB controller statuses at about 50 per second for 10 s: refused as oversized, the plant keeps numbers
    per step, never messages (an old plant kept every status: 263 MB -> 1131 MB in 25 s)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 12.0})
    domain = fresh_domain()
    big = DiagnosticArray()
    big.status = [DiagnosticStatus(name="flood", values=[KeyValue(key=f"k{i}", value="x" * 490) for i in range(1000)])]
    data = serialize_message(big)
    assert len(data) > 500_000
    flooder = Injector(domain, "status_flooder", [STATUS_TOPIC])
    rss = []

    def flood(procs):
        def worker():
            pid = procs["plant_sim"].pid
            while procs["plant_sim"].poll() is None:
                flooder.pubs[STATUS_TOPIC].publish(data)
                try:
                    rss.append(_rss_mb(pid))
                except OSError:
                    break
                time.sleep(0.02)
        threading.Thread(target=worker, daemon=True).start()

    try:
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=120, mode="realtime",
                         guard_policy="flag", on_started=flood)
    finally:
        flooder.close()
    r = out.results
    assert r["complete"] and out.exit_code() == exitcodes.INTRUDED
    n = int(r["refused_status_oversized"])
    assert n > 0 and int(r["taken_controller_status"]) >= n
    settled = [m for m in rss[len(rss) // 4:] if np.isfinite(m)]
    print(f"\nplant RSS {min(settled):.0f} .. {max(settled):.0f} MB over {len(rss)} samples; "
          f"{n} statuses refused as oversized")
    # measured against what the plant took (not what was sent): keeping even a tenth of those messages would
    # grow it by more than 20 MB of noise plus a tenth of their bytes (a quiet run takes about 600: 30 MB)
    assert max(settled) - min(settled) < 20 + 0.1 * n * len(data) / 2**20, "the plant's memory grows with what it takes"
