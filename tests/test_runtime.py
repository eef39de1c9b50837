"""rvd_ros.runtime's teardown watchdog: a node whose middleware teardown hangs still exits, with its own code,
or, stuck in C with the GIL held (no Python thread can run), by its own alarm (D87); the launcher names it."""
import signal
import subprocess
import sys

from rvd.base import exitcodes
from rvd.system.launcher import RunOutcome

SCRIPT = """
import time
from rvd_ros import runtime
runtime.TEARDOWN_S = {teardown_s}
runtime.TEARDOWN_ALARM_S = 1
done = runtime._exit_if_stuck({code})
{body}
"""


def test_a_stuck_teardown_exits_with_the_nodes_code():
    # a teardown stuck for 600 s: the watchdog exits with the node's code (a normal end would be 0, and later
    # than the subprocess timeout)
    p = subprocess.run([sys.executable, "-c", SCRIPT.format(code=4, teardown_s=0.3, body="time.sleep(600)")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 4 and "teardown did not finish" in p.stderr, p.stderr


def test_a_teardown_that_finishes_is_left_alone():
    # done at once, then 2.5 s more of the process: neither the watchdog (2 s) nor the alarm (1 s) may fire
    script = SCRIPT.format(code=4, teardown_s=2.0, body="done.set(); time.sleep(2.5)")
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "teardown" not in p.stderr, p.stderr


def test_a_teardown_stuck_with_the_gil_held_ends_by_its_alarm():
    # libc's sleep called through PyDLL keeps the GIL: the watchdog thread cannot run (before D87 the
    # process lived until the launcher's SIGKILL); the kernel's alarm ends it after 1 s
    body = "import ctypes; ctypes.PyDLL(None).sleep(600)"
    p = subprocess.run([sys.executable, "-c", SCRIPT.format(code=4, teardown_s=0.3, body=body)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == -signal.SIGALRM == -exitcodes.TEARDOWN_SIGNAL, (p.returncode, p.stderr)


def test_the_launcher_names_a_node_its_alarm_ended_and_keeps_the_run():
    results = {"end_reason": "completed", "intrusions_json": "[]", "altered_json": "[]", "diverged": ""}
    codes = {"plant_sim": 0, "adaptive_controller": 0, "state_estimator": -exitcodes.TEARDOWN_SIGNAL}
    ended = RunOutcome(out_dir=None, results=results, metrics={}, exit_codes=codes, pids={}, domain_id=0)
    assert ended.stuck_teardowns == ["state_estimator"] and ended.exit_code() == exitcodes.OK
    killed = RunOutcome(out_dir=None, results=results, metrics={}, exit_codes={**codes, "state_estimator": -9},
                        pids={}, domain_id=0)
    assert killed.stuck_teardowns == [] and killed.exit_code() == exitcodes.FAILURE
