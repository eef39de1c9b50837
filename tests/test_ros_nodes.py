"""The ROS 2 nodes of rvd_ros as real processes over real DDS (Fast DDS, localhost only).

What is validated and why:

* lockstep over DDS is the in-process loop: the paper scenario (gains 29, 200 s) run as three
  processes (plant_sim -> state_estimator -> adaptive_controller -> plant_sim) ends in the state of
  ``rvd.sim.closed_loop.run_closed_loop`` to 1e-9 relative, with the same metrics; a second run of the
  same configuration is identical bit for bit (lockstep must be deterministic);
* real time at speed factor 10 converges like the in-process run of the same 60 s (|r| falls
  from 24.5 m to below 2 % of it), takes at least the wall time the speed factor implies, and
  its counters add up;
* the lockstep timeout policy: a responder in this test process answers the truth of every step
  but a few; the plant must apply exactly the documented wrench there (hold_last: the previous
  one, zero: zeros), count the timeouts and otherwise apply the responder's wrench of the same
  stamp. The responder also checks the wire: every truth message is the plant's own state of that
  step (decoded with the documented convention), target odometry comes with the same stamps, and
  /clock carries t_k;
* a new run is announced by ``~/reset``, never by a message: a restarted plant's stamps are
  refused by the estimator (backwards) until the reset, then the run is the in-process loop again;
* Ctrl-C: SIGINT to the launcher mid-run stops every node, exit code 130, no child left, and none
  of the Fast DDS shared-memory files the children had mapped is left behind;
* an invalid parameter file stops each node at start-up with exit code 2 and a message naming
  the parameter.

Each test runs on a ROS_DOMAIN_ID of its own (leased: rvd.system.domain) and stops every process
it starts, also on failure.
"""
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from ros_harness import (
    LOOP_NODES,
    PY,
    Listener,
    Responder,
    assert_nodes_reject,
    cli_env,
    fresh_domain,
    params_doc,
    run_plant_alone,
    run_system,
    start_node,
    write_params,
)

from rvd.base import exitcodes
from rvd.params.scenario import ScenarioConfig
from rvd.sim.closed_loop import run_closed_loop
from rvd.sim.metrics import compute_metrics, network_coverage
from rvd.system.launcher import load_results, stop_processes

pytestmark = pytest.mark.ros


def assert_metrics_agree(a: dict, b: dict, rtol=1e-9):
    assert a.keys() == b.keys()
    for k in a:
        if a[k] is None or b[k] is None:
            assert a[k] is None and b[k] is None, k
        elif isinstance(a[k], dict):
            assert a[k] == b[k], k
        else:
            np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=0, err_msg=k)


# --- lockstep --------------------------------------------------------------------------------

def test_lockstep_matches_in_process_loop_and_is_deterministic(workspace, tmp_path):
    cfg = ScenarioConfig().with_overrides(controller={"gains": "29", "variant": "full"}, timing={"duration_s": 200.0})
    ref = run_closed_loop(cfg)
    # a long lockstep timeout: a loaded machine must not turn a slow step into a timeout here
    runs = [run_system(cfg, mode="lockstep", out_dir=tmp_path / f"run{i}", ws=workspace, timeout_s=180,
                       plant={"lockstep_timeout_s": 30.0}) for i in range(2)]
    r = runs[0].results
    K = len(ref.u)
    assert r["complete"] and r["steps"] == K and r["x"].shape == (K + 1, 12)
    assert r["timeouts"] == 0 and np.all(r["command_state"] == 1)
    err = np.linalg.norm(r["x"][-1] - ref.x[-1]) / np.linalg.norm(ref.x[-1])
    assert err < 1e-9, f"final state differs from run_closed_loop by {err:.2e} (relative)"
    np.testing.assert_allclose(r["t"], ref.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r["h"], ref.h, rtol=0, atol=1e-9)      # h arrives through the status topic
    assert_metrics_agree(runs[0].metrics, compute_metrics(ref.t, ref.x, ref.u, ref.h,
                                                          coverage=network_coverage(cfg, ref.t, ref.x)))
    second = runs[1].results
    for key in ("t", "x", "u", "h"):
        assert np.array_equal(second[key], r[key]), f"two lockstep runs differ in {key}"
    assert all(c == 0 for run in runs for c in run.exit_codes.values())


def test_a_new_run_is_announced_by_reset_never_by_a_message(workspace, tmp_path):
    """The estimator and controller stay up while the plant runs again.

    Without ~/reset the second plant's stamps (from 0 again) are refused as going backwards: no
    message resets the adaptive state, and with no estimate the plant gives up (exit 3). After
    ~/reset on both, the next run is the in-process loop again.
    """
    from std_srvs.srv import Trigger

    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 5.0})
    ref = run_closed_loop(cfg)
    domain = fresh_domain()
    env = workspace.environment(domain)
    params = write_params(tmp_path / "params.yaml", cfg)
    procs = {}
    listener = Listener(domain, clients={"est": (Trigger, "/state_estimator/reset"),
                                         "ctl": (Trigger, "/adaptive_controller/reset")})
    try:
        for node in ("state_estimator", "adaptive_controller"):
            procs[node] = start_node(workspace, node, params, env, tmp_path / "logs")
        for run, reset, startup, expect in ((0, False, 60.0, 0), (1, False, 4.0, exitcodes.NO_CONTROLLER),
                                            (2, True, 60.0, 0)):
            if reset:
                assert listener.call("est", Trigger.Request()).success
                assert listener.call("ctl", Trigger.Request()).success
            f = write_params(tmp_path / f"plant{run}.yaml", cfg, {"plant_sim": {
                "results_path": str(tmp_path / f"r{run}.npz"), "lockstep_timeout_s": 30.0,
                "startup_timeout_s": startup}}, common={"graph_guard.rig": ["test_listener"]})  # calls ~/reset
            plant = start_node(workspace, "plant_sim", f, env, tmp_path / f"logs{run}")
            procs[f"plant{run}"] = plant
            assert plant.wait(timeout=90) == expect, (tmp_path / f"logs{run}" / "plant_sim.log").read_text()
    finally:
        codes = stop_processes(procs)
        listener.close()
    assert codes["adaptive_controller"] == 0 and codes["state_estimator"] == 0
    for run in (0, 2):
        r = load_results(tmp_path / f"r{run}.npz")
        np.testing.assert_allclose(r["x"], ref.x, rtol=0, atol=1e-9 * np.abs(ref.x).max(), err_msg=f"run {run}")
    est = [v for _, v in listener.estimator_status if int(v.get("refused_truth_backwards", 0))]
    assert est, "the estimator did not refuse the restarted plant's stamps"
    log = (tmp_path / "logs" / "adaptive_controller.log").read_text()
    assert "~/reset at t = " in log


# --- real time ---------------------------------------------------------------------------------

def test_realtime_at_speed_factor_10_converges(workspace, tmp_path):
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 60.0})
    out = run_system(cfg, mode="realtime", speed_factor=10.0, out_dir=tmp_path, ws=workspace, timeout_s=120)
    r = out.results
    K = 600
    assert r["complete"] and r["mode"] == "realtime" and r["steps"] == K
    r0 = np.linalg.norm(r["x"][0, 0:3])
    r_end = np.linalg.norm(r["x"][-1, 0:3])
    ref_end = np.linalg.norm(run_closed_loop(cfg).x[-1, 0:3])      # about 0.1 m: 0.4 % of r0
    assert r_end < 0.02 * r0, f"|r| {r0:.1f} m -> {r_end:.3f} m (in-process: {ref_end:.3f} m)"
    assert r["loop_wall_s"] >= 0.95 * 60.0 / 10.0                    # paced by the wall clock
    late = r["command_state"] == 2
    zeroed = r["command_state"] == 4          # the watchdog: 5 periods without a command (a loaded machine)
    assert r["late_commands"] == late.sum() and r["watchdog_steps"] == zeroed.sum()
    assert np.all(r["command_state"][~late & ~zeroed] == 1)
    assert np.isfinite(r["u"]).all()


# --- lockstep timeout policy, with a responder in this process ------------------------------------

@pytest.mark.parametrize("policy", ["hold_last", "zero"])
def test_lockstep_timeout_policy(workspace, tmp_path, policy):
    T, K, skip = 0.1, 15, {3, 4, 9}
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": K * T})
    params = tmp_path / "params.yaml"
    results = tmp_path / "plant.npz"
    write_params(params, cfg, {"plant_sim": {"lockstep_timeout_s": 0.5, "timeout_policy": policy,
                                             "results_path": str(results)}},
                 common={"graph_guard.controller": ["responder"]})
    domain = fresh_domain()
    responder = Responder(domain, T, skip)
    run_plant_alone(workspace, tmp_path, params, domain, responder)
    r = load_results(results)
    assert r["complete"] and r["timeouts"] == len(skip) and r.get("refused_commands_stale", 0) == 0
    assert [k for k in range(K) if r["command_state"][k] == 2] == sorted(skip)
    applied = np.zeros(6)
    for k in range(K):
        if k in skip:
            expected = applied if policy == "hold_last" else np.zeros(6)
        else:
            expected = Responder.wrench(k)
        np.testing.assert_array_equal(r["u"][k], expected, err_msg=f"step {k}")
        applied = expected
    # the wire: truth of every step is the plant's state of that step, target and clock carry t_k
    assert sorted(responder.truth) == list(range(K + 1))
    for k, x in responder.truth.items():
        np.testing.assert_allclose(x, r["x"][k], rtol=0, atol=1e-12 * (1 + np.abs(r["x"][k]).max()))
    assert set(responder.target_stamps) == {k * responder.T_ns for k in range(K + 1)}
    assert responder.clock_stamps and set(responder.clock_stamps) <= {k * responder.T_ns for k in range(K + 1)}
    assert responder.clock_stamps == sorted(responder.clock_stamps)


# --- Ctrl-C ------------------------------------------------------------------------------------

def _mapped_shm(pid: int) -> set:
    try:
        lines = Path(f"/proc/{pid}/maps").read_text().splitlines()
    except (FileNotFoundError, ProcessLookupError):
        return set()
    return {ln.split()[-1] for ln in lines if "/dev/shm/" in ln and "fastrtps_" in ln}


def _all_mapped_shm() -> set:
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                out |= _mapped_shm(int(d.name))
            except PermissionError:
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        return "rvd_ros" in Path(f"/proc/{pid}/cmdline").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False


def _shm_listing() -> set:
    return {str(f) for f in Path("/dev/shm").iterdir() if "fastrtps_" in f.name}


def test_sigint_to_launcher_stops_everything_cleanly(workspace, tmp_path):
    out = tmp_path / "run"
    before = _shm_listing()
    cmd = [PY, "-m", "rvd.system.cli", "--mode", "realtime", "--speed-factor", "1",
           "--duration", "60", "--out", str(out),
           "--workspace-base", str(workspace.install.parent), "--timeout", "120"]
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=cli_env())
    pids, shm = {}, set()
    try:
        plant_log = out / "logs" / "plant_sim.log"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and launcher.poll() is None:
            if plant_log.exists() and "loop closed" in plant_log.read_text():
                break
            time.sleep(0.1)
        assert launcher.poll() is None, launcher.communicate()[0]
        time.sleep(1.0)
        pids = json.loads((out / "run.json").read_text())["pids"]
        assert all(_alive(p) for p in pids.values())
        shm = set().union(*(_mapped_shm(p) for p in pids.values()))
        assert shm, "the nodes map no Fast DDS shared memory: nothing to check"
        launcher.send_signal(signal.SIGINT)
        output, _ = launcher.communicate(timeout=30)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        for p in pids.values():
            if _alive(p):
                os.kill(p, signal.SIGKILL)
    assert launcher.returncode == exitcodes.INTERRUPTED, output
    assert "interrupted" in output and "all nodes stopped" in output and "Traceback" not in output, output
    assert not [n for n, p in pids.items() if _alive(p)], "orphaned node processes"
    in_use = _all_mapped_shm()               # other live processes on this host may share port files
    # files that existed before the run are not the nodes' (Fast DDS reuses orphaned port files of
    # earlier processes on this host, e.g. fastrtps_port7003, and does not remove them)
    left = {f for f in shm if Path(f).exists()} - in_use - before
    assert not left, f"shared memory of the nodes left behind: {sorted(left)}"
    # (files that appeared but that the nodes never mapped belong to other processes on the host)
    partial = load_results(out / "plant_results.npz")     # the plant saved the run so far
    assert not partial["complete"] and 0 < partial["steps"] < 600
    # the launcher records by default, bag_recorder composed with the plant: its bag was closed too
    assert (out / f"{out.name}_0.mcap").exists() and (out / "metadata.yaml").exists(), \
        "bag_recorder in plant_sim's process did not close its bag"


# --- invalid parameters --------------------------------------------------------------------------

def test_invalid_parameters_stop_each_node_naming_the_field(workspace, tmp_path):
    bad_mass = params_doc()
    bad_mass["/**"]["ros__parameters"]["scenario"]["spacecraft"]["mass_kg"] = -60.0
    unknown_key = params_doc()
    unknown_key["/**"]["ros__parameters"]["scenario"]["network"]["nodez"] = 100
    cases = [(node, bad_mass, "scenario.spacecraft.mass_kg") for node in LOOP_NODES]
    cases += [("adaptive_controller", unknown_key, "scenario.network.nodez"),
              ("plant_sim", params_doc(plant_sim={"mode": "warp"}), "mode"),
              ("plant_sim", params_doc(plant_sim={"lockstep_timeout_s": -1.0}), "lockstep_timeout_s"),
              ("plant_sim", params_doc(plant_sim={"graph_guard.policy": "ignore"}), "graph_guard.policy"),
              ("state_estimator", params_doc(state_estimator={"gain": 2.0}), "gain")]
    assert_nodes_reject(workspace, tmp_path, cases)
