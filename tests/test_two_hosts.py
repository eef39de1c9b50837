"""Plant and controller on two "hosts": two network namespaces joined by a veth pair.

What is validated and why (issue 5, item 6):

* the plant side (plant_sim + state_estimator) runs in one network namespace, the controller
  (adaptive_controller) in another; the two are joined only by a veth pair on a private /30
  (10.213.7.1 / 10.213.7.2, addresses that exist only inside these namespaces). Estimate and target
  odometry go one way, wrench and status the other, through a real network interface;
* the lockstep paper scenario (gains 29, 200 s) run so ends in the state of
  ``rvd.sim.closed_loop.run_closed_loop`` to 1e-9 relative, as on one host (lockstep is deterministic);
* the traffic really crossed the veth: its packet counters grew by at least two datagrams per step
  from the plant's side (estimate and target odometry; /clock too) and one per step back (the
  wrench; the status too), and no node maps any Fast DDS shared memory (namespaces still share
  /dev/shm, and Fast DDS would use it between them);
* nothing of this test leaves the namespaces: each holds only ``lo`` and its veth end and has no
  route but the /30 (no default route, no multicast route; checked before and after the run), every
  node process is inside its namespace (checked by /proc/<pid>/ns/net), no multicast group is joined
  in either namespace during the run, and the test process itself opens no DDS participant.

How DDS is configured: Fast DDS profile ``tests/data/fastdds_netns_unicast.xml`` (through
FASTRTPS_DEFAULT_PROFILES_FILE) with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT, so rmw_fastrtps
uses the profile as it is: a single UDPv4 transport (no shared memory), unicast discovery to the two
namespace addresses only, no multicast locator. FASTDDS_BUILTIN_TRANSPORTS=UDPv4 is set as well.

The namespaces are created and removed by the test (unique names per run, removed also on failure).
Where they cannot be made (not root, no ``ip``, no CAP_NET_ADMIN) the test skips and says why.
"""
import ctypes
import os
import signal
import socket
import struct
import subprocess
import time
from pathlib import Path

import netns_hosts
import numpy as np
import pytest
from ros_harness import LOOP_NODES, node_command, write_params

from rvd.params.scenario import ScenarioConfig
from rvd.sim.closed_loop import run_closed_loop
from rvd.system.launcher import load_results, stop_processes

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.ros

PROFILE = ROOT / "tests" / "data" / "fastdds_netns_unicast.xml"
PLANT_HOST, CONTROLLER_HOST = "a", "b"
PLACEMENT = {"state_estimator": PLANT_HOST, "adaptive_controller": CONTROLLER_HOST, "plant_sim": PLANT_HOST}
# discovery settings of the caller that must not reach the nodes (they would change rmw's setup)
DROPPED_ENV = ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY", "ROS_DISCOVERY_SERVER", "ROS_SUPER_CLIENT",
               "RMW_FASTRTPS_USE_QOS_FROM_XML", "FASTDDS_DEFAULT_PROFILES_FILE", "FASTDDS_ENVIRONMENT_FILE",
               "RMW_IMPLEMENTATION")


@pytest.fixture
def hosts():
    """Two fresh network namespaces joined by a veth pair; always removed afterwards."""
    netns_hosts.remove_stale()                  # pairs left by killed runs of this test
    try:
        pair = netns_hosts.HostPair.create()
    except netns_hosts.Unavailable as exc:
        pytest.skip(f"two-host test needs network namespaces: {exc}")
    try:
        yield pair
    finally:
        errors = pair.close()
        assert not errors, f"network namespaces not removed: {errors}"
        assert not any(Path("/run/netns", n).exists() for n in pair.ns.values())


def own_domain() -> int:
    """A ROS_DOMAIN_ID for this test (the namespaces isolate it anyway: no other participant can reach them)."""
    taken = os.environ.get("ROS_DOMAIN_ID")
    for i in range(100):
        d = 100 + (os.getpid() * 13 + i) % 100
        if str(d) != taken:
            return d
    raise RuntimeError("unreachable")


def _die_with_parent():
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def node_environment(ws, domain: int) -> dict:
    base = {k: v for k, v in os.environ.items() if k not in DROPPED_ENV}
    base.update(ROS_AUTOMATIC_DISCOVERY_RANGE="SYSTEM_DEFAULT", FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE),
                FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
    env = ws.environment(domain, base=base)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(PROFILE)
    return env


def start_in(pair, side, ws, node, params, env, log_dir) -> subprocess.Popen:
    """``ip netns exec <ns> <install>/lib/rvd_ros/<node> --ros-args ...`` (ip execs the node: same pid)."""
    log_dir.mkdir(parents=True, exist_ok=True)
    with open(log_dir / f"{node}.log", "wb") as out:
        return subprocess.Popen(pair.exec_prefix(side) + node_command(ws, node, params), env=env,
                                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True, preexec_fn=_die_with_parent)


def wait_exec(p: subprocess.Popen, node: str, timeout=10.0) -> bool:
    """Wait until ``ip netns exec`` (which enters the namespace first) has replaced itself with the node."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and p.poll() is None:
        try:
            argv = Path(f"/proc/{p.pid}/cmdline").read_bytes().split(b"\0")
        except (FileNotFoundError, ProcessLookupError):
            return False
        if any(a.endswith(f"/{node}".encode()) for a in argv[:2]) and Path(argv[0].decode()).name != "ip":
            return True
        time.sleep(0.005)
    return False


def mapped_dds_shm(pid: int) -> set:
    """Fast DDS shared-memory files (transport segments, port files, data sharing) the process maps."""
    try:
        files = {ln.split()[-1] for ln in Path(f"/proc/{pid}/maps").read_text().splitlines() if "/dev/shm/" in ln}
    except (FileNotFoundError, ProcessLookupError):
        return set()
    return {f for f in files if any(tag in Path(f).name for tag in ("fastrtps", "fastdds", "fast_datasharing"))}


def multicast_groups(pid: int) -> set:
    """IPv4 multicast groups joined in the network namespace of ``pid`` (/proc/<pid>/net/igmp), but 224.0.0.1
    (all hosts, joined by every interface). A Fast DDS participant with multicast discovery joins 239.255.0.1."""
    try:
        text = Path(f"/proc/{pid}/net/igmp").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return set()
    groups = {socket.inet_ntoa(struct.pack("<I", int(ln.split()[0], 16)))
              for ln in text.splitlines() if ln.startswith("\t\t") and ln.split()}
    return groups - {"224.0.0.1"}


def assert_confined(pair):
    """Only lo and the veth end in each namespace, and no route that could lead anywhere else."""
    for side in ("a", "b"):
        assert pair.links(side) == sorted(["lo", pair.veth[side]]), pair.links(side)
        routes = pair.routes(side)
        assert not [r for r in routes if r.startswith(("default", "multicast")) or "via" in r.split()], routes
        assert all(f"dev {pair.veth[side]}" in r or " dev lo " in f"{r} " for r in routes), routes
        main = [r for r in routes if " table " not in r]
        assert main == [f"10.213.7.0/30 dev {pair.veth[side]} proto kernel scope link src {pair.addr[side]}"], main


def test_plant_and_controller_on_two_hosts_match_in_process_loop(hosts, workspace, tmp_path):
    pair = hosts
    assert_confined(pair)
    cfg = ScenarioConfig().with_overrides(controller={"gains": "29", "variant": "full"}, timing={"duration_s": 200.0})
    ref = run_closed_loop(cfg)
    K = len(ref.u)
    results_path = tmp_path / "plant_results.npz"
    # a long lockstep timeout: a loaded machine must not turn a slow step into a timeout here; no discovery
    # within 30 s ends the plant with its own message (exit code 3)
    params = write_params(tmp_path / "params.yaml", cfg, {"plant_sim": {
        "mode": "lockstep", "results_path": str(results_path), "lockstep_timeout_s": 30.0,
        "startup_timeout_s": 30.0}})
    env = node_environment(workspace, own_domain())
    before = {side: pair.counters(side) for side in ("a", "b")}
    procs, shm, groups, failure = {}, set(), set(), None
    try:
        for node in LOOP_NODES:
            procs[node] = start_in(pair, PLACEMENT[node], workspace, node, params, env, tmp_path / "logs")
        for node, p in procs.items():
            # every participant is inside its namespace (ip netns exec enters it, then execs the node)
            assert wait_exec(p, node), f"{node} did not start"
            assert netns_hosts.process_netns(p.pid) == pair.netns_id(PLACEMENT[node]), node
        deadline = time.monotonic() + 70
        while procs["plant_sim"].poll() is None:
            for p in procs.values():
                shm |= mapped_dds_shm(p.pid)
                groups |= multicast_groups(p.pid)
            dead = [n for n, p in procs.items() if n != "plant_sim" and p.poll() is not None]
            if dead:
                failure = f"{dead[0]} exited with code {procs[dead[0]].returncode} before the plant finished"
                break
            if time.monotonic() > deadline:
                failure = "the plant did not finish within 70 s"
                break
            time.sleep(0.02)
        else:
            if procs["plant_sim"].returncode != 0:
                failure = f"plant_sim exited with code {procs['plant_sim'].returncode}"
    finally:
        codes = stop_processes(procs)
    after = {side: pair.counters(side) for side in ("a", "b")}
    logs = "\n".join(f"--- {n}.log\n" + (tmp_path / "logs" / f"{n}.log").read_text(errors="replace")[-1500:]
                     for n in procs)
    assert failure is None, f"{failure}\n{logs}"
    assert all(c == 0 for c in codes.values()), f"exit codes {codes}\n{logs}"
    assert not shm, f"the nodes mapped Fast DDS shared memory: {sorted(shm)}"
    assert not groups, f"multicast groups joined inside the namespaces: {sorted(groups)}"
    assert_confined(pair)

    # traffic crossed the veth, both ways
    d = {side: {k: after[side][k] - before[side][k] for k in after[side]} for side in ("a", "b")}
    print(f"\nveth packets: plant host tx {d['a']['tx_packets']} rx {d['a']['rx_packets']}, "
          f"controller host tx {d['b']['tx_packets']} rx {d['b']['rx_packets']} ({K} steps); "
          f"bytes plant->controller {d['a']['tx_bytes']}, controller->plant {d['b']['tx_bytes']}; "
          f"multicast received {d['a']['rx_multicast']} / {d['b']['rx_multicast']}")
    # per step at least estimate and target odometry one way (and /clock), the wrench (and status) back,
    # each a datagram of its own; both ends count it (tx of one end = rx of the other unless dropped)
    assert min(d["a"]["tx_packets"], d["b"]["rx_packets"]) >= 2 * K, d
    assert min(d["b"]["tx_packets"], d["a"]["rx_packets"]) >= K, d
    assert d["a"]["rx_multicast"] == 0 and d["b"]["rx_multicast"] == 0, d       # unicast only

    # the run is the in-process loop
    r = load_results(results_path)
    assert r["complete"] and r["steps"] == K and r["x"].shape == (K + 1, 12)
    assert r["timeouts"] == 0 and np.all(r["command_state"] == 1)
    err = np.linalg.norm(r["x"][-1] - ref.x[-1]) / np.linalg.norm(ref.x[-1])
    traj = np.abs(r["x"] - ref.x).max() / np.abs(ref.x).max()
    print(f"final state vs run_closed_loop: {err:.2e} relative (whole trajectory {traj:.2e}); "
          f"|r| {np.linalg.norm(r['x'][0, :3]):.2f} m -> {np.linalg.norm(r['x'][-1, :3]):.2e} m; "
          f"{K} steps in {r['loop_wall_s']:.2f} s wall")
    assert err < 1e-9, f"final state differs from run_closed_loop by {err:.2e} (relative)"
    assert traj < 1e-9, f"trajectory differs from run_closed_loop by {traj:.2e} (relative to max |x|)"
    np.testing.assert_allclose(r["t"], ref.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r["h"], ref.h, rtol=0, atol=1e-9)      # h crossed the veth in the status
