"""Warm starts (rvd.system.warm_start, D88): a script forked from the warm server behaves as the same
script started from its executable: argv, environment, working directory, stdin, output, session, exit
code (its own, a signal's), and the server stops with close(). No DDS here: tests/test_campaign_dds.py
runs a campaign's nodes so started against the in-process rows."""
from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rvd.system.warm_start import WarmStarter

SCRIPT = f"""#!{sys.executable}
import atexit, os, sys, threading, time
atexit.register(lambda: print("atexit"))        # unflushed: only the end's flush shows it
print("argv", sys.argv[1:], flush=True)
print("env", os.environ.get("RVD_WARM_TEST"), flush=True)
print("cwd", os.getcwd(), flush=True)
print("stdin", repr(sys.stdin.read()), flush=True)
print("sid", os.getsid(0) == os.getpid(), flush=True)
print("path0", sys.path[0] == os.path.dirname(os.path.abspath(sys.argv[0])), flush=True)
print("fds", sorted(int(f) for f in os.listdir("/proc/self/fd"))[:3], len(os.listdir("/proc/self/fd")), flush=True)
if sys.argv[1] == "sleep":
    print("sleeping", flush=True)
    time.sleep(60)
if sys.argv[1] == "thread":
    threading.Thread(target=lambda: (time.sleep(0.3), print("thread done", flush=True))).start()
if sys.argv[1] == "pool":                        # its workers end by the threading module's exit hook
    import concurrent.futures
    concurrent.futures.ThreadPoolExecutor(1).submit(lambda: (time.sleep(0.3), print("pool done", flush=True)))
if sys.argv[1] == "raise":
    raise ValueError("boom")
if sys.argv[1] == "interrupt":
    raise KeyboardInterrupt
if sys.argv[1] == "message":
    sys.exit("a message")
if sys.argv[1] == "unflushed":
    sys.stdout.write("no newline, no flush: ")
sys.exit(int(sys.argv[1]) if sys.argv[1].isdigit() else 0)
"""


def _buffered_env() -> dict:
    """The environment without PYTHONUNBUFFERED: Python's own stdout buffered, so that what the end flushes shows."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}


@pytest.fixture(scope="module")
def starter(tmp_path_factory):
    s = WarmStarter(_buffered_env(), [])
    yield s
    script = tmp_path_factory.mktemp("after") / "node"
    script.write_text(SCRIPT)
    assert s.can_start([str(script)])
    s.close()
    assert s.proc.poll() is not None                  # the server is gone
    assert not s.can_start([str(script)])             # the launcher then starts the node cold


def _ended(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def _lines(proc, until: str | None = None, timeout: float = 30.0) -> list[str]:
    """The child's output lines, until EOF (or ``until``), within ``timeout`` (never a hung test)."""
    fd, buf, out = proc.stdout.fileno(), b"", []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not select.select([fd], [], [], max(0.0, deadline - time.monotonic()))[0]:
            continue
        chunk = os.read(fd, 4096)
        if not chunk:
            break
        buf += chunk
        *done, buf = buf.split(b"\n")
        out += [d.decode() for d in done]
        if until is not None and until in out:
            break
    return out


def test_a_forked_script_is_the_script(starter, tmp_path, monkeypatch):
    script = tmp_path / "node"
    script.write_text(SCRIPT)
    script.chmod(0o755)
    assert starter.can_start([str(script)])
    monkeypatch.chdir(tmp_path)
    other = starter.start([str(script), "sleep"], dict(os.environ))     # another child runs meanwhile
    assert _lines(other, until="sleeping")[-1] == "sleeping"
    proc = starter.start([str(script), "3", "--ros-args"], {**os.environ, "RVD_WARM_TEST": "lane 7"})
    lines = _lines(proc)
    other.send_signal(signal.SIGKILL)
    assert other.wait(timeout=30) == -signal.SIGKILL
    assert proc.wait(timeout=30) == 3 and proc.poll() == 3
    assert lines[:6] == ["argv ['3', '--ros-args']", "env lane 7", f"cwd {tmp_path}", "stdin ''", "sid True",
                         "path0 True"], lines
    assert lines[6].startswith("fds [0, 1, 2]"), lines
    cold = subprocess.run([str(script), "3", "--ros-args"], capture_output=True, text=True,
                          env={**os.environ, "RVD_WARM_TEST": "lane 7"}, stdin=subprocess.DEVNULL,
                          start_new_session=True)
    cold_lines = cold.stdout.splitlines()
    assert cold.returncode == 3 and cold_lines[:6] == lines[:6]
    assert lines[6] == cold_lines[6], (lines[6], cold_lines[6])     # the same descriptors: nothing of the server


@pytest.mark.parametrize("mode", ["raise", "interrupt", "message", "thread", "pool", "unflushed", "0"])
def test_it_ends_as_the_interpreter_ends_the_script(starter, tmp_path, mode):
    """An uncaught exception (its traceback, 1), an uncaught KeyboardInterrupt (its traceback, then SIGINT),
    sys.exit with a message (printed, 1), a thread still running (joined), a thread pool left open (its workers
    stopped by the threading module's exit hook), output never flushed (written),
    the atexit functions (run): as the script started from its executable, though the forked child skips
    the teardown of its modules."""
    script = tmp_path / "node"
    script.write_text(SCRIPT)
    script.chmod(0o755)
    proc = starter.start([str(script), mode], _buffered_env())
    warm = _lines(proc)
    code = proc.wait(timeout=30)
    cold = subprocess.run([str(script), mode], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          env=_buffered_env(), stdin=subprocess.DEVNULL, start_new_session=True)
    cold_lines = cold.stdout.splitlines()
    assert code == cold.returncode, (warm, cold_lines)
    unindented = [w for w in warm if not w.startswith(" ")]      # a traceback's frames differ: runpy's are in it
    assert unindented == [c for c in cold_lines if not c.startswith(" ")], (warm, cold_lines)
    assert warm[-1].endswith("atexit") and (mode != "thread" or "thread done" in warm)
    assert mode != "pool" or "pool done" in warm


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_signals_end_it_as_they_end_the_script(starter, tmp_path, sig):
    script = tmp_path / "node"
    script.write_text(SCRIPT)
    script.chmod(0o755)
    proc = starter.start([str(script), "sleep"], dict(os.environ))
    assert _lines(proc, until="sleeping")[-1] == "sleeping"
    assert proc.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=0.2)
    proc.send_signal(sig)
    assert proc.wait(timeout=30) == -sig                      # as Popen says of the script started cold
    with pytest.raises(ProcessLookupError):
        os.kill(proc.pid, 0)                                  # reaped by the server


def test_what_it_cannot_start(starter, tmp_path):
    sh = tmp_path / "wrapper"
    sh.write_text("#!/bin/sh\nexec true\n")
    sh.chmod(0o755)
    other = tmp_path / "other_python"
    other.write_text("#!/usr/bin/python3.99\nprint(1)\n")
    assert not starter.can_start([str(sh)])                   # a shell: started from its executable
    assert not starter.can_start([str(other)])                # another interpreter
    assert not starter.can_start([str(tmp_path / "missing")])


def test_a_server_that_dies_takes_its_nodes_and_says_so(tmp_path):
    """The server SIGKILLed under a running child: the child ends too (its parent-death signal), and the
    launcher's handle sees it end (through its pidfd) instead of taking the lost connection for an exit."""
    script = tmp_path / "node"
    script.write_text(SCRIPT)
    script.chmod(0o755)
    s = WarmStarter(dict(os.environ), [])
    try:
        proc = s.start([str(script), "sleep"], dict(os.environ))
        assert _lines(proc, until="sleeping")[-1] == "sleeping"
        os.kill(s.proc.pid, signal.SIGKILL)
        s.proc.wait(timeout=10)
        assert proc.wait(timeout=30) == -signal.SIGTERM
        assert _ended(proc.pid)        # gone, or a zombie of the init that inherited it: it runs no more
        assert not s.can_start([str(script)]) and s.try_start([str(script), "0"], dict(os.environ)) is None
    finally:
        s.close()


def _segments(pid: int) -> set[str]:
    """The Fast DDS shared-memory segments (not its port files) process ``pid`` maps: its participant's own
    and those of the peers it writes to."""
    maps = Path(f"/proc/{pid}/maps").read_text()
    return {line.split()[-1] for line in maps.splitlines()
            if "/dev/shm/fastrtps_" in line and "port" not in line.rsplit("/", 1)[-1]}


@pytest.mark.ros
@pytest.mark.parametrize("package,node,ready", [("rvd_ros", "adaptive_controller", "activate at t = 0 s"),
                                                ("rvd_example_pd", "pd_controller", "pd_controller: kp_r=")])
def test_a_forked_node_takes_its_participant_with_it(workspace, tmp_path, package, node, ready):
    """A node forked warm (adaptive_controller, a lifecycle node; the PD example, a plain one), then stopped with
    SIGINT: exit 0, and its DDS participant is gone with it, its shared-memory segment removed. The forked child
    skips its modules' teardown (ChildStart.run), and rclpy keeps a lifecycle node's context, so the participant,
    until the garbage collector takes the state machine: without rvd_ros.runtime's release, the segment stayed in
    /dev/shm after every run."""
    from ros_harness import write_params

    from rvd.params.scenario import ScenarioConfig
    from rvd.system import domain
    from rvd.system.launcher import command

    lease = domain.lease()
    env = workspace.environment(lease.domain_id)
    s = WarmStarter(env, [node])
    try:
        params = (write_params(tmp_path / "ctl.yaml", ScenarioConfig()) if package == "rvd_ros"
                  else workspace.share(package, "config", "pd.yaml"))
        proc = s.start(command(workspace, package, node, params, sim_time=True), env)
        out, deadline = [], time.monotonic() + 60
        while not any(ready in line for line in out) and proc.poll() is None and time.monotonic() < deadline:
            out += _lines(proc, timeout=0.5)           # until its start-up's last line: the node is made
        assert any(ready in line for line in out), out
        own = _segments(proc.pid)
        assert own, "no shared-memory segment mapped: the test would tell nothing"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, _lines(proc, timeout=1)
        assert [f for f in own if os.path.exists(f)] == []
    finally:
        s.close()
        lease.release()


FIRST_USES = f"""#!{sys.executable}
import inspect, sys
unmapped = [n for n, m in list(sys.modules.items()) if getattr(m, "__file__", None) and n != "__main__"
            and inspect._filesbymodname.get(n) != m.__file__]
from numba.core.registry import CPUDispatcher
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from lifecycle_msgs.msg import TransitionEvent
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterEvent
from rosgraph_msgs.msg import Clock
from std_srvs.srv import SetBool, Trigger
types = [DiagnosticArray, WrenchStamped, TransitionEvent, Odometry, ParameterEvent, Clock, SetBool, Trigger]
print("type support not loaded", [t.__name__ for t in types if type(t)._TYPE_SUPPORT is None])
print("modules unmapped", len(unmapped), len(sys.modules))
kernels = [k for name, m in list(sys.modules.items()) if name.startswith("rvd.") for k in vars(m).values()
           if isinstance(k, CPUDispatcher)]
loaded = sum(len(k.overloads) for k in kernels)
from rvd.params.guard import GuardConfig
from rvd.params.scenario import VARIANTS, ScenarioConfig
from rvd.sim.controller_session import ControllerSession
for variant in VARIANTS:
    ControllerSession(ScenarioConfig().with_overrides(controller={{"variant": variant}}), GuardConfig(), None).warm_up()
print("kernels compiled or loaded by the warm-up", sum(len(k.overloads) for k in kernels) - loaded, "of", loaded)
"""


@pytest.mark.ros
def test_what_a_node_would_load_at_its_first_use_is_loaded_before_the_fork(workspace, tmp_path):
    """D91: a child of a server started for the run's executables finds the type support of the loop's types
    loaded, inspect's module table complete, each module with its file (rclpy's logger looks its caller up at
    every line), and every kernel the controller's warm-up calls, for every variant of the default scenario,
    already compiled: none of it is paid per node per run.
    Without warm_first_uses each of the three lines fails (tried)."""
    env = workspace.environment(0)
    s = WarmStarter(env, ["plant_sim", "state_estimator", "adaptive_controller"])
    try:
        script = tmp_path / "first_uses"
        script.write_text(FIRST_USES)
        script.chmod(0o755)
        proc = s.start([str(script)], env)
        lines = _lines(proc)
        assert proc.wait(timeout=30) == 0, lines
    finally:
        s.close()
    assert lines[0] == "type support not loaded []", lines
    unmapped, loaded = (int(v) for v in lines[1].split()[-2:])
    assert lines[1].startswith("modules unmapped 0 ") and loaded > 500, lines
    compiled, of = lines[2].split()[-3], int(lines[2].split()[-1])
    assert compiled == "0" and of > 10, lines
