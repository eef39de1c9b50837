"""The operator's command line for the bench, with real processes over DDS (docs/operator.md, D81-D83).

* ``ros2run --exec``: an integrator's own script runs with the run's environment on a domain leased
  for it and for what it starts: the lease outlives the script while a child of it runs, and a run
  started inside (``RVD_DOMAIN_LEASE``) takes the domain as its own;
* ``bench`` (node ``rvd_bench``, in the run's rig through ``demo.sh --rig-node``) on a realtime
  ``demo.sh`` run with two controllers (``--controller-node`` with two names; the second started
  by hand, inactive): ``nodes`` lists both with their lifecycle states, ``handover`` hands over
  without an intrusion, ``wait-end`` (started before) returns when the plant's end-of-run status
  says the run is over, with the run's exit code (6: altered), and the run's records name both
  controllers and the hand-over.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ros_harness import PY, cli_env, wait_for

from rvd.base import exitcodes
from rvd.system import domain as domains
from rvd.system.launcher import load_results, stop_processes

pytestmark = pytest.mark.ros


def ros2run(workspace, *args) -> list[str]:
    return [PY, "-m", "rvd.system.ros2run", *args]


def _env(workspace, domain=None) -> dict:
    env = cli_env(RVD_WORKSPACE_BASE=str(workspace.install.parent))
    env.pop(domains.LEASE_ENV, None)
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    return env


SCRIPT = """\
import os
d = os.environ['ROS_DOMAIN_ID']
print('domain', d, os.environ.get('RVD_DOMAIN_LEASE'), flush=True)
import rclpy                                     # the workspace's environment: rclpy and the messages
from rvd.system import domain
with domain.lease(int(d)) as mine:               # a run started here takes the leased domain as its own
    print('inside', mine.domain_id, flush=True)
"""


def test_ros2run_exec_leases_a_domain_for_a_script_and_its_children(workspace, tmp_path):
    script = tmp_path / "mine.py"                 # not executable: run with the venv's Python
    script.write_text(SCRIPT)
    out = subprocess.run(ros2run(workspace, "--exec", str(script)), capture_output=True, text=True,
                         timeout=120, env=_env(workspace))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "inside" in out.stdout
    # a shell's background job keeps the lease after the shell has exited
    shell = f"{PY} {script} && (sleep 8 >/dev/null 2>&1 & echo child $!)"
    out = subprocess.run(ros2run(workspace, "--exec", "bash", "-c", shell),
                         capture_output=True, text=True, timeout=120, env=_env(workspace))
    assert out.returncode == 0, out.stdout + out.stderr
    words = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    d, leased = words["domain"].split()
    assert leased == d and words["inside"] == d, out.stdout
    assert f"ROS_DOMAIN_ID={d}" in out.stderr
    # the script has exited; its child still runs and still holds the domain: nobody else gets it
    child = int(words["child"])
    assert not _zombie(child)
    with pytest.raises(domains.DomainError, match="held by another rvd run"):
        domains.lease(int(d))
    wait_for(lambda: not os.path.exists(f"/proc/{child}") or _zombie(child), 30, "the child's end")
    time.sleep(0.2)
    domains.lease(int(d), require_free=False).release()           # gone with the last of them
    # usage: nothing to run
    bad = subprocess.run(ros2run(workspace, "--exec"), capture_output=True, text=True, timeout=60,
                         env=_env(workspace))
    assert bad.returncode == exitcodes.USAGE and "usage" in bad.stderr


def _zombie(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1].startswith("Z")
    except OSError:
        return True


def _bench(workspace, domain, *args, timeout=90):
    return subprocess.run(ros2run(workspace, "rvd_ros", "bench", *args), capture_output=True, text=True,
                          timeout=timeout, env=_env(workspace, domain))


def test_bench_lists_hands_over_and_waits_for_the_end(workspace, tmp_path):
    out_dir = tmp_path / "run"
    # 150 s at 3x real time: 50 s of wall time for the second controller's start, the listing and the
    # hand-over (a loaded machine took 30 s for them: with 90 s the hand-over came 0.3 s before the end)
    cmd = [PY, "-m", "rvd.system.cli", "--mode", "realtime", "--speed-factor", "3", "--duration", "150",
           "--no-scene", "--out", str(out_dir), "--workspace-base", str(workspace.install.parent),
           "--timeout", "200", "--controller-node", "adaptive_controller", "adaptive_controller_b",
           "--rig-node", "rvd_bench"]
    demo = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=cli_env())
    procs = {}
    b_log = open(tmp_path / "adaptive_controller_b.log", "w")
    try:
        wait_for(lambda: (out_dir / "run.json").exists(), 90, "run.json", {"demo": demo})
        domain = json.loads((out_dir / "run.json").read_text())["domain_id"]
        env = _env(workspace, domain)
        procs["b"] = subprocess.Popen(ros2run(workspace, "rvd_ros", "adaptive_controller", "--ros-args",
                                              "--params-file", str(out_dir / "params.yaml"),
                                              "-r", "__node:=adaptive_controller_b", "-p", "auto_activate:=false",
                                              "-p", "use_sim_time:=true",       # a renamed node gets only /**:
                                              "-p", "graph_guard.controller:=[adaptive_controller, "
                                                    "adaptive_controller_b]",     # the run's roles, as the
                                              "-p", "graph_guard.rig:=[rvd_bench]"),   # launcher gave its nodes
                                      stdout=b_log, stderr=subprocess.STDOUT, env=env)
        procs["wait"] = subprocess.Popen(ros2run(workspace, "rvd_ros", "bench", "wait-end", "--timeout", "200"),
                                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        wait_for(lambda: "waiting for configure/activate" in (tmp_path / "adaptive_controller_b.log").read_text(),
                 90, "the second controller, unconfigured", procs)
        # a listing holds no client of a state-changing service: a viewer outside the rig is no intruder
        listing = _bench(workspace, domain, "--name", "bench_viewer", "nodes")
        assert listing.returncode == 0, listing.stdout + listing.stderr
        rows = {line.split()[0]: line.split()[1:] for line in listing.stdout.splitlines() if line.startswith("/")}
        assert rows["/adaptive_controller"][0] == "active" and "enable" in rows["/adaptive_controller"][1], rows
        assert rows["/adaptive_controller_b"][0] == "unconfigured", rows
        assert rows["/plant_sim"][0] == "-" and "/state_estimator" in rows, listing.stdout
        assert "plant: phase running" in listing.stdout, listing.stdout
        hand = _bench(workspace, domain, "handover", "adaptive_controller", "adaptive_controller_b")
        assert hand.returncode == 0, hand.stdout + hand.stderr
        assert "/adaptive_controller/enable false: done (inactive)" in hand.stdout, hand.stdout
        assert "/adaptive_controller_b/enable true: done (active)" in hand.stdout, hand.stdout
        waited_out, waited_err = procs["wait"].communicate(timeout=200)
        output, _ = demo.communicate(timeout=200)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
        codes = stop_processes(procs)
        b_log.close()
    assert demo.returncode == exitcodes.ALTERED, output
    # the plant's end-of-run status, watched by a node of no role: the run's end and its code
    assert codes["wait"] == exitcodes.ALTERED, (waited_out, waited_err)
    assert "the run ended: completed" in waited_out and "hand-over" in waited_out, waited_out
    r = load_results(out_dir / "plant_results.npz")
    assert r["complete"] and r["intrusions_json"] == "[]", r["intrusions_json"]
    hand = json.loads(r["handovers_json"])
    assert [(h["from"], h["to"]) for h in hand] == [("/adaptive_controller", "/adaptive_controller_b")], hand
    assert "NOT A PLAIN SUCCESS: hand-over" in output and "/adaptive_controller_b" in output, output
    calls = json.loads(r["state_calls_json"])
    assert any(c["node"] == "/adaptive_controller" and "deactivate" in c["last"] for c in calls), calls
    # the recorded run re-run offline (D80): both controllers are the law's, each reset at its activation: PASS;
    # standing for the first alone, the second's steps are named and not compared
    rerun = [str(Path(PY).parent / "rvd-replay"), str(out_dir), "--rerun-controller", "--json",
             str(tmp_path / "replay.json")]
    replay = subprocess.run(rerun, capture_output=True, text=True, timeout=180)
    res = json.loads((tmp_path / "replay.json").read_text())
    assert replay.returncode == 0 and res["resets_at_handover"] == 1, replay.stdout + replay.stderr
    assert res["nodes"] == ["/adaptive_controller", "/adaptive_controller_b"] and res["max"] <= 1e-9, res
    replay = subprocess.run(rerun + ["--node", "adaptive_controller"], capture_output=True, text=True, timeout=180)
    res = json.loads((tmp_path / "replay.json").read_text())
    assert replay.returncode == 0 and res["flown_by_others"]["/adaptive_controller_b"] > 0, replay.stdout
    record = json.loads((out_dir / "run.json").read_text())
    assert record["end_reason"] == "completed" and record["domain_id"] == domain
    print(f"\nbench hand-over at step {hand[0]['step']} (t = {hand[0]['t_s']:g} s); "
          f"{json.loads(r['controllers_json'])}", file=sys.stderr)


def test_a_run_the_guard_stopped_at_step_0_is_reported_as_such(workspace, tmp_path):
    """A foreign node holding a client of the controller's ``~/enable`` from before the start: the
    guard stops the run at step 0, and ``demo.sh`` says so (not "the plant wrote no results"),
    with exit 5 and a run.json holding every node's exit code. The domain is the test's, leased
    for the launcher too (``RVD_DOMAIN_LEASE``, D82): the intruder is on it before the run.
    The controller is external and never started (its node named), so the loop cannot begin
    before the plant's graph shows the intruder: how soon discovery tells it is the machine's
    (under load it came after 25 lockstep steps with a controller running)."""
    from ros_harness import Listener, fresh_domain
    from std_srvs.srv import SetBool

    domain = fresh_domain()
    foreign = Listener(domain, clients={"enable": (SetBool, "/adaptive_controller/enable")}, name="foreign_caller")
    out_dir = tmp_path / "run"
    try:
        out = subprocess.run([PY, "-m", "rvd.system.cli", "--duration", "20", "--no-record", "--no-scene", "--out",
                              str(out_dir), "--workspace-base", str(workspace.install.parent), "--timeout", "150",
                              "--controller", "external", "--controller-node", "adaptive_controller",
                              "--startup-timeout", "120"],
                             capture_output=True, text=True, timeout=200,
                             env=cli_env(ROS_DOMAIN_ID=str(domain), **{domains.LEASE_ENV: str(domain)}))
    finally:
        foreign.close()
    assert out.returncode == exitcodes.INTRUDED, out.stdout + out.stderr
    assert "the run ended at step 0 (intrusion)" in out.stderr and "wrote no results" not in out.stderr, out.stderr
    assert "INTRUDED: /foreign_caller" in out.stderr, out.stderr
    r = load_results(out_dir / "plant_results.npz")
    assert int(r["steps"]) == 0 and r["end_reason"] == "intrusion"
    record = json.loads((out_dir / "run.json").read_text())
    assert record["domain_id"] == domain and record["end_reason"] == "intrusion" and record["steps"] == "0 / 200"
    assert set(record["exit_codes"]) == set(record["pids"]) and record["ended_utc"] >= record["started_utc"]
    assert record["exit_codes"]["plant_sim"] == exitcodes.INTRUDED and record["command"], record
