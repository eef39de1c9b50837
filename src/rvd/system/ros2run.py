"""``scripts/ros2run PKG EXECUTABLE [ARGS...]`` without ``ros2``: ``ros2 run`` on this workspace (ROS-free).

Also ``ros2run --exec CMD [ARGS...]``: an integrator's own program or script (a ``.py`` file that is
not executable runs with the venv's Python) with the same environment; and ``ros2run --shell``: an
interactive shell (``$SHELL``) with it. Without an exported ROS_DOMAIN_ID both lease a free domain
for the shell or program *and every process started from it*: the lease's lock is inherited and
``RVD_DOMAIN_LEASE`` names the domain, so ``demo.sh`` in that shell takes the domain as its own
(:mod:`rvd.system.domain`, D82); the lease ends when the last of them exits.

Runs ``<install>/<PKG>/lib/<PKG>/<EXECUTABLE>`` of the repository's colcon workspace (built first
if needed, as the launcher does: :class:`rvd.system.launcher.Workspace`; ``RVD_WORKSPACE_BASE``
names another build/install base) with the environment the launcher gives its nodes: the venv,
the install's PYTHONPATH and AMENT_PREFIX_PATH, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless
set, the Fast DDS discovery profile. ROS_DOMAIN_ID: the exported one (a run's, e.g. the one
``demo.sh --controller external`` prints), else a free one of this machine, leased while the
node runs; either way it is printed. Ctrl-C and SIGTERM go to the node; its exit code is
returned. Unknown package or executable, or an invalid ROS_DOMAIN_ID: one line and exit 2.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from rvd.base import exitcodes
from rvd.system import domain as domains
from rvd.system.launcher import RunError, Workspace

USAGE = ("usage: ros2run PKG EXECUTABLE [ARGS...]   (as `ros2 run`; e.g. ros2run rvd_example_pd pd_controller)\n"
         "       ros2run --exec CMD [ARGS...]          (your own program or script, with the run's environment)\n"
         "       ros2run --shell                       (a shell on a leased ROS_DOMAIN_ID, for what you start in it)")


def _say(text: str) -> None:
    print(f"[ros2run] {text}", file=sys.stderr, flush=True)


def executables(ws: Workspace, package: str) -> list[str]:
    d = ws.install / package / "lib" / package
    return sorted(p.name for p in d.iterdir() if p.is_file() and os.access(p, os.X_OK)) if d.is_dir() else []


def own_command(argv: list[str]) -> list[str] | None:
    """``--exec CMD ARGS`` -> the command to run (a ``.py`` file that is not executable: with this Python;
    a name: looked up on PATH); ``--shell`` -> ``$SHELL`` (else bash); None: not one of these."""
    if argv[:1] == ["--shell"] and len(argv) == 1:
        return [os.environ.get("SHELL") or "/bin/bash"]
    if argv[:1] != ["--exec"] or len(argv) < 2:
        return None
    cmd, args = argv[1], argv[2:]
    if cmd.endswith(".py") and Path(cmd).is_file() and not os.access(cmd, os.X_OK):
        return [sys.executable, cmd, *args]
    return [cmd, *args]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    own = own_command(argv)
    if own is None and (len(argv) < 2 or argv[0].startswith("-")):
        print(USAGE, file=sys.stderr)
        return exitcodes.OK if argv[:1] in (["-h"], ["--help"]) else exitcodes.USAGE
    base = os.environ.get("RVD_WORKSPACE_BASE")
    ws = Workspace.under(Path(base)) if base else Workspace()
    try:
        ws.ensure_built(_say)
    except RunError as exc:
        _say(str(exc))
        return exc.code
    if own is not None:
        command = own
    else:
        package, exe, args = argv[0], argv[1], argv[2:]
        path = ws.executable(package, exe)
        if not path.exists():
            have = executables(ws, package)
            _say(
                f"no executable {exe!r} in package {package!r}"
                + (f" (it has: {', '.join(have)})" if have else f" (no such package in {ws.install})")
            )
            return exitcodes.USAGE
        command = [str(path), *args]
    lease = None
    try:
        explicit = os.environ.get("ROS_DOMAIN_ID") or None
        if explicit is not None:
            domain_id = domains.validate(explicit)
            _say(f"ROS_DOMAIN_ID={domain_id} (exported)")
        else:
            lease = domains.lease()
            domain_id = lease.domain_id
            _say(f"ROS_DOMAIN_ID={domain_id} (a free one, leased; export ROS_DOMAIN_ID to join a run's)")
    except domains.DomainError as exc:
        _say(str(exc))
        return exitcodes.USAGE
    env = ws.environment(domain_id)
    if "RVD_PROGRESS" not in os.environ:
        env.pop("RVD_PROGRESS", None)  # the node writes to this terminal, not to a log file
    keep = ()
    if own is not None and lease is not None and lease._fd is not None:
        env[domains.LEASE_ENV] = str(domain_id)  # the lease goes with the shell or program and its children
        keep = (lease._fd,)
        if command == own and argv[0] == "--shell":
            _say(f"a shell on ROS_DOMAIN_ID={domain_id}, leased until it and every process started from it exit")
    try:
        try:
            proc = subprocess.Popen(command, env=env, pass_fds=keep)
        except OSError as exc:
            _say(f"cannot run {command[0]}: {exc}")
            return exitcodes.USAGE
        forward = lambda signum, _frame: proc.send_signal(signum)  # noqa: E731
        previous = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return proc.wait()
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
    finally:
        if lease is not None:
            lease.release()


if __name__ == "__main__":
    sys.exit(main())
