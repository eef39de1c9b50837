"""The ROS 2 nodes of rvd_ros as real processes over real DDS (Fast DDS, localhost only).

What is validated and why:

* lockstep over DDS is the in-process loop: the paper scenario (gains 29, 200 s) run as three
  processes (plant_sim -> state_estimator -> adaptive_controller -> plant_sim) ends in the state of
  ``rvd.simulation.run_closed_loop`` to 1e-9 relative, with the same metrics; a second run of the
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
* Ctrl-C: SIGINT to the launcher mid-run stops every node, exit code 0, no child left, and none of
  the Fast DDS shared-memory files the children had mapped is left behind;
* an invalid parameter file stops each node at start-up with exit code 2 and a message naming
  the parameter.

Each test runs on a ROS_DOMAIN_ID of its own (100..199, skipping domains in use on this host) and
stops every process it starts, also on failure.
"""
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "rvd_ros"))

import rvd_system  # noqa: E402

from rvd.config import ScenarioConfig  # noqa: E402
from rvd.metrics import compute_metrics  # noqa: E402
from rvd.simulation import run_closed_loop  # noqa: E402
from rvd_ros.params import params_file_text  # noqa: E402

pytestmark = pytest.mark.ros
PY = sys.executable
_DOMAINS_TAKEN = {int(os.environ.get("ROS_DOMAIN_ID", "0"))}


def fresh_domain() -> int:
    """A ROS_DOMAIN_ID in 100..199 of this test alone: derived from the pid, skipping domains whose
    first participant's shared-memory port exists on this host (someone is using it)."""
    for i in range(100):
        d = 100 + (os.getpid() * 7 + 11 * len(_DOMAINS_TAKEN) + i) % 100
        if d in _DOMAINS_TAKEN or Path(f"/dev/shm/fastrtps_port{7411 + 250 * d}").exists():
            continue
        _DOMAINS_TAKEN.add(d)
        return d
    raise RuntimeError("no free ROS_DOMAIN_ID in 100..199")


@pytest.fixture(scope="session")
def workspace(tmp_path_factory):
    """rvd_ros built with colcon into a temporary build/install (works from a clean clone)."""
    ws = rvd_system.Workspace.under(tmp_path_factory.mktemp("ros_ws"))
    ws.build()
    return ws


def quiet(_):
    pass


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
    runs = [rvd_system.run_system(cfg, mode="lockstep", out_dir=tmp_path / f"run{i}", domain_id=fresh_domain(),
                                  ws=workspace, timeout_s=180, plant_params={"lockstep_timeout_s": 30.0}, log=quiet)
            for i in range(2)]
    r = runs[0].results
    K = len(ref.u)
    assert r["complete"] and r["steps"] == K and r["x"].shape == (K + 1, 12)
    assert r["timeouts"] == 0 and np.all(r["command_state"] == 1)
    err = np.linalg.norm(r["x"][-1] - ref.x[-1]) / np.linalg.norm(ref.x[-1])
    assert err < 1e-9, f"final state differs from run_closed_loop by {err:.2e} (relative)"
    np.testing.assert_allclose(r["t"], ref.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r["h"], ref.h, rtol=0, atol=1e-9)      # h arrives through the status topic
    assert_metrics_agree(runs[0].metrics, compute_metrics(ref.t, ref.x, ref.u, ref.h))
    second = runs[1].results
    for key in ("t", "x", "u", "h"):
        assert np.array_equal(second[key], r[key]), f"two lockstep runs differ in {key}"
    assert all(c == 0 for run in runs for c in run.exit_codes.values())


def test_controller_resets_for_a_restarted_plant(workspace, tmp_path):
    """The estimator and controller stay up while the plant runs twice: both runs are the in-process loop."""
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 5.0})
    ref = run_closed_loop(cfg)
    domain = fresh_domain()
    env = workspace.environment(domain)
    procs = {}
    try:
        for node in ("state_estimator", "adaptive_controller"):
            params = tmp_path / "params.yaml"
            params.write_text(params_file_text(cfg))
            procs[node] = rvd_system.start_node(workspace, node, params, env, tmp_path / "logs")
        for run in range(2):
            f = tmp_path / f"plant{run}.yaml"
            f.write_text(params_file_text(cfg, {"plant_sim": {"results_path": str(tmp_path / f"r{run}.npz"),
                                                              "lockstep_timeout_s": 30.0}}))
            plant = rvd_system.start_node(workspace, "plant_sim", f, env, tmp_path / f"logs{run}")
            procs[f"plant{run}"] = plant
            assert plant.wait(timeout=90) == 0, (tmp_path / f"logs{run}" / "plant_sim.log").read_text()
    finally:
        codes = rvd_system.stop_processes(procs)
    assert codes["adaptive_controller"] == 0 and codes["state_estimator"] == 0
    for run in range(2):
        r = rvd_system.load_results(tmp_path / f"r{run}.npz")
        np.testing.assert_allclose(r["x"], ref.x, rtol=0, atol=1e-9 * np.abs(ref.x).max(), err_msg=f"run {run}")
    assert "new run, controller reset" in (tmp_path / "logs" / "adaptive_controller.log").read_text()


# --- real time ---------------------------------------------------------------------------------

def test_realtime_at_speed_factor_10_converges(workspace, tmp_path):
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 60.0})
    out = rvd_system.run_system(cfg, mode="realtime", speed_factor=10.0, out_dir=tmp_path, domain_id=fresh_domain(),
                                ws=workspace, timeout_s=120, log=quiet)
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

class Responder:
    """A stand-in controller: answers /rvd/relative/truth with u(k), except at the steps in ``skip``."""

    def __init__(self, domain: int, T: float, skip: set):
        import rclpy
        from geometry_msgs.msg import WrenchStamped
        from nav_msgs.msg import Odometry
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock

        from rvd_ros import conversions as cv
        from rvd_ros.interfaces import CLOCK_TOPIC, LOOP_QOS, TARGET_TOPIC, TRUTH_TOPIC, WRENCH_TOPIC

        self.cv, self.T_ns, self.skip = cv, cv.seconds_to_ns(T), skip
        self.truth, self.target_stamps, self.clock_stamps = {}, [], []
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("responder", context=self.ctx)
        self.pub = self.node.create_publisher(WrenchStamped, WRENCH_TOPIC, LOOP_QOS)
        self.node.create_subscription(Odometry, TRUTH_TOPIC, self._on_truth, LOOP_QOS)
        self.node.create_subscription(Odometry, TARGET_TOPIC,
                                      lambda m: self.target_stamps.append(cv.stamp_to_ns(m.header.stamp)), LOOP_QOS)
        self.node.create_subscription(Clock, CLOCK_TOPIC,
                                      lambda m: self.clock_stamps.append(cv.stamp_to_ns(m.clock)), 10)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    @staticmethod
    def wrench(k: int) -> np.ndarray:
        return np.array([1.0 + k, -0.5 * k, 0.25, 0.01 * k, -0.02, 0.003 * k])

    def _on_truth(self, msg):
        stamp, x = self.cv.relative_state_from_msg(msg)
        k, rem = divmod(stamp, self.T_ns)
        assert rem == 0
        self.truth[k] = x
        if k not in self.skip:
            self.pub.publish(self.cv.wrench_msg(stamp, self.wrench(k)))

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        import rclpy
        self._stop.set()
        self.thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def run_plant_alone(workspace, tmp_path, params, domain, *helpers):
    """Run plant_sim to its end against in-test stand-ins (closed afterwards); it must exit 0."""
    procs = {}
    try:
        procs["plant_sim"] = rvd_system.start_node(workspace, "plant_sim", params, workspace.environment(domain),
                                                   tmp_path / "logs")
        assert procs["plant_sim"].wait(timeout=90) == 0, (tmp_path / "logs" / "plant_sim.log").read_text()
    finally:
        rvd_system.stop_processes(procs)
        for h in helpers:
            h.close()


@pytest.mark.parametrize("policy", ["hold_last", "zero"])
def test_lockstep_timeout_policy(workspace, tmp_path, policy):
    T, K, skip = 0.1, 15, {3, 4, 9}
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": K * T})
    params = tmp_path / "params.yaml"
    results = tmp_path / "plant.npz"
    params.write_text(params_file_text(cfg, {"plant_sim": {"lockstep_timeout_s": 0.5, "timeout_policy": policy,
                                                            "results_path": str(results)}}))
    domain = fresh_domain()
    responder = Responder(domain, T, skip)
    run_plant_alone(workspace, tmp_path, params, domain, responder)
    r = rvd_system.load_results(results)
    assert r["complete"] and r["timeouts"] == len(skip) and r["stale_commands"] == 0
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
    cmd = [PY, str(ROOT / "scripts" / "run_system.py"), "--mode", "realtime", "--speed-factor", "1",
           "--duration", "60", "--out", str(out), "--domain-id", str(fresh_domain()),
           "--workspace-base", str(workspace.install.parent), "--timeout", "120"]
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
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
        pids = json.loads((out / "pids.json").read_text())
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
    assert launcher.returncode == 0, output
    assert "interrupted" in output and "exit codes {'state_estimator': 0, 'adaptive_controller': 0, 'plant_sim': 0}" \
        in output, output
    assert not [n for n, p in pids.items() if _alive(p)], "orphaned node processes"
    in_use = _all_mapped_shm()               # other live processes on this host may share port files
    # files that existed before the run are not the nodes' (Fast DDS reuses orphaned port files of
    # earlier processes on this host, e.g. fastrtps_port7003, and does not remove them)
    left = {f for f in shm if Path(f).exists()} - in_use - before
    assert not left, f"shared memory of the nodes left behind: {sorted(left)}"
    # (files that appeared but that the nodes never mapped belong to other processes on the host)
    partial = rvd_system.load_results(out / "plant_results.npz")     # the plant saved the run so far
    assert not partial["complete"] and 0 < partial["steps"] < 600
    # the launcher records by default, bag_recorder composed with the plant: its bag was closed too
    assert (out / f"{out.name}_0.mcap").exists() and (out / "metadata.yaml").exists(), \
        "bag_recorder in plant_sim's process did not close its bag"


# --- invalid parameters --------------------------------------------------------------------------

def _params_doc(**node_sections):
    doc = yaml.safe_load(params_file_text())
    for node, values in node_sections.items():
        doc.setdefault(node, {"ros__parameters": {}})["ros__parameters"].update(values)
    return doc



def start_with_param_files(workspace, tmp_path, cases, timeout_s=90):
    """Start each (node, params document) as its own process; return [(returncode, stdout, stderr)]."""
    env = workspace.environment(fresh_domain())
    procs, outputs = {}, {}
    try:
        for i, (node, doc) in enumerate(cases):
            f = tmp_path / f"bad{i}.yaml"
            f.write_text(yaml.safe_dump(doc, sort_keys=False))
            procs[i] = subprocess.Popen(rvd_system.node_command(workspace, node, f), env=env, text=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        outputs = {i: p.communicate(timeout=timeout_s) for i, p in procs.items()}
    finally:
        rvd_system.stop_processes({str(i): p for i, p in procs.items()})
    return [(procs[i].returncode, *outputs[i]) for i in range(len(cases))]


def assert_nodes_reject(workspace, tmp_path, cases):
    """Every (node, params document, field) case exits 2 with a message naming the field."""
    results = start_with_param_files(workspace, tmp_path, [(n, d) for n, d, _ in cases])
    for (node, _, field), (code, out, err) in zip(cases, results):
        assert code == 2, f"{node}: exit {code}\n{out}\n{err}"
        assert f"invalid parameter: {field}:" in err, f"{node} should name {field}:\n{err}"

def test_invalid_parameters_stop_each_node_naming_the_field(workspace, tmp_path):
    bad_mass = _params_doc()
    bad_mass["/**"]["ros__parameters"]["scenario"]["spacecraft"]["mass_kg"] = -60.0
    unknown_key = _params_doc()
    unknown_key["/**"]["ros__parameters"]["scenario"]["network"]["nodez"] = 100
    cases = [(node, bad_mass, "scenario.spacecraft.mass_kg") for node in rvd_system.NODES]
    cases += [("adaptive_controller", unknown_key, "scenario.network.nodez"),
              ("plant_sim", _params_doc(plant_sim={"mode": "warp"}), "mode"),
              ("plant_sim", _params_doc(plant_sim={"lockstep_timeout_s": -1.0}), "lockstep_timeout_s"),
              ("state_estimator", _params_doc(state_estimator={"gain": 2.0}), "gain")]
    assert_nodes_reject(workspace, tmp_path, cases)
