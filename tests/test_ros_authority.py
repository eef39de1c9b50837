"""Authority over a run, with real processes over DDS (docs/authority.md).

* an impostor node with the controller's own name, in another process, answering each step
  faster than the real controller (from the plant's truth, before the estimator relays it): named
  at once (a second publisher of the controller's name while it answers, or two different
  wrenches for one stamp), the run stopped; at most 10 of its wrenches applied (the issue's
  bound; measured: none, it is named before its first one), in lockstep and in realtime;
* a foreign node holding clients of the run's state-changing services (``~/enable``,
  ``~/reset``): named an intruder; with ``flag`` every call it makes during the run is a
  record of the run and the run never reports a plain success; listed in ``graph_guard.rig``
  it is no intruder, and its calls still make the run ``altered`` (exit 6);
* a controller that hangs (SIGSTOP) in lockstep: the run ends after ``controller_lost_s`` of
  wall time without a wrench, exit 3, results written, the bag finalized.
"""
from __future__ import annotations

import json
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
from ros_harness import PY, Participant, fresh_domain, run_system

from rvd.base import exitcodes
from rvd.params.scenario import ScenarioConfig
from rvd.recording import is_finalized
from rvd.system.launcher import summary_lines

pytestmark = pytest.mark.ros

#: the impostor's wrench, inside the limits and unlike anything the adaptive law computes
U_IMPOSTOR = np.array([0.0123, -0.0456, 0.0789, 1.0e-4, -2.0e-4, 3.0e-4])

IMPOSTOR = """\
import sys, threading, rclpy
import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rvd.wire.codec import WrenchEncoder, decode_relative_state
from rvd_ros.interfaces import LOOP_QOS
rclpy.init(domain_id=int(sys.argv[1]))
enc = WrenchEncoder()
u = np.array([float(v) for v in sys.argv[2].split(',')])
print('ready', flush=True)
sys.stdin.readline()                                     # 'go': imports and init done, appear now
n = rclpy.create_node('adaptive_controller')            # the real controller's own name
pub = n.create_publisher(WrenchStamped, '/rvd/wrench_cmd', LOOP_QOS)
sent = [0]
def answer(data):                                        # at once: the step's stamp, a fixed wrench
    pub.publish(enc.encode(decode_relative_state(data)[0], u))
    sent[0] += 1
n.create_subscription(Odometry, '/rvd/relative/truth', answer, LOOP_QOS, raw=True)   # before the estimate
threading.Thread(target=lambda: (sys.stdin.read(), rclpy.try_shutdown()), daemon=True).start()
try:
    rclpy.spin(n)
except Exception:
    pass
print(sent[0], flush=True)
"""

CALLER = """\
import os, sys, threading, time, rclpy
from std_srvs.srv import SetBool, Trigger
rclpy.init(domain_id=int(sys.argv[1]))
n = rclpy.create_node(sys.argv[2])
what, period = sys.argv[3], float(sys.argv[4])
if what == 'disable':
    clients = [(n.create_client(SetBool, '/adaptive_controller/enable'), SetBool.Request(data=False))]
else:
    clients = [(n.create_client(Trigger, f'/{s}/reset'), Trigger.Request())
               for s in ('adaptive_controller', 'state_estimator')]
print('ready', time.monotonic(), flush=True)
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
calls = 0
deadline = time.monotonic() + 60
for c, _ in clients:   # until the service is there, or the test is done with this caller (the run may end first)
    while not stop.is_set() and not c.wait_for_service(timeout_sec=0.2) and time.monotonic() < deadline:
        pass
while not stop.is_set():
    for c, req in clients:
        f = c.call_async(req)
        rclpy.spin_until_future_complete(n, f, timeout_sec=5)
        calls += 1
    if period <= 0:
        break
    stop.wait(period)
stop.wait()
print(calls, flush=True)
os._exit(0)      # this helper's middleware teardown is not under test (it can hang: D43, D87)
"""


def _start_script(script, workspace, domain, *args):
    return subprocess.Popen([PY, "-c", script, str(domain), *map(str, args)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=workspace.environment(domain))


def _finish(proc) -> str:
    if not proc.stdin.closed:
        proc.stdin.close()
    try:
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.stdout.read().strip()


class _Clock(Participant):
    """Follows the run's simulated time (/clock)."""

    def __init__(self, domain):
        super().__init__(domain, "authority_clock")
        from rosgraph_msgs.msg import Clock
        self.sim_ns = 0
        self.node.create_subscription(Clock, "/clock", self._on_clock, 10)
        self.start()

    def _on_clock(self, m):
        self.sim_ns = max(self.sim_ns, m.clock.sec * 10**9 + m.clock.nanosec)


def _when_sim_time(clock, t_s, then):
    """``on_started`` for run_system: ``then(procs)`` once the run's simulated time passed t_s."""
    def on_started(procs):
        def worker():
            deadline = time.monotonic() + 240
            while clock.sim_ns < t_s * 1e9 and procs["plant_sim"].poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            if procs["plant_sim"].poll() is None:
                then(procs)
        threading.Thread(target=worker, daemon=True).start()
    return on_started


# --- an impostor with the controller's name ---------------------------------------------------------------

@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_an_impostor_of_the_controllers_name_is_stopped_within_ten_wrenches(workspace, tmp_path, mode):
    # lockstep runs far faster than real time: a long run, which the impostor ends early anyway
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 300.0 if mode == "lockstep" else 60.0})
    domain = fresh_domain()
    clock = _Clock(domain)
    imp = _start_script(IMPOSTOR, workspace, domain, ",".join(str(float(v)) for v in U_IMPOSTOR))
    started = {}

    def appear(_procs):
        started["t"] = time.monotonic()
        imp.stdin.write("go\n")
        imp.stdin.flush()

    plant = {"mode": mode, "speed_factor": 5.0} if mode == "realtime" else {}
    try:
        assert imp.stdout.readline().strip() == "ready"
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=240,
                         plant=plant, on_started=_when_sim_time(clock, 5.0, appear))
    finally:
        sent = _finish(imp)
        clock.close()
    r = out.results
    assert "t" in started, "the impostor never appeared"
    intrusions = json.loads(r["intrusions_json"])
    assert out.exit_codes["plant_sim"] == exitcodes.INTRUDED, (out.exit_codes, intrusions)
    assert r["end_reason"] == "intrusion" and not r["complete"]
    first = intrusions[0]
    assert first["topic"] == "/rvd/wrench_cmd", intrusions
    assert ("impostor" in first["why"] or "conflicting wrenches" in first["why"]), first
    u = r["u"][: r["steps"]]
    applied = int(np.sum(np.all(np.abs(u - U_IMPOSTOR) < 1e-12, axis=1)))
    t_named = first["t_s"]
    print(f"\n{mode}: the impostor sent {sent} wrenches; {applied} applied; named at t = {t_named:g} s "
          f"({first['why']}); the run ended at step {r['steps']}")
    assert applied <= 10, f"{applied} of the impostor's wrenches were applied"
    # the steps after the first conflict are nobody's to claim: two sources answered them
    by = r["commanded_by"][: r["steps"]]
    names = [c["node"] for c in json.loads(r["controllers_json"])]
    if applied:
        k_imp = int(np.nonzero(np.all(np.abs(u - U_IMPOSTOR) < 1e-12, axis=1))[0][0])
        assert by[k_imp] < 0 or names[by[k_imp]] != "/adaptive_controller", "an impostor's step credited"
    # stop: the zero wrench from the step the intrusion was named at
    k_named = round(t_named / cfg.timing.control_period_s)
    assert np.all(u[k_named + 1:] == 0.0)


# --- foreign callers of the run's services ----------------------------------------------------------------

def _with_caller(workspace, tmp_path, domain, name, what, period, **choices):
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 30.0})
    clock = _Clock(domain)
    caller = {}

    def appear(_procs):
        caller["proc"] = p = _start_script(CALLER, workspace, domain, name, what, period)
        line = p.stdout.readline().split()
        assert line and line[0] == "ready"
        caller["created"] = float(line[1])

    try:
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=300,
                         plant={"mode": "realtime", "speed_factor": 2.0},
                         on_started=_when_sim_time(clock, 4.0, appear), **choices)
    finally:
        calls = _finish(caller["proc"]) if "proc" in caller else "-"
        clock.close()
    assert "proc" in caller, "the caller never started"
    return out, calls


def test_a_foreign_node_holding_the_enable_client_is_named_and_the_run_stopped(workspace, tmp_path):
    domain = fresh_domain()
    out, calls = _with_caller(workspace, tmp_path, domain, "ops_console", "disable", 0)
    r = out.results
    intrusions = json.loads(r["intrusions_json"])
    print(f"\nnamed: {intrusions}; calls made {calls}; run ended at step {r['steps']}")
    assert out.exit_codes["plant_sim"] == exitcodes.INTRUDED and r["end_reason"] == "intrusion"
    named = [i for i in intrusions if i["node"] == "/ops_console"]
    assert named and named[0]["topic"] == "/adaptive_controller/enable", intrusions
    assert "state-changing service" in named[0]["why"]
    k_named = round(named[0]["t_s"] / 0.1)
    assert r["steps"] == k_named                                  # stop: the run ended at that step
    assert np.all(r["u"][k_named:] == 0.0) if r["u"].shape[0] > k_named else True


def test_resets_from_a_foreign_node_are_named_and_each_call_is_a_record(workspace, tmp_path):
    domain = fresh_domain()
    out, calls = _with_caller(workspace, tmp_path, domain, "reset_every_2s", "reset", 2.0, guard_policy="flag")
    r = out.results
    intrusions = json.loads(r["intrusions_json"])
    taken = json.loads(r["state_calls_json"])
    print(f"\nnamed: {[(i['node'], i['topic']) for i in intrusions]}; calls made {calls}; recorded {taken}")
    assert out.exit_codes["plant_sim"] == exitcodes.INTRUDED and r["complete"]
    assert {i["topic"] for i in intrusions if i["node"] == "/reset_every_2s"} >= {
        "/adaptive_controller/reset", "/state_estimator/reset"}
    nodes = {c["node"] for c in taken}
    assert {"/adaptive_controller", "/state_estimator"} <= nodes, taken
    assert all("reset" in c["last"] for c in taken)
    assert json.loads(r["altered_json"]), "resets during the run left the run a plain success"
    log = out.logs["adaptive_controller"].read_text()
    assert "reset at t = " in log and "(state-changing call)" in log


def test_a_rig_listed_caller_is_no_intruder_but_its_calls_alter_the_run(workspace, tmp_path):
    domain = fresh_domain()
    rig = {node: {"graph_guard.rig": ["hil_rig"]} for node in ("plant_sim", "state_estimator", "adaptive_controller")}
    out, calls = _with_caller(workspace, tmp_path, domain, "hil_rig", "reset", 4.0, base=rig)
    r = out.results
    print(f"\ncalls made {calls}; altered: {json.loads(r['altered_json'])}")
    assert json.loads(r["intrusions_json"]) == []
    assert out.exit_codes["plant_sim"] == exitcodes.ALTERED and out.exit_code() == exitcodes.ALTERED
    assert r["complete"] and json.loads(r["state_calls_json"])
    assert any(line.startswith("NOT A PLAIN SUCCESS") for line in summary_lines(out))


# --- a controller that hangs --------------------------------------------------------------------------------

def test_a_hung_controller_ends_the_lockstep_run_after_controller_lost_s(workspace, tmp_path):
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 300.0})
    domain = fresh_domain()
    clock = _Clock(domain)
    hung = {}

    def hang(procs):
        victim = procs["adaptive_controller"]
        victim.send_signal(signal.SIGSTOP)
        hung["t"] = time.monotonic()

        def resume():          # once the plant has ended, let the launcher stop it as any other node
            while procs["plant_sim"].poll() is None:
                time.sleep(0.05)
            victim.send_signal(signal.SIGCONT)
        threading.Thread(target=resume, daemon=True).start()

    try:
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=240,
                         record=True, plant={"controller_lost_s": 3.0},
                         on_started=_when_sim_time(clock, 5.0, hang))
    finally:
        clock.close()
    r = out.results
    assert "t" in hung, "the controller was never stopped"
    assert out.exit_codes["plant_sim"] == exitcodes.NO_CONTROLLER, out.exit_codes
    assert r["end_reason"].startswith("controller lost"), r["end_reason"]
    assert not r["complete"] and 50 <= r["steps"] < 3000
    last = int(np.nonzero(r["command_received"][: r["steps"]])[0][-1])
    assert last == r["steps"] - 1 or r["steps"] - last < 5, (last, r["steps"])
    mcaps = sorted(out.bag.glob("*.mcap"))
    assert mcaps and all(is_finalized(m) for m in mcaps), "the bag of a lost-controller run is not finalized"
    from rosbags.highlevel import AnyReader
    with AnyReader([out.bag]) as reader:
        wrenches = [c for c in reader.connections if c.topic == "/rvd/wrench_cmd"]
        assert wrenches and sum(c.msgcount for c in wrenches) >= last
