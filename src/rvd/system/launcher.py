"""Build the ROS 2 workspace and run a :class:`RunDescription` as separate OS processes (ROS-free).

Each process is started as ``ros2 run <package> <executable>`` would start it: the executable
``<install>/<pkg>/lib/<pkg>/<exe>`` with ``--ros-args --params-file <out>/params.yaml`` in the
environment ``source install/setup.bash`` gives, on a DDS domain of the run's own
(:mod:`rvd.system.domain`) with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``. The plant ends
the run; the others are then stopped with SIGINT (SIGTERM, SIGKILL if they do not exit).
Warnings and errors the nodes log are echoed on the console as they come (what changes what
the user gets is never only in the logs). Metrics come from the plant's results file with
:mod:`rvd.sim.metrics`, as in ``rvd-sim``.

Used by ``scripts/demo.sh`` (:mod:`rvd.system.cli`), the benchmarks and the tests.
"""
from __future__ import annotations

import ctypes
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

from rvd.base import exitcodes
from rvd.base.keys import KeyTable, keys
from rvd.params.nodes import process_sim_time
from rvd.system import domain as domains
from rvd.system.description import PACKAGE, PD_PACKAGE, RECORDER, RunDescription
from rvd.system.run_progress import RunProgress

REPO = Path(__file__).resolve().parents[3]          # src/rvd/system/launcher.py -> the repository
STOP_GRACE_S = (5.0, 2.0)        # wait after SIGINT, then after SIGTERM, before SIGKILL
PACKAGES = (PACKAGE, PD_PACKAGE)
EXECUTABLES = {PACKAGE: ("plant_sim", "state_estimator", "adaptive_controller", RECORDER, "bag_player", "compose",
                         "scene_publisher", "live_view", "run_reset"),
               PD_PACKAGE: ("pd_controller",)}
_CONSOLE_LEVELS = re.compile(r"^\[(WARN|ERROR|FATAL)\]")


# --- Ctrl-C ------------------------------------------------------------------------------

_SIGNALLED = threading.Event()


def _interrupt(signum, frame):
    _SIGNALLED.set()
    raise KeyboardInterrupt


@contextmanager
def interrupts_recorded():
    """SIGINT and SIGTERM raise KeyboardInterrupt and are remembered.

    Python swallows an exception raised inside some callbacks ("Exception ignored in ...", as
    in logging's at-fork handler, see :func:`spawn`): :func:`interrupt_point` raises it again,
    so no Ctrl-C is lost.
    """
    _SIGNALLED.clear()
    previous = handle_stop_signals(_interrupt)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def handle_stop_signals(handler) -> dict:
    """SIGINT and SIGTERM to ``handler``; the previous handlers, or {} off the main thread (a Dask worker's
    thread, rvd.system.dask_lanes), where signals are not this code's to take and stay as they are."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}


def interrupt_point() -> None:
    """Raise KeyboardInterrupt if a signal arrived whose KeyboardInterrupt was swallowed."""
    if _SIGNALLED.is_set():
        raise KeyboardInterrupt


class RunError(RuntimeError):
    """The workspace did not build, a node failed, or the run timed out; ``code`` is the exit code to give."""

    def __init__(self, text: str, code: int = exitcodes.FAILURE):
        super().__init__(text)
        self.code = code


# --- the workspace ----------------------------------------------------------------------

def _default_src() -> Path:
    return Path(os.environ.get("RVD_ROS2_WS") or REPO / "ros2_ws") / "src"


@dataclass
class Workspace:
    """A colcon workspace: sources, and where build, install and log go."""
    src: Path = field(default_factory=_default_src)
    build_base: Path = field(default_factory=lambda: _default_src().parent / "build")
    install: Path = field(default_factory=lambda: _default_src().parent / "install")
    log_base: Path = field(default_factory=lambda: _default_src().parent / "log")

    @classmethod
    def under(cls, base: Path, src: Path | None = None) -> "Workspace":
        """Build, install and log below ``base`` (e.g. a temporary directory)."""
        base = Path(base)
        return cls(src=Path(src) if src else _default_src(), build_base=base / "build", install=base / "install",
                   log_base=base / "log")

    @property
    def stamp(self) -> Path:
        return self.install / f".{PACKAGE}_built"

    def executable(self, package: str, exe: str) -> Path:
        return self.install / package / "lib" / package / exe

    def share(self, package: str, *parts) -> Path:
        return self.install.joinpath(package, "share", package, *parts)

    def needs_build(self) -> bool:
        """True when install/ lacks an executable or a source file is newer than the last build."""
        if not self.stamp.exists() or not all(self.executable(p, e).exists()
                                               for p, exes in EXECUTABLES.items() for e in exes):
            return True
        built = self.stamp.stat().st_mtime
        for p in (f for pkg in PACKAGES for f in (self.src / pkg).rglob("*")):
            if p.is_file() and "__pycache__" not in p.parts and p.stat().st_mtime > built:
                return True
        return False

    def build(self, log=None) -> None:
        """``colcon build --packages-up-to rvd_ros rvd_example_pd`` into this workspace's build/install/log."""
        if not self.src.is_dir():
            raise RunError(f"no ROS 2 workspace sources at {self.src} (set RVD_ROS2_WS)")
        colcon = Path(sys.executable).with_name("colcon")
        cmd = [str(colcon) if colcon.exists() else "colcon", "--log-base", str(self.log_base), "build",
               "--base-paths", str(self.src), "--build-base", str(self.build_base),
               "--install-base", str(self.install), "--packages-up-to", *PACKAGES,
               "--event-handlers", "console_direct-", "console_start_end+"]
        t0 = time.time()
        proc = spawn(cmd, cwd=self.src.parent, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                     start_new_session=True)
        lines = []
        try:
            for line in proc.stdout:                    # colcon's "Starting >>> pkg" / "Finished <<< pkg [2.1s]"
                interrupt_point()
                lines.append(line)
                if log and (line.startswith(("Starting", "Finished", "Failed", "Summary"))):
                    log(f"[colcon] {line.rstrip()} ({time.time() - t0:.0f} s)")
            code = proc.wait()
            interrupt_point()
        except KeyboardInterrupt:
            _stop_build(proc)
            raise
        if code != 0:
            raise RunError(f"colcon build failed ({' '.join(cmd)}):\n{''.join(lines)[-4000:]}")
        self.stamp.parent.mkdir(parents=True, exist_ok=True)
        self.stamp.write_text(f"{t0}\n")
        os.utime(self.stamp, (t0, t0))   # sources edited during the build stay "newer"

    def ensure_built(self, log=print) -> None:
        if self.needs_build():
            log(f"[rvd] building {', '.join(PACKAGES)} with colcon into {self.install}")
            self.build(log)

    def environment(self, domain_id: int, base: dict | None = None) -> dict:
        """The child environment: ``source install/setup.bash`` plus the DDS settings."""
        env = dict(os.environ if base is None else base)
        prefixes = [self.install / pkg for pkg in PACKAGES]
        site = [str(s[-1]) for s in (sorted(pre.glob("lib/python3*/site-packages")) for pre in prefixes) if s]
        if site:
            env["PYTHONPATH"] = os.pathsep.join(site + [p for p in [env.get("PYTHONPATH")] if p])
        venv = Path(sys.prefix)
        ament = [str(pre) for pre in prefixes] + ([str(venv)] if (venv / "share" / "ament_index").exists() else [])
        ament += [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p and p not in ament]
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(ament)
        env["ROS_DOMAIN_ID"] = str(domains.validate(domain_id))
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        profile = self.share(PACKAGE, "config", "fastdds_discovery.xml")
        if profile.exists():
            env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile))
        env["PYTHONUNBUFFERED"] = "1"
        env.setdefault("RVD_PROGRESS", "0")          # the nodes' logs are files: no progress bars there
        return env


BUILD_STOP_S = (10.0, 5.0)   # an interrupted colcon's grace after SIGINT, then after SIGTERM [s]


def _stop_build(proc) -> None:
    """Ctrl-C during the build: colcon's session stopped as the nodes are (:func:`stop_processes`: SIGINT, then
    SIGTERM and SIGKILL after BUILD_STOP_S). Seen once in CI under load: colcon deadlocked in its own shutdown
    (its event thread waiting for a logging lock its interrupted main thread held, the main thread joining it,
    SIGINT ignored from then on); SIGTERM ends it."""
    stop_processes({"colcon": proc}, grace=BUILD_STOP_S, group=True)


# --- processes ------------------------------------------------------------------------------

def _find_prctl():
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _find_prctl()    # resolved here, not in the forked child (a dlopen there can deadlock a threaded parent)


def set_parent_death_signal() -> None:
    """SIGTERM to this process when its parent dies without cleaning up (Linux): a preexec of the
    launcher's children, and of the warm server's (rvd.system.warm_start)."""
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGTERM)   # PR_SET_PDEATHSIG


def command(ws: Workspace, package: str, exe: str, params_file: Path, extra=(), args=(), sim_time=False) -> list[str]:
    """The command line of one process, as ``ros2 run <package> <exe> [args] --ros-args ...`` (+ ``extra``)."""
    cmd = [str(ws.executable(package, exe)), *args, "--ros-args", "--params-file", str(params_file)]
    if sim_time:
        cmd += ["-p", "use_sim_time:=true"]
    return cmd + list(extra)


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def spawn(cmd, *, die_with_parent: bool = False, **popen) -> subprocess.Popen:
    """``subprocess.Popen`` with SIGINT and SIGTERM held back while it forks.

    A Ctrl-C then arrives just after, where KeyboardInterrupt can be caught: raised inside
    fork's callbacks (logging's at-fork lock handler), Python swallowed it with a printed
    traceback and the run went on. The child starts with both signals as usual.
    """
    def child():
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
        if die_with_parent:
            set_parent_death_signal()

    held = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        return subprocess.Popen(cmd, preexec_fn=child, **popen)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)


def start_process(cmd: list[str], env: dict, log_path: Path) -> subprocess.Popen:
    """Start one process in its own session (Ctrl-C on the terminal reaches only the launcher), output to a log."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "wb") as out:
        return spawn(cmd, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                     start_new_session=True, die_with_parent=True)


def start_node(ws: Workspace, node: str, params_file: Path, env: dict, log_dir: Path, extra=(),
               log_name: str | None = None, args=(), package: str = PACKAGE) -> subprocess.Popen:
    """Start one executable of a package (``node``) with the run's parameter file (its clock:
    :data:`rvd.params.nodes.NODE_CLOCKS`)."""
    sim = process_sim_time(node, tuple(args))
    return start_process(command(ws, package, node, params_file, extra, args, sim_time=sim), env,
                         log_dir / f"{log_name or node}.log")


def stop_processes(procs: dict[str, subprocess.Popen], grace=STOP_GRACE_S, group: bool = False) -> dict[str, int]:
    """SIGINT to every live process, wait; then SIGTERM, wait; then SIGKILL. Returns exit codes.

    ``group``: each process leads its own session (``start_new_session``) and the signals go to its
    whole process group, which is waited for too (a wrapper's children: ``ros2 run``, a shell)."""
    def alive(p) -> bool:
        if p.poll() is None:
            return True
        if group:
            try:
                os.killpg(p.pid, 0)
                return True
            except (ProcessLookupError, PermissionError):
                return False
        return False

    for sig, wait_s in ((signal.SIGINT, grace[0]), (signal.SIGTERM, grace[1]), (signal.SIGKILL, 5.0)):
        live = [p for p in procs.values() if alive(p)]
        if not live:
            break
        for p in live:
            try:
                os.killpg(p.pid, sig) if group else p.send_signal(sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(alive(p) for p in live):
            time.sleep(0.02)
    return {n: p.wait() for n, p in procs.items()}


class NodeOutput:
    """One process's output through a pipe: each line is appended to its log file and handed to
    ``on_line(name, line)`` at once. The console does not depend on the log file: when the disk of
    the output directory is full, the file's copy of a line is lost (counted in ``unwritten``),
    never the line (a full disk had swallowed the recorder's own "RECORDING STOPPED")."""

    def __init__(self, name: str, proc: subprocess.Popen, log_path: Path, on_line):
        self.name, self.proc, self.on_line = name, proc, on_line
        self.tail: deque[bytes] = deque(maxlen=100)    # the last lines, for a failure's message
        self.unwritten = 0
        try:
            self._file = open(log_path, "ab", buffering=0)
        except OSError:
            self._file = None
        self._thread = threading.Thread(target=self._pump, name=f"rvd-log-{name}", daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        for raw in iter(self.proc.stdout.readline, b""):
            self.tail.append(raw)
            try:
                if self._file is None:
                    raise OSError
                self._file.write(raw)
            except OSError:
                self.unwritten += 1
            self.on_line(self.name, raw.decode("utf-8", "replace").rstrip("\r\n"))
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass

    def join(self, timeout: float = 2.0) -> None:
        self._thread.join(timeout)

    def text(self, limit: int = 1500) -> str:
        return b"".join(self.tail).decode("utf-8", "replace")[-limit:]


def start_piped(name: str, cmd: list[str], env: dict, log_path: Path, on_line,
                starter=None) -> tuple[subprocess.Popen, NodeOutput]:
    """:func:`start_process`, its output taken by a :class:`NodeOutput`; forked from ``starter`` (a lane's
    :class:`rvd.system.warm_start.WarmStarter`) when it can start ``cmd``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log_path.touch()
    proc = None
    if starter is not None and starter.can_start(cmd):
        proc = starter.try_start(cmd, env)    # None: nothing was forked (the server went away): start it cold
    if proc is None:
        proc = spawn(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                     start_new_session=True, die_with_parent=True)
    return proc, NodeOutput(name, proc, log_path, on_line)


class LogEcho:
    """Echo the WARN/ERROR/FATAL lines of the nodes on the console while they run (given by their
    :class:`NodeOutput`, from several threads).

    ``progress`` (optional) is given every other line of the plant's log (its progress lines:
    :class:`rvd.system.run_progress.RunProgress`).
    """

    def __init__(self, out=None, progress=None):
        self.out = out or (lambda s: print(s, file=sys.stderr, flush=True))
        self.progress = progress
        self.lines: list[str] = []
        self._lock = threading.Lock()

    def line(self, name: str, line: str) -> None:
        with self._lock:
            if _CONSOLE_LEVELS.match(line):
                self.lines.append(line)
                self.out(f"[{name}] {line}")
            elif self.progress is not None and name == "plant_sim":
                self.progress(line)


# --- one run ----------------------------------------------------------------------------------

#: The keys of ``run.json`` (the run's record beside its results; docs/plant.md, generated from this table).
RUN_JSON_KEYS = KeyTable("run.json", keys(
    ("command", "the launcher's command line (argv)"),
    ("cwd", "its working directory"),
    ("label", "controller variant and gains (or the third-party controller)"),
    ("mode", "`lockstep` or `realtime`"),
    ("domain_id", "the ROS_DOMAIN_ID of the run (leased)"),
    ("processes", "every process started: its command line"),
    ("pids", "their process ids"),
    ("warm_started", "the processes forked from the lane's warm server, their imports done (D88); [] when "
                     "every one was started from its executable"),
    ("started_utc", "when the processes were started (UTC, ISO 8601, to the millisecond)"),
    ("git_commit", "the rvd commit (`unknown` outside a git checkout)"),
    ("git_dirty", "`true` when tracked files differ from that commit"),
    ("ended_utc", "when the run ended (written at the end)"),
    ("exit_codes", "every process's exit code (written at the end; negative: killed by that signal; "
                   "-14, SIGALRM: its own alarm ended a teardown that hung after its work was done, D87)"),
    ("end_reason", "the plant's end reason (`completed`, `diverged`, `intrusion`, `no controller`, ...)"),
    ("steps", "steps done of the steps planned (`n / K`)"),
))


class RunRecord:
    """``run.json``: written when the processes are up, completed when the run ended (atomically)."""

    def __init__(self, out_dir: Path, desc, domain_id: int, pids: dict, commands: dict, warm_started=()):
        from rvd.recording.run_info import software_info

        sw = software_info()
        self.path = Path(out_dir) / "run.json"
        self.data = {"command": list(sys.argv), "cwd": os.getcwd(), "label": desc.label(), "mode": desc.mode,
                     "domain_id": domain_id, "processes": {n: [str(a) for a in c] for n, c in commands.items()},
                     "pids": pids, "warm_started": list(warm_started), "started_utc": _utc_now(),
                     "git_commit": sw["git_commit"], "git_dirty": sw["git_dirty"]}

    def write(self) -> None:
        tmp = self.path.with_name(".run.json.tmp")
        try:
            tmp.write_text(json.dumps(self.data, indent=2) + "\n")
            os.replace(tmp, self.path)
        except OSError:
            pass                                  # a full disk: the run goes on (its results say where)

    def ended(self, codes: dict, results: dict | None) -> None:
        self.data.update(ended_utc=_utc_now(), exit_codes={n: int(c) for n, c in codes.items()})
        if results is not None:
            self.data.update(end_reason=str(results.get("end_reason", "")),
                             steps=f"{int(results['steps'])} / {int(results['steps_planned'])}")
        self.write()


def _utc_now() -> str:
    from datetime import datetime, timezone
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


@dataclass
class RunOutcome:
    """What a run left: results (the plant's npz as a dict), metrics, exit codes, paths."""
    out_dir: Path
    results: dict | None
    metrics: dict | None
    exit_codes: dict
    pids: dict
    domain_id: int
    interrupted: bool = False
    label: str = ""
    logs: dict = field(default_factory=dict)
    bag: Path | None = None          # the bag directory (= out_dir) when a bag was written
    results_path: Path | None = None
    warnings: list = field(default_factory=list)

    @property
    def intrusions(self) -> list:
        r = self.results or {}
        text = r.get("intrusions_json", "[]")
        return json.loads(text) if isinstance(text, str) else []

    @property
    def altered(self) -> list:
        text = (self.results or {}).get("altered_json", "[]")
        return json.loads(str(text)) if text is not None else []

    @property
    def stuck_teardowns(self) -> list:
        """Nodes whose teardown hung after their work was done, ended by their own alarm (D87)."""
        return [n for n, c in self.exit_codes.items() if c == -exitcodes.TEARDOWN_SIGNAL]

    @property
    def diverged(self) -> str:
        return str((self.results or {}).get("diverged", "") or "")

    def exit_code(self) -> int:
        """The launcher's exit code for this run (rvd.base.exitcodes)."""
        if self.interrupted:
            return exitcodes.INTERRUPTED
        if self.results is None:
            return exitcodes.FAILURE
        if self.intrusions:
            return exitcodes.INTRUDED
        if self.diverged:
            return exitcodes.DIVERGED
        if str(self.results.get("end_reason", "")) in ("no controller", "controller lost"):
            return exitcodes.NO_CONTROLLER
        stuck = self.stuck_teardowns           # their work done and written: named, not a failed run
        if any(c != 0 for n, c in self.exit_codes.items() if n != "plant_sim" and n not in stuck):
            return exitcodes.FAILURE
        if self.altered:
            return exitcodes.ALTERED
        if any(c != 0 for n, c in self.exit_codes.items() if n not in stuck):
            return exitcodes.FAILURE
        return exitcodes.OK


def load_results(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as d:
        return {k: (d[k].item() if d[k].shape == () else d[k]) for k in d.files}


def _bag_written(out_dir: Path) -> bool:
    return any(p.stat().st_size > 8 for p in out_dir.glob("*.mcap"))


def run(desc: RunDescription, *, out_dir: Path | None = None, domain_id: int | domains.Lease | None = None,
        ws: Workspace | None = None, timeout_s: float | None = None, log=print, on_started=None,
        launch_command: str = "", pd_params_file: Path | None = None, echo: bool = True,
        progress: bool | None = None, build: bool = True, starter=None) -> RunOutcome:
    """Run ``desc`` over DDS to its end; returns the outcome.

    ``starter``: a lane's warm server (:class:`rvd.system.warm_start.WarmStarter`, D88): the nodes are forked
    from it, their imports done; run.json names them (``warm_started``).
    ``build`` False: the caller built ``ws`` (a campaign's lanes: every run on the nodes built at its
    start, never a colcon build racing another lane's nodes when a source changes mid-campaign).

    ``domain_id``: the DDS domain: None for a free one (leased for the run), an id (it must be
    free: DomainError otherwise), or a :class:`rvd.system.domain.Lease` the caller holds (a test
    that brings its own participants onto the domain first).
    ``on_started(procs)`` is called once all processes are started. ``progress`` (default: as
    ``echo``) shows the run's progress from the plant's log (:mod:`rvd.system.run_progress`).
    KeyboardInterrupt (Ctrl-C, or
    SIGTERM mapped to it by the command line) stops the nodes cleanly and returns with
    ``interrupted=True``. RunError when a node fails (its ``code``: 2 for invalid parameters).
    """
    from rvd.sim.metrics import compute_metrics, network_coverage

    ws = ws or Workspace()
    if build:
        ws.ensure_built(log)
    out_dir = Path(out_dir or Path.cwd() / "runs" / datetime.now().strftime("%Y%m%d-%H%M%S"))
    if desc.record and out_dir.is_dir() and ((out_dir / "metadata.yaml").exists() or any(out_dir.glob("*.mcap"))):
        raise RunError(f"{out_dir} already holds a bag: choose another --out or --bag-name", exitcodes.USAGE)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"cannot create the output directory {out_dir}: {exc.strerror or exc}") from None
    results_path = out_dir / "plant_results.npz"
    results_path.unlink(missing_ok=True)
    fallback = Path(tempfile.mkdtemp(prefix="rvd-results-"))
    desc.plant.setdefault("results_path", str(results_path))
    desc.plant.setdefault("results_fallback_dir", str(fallback))
    if desc.record:
        desc.recorder.setdefault("output_dir", str(out_dir.resolve().parent))
        desc.recorder.setdefault("bag_name", out_dir.resolve().name)
        desc.recorder.setdefault("launch_command", launch_command)
        if desc.controller == "external":    # hold truth (and so the plant) until the controller is heard
            desc.recorder.setdefault("last_topics_timeout_s", 0.0)
    if desc.view:
        _check_view(desc, log)
    params = out_dir / "params.yaml"
    try:
        params.write_text(desc.params_text())
    except OSError as exc:
        raise RunError(f"cannot write {params}: {exc.strerror or exc}") from None
    pd_params = Path(pd_params_file) if pd_params_file else ws.share(PD_PACKAGE, "config", "pd.yaml")
    own_lease = not isinstance(domain_id, domains.Lease)
    lease = domains.lease(domain_id) if own_lease else domain_id
    env = ws.environment(lease.domain_id)
    log(f"[rvd] {desc.label()}, {desc.mode}, {desc.cfg.timing.duration_s:g} s on ROS_DOMAIN_ID={lease.domain_id}; "
        f"output in {out_dir}{f' (recorded, recorder {desc.recorder_placement})' if desc.record else ''}")
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}
    pids: dict[str, int] = {}
    record = None
    codes: dict[str, int] = {}
    interrupted = False
    failure = None
    recorder_died = False
    echoer = shown = None
    t0 = time.monotonic()
    outputs: dict[str, NodeOutput] = {}
    try:
        if echo:
            shown = RunProgress(desc.cfg.timing.duration_s, "run") if (echo if progress is None else progress) else None
            echoer = LogEcho(log, progress=shown.line if shown else None)
        on_line = echoer.line if echoer is not None else (lambda name, line: None)
        commands = {}
        for spec in desc.processes():
            pfile = pd_params if spec.own_params_file else params
            cmd = command(ws, spec.package, spec.executable, pfile, args=spec.args, sim_time=spec.sim_time)
            commands[spec.name] = cmd
            logs[spec.name] = out_dir / "logs" / f"{spec.name}.log"
            procs[spec.name], outputs[spec.name] = start_piped(spec.name, cmd, env, logs[spec.name], on_line, starter)
            interrupt_point()
        if desc.controller == "external":
            log(f"[rvd] no controller started: the plant waits up to {desc.plant_values()['startup_timeout_s']:g} s "
                f"for one node publishing /rvd/wrench_cmd on ROS_DOMAIN_ID={lease.domain_id}, e.g.:\n"
                f"  ROS_DOMAIN_ID={lease.domain_id} ./scripts/ros2run rvd_example_pd pd_controller --ros-args "
                f"--params-file {pd_params} -p use_sim_time:=true")
        pids = {n: p.pid for n, p in procs.items()}
        warm = [n for n, p in procs.items() if not isinstance(p, subprocess.Popen)]
        record = RunRecord(out_dir, desc, lease.domain_id, pids, commands, warm)
        record.write()
        if on_started:
            on_started(procs)
        plant = procs["plant_sim"]
        while plant.poll() is None:
            interrupt_point()
            dead = [n for n, p in procs.items() if p.poll() is not None and n not in (RECORDER, "plant_sim")]
            if RECORDER in procs and procs[RECORDER].poll() is not None and not recorder_died:
                recorder_died = True
                log(f"[rvd] {RECORDER} exited with code {procs[RECORDER].returncode}; the run goes on "
                    f"(finalize the bag with: rvd-bag repair {out_dir})")
            if dead:
                code = procs[dead[0]].returncode
                failure = RunError(f"{dead[0]} exited with code {code} before the plant finished",
                                   exitcodes.USAGE if code == exitcodes.USAGE else exitcodes.FAILURE)
                break
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                failure = RunError(f"run did not finish within {timeout_s} s")
                break
            try:
                plant.wait(timeout=0.05)               # returns as the plant ends
            except subprocess.TimeoutExpired:
                pass
        else:
            code = plant.returncode
            if code not in (exitcodes.OK, exitcodes.DIVERGED, exitcodes.INTRUDED, exitcodes.NO_CONTROLLER,
                            exitcodes.ALTERED, -exitcodes.TEARDOWN_SIGNAL):
                failure = RunError(f"plant_sim exited with code {code} ({exitcodes.NAMES.get(code, 'crashed')})",
                                   code if code == exitcodes.USAGE else exitcodes.FAILURE)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        # a second Ctrl-C (or a SIGTERM) must not cut the cleanup short
        previous = handle_stop_signals(signal.SIG_IGN)
        try:
            codes = stop_processes({n: p for n, p in procs.items() if n != RECORDER})
            if RECORDER in procs:         # last, so that it records the other nodes' final messages
                codes.update(stop_processes({RECORDER: procs[RECORDER]}))
            for output in outputs.values():   # every line the nodes wrote is handed on before the end
                output.join()
            if shown is not None:
                shown.close()
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            if own_lease:
                lease.release()
    unwritten = {n: o.unwritten for n, o in outputs.items() if o.unwritten}
    if unwritten:
        log(f"[rvd] the log files in {out_dir / 'logs'} could not take {sum(unwritten.values())} lines "
            f"({', '.join(f'{n} {k}' for n, k in unwritten.items())}): the disk is full; their warnings and "
            "errors are above")
    found = results_path if results_path.exists() else next(iter(sorted(fallback.glob("*.npz"))), None)
    if found is None or found == results_path:
        _remove_empty(fallback)
    if failure is not None and not interrupted:
        tails = "\n".join(f"--- {n}.log\n" + o.text() for n, o in outputs.items())
        failure.args = (f"{failure}\n{tails}",)
        raise failure
    results = load_results(found) if found is not None else None
    if record is not None:
        record.ended(codes, results)
    metrics = None
    if results is not None and results["steps"] > 0:
        div = results.get("diverged_at_s")
        cov = network_coverage(desc.cfg, results["t"], results["x"]) if desc.controller == "adaptive" else None
        metrics = compute_metrics(results["t"], results["x"], results["u"], results["h"],
                                  diverged_at_s=float(div) if div is not None and np.isfinite(div) else None,
                                  coverage=cov)
    warnings = echoer.lines if echoer is not None else []
    for n, c in codes.items():
        if c == -exitcodes.TEARDOWN_SIGNAL:
            log(f"[rvd] {n}: its teardown hung after its work was done; its own alarm ended it (exit {c}, D87)")
    return RunOutcome(out_dir=out_dir, results=results, metrics=metrics, exit_codes=codes, pids=pids,
                      domain_id=lease.domain_id, interrupted=interrupted, label=desc.label(), logs=logs,
                      bag=out_dir if desc.record and _bag_written(out_dir) else None, results_path=found,
                      warnings=warnings)


def _check_view(desc: RunDescription, log) -> None:
    """--view: its port must be free (one clear line and exit 2 otherwise); say what to open."""
    from rvd.system.view import exposed, links, port_problem

    address, port = desc.view_params.get("address", "127.0.0.1"), int(desc.view_params.get("port", 8765))
    problem = port_problem(address, port)
    if problem:
        raise RunError(f"--view: cannot listen on {problem} (another live view or program has the port? "
                       "choose another with --view-port)", exitcodes.USAGE)
    url, app = links(address, port)
    log(f"[rvd] live view: open {url} in the Foxglove app (Open connection > Foxglove WebSocket), or {app}")
    if exposed(address):
        log(f"[rvd] WARNING: the live view listens on {address}: anyone who reaches this machine's port {port} "
            "sees the run (no authentication)")


def _remove_empty(d: Path) -> None:
    try:
        d.rmdir()
    except OSError:
        pass


#: The plant's counters the summary shows when they are not zero (every refusal and taken count is too).
PLANT_COUNTERS = ("timeouts", "retransmissions", "handshake_publishes", "late_commands", "late_taken_commands",
                  "clipped_commands", "repeated_commands", "commands_outside_run", "watchdog_trips",
                  "watchdog_steps", "watchdog_releases", "statuses_repeated", "other_source_statuses",
                  "warnings_suppressed", "callback_errors")


def flown_by(results: dict | None, label: str) -> str:
    """The metrics' column header: the run's label, or each controller that flew it with its share."""
    flown = [c for c in json.loads(str((results or {}).get("controllers_json", "[]")))
             if c["steps"] and c["node"].startswith("/")]
    if len(flown) <= 1:
        return label
    return " + ".join(f"{c['node']} {100 * c['share']:.0f} %" for c in flown)


def _count(key: str, value) -> bool:
    """A peer's non-zero counter (not a state, a time or an identity: those are in the results)."""
    if key == "refused_total" or key.endswith("_s"):
        return False
    try:
        return float(value) != 0.0
    except (TypeError, ValueError):
        return False


def summary_lines(outcome: RunOutcome) -> list[str]:
    """The counters and speed of a run, for the console (what the user must know, not only in logs)."""
    r = outcome.results
    if r is None:
        return []
    sim = r["steps"] * r["control_period_s"]
    wall = r["loop_wall_s"]
    speed = f" ({sim / wall:.1f}x real time)" if wall and np.isfinite(wall) and wall > 0 else ""
    lines = [f"{r['mode']}: {r['steps']} steps ({sim:g} s simulated) in {wall:.2f} s wall{speed}; "
             f"timeouts {r['timeouts']}, retransmissions {r.get('retransmissions', 0)}, watchdog "
             f"{r.get('watchdog_trips', 0)} trips ({r.get('watchdog_steps', 0)} zero-wrench steps)"]
    counted = {k: int(r[k]) for k in PLANT_COUNTERS if k in r and int(r[k])}
    counted.update({k: int(v) for k, v in r.items() if k.startswith(("refused_commands_", "refused_status_", "taken_"))
                    and not k.endswith("_total") and int(v)})
    if counted:
        lines.append("plant counted: " + ", ".join(f"{k} {v}" for k, v in counted.items()))
    by_node = json.loads(str(r.get("peers_by_node_json", "{}")))
    for node, values in by_node.items():
        counts = {k: v for k, v in values.items() if _count(k, v)}
        if counts:
            lines.append(f"{node} counted (its last status): "
                         + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    flown = [c for c in json.loads(str(r.get("controllers_json", "[]"))) if c["steps"]]
    if flown:
        lines.append("commanded by: " + ", ".join(
            f"{c['node']} {c['steps']} steps ({100 * c['share']:.0f} %"
            + (f", steps {c['first_step']}-{c['last_step']})" if "first_step" in c else ")") for c in flown))
    for why in outcome.altered:
        lines.append(f"NOT A PLAIN SUCCESS: {why}")
    if r["mode"] == "realtime" and "jitter_rms_s" in r:
        lines.append(f"timer period jitter rms {r['jitter_rms_s'] * 1e3:.2f} ms, max {r['jitter_max_s'] * 1e3:.2f} ms; "
                     f"overruns {r['overruns']}, late {r['late_commands']}")
    cyc = r["cycle_s"][r["cycle_s"] >= 0] * 1e3
    if cyc.size:
        lines.append(f"cycle (state published -> wrench back) median {np.median(cyc):.2f} ms, "
                     f"p99 {np.percentile(cyc, 99):.2f} ms")
    for i in outcome.intrusions:
        lines.append(f"INTRUDED: {i['node']} on {i['topic']}: {i['why']} (named at t = {i['t_s']:g} s)")
    if outcome.diverged:
        lines.append(f"DIVERGED at t = {r['diverged_at_s']:g} s: {outcome.diverged}")
    if not r["complete"] and not outcome.interrupted:
        lines.append(f"the run ended at step {r['steps']} of {r['steps_planned']}: {r.get('end_reason', '')}")
    if outcome.results_path is not None and outcome.results_path.parent != outcome.out_dir:
        lines.append(f"results written to {outcome.results_path} (the output directory could not take them)")
    return lines
