"""A controller the campaign did not write: ``rvd-mc run --engine dds --controller external`` (docs/campaigns.md).

Two ways to hand it each run of a campaign:

* a node the user started and keeps running (``--domain-id N``, one lane): before each run the lane calls
  its ``~/reset`` (:func:`announce_run`, the executable ``run_reset`` of rvd_ros; docs/authority.md);
* the command that starts it (``--controller-command CMD``, any number of lanes): the lane runs it for each
  run on the run's leased domain and stops it when the run ends (:func:`user_controller`, D86), so a node
  that offers no ``~/reset`` starts every run afresh, as the nodes the campaign starts do.
"""
from __future__ import annotations

import signal
import subprocess
from contextlib import contextmanager
from pathlib import Path

COMMAND_LOG = "controller_command.log"      # the user's command's output, in the run's directory


def announce_run(ws, controller_nodes, reset_timeout_s: float, lease, out: Path) -> str:
    """``run_reset NAME/reset ...`` on the lane's domain before a run; '' or why it failed."""
    from rvd.system.description import PACKAGE
    from rvd.system.launcher import spawn

    services = [f"/{n.strip('/')}/reset" for n in controller_nodes]
    cmd = [str(ws.executable(PACKAGE, "run_reset")), *services, "--timeout", repr(reset_timeout_s)]
    with open(out / "run_reset.log", "wb") as log:
        p = spawn(cmd, env=ws.environment(lease.domain_id), stdin=subprocess.DEVNULL, stdout=log,
                  stderr=subprocess.STDOUT, start_new_session=True, die_with_parent=True)
        try:
            code = p.wait(timeout=reset_timeout_s * (len(services) + 1) + 30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            return f"run_reset {' '.join(services)} did not end"
    if code == 0:
        return ""
    text = (out / "run_reset.log").read_text(errors="replace").strip().splitlines()
    why = {3: "offers no ~/reset"}.get(code, "")
    return f"the controller {why or 'was not reset'}: {text[-1] if text else f'run_reset exit {code}'}"


class UserController:
    """The user's controller process of one run; ``exited`` is its exit code if it ended before the run did."""

    def __init__(self, proc: subprocess.Popen | None):
        self.proc, self.exited = proc, None


@contextmanager
def user_controller(command, ws, lease, out: Path):
    """Run ``command`` (an argument list, no shell) on the run's domain for the ``with`` block, then stop it
    as the launcher stops its nodes (SIGINT, SIGTERM, SIGKILL). No command: nothing is started.

    RunError when it cannot be started (the run is then an ``error`` row naming the command)."""
    from rvd.system.launcher import RunError, handle_stop_signals, start_process, stop_processes

    if not command:
        yield UserController(None)
        return
    try:
        proc = start_process(list(command), ws.environment(lease.domain_id), out / COMMAND_LOG)
    except OSError as exc:
        raise RunError(f"--controller-command {command[0]}: cannot start it: {exc.strerror or exc}") from None
    handle = UserController(proc)
    try:
        yield handle
    finally:
        handle.exited = proc.poll()
        previous = handle_stop_signals(signal.SIG_IGN)   # a second Ctrl-C must not leave it running
        try:
            # its own session: the whole group, so that what a wrapper (ros2 run, a shell) started goes too
            stop_processes({"controller_command": proc}, group=True)
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
