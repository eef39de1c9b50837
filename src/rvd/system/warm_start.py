"""Warm starts (D88): a campaign lane's node processes forked from a server that has imported them once.

A node's process spends 1.5-1.9 s of CPU before its first message: importing rclpy, numpy, scipy, numba
and the library, then loading the compiled kernels from numba's cache. A lane starts three per run. The
warm server, one per lane, started once, imports the modules of the run's executables (their
``console_scripts`` entry points) and runs every kernel once
(:func:`rvd.sim.closed_loop.run_closed_loop_estimated` for three steps) and loads what each node would
load at its first use (:func:`warm_first_uses`, D91), then forks one child per start request. The child
takes the request's argument vector, environment, working directory and standard streams, leads a
session of its own (as ``start_new_session``), and runs the executable's script as ``python SCRIPT
ARGS`` would, its imports already done, and ends as the interpreter does (its exit code, its threads
joined, its atexit functions, its streams flushed) but without the teardown of its modules
(:func:`_end`, D90). DDS is never started in the server: ``rclpy.init`` runs in the child, with the
child's ROS_DOMAIN_ID. A fork of a threaded process can deadlock: the server forks only with the
LTTng-UST listener threads rcl's tracing library starts (see :func:`_threads_allowed`) and refuses to
start with any more. What a child takes from the server rather than from its request: what the
interpreter reads at its start (PYTHONHASHSEED, PYTHONWARNINGS, -X options), the modules of the other
nodes, already imported, and a single-threaded BLAS (``SERVER_ENV``, also in its environment).

Protocol: one Unix-socket connection per child. The request is one JSON line ``{"argv", "env",
"cwd"}`` sent with the child's stdin and stdout (stderr goes to stdout) as SCM_RIGHTS; the server
answers ``{"pid": N}``, later ``{"exit": CODE}`` when the child has ended (negative: killed by that
signal, as :class:`subprocess.Popen` says), then closes. Closing the server's stdin stops it.
A request it cannot serve is answered ``{"error": ...}``; a client gone before the pid reached it gets
its child killed.

Why not :mod:`multiprocessing`'s forkserver: it runs a pickled Python callable in its children, not an
executable's script with its own argv, environment, session and standard streams, and its server takes
the environment of the first process that uses it.
"""
from __future__ import annotations

import ctypes
import gc
import importlib
import importlib.metadata
import json
import os
import select
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from rvd.system.launcher import set_parent_death_signal, spawn    # prctl resolved there, before any fork

READY = "rvd-warm-start ready"
_MAX_REQUEST = 1 << 20


# --- the server -------------------------------------------------------------------------------------

def entry_module(executable: str) -> str | None:
    """The module of console script ``executable`` (its package's entry points), or None."""
    for ep in importlib.metadata.entry_points(group="console_scripts", name=executable):
        return ep.module
    return None


def _threads() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _threads_allowed() -> int:
    """This thread, and the two listener threads of LTTng-UST (the tracing library rcl links, tracetools),
    when it is loaded: they wait for a session daemon, hold no lock a child uses, and are not in the
    child (its nodes are not traced). Any other thread (a BLAS pool: the server runs with
    OPENBLAS_NUM_THREADS=1) makes forking unsafe."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return 1
    return 3 if "liblttng-ust" in maps else 1


def warm_kernels() -> None:
    """Run every compiled kernel the nodes use once (the plant, the controller, the estimator model)."""
    from rvd.params.estimator import EstimatorConfig
    from rvd.params.scenario import ScenarioConfig
    from rvd.sim.closed_loop import run_closed_loop_estimated

    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 0.3})
    run_closed_loop_estimated(cfg, EstimatorConfig(position_noise_m=1e-3, attitude_noise_rad=1e-4,
                                                   velocity_noise_mps=1e-4, rate_noise_radps=1e-5))


def warm_first_uses() -> None:
    """What every node paid at its first use of something loaded lazily, paid once here instead (D91; per node,
    timed in a child forked after :func:`warm_kernels` alone: 130-170 ms of CPU before its first message):

    * the C type support of every ROS interface type imported (rclpy loads it at the first publisher,
      subscription or service of a type, and imports rosidl_generator_py to do it);
    * the controller's warm-up (:meth:`rvd.sim.controller_session.ControllerSession.warm_up`) for each variant:
      its kernels with the argument types of decoded messages, which the closed loop does not use;
    * the table from module files to modules that :mod:`inspect` builds at its first frame lookup (rclpy's
      logger looks up its caller for every line: the first one stats every loaded module's file, ~10,000
      calls)."""
    import inspect

    from rvd.params.guard import GuardConfig
    from rvd.params.scenario import VARIANTS, ScenarioConfig
    from rvd.sim.controller_session import ControllerSession

    for name, module in list(sys.modules.items()):
        parts = name.split(".")
        if module is not None and len(parts) == 3 and parts[1] in ("msg", "srv", "action") and parts[2].startswith("_"):
            for obj in list(vars(module).values()):
                meta = type(obj)
                if isinstance(obj, type) and obj.__module__ == name and getattr(meta, "_TYPE_SUPPORT", 0) is None:
                    try:                                 # as rclpy.type_support.check_for_type_support does
                        meta.__import_type_support__()
                    except Exception:  # noqa: BLE001 - the node meets it at its first use, as without this
                        continue
    for variant in VARIANTS:
        cfg = ScenarioConfig().with_overrides(controller={"variant": variant})
        ControllerSession(cfg, GuardConfig(), log=None).warm_up()
    inspect.getframeinfo(sys._getframe())


class ChildStart:
    """What a forked child runs once it has left the server's loop: ``python SCRIPT ARGS``."""

    def __init__(self, argv: list[str]):
        self.argv = argv

    def run(self) -> None:
        """The script as __main__, then its end as the interpreter ends it (:func:`_end`): SystemExit's code
        (None 0, a number, anything else printed and 1), an uncaught KeyboardInterrupt (a traceback, then
        SIGINT), another exception (a traceback, exit 1)."""
        import runpy
        import traceback

        sys.argv = self.argv
        sys.path[0] = os.path.dirname(os.path.abspath(self.argv[0]))     # as ``python SCRIPT`` sets it
        code, interrupted = 0, False
        try:
            try:
                runpy.run_path(self.argv[0], run_name="__main__")
            except SystemExit as exc:
                code = _exit_status(exc.code)
            except KeyboardInterrupt:
                traceback.print_exc()
                interrupted = True
            except BaseException:  # noqa: BLE001 - as the interpreter: the traceback, exit 1
                sys.excepthook(*sys.exc_info())
                code = 1
        except BaseException:  # noqa: BLE001 - a signal inside a handler above: the end still comes
            code = code or 1
        _end(code, interrupted)


def _exit_status(code) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


_LIBC = ctypes.CDLL(None)              # resolved in the server, before any fork (C stdio's fflush)


def _end(code: int, interrupted: bool):
    """A process's end as the interpreter's, but for the teardown of its modules (D90): the threading module's
    shutdown (its exit hooks, the non-daemon threads joined), the atexit functions, Python's streams then C's
    flushed (a stream that cannot be flushed: exit 120, as the interpreter's), then ``os._exit``. In a child
    forked from the server that teardown writes to every page it shares with the server (0.45-0.50 s per
    node). What it would have released that the kernel does not, a node releases itself: rvd_ros.runtime
    destroys its DDS participant (its shared-memory segment); the nodes close their files. An exception or a
    signal in a step is reported (sys.unraisablehook) and the next step runs."""
    import atexit

    def step(fn, *args):
        try:
            fn(*args)
            return True
        except BaseException as exc:  # noqa: BLE001 - the end goes on, as the interpreter's does
            try:
                sys.unraisablehook(_Unraisable(exc))
            except BaseException:  # noqa: BLE001
                pass
            return False

    try:
        step(threading._shutdown)             # what the interpreter calls (no public name)
        step(atexit._run_exitfuncs)           # idem
        for stream in (sys.stdout, sys.stderr):
            if stream is not None and not step(stream.flush) and code == 0:
                code = 120
        step(_LIBC.fflush, None)
        if interrupted:                       # as the interpreter reports an uncaught KeyboardInterrupt
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGINT)
            code = 128 + signal.SIGINT        # if the signal could not end it
    finally:
        os._exit(code)


class _Unraisable:
    """What :data:`sys.unraisablehook` takes."""

    def __init__(self, exc: BaseException):
        self.exc_type, self.exc_value, self.exc_traceback = type(exc), exc, exc.__traceback__
        self.err_msg, self.object = "Exception ignored at the end of the process", None


def serve(sock_path: str, executables: list[str]):
    """The server's loop (``python -m rvd.system.warm_start SOCKET EXE...``): its exit code, or, in a
    forked child, the :class:`ChildStart` to run."""
    for exe in executables:
        module = entry_module(exe)
        if module is not None:
            importlib.import_module(module)
    warm_kernels()
    warm_first_uses()
    gc.freeze()        # the children never collect what they share with the server (no copy-on-write by gc)
    if _threads() > _threads_allowed():
        print(f"rvd-warm-start: {_threads()} threads after the imports ({_threads_allowed()} expected): "
              "cannot fork safely", flush=True)
        return 1
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(sock_path)
    listener.listen(16)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ, "accept")
    sel.register(sys.stdin, selectors.EVENT_READ, "control")
    children: dict[int, socket.socket] = {}
    print(READY, flush=True)
    _quiet()                                   # nobody reads the lane's pipe from now on
    while True:
        for key, _ in sel.select(timeout=0.02):
            if isinstance(key.data, int):                     # a child's pidfd: it has ended, reaped below
                sel.unregister(key.fd)
                os.close(key.fd)
                continue
            if key.data == "control":
                if not sys.stdin.buffer.read1(4096):        # EOF: the lane closed its end, or died
                    for conn in children.values():
                        conn.close()
                    return 0
                continue
            try:
                conn, _ = listener.accept()
            except OSError:                      # out of descriptors: that start fails, not the lane
                continue
            started = _fork_child(conn, listener, children, sel)
            if isinstance(started, ChildStart):
                return started                   # the forked child: out of the loop, to run its script
            if started is not None:
                children[started] = conn
                _watch(sel, started)
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            conn = children.pop(pid, None)
            if conn is not None:
                _send(conn, {"exit": os.waitstatus_to_exitcode(status)})
                conn.close()


def _watch(sel, pid: int) -> None:
    """The child's pidfd in the loop's selector: its end wakes the loop at once (without one, out of
    descriptors, the loop's 20 ms timeout finds it)."""
    try:
        fd = os.pidfd_open(pid)
    except OSError:
        return
    try:
        sel.register(fd, selectors.EVENT_READ, pid)
    except (OSError, ValueError):
        os.close(fd)


def _quiet() -> None:
    """The server's own stdout and stderr to /dev/null (its children get their own)."""
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    os.close(null)


def _send(conn: socket.socket, obj: dict) -> bool:
    try:
        conn.sendall((json.dumps(obj) + "\n").encode())
        return True
    except OSError:
        return False                           # the client is gone


def _fork_child(conn: socket.socket, listener, children, sel):
    """Read one request and fork its child: the child's pid (in the server), a :class:`ChildStart` (in the
    child), or None (a request refused, or no fork: the client is told why)."""
    fds: list[int] = []
    try:
        conn.settimeout(5.0)
        data, fds, _, _ = socket.recv_fds(conn, _MAX_REQUEST, 2)
        while data and not data.endswith(b"\n") and len(data) < _MAX_REQUEST:
            more = conn.recv(_MAX_REQUEST)
            if not more:
                break
            data += more
        req = json.loads(data.decode())
        argv = [str(a) for a in req["argv"]]
        env, cwd = {str(k): str(v) for k, v in req["env"].items()}, str(req["cwd"])
        if len(fds) != 2 or not argv:
            raise ValueError("a request needs argv and two descriptors")
        pid = os.fork()
    except Exception as exc:  # noqa: BLE001 - a bad request, a fork the machine refuses: that start fails
        for fd in fds:
            os.close(fd)
        _send(conn, {"error": f"{type(exc).__name__}: {exc}"[:500]})
        conn.close()
        return None
    if pid:
        for fd in fds:
            os.close(fd)
        if not _send(conn, {"pid": pid}):       # the client gave up: nobody would ever stop this child
            os.kill(pid, signal.SIGKILL)
        return pid
    server = os.getppid()
    for key in list(sel.get_map().values()):
        if isinstance(key.data, int):           # the other children's pidfds: nothing of the server stays open
            os.close(key.fd)
    sel.close()
    listener.close()
    conn.close()
    for c in children.values():
        c.close()
    os.setsid()
    set_parent_death_signal()                 # the child ends with its server ...
    if os.getppid() != server:                # ... also with one that died before the line above
        os._exit(128 + signal.SIGTERM)
    os.dup2(fds[0], 0)
    os.dup2(fds[1], 1)
    os.dup2(fds[1], 2)
    for fd in fds:
        os.close(fd)
    signal.signal(signal.SIGINT, signal.default_int_handler)      # what the interpreter sets at its start
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    for sig in (signal.SIGTERM, signal.SIGCHLD):
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_SETMASK, [])
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    return ChildStart(argv)


# --- the client --------------------------------------------------------------------------------------

class WarmStartUnavailable(OSError):
    """No child was forked (the server is gone, or refused the request): the node may start cold."""


class WarmProcess:
    """A forked node, as the launcher uses a :class:`subprocess.Popen`: ``pid``, ``stdout``, ``poll()``,
    ``wait()``, ``send_signal()``, ``returncode``. It is the server's child, not this process's: its exit
    code comes from the server, its liveness and signals go through a pidfd (never a reused pid)."""

    def __init__(self, conn: socket.socket, pid: int, stdout):
        self._conn, self.pid, self.stdout = conn, pid, stdout
        try:
            self._pidfd: int | None = os.pidfd_open(pid)
        except ProcessLookupError:           # it has ended already: its exit code is on its way
            self._pidfd = None
        self.returncode: int | None = None
        self._buf = b""
        self._server_lost = False
        self.args = ()

    def _read(self, timeout: float | None) -> None:
        if self.returncode is not None:
            return
        if self._server_lost:                # only the pidfd can tell: readable once the child has ended
            if self._pidfd is None or select.select([self._pidfd], [], [], timeout)[0]:
                self._ended(-signal.SIGTERM)   # its code went with the server; SIGTERM is what that sends it
            return
        self._conn.settimeout(timeout)
        try:
            chunk = self._conn.recv(4096)
        except (TimeoutError, BlockingIOError):
            return
        except OSError:
            chunk = b""
        if not chunk:                        # the server is gone without a word: the child may still run
            self._server_lost = True
            self._conn.close()
            self._read(0.0)
            return
        self._buf += chunk
        for line in self._buf.split(b"\n")[:-1]:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if "exit" in msg:
                self._ended(int(msg["exit"]))
                self._conn.close()
                return

    def _ended(self, code: int) -> None:
        self.returncode = code
        if self._pidfd is not None:
            os.close(self._pidfd)

    def poll(self) -> int | None:
        self._read(0.0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.returncode is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self._read(left if left is not None else 1.0)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None and self._pidfd is not None:
            try:
                signal.pidfd_send_signal(self._pidfd, sig)
            except ProcessLookupError:
                pass


class WarmStarter:
    """A lane's warm server (:func:`serve`): ``start(cmd, env)`` forks a node from it; ``close()`` stops it.

    ``executables``: the console scripts whose modules it imports first. ``env``: the server's environment
    (the workspace's, so that the scripts' packages import); each child gets the environment of its request.
    The server ends when its stdin closes: when ``close()`` is called, or when this process dies (no
    parent-death signal: that follows the thread that started it, and Dask's threads come and go).
    """

    def __init__(self, env: dict, executables, timeout_s: float = 120.0):
        self._dir = tempfile.mkdtemp(prefix="rvd-warm-")
        self.socket_path = str(Path(self._dir) / "server.sock")
        env = {**env, **SERVER_ENV}
        self.proc = spawn([sys.executable, "-m", "rvd.system.warm_start", self.socket_path, *executables],
                          env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          start_new_session=True)
        try:
            said = _read_until(self.proc.stdout, READY, timeout_s)
        except BaseException:                 # Ctrl-C while it starts: no server left behind
            self.close()
            raise
        if said[-1:] != [READY]:
            self.close()
            raise RuntimeError(f"the warm-start server did not start: {' / '.join(said)[-300:] or 'no answer'}")

    def can_start(self, cmd) -> bool:
        """``cmd`` is a Python script of this interpreter (a console script of the workspace)."""
        try:
            with open(cmd[0], "rb") as f:
                first = f.readline(512)
        except OSError:
            return False
        if not first.startswith(b"#!"):
            return False
        interpreter = first[2:].strip().split(b" ")[0].decode(errors="replace")
        # the same path, not only the same binary: a venv's python and its base share one
        return os.path.abspath(interpreter) == os.path.abspath(sys.executable) and self.proc.poll() is None

    def start(self, cmd, env: dict) -> WarmProcess:
        """Fork ``cmd`` from the server: a :class:`WarmProcess` whose ``stdout`` reads the child's output.

        :class:`WarmStartUnavailable` when no child was forked (the caller may start it cold); OSError
        when the server did not answer in time (a child may exist: the server kills it once it finds this
        end closed, so the caller must not start another)."""
        r, w = os.pipe()
        null = os.open(os.devnull, os.O_RDONLY)
        conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            try:
                conn.connect(self.socket_path)
                req = {"argv": [str(a) for a in cmd], "env": {**env, **SERVER_ENV}, "cwd": os.getcwd()}
                socket.send_fds(conn, [json.dumps(req).encode() + b"\n"], [null, w])
            except OSError as exc:
                raise WarmStartUnavailable(f"the warm-start server cannot be reached: {exc}") from None
            conn.settimeout(30.0)
            reply = b""
            while not reply.endswith(b"\n"):
                chunk = conn.recv(4096)
                if not chunk:
                    raise WarmStartUnavailable("the warm-start server closed the connection")
                reply += chunk
            first, _, rest = reply.partition(b"\n")
            try:
                msg = json.loads(first)
            except ValueError:
                raise OSError(f"the warm-start server answered {first[:80]!r}") from None
            if "pid" not in msg:
                raise WarmStartUnavailable(f"the warm-start server refused: {msg.get('error', msg)}")
            proc = WarmProcess(conn, int(msg["pid"]), os.fdopen(r, "rb"))
        except BaseException:
            os.close(r)
            conn.close()
            raise
        finally:
            os.close(w)
            os.close(null)
        proc.args = tuple(cmd)
        proc._buf = rest
        return proc

    def try_start(self, cmd, env: dict) -> WarmProcess | None:
        """:meth:`start`, or None when no child was forked (:class:`WarmStartUnavailable`)."""
        try:
            return self.start(cmd, env)
        except WarmStartUnavailable:
            return None

    def close(self) -> None:
        """Stop the server (its children are the runs'; the launcher stops them)."""
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
            self.proc.wait(timeout=5.0)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()
        finally:
            if self.proc.stdout is not None:
                self.proc.stdout.close()
            try:
                os.unlink(self.socket_path)
            except OSError:
                pass
            try:
                os.rmdir(self._dir)
            except OSError:
                pass


#: The server's environment beyond the workspace's, also given to each child (so that its environment
#: says what its libraries were loaded with): no BLAS thread pool in a process that forks.
SERVER_ENV = {"OPENBLAS_NUM_THREADS": "1"}


def _read_until(stream, last: str, timeout_s: float) -> list[str]:
    """The server's lines up to ``last`` (its imports can take a while on a loaded machine; a warning
    printed before it is kept for the message)."""
    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    buf = b""
    lines: list[str] = []
    while time.monotonic() < deadline and last not in lines:
        if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
            continue
        chunk = os.read(stream.fileno(), 4096)
        if not chunk:
            break
        buf += chunk
        *done, buf = buf.split(b"\n")
        lines += [d.decode(errors="replace").strip() for d in done]
    sel.close()
    return lines[: lines.index(last) + 1] if last in lines else lines


if __name__ == "__main__":
    _out = serve(sys.argv[1], sys.argv[2:])
    if isinstance(_out, ChildStart):
        _out.run()                            # a forked node: from here on it is ``python SCRIPT``
    else:
        sys.exit(_out)
