"""Controller swap and handover with real processes: the plant and the estimator never change.

What is validated and why:

* ``--controller pd`` (``run_system(controller='pd')``): plant_sim, state_estimator (and
  bag_recorder in the plant's process, when the workspace has it) run exactly as with the adaptive controller, with the
  third-party ``rvd_example_pd`` controller as a separate process; lockstep completes without a
  timeout and the pursuer converges by the criteria of the PD's offline tuning
  (tests/test_example_pd.py: final |r| < 0.5 m, |sigma| < 0.05), and ends where the offline
  closed loop of the same law ends, to 1e-9 relative (each estimate answered with the target of
  its own stamp, docs/interfaces.md rule 2);
* ``--controller external``: the launcher starts everything but a controller, waits, and a
  controller started by hand afterwards (the PD executable) closes the loop;
* handover between two managed controllers without stopping the plant (realtime): a second
  ``adaptive_controller`` (renamed, ``auto_activate: false``) is configured while the first one
  runs, publishes nothing while inactive, and takes over when the first is disabled through
  ``~/enable`` and the second activated through the lifecycle ``~/change_state``: the stamps they
  answered are disjoint and ordered, the run completes and converges.
"""
import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from ros_harness import (
    PY,
    Listener,
    bag_messages,
    cli_env,
    converged,
    fresh_domain,
    run_system,
    start_node,
    wait_for,
    write_params,
)
from test_example_pd import closed_loop, shipped_params

from rvd.base import exitcodes
from rvd.params.scenario import ScenarioConfig
from rvd.system.launcher import load_results, stop_processes

pytestmark = pytest.mark.ros


def test_pd_controller_swapped_in_with_one_option(workspace, tmp_path):
    duration = 60.0
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": duration})
    record = True
    out = run_system(cfg, mode="lockstep", controller="pd", out_dir=tmp_path / "run", ws=workspace, timeout_s=150,
                     plant={"lockstep_timeout_s": 30.0}, record=record)
    r = out.results
    K = int(duration * 10)
    expected = {"state_estimator", "pd_controller", "plant_sim"}     # a recorder runs inside plant_sim's process
    assert set(out.exit_codes) == expected and all(c == 0 for c in out.exit_codes.values()), out.exit_codes
    assert not record or (out.out_dir / "metadata.yaml").exists(), "the recorder did not close its bag"
    assert r["complete"] and r["steps"] == K and r["timeouts"] == 0 and np.all(r["command_state"] == 1)
    assert r["statuses_received"] == 0 and np.isnan(r["h"]).all()     # the PD publishes no status
    ok, rn, sn = converged(r["x"])
    assert ok, f"PD over DDS: |r| = {rn:.3f} m, |sigma| = {sn:.4f} at t = {duration} s"
    _, x_off, u_off = closed_loop(shipped_params(), duration=duration)
    dev = np.abs(r["x"] - x_off).max() / np.abs(x_off).max()
    # every estimate is answered with the target of its own stamp (the page's rule 2): the offline loop's
    assert dev < 1e-9, f"PD over DDS differs from the offline loop by {dev:.1e} (relative)"
    assert np.all(np.linalg.norm(r["u"][:, 0:3], axis=1) <= shipped_params().max_force_N + 1e-9)
    if record:
        topics = bag_messages(out.bag)
        assert len(topics["/rvd/wrench_cmd"]) >= K and len(topics["/rvd/relative/estimate"]) >= K + 1
        assert "/rvd/controller/status" not in topics
        # the adaptive law re-run on a run the PD flew: nothing of its own to compare (D80): cannot tell, never pass
        shares = json.loads(r["controllers_json"])
        assert [(c["node"], c["steps"]) for c in shares] == [("/pd_controller", K)], shares
        replay = subprocess.run([str(Path(PY).parent / "rvd-replay"), str(out.bag), "--rerun-controller", "--json",
                                 str(tmp_path / "replay.json")], capture_output=True, text=True, timeout=120)
        assert replay.returncode == exitcodes.CANNOT_TELL, replay.stdout + replay.stderr
        res = json.loads((tmp_path / "replay.json").read_text())
        assert res["verdict"] == "cannot tell" and res["steps"] == 0 and not res["pass"], res
        assert res["flown_by_others"] == {"/pd_controller": K} and res["provenance"] == "results", res
        assert "not compared, flown by: /pd_controller" in replay.stdout and "CANNOT TELL" in replay.stdout
        # named as the law's node, the PD's steps are compared: another law, far beyond the bound: FAIL
        replay = subprocess.run([str(Path(PY).parent / "rvd-replay"), str(out.bag), "--rerun-controller", "--node",
                                 "pd_controller"], capture_output=True, text=True, timeout=120)
        assert replay.returncode == exitcodes.FAILURE and "FAIL" in replay.stdout, replay.stdout + replay.stderr


def test_external_controller_started_by_hand(workspace, tmp_path):
    out = tmp_path / "run"
    cmd = [PY, "-m", "rvd.system.cli", "--controller", "external", "--duration", "30",
           "--out", str(out), "--workspace-base", str(workspace.install.parent), "--timeout", "150", "--no-record"]
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=cli_env())
    pd = None
    try:
        plant_log = out / "logs" / "plant_sim.log"
        wait_for(lambda: plant_log.exists() and "waiting for the controller" in plant_log.read_text(), 60,
                 "the plant waiting", {"launcher": launcher})
        time.sleep(1.0)
        assert launcher.poll() is None
        domain = json.loads((out / "run.json").read_text())["domain_id"]
        pd_yaml = workspace.share("rvd_example_pd", "config", "pd.yaml")
        pd = start_node(workspace, "pd_controller", pd_yaml, workspace.environment(domain), tmp_path)
        output, _ = launcher.communicate(timeout=150)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        codes = stop_processes({"pd": pd} if pd else {})
    assert launcher.returncode == 0, output
    assert "no controller started" in output and "external controller" in output, output
    assert codes.get("pd") == 0
    r = load_results(out / "plant_results.npz")
    assert r["complete"] and r["timeouts"] == 0
    ok, rn, sn = converged(r["x"])
    assert ok, f"|r| = {rn:.3f} m, |sigma| = {sn:.4f}"


def test_handover_between_managed_controllers_without_stopping_the_plant(workspace, tmp_path):
    from lifecycle_msgs.srv import ChangeState, GetState
    from std_srvs.srv import SetBool

    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 60.0})
    results = tmp_path / "plant.npz"
    params = write_params(tmp_path / "params.yaml", cfg, {"plant_sim": {"mode": "realtime", "speed_factor": 10.0,
                                                                        "results_path": str(results)}},
                          common={"graph_guard.controller": ["adaptive_controller", "adaptive_controller_b"],
                                  "graph_guard.rig": ["test_listener"]})       # the hand-over's caller
    domain = fresh_domain()
    env = workspace.environment(domain)
    logs = tmp_path / "logs"
    listener = Listener(domain, controller_status=True, clients={
        "a_enable": (SetBool, "/adaptive_controller/enable"),
        "a_state": (GetState, "/adaptive_controller/get_state"),
        "b_change": (ChangeState, "/adaptive_controller_b/change_state"),
        "b_state": (GetState, "/adaptive_controller_b/get_state")})
    procs = {}

    def change(label):
        req = ChangeState.Request()
        req.transition.label = label
        return listener.call("b_change", req).success

    try:
        for node in ("state_estimator", "adaptive_controller"):
            procs[node] = start_node(workspace, node, params, env, logs)
        procs["b"] = start_node(workspace, "adaptive_controller", params, env, logs,
                                extra=["-r", "__node:=adaptive_controller_b", "-p", "auto_activate:=false"],
                                log_name="adaptive_controller_b")
        assert listener.call("b_state", GetState.Request()).current_state.label == "unconfigured"
        assert change("configure")
        assert listener.call("b_state", GetState.Request()).current_state.label == "inactive"
        procs["plant_sim"] = start_node(workspace, "plant_sim", params, env, logs)
        wait_for(lambda: listener.sim_s >= 15.0, 90, "sim time 15 s", procs)
        resp = listener.call("a_enable", SetBool.Request(data=False))
        assert resp.success and resp.message == "inactive"
        handover_ns = listener.sim_ns
        assert change("activate")
        assert listener.call("a_state", GetState.Request()).current_state.label == "inactive"
        assert listener.call("b_state", GetState.Request()).current_state.label == "active"
        # a hand-over is no plain success: the run completed, flown by two controllers (exit 6)
        assert procs["plant_sim"].wait(timeout=120) == exitcodes.ALTERED, (logs / "plant_sim.log").read_text()
    finally:
        codes = stop_processes(procs)
        listener.close()
    assert codes.pop("plant_sim") == exitcodes.ALTERED and all(c == 0 for c in codes.values()), codes
    a = sorted({s for name, s, v in listener.controller_status if name == "adaptive_controller" and "h" in v})
    b = sorted({s for name, s, v in listener.controller_status if name == "adaptive_controller_b" and "h" in v})
    assert a and b and a[-1] < b[0], "both controllers answered after the handover"
    assert b[0] >= handover_ns - 10 ** 9, "the inactive controller published before its activation"
    r = load_results(results)
    assert r["complete"]
    k_b = int(b[0] // 100_000_000)
    assert r["command_received"][k_b:].any() and r["intrusions_json"] == "[]"   # it answers; no intruder
    # who flew each step: A up to the hand-over, B from its first answer on; both shares add up
    shares = {c["node"]: c for c in json.loads(r["controllers_json"])}
    a_c, b_c = shares["/adaptive_controller"], shares["/adaptive_controller_b"]
    assert a_c["last_step"] < b_c["first_step"] and b_c["first_step"] >= k_b, (a_c, b_c)
    assert sum(c["steps"] for c in shares.values()) == r["steps"]
    src = r["commanded_by_source"][r["command_received"].astype(bool)]      # every step answered is someone's:
    assert set(src) <= {1, 2} and np.mean(src == 1) > 0.9, np.bincount(src)  # by its step status, else the graph
    hand = json.loads(r["handovers_json"])
    assert [(h["from"], h["to"], h["step"]) for h in hand] == [("/adaptive_controller", "/adaptive_controller_b",
                                                                 b_c["first_step"])]
    altered = json.loads(r["altered_json"])
    assert any("hand-over" in w for w in altered), altered
    assert any(w.startswith("/adaptive_controller: deactivate") for w in altered), altered
    assert any(e["node"] == "/adaptive_controller_b" and e["to"] in ("activating", "active")
               for e in json.loads(r["lifecycle_json"])), r["lifecycle_json"]
    ok, rn, sn = converged(r["x"])
    assert ok, f"after the handover at t = {k_b / 10:.1f} s: |r| = {rn:.3f} m, |sigma| = {sn:.4f}"
    assert "activate at t = " in (logs / "adaptive_controller_b.log").read_text()
