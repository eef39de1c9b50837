"""The ``main`` shared by the nodes: init, parameters, spin, clean shutdown, exit code; guarded
callbacks.

Exit codes (rvd.base.exitcodes): 0 normal end or SIGINT/SIGTERM; 2 invalid parameters or arguments
(the message names the parameter); other values as the node sets them (the plant: 3 no
controller, 4 diverged, 5 intruded).

:func:`guarded` wraps every callback that takes bytes from DDS: it counts every message the
node takes on that input (:func:`taken`, the ``taken_<input>`` keys of the statuses: what
reached the node, whatever a publisher sent), and whatever a message does to the code behind
it, the exception is counted (``callback_errors``), logged at a limited rate with its
traceback, and the node goes on. Decoders refuse hostile bytes themselves
(``rvd.wire.cdr.WireError``); this is the second line.

The executor is ``rclpy.experimental.EventsExecutor`` (the fastest here), spun in slices of
``SPIN_SLICE_S`` with ``spin_until_future_complete(never, timeout_sec=...)``: in rclpy 7.1.6 its
blocking ``spin()`` neither runs timers nor returns on SIGINT, whereas a spin with a timeout does
both (rclpy's signal handler shuts the context down, the spin raises ExternalShutdownException).
A slice runs every callback due within it in C++; ``spin_once`` returned to Python after each one
and asked ``rclpy.ok()``, 10-16 % of each node's busy time in py-spy profiles of the loop
(the 10 Hz lockstep: 103 times real time with ``spin_once``, 109 with slices, medians of 4
interleaved runs each, one run: within the spread; docs/benchmarks.md). The primary's
``exit_code`` is seen within a slice.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import traceback

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.task import Future
from rvd.base import exitcodes
from rvd.base.refusals import Refusals
from rvd.params.scenario import ConfigError

from rvd_ros.rclpy_private import release_lifecycle

#: Wall time [s] the executor runs callbacks before the loop looks at the primary's exit code
SPIN_SLICE_S = 0.02


def guarded(node, fn, what: str):
    """``fn`` as a callback that never raises: each call is counted as a message taken on input
    ``what`` (:func:`taken`), an exception is counted (:func:`callback_errors`) and logged."""
    errors = getattr(node, "_rvd_callback_errors", None)
    if errors is None:
        errors = node._rvd_callback_errors = Refusals()
    counts = getattr(node, "_rvd_taken", None)
    if counts is None:
        counts = node._rvd_taken = {}
    key = "taken_" + what.replace(" ", "_")
    counts.setdefault(key, 0)

    def callback(*args):
        counts[key] += 1
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001 - a hostile message must never stop the node
            if errors.count(what, f"{type(exc).__name__}: {exc}"):
                node.get_logger().error(
                    f"{what}: {type(exc).__name__}: {exc} (counted as callback_errors; the "
                    f"node goes on)\n{traceback.format_exc(limit=6)}"
                )
            return None

    return callback


def taken(node) -> dict[str, int]:
    """``{"taken_<input>": messages}``: every message each guarded callback of the node took."""
    return dict(getattr(node, "_rvd_taken", {}))


def callback_errors(node) -> int:
    """How many exceptions :func:`guarded` caught in this node's callbacks."""
    errors = getattr(node, "_rvd_callback_errors", None)
    return errors.total if errors is not None else 0


def log(node, text: str, level: str = 'info') -> None:
    """A log line (``level``: info, warning, error) that still prints once the context is shut
    down (after SIGINT; a warning or an error then keeps its mark, which the launcher echoes);
    a full log disk is not an error."""
    if rclpy.ok():
        getattr(node.get_logger(), level)(text)
    else:
        mark = {'warning': '[WARN] ', 'error': '[ERROR] '}.get(level, '')
        try:
            print(f'{mark}[{node.get_name()}] {text}', file=sys.stderr, flush=True)
        except OSError:
            pass


def _flush_quietly() -> None:
    """The log file may be on a full disk: what cannot be written is lost, the exit code is the
    node's."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except OSError:
            pass


def run(make_node, name: str, args=None) -> int:
    """Create the node with ``make_node()`` and spin it until it sets ``exit_code`` or is
    signalled."""
    return run_nodes([make_node], name, args)


def run_nodes(makers, name: str, args=None, linger_s: float = 0.0) -> int:
    """Nodes from ``makers`` in one process and one executor (the first one is the primary).

    Spins until the primary sets ``exit_code`` or the process is signalled; after a normal end
    the others are spun ``linger_s`` longer (wall time: a recorder takes the peers' last
    messages). Each node's ``close(interrupted)`` is called in creation order, so a recorder
    created after the node it records closes after it; an exception from any node's callback
    closes them all as interrupted, then propagates. Returns the primary's exit code.
    """
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - rcl rejects the arguments or the parameter file
        print(f'{name}: cannot start: {exc}', file=sys.stderr)
        return exitcodes.USAGE
    nodes = []
    interrupted = False
    code = 0
    executor = None
    try:
        executor = EventsExecutor()
        for make_node in makers:
            nodes.append(make_node())
            executor.add_node(nodes[-1])
        primary = nodes[0]
        never = Future()
        while primary.exit_code is None:
            if not rclpy.ok():  # the signal handler shut the context down between two spins
                raise ExternalShutdownException()
            executor.spin_until_future_complete(never, timeout_sec=SPIN_SLICE_S)
        code = primary.exit_code
        end = time.monotonic() + linger_s
        while len(nodes) > 1 and rclpy.ok() and time.monotonic() < end:
            executor.spin_once(timeout_sec=max(0.0, min(0.05, end - time.monotonic())))
    except ConfigError as exc:
        print(f'{name}: invalid parameter: {exc}', file=sys.stderr)
        code = exitcodes.USAGE
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    except Exception:
        interrupted = (
            True  # a node failed: the others close as if stopped (the plant saves its run so far)
        )
        raise
    finally:
        errors = []
        for node in nodes:  # every node is closed, whatever another one raises
            try:
                node.close(interrupted)
            except Exception as exc:  # noqa: BLE001 - re-raised below, once all are closed
                errors.append(exc)
        # everything is written; tearing the middleware down can still hang (seen once in a full
        # test run: a node stuck after close() until SIGKILL): exit anyway after TEARDOWN_S
        done = _exit_if_stuck(exitcodes.FAILURE if errors else code)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)  # before the nodes go (rclpy's order)
        for node in nodes:
            node.destroy_node()
            # with its last node the DDS participant goes (a lifecycle node's state machine held
            # it): peers see it leave at once, and a process that ends without tearing its modules
            # down (a warm start, rvd.system.warm_start) leaves no shared-memory segment behind.
            # The context itself is not destroyed here: rcl_context_fini hung past the alarm in 2
            # of 4 suite runs (the estimator, exit -14, D87); the process's exit frees it
            release_lifecycle(node)
        rclpy.try_shutdown()
        _flush_quietly()
        done.set()
        if errors:
            raise errors[0]
    return code


TEARDOWN_S = 3.0
TEARDOWN_ALARM_S = 4   # the kernel's fallback [s], before the launcher's SIGINT grace (5 s) ends


class _Teardown(threading.Event):
    """Set when the teardown is done: the watchdog stands down and the alarm is cancelled."""

    def set(self) -> None:
        signal.alarm(0)
        super().set()


def _exit_if_stuck(code: int) -> threading.Event:
    """A watchdog of the teardown: ``os._exit(code)`` unless the returned event is set within
    TEARDOWN_S (the launcher's SIGINT grace is 5 s: a stuck node still ends with its own code)."""
    done = _Teardown()

    def watch() -> None:
        if not done.wait(TEARDOWN_S):
            print(f'teardown did not finish within {TEARDOWN_S} s: exiting', file=sys.stderr)
            _flush_quietly()
            os._exit(code)

    threading.Thread(target=watch, name='teardown-watchdog', daemon=True).start()
    # a teardown stuck in C with the GIL held starves that thread (seen: the estimator killed
    # after the launcher's grace, no line of it): the kernel's alarm ends the process then,
    # without Python, by SIGALRM's default action; the launcher names a node so ended (D87)
    signal.signal(exitcodes.TEARDOWN_SIGNAL, signal.SIG_DFL)
    signal.alarm(TEARDOWN_ALARM_S)
    return done
