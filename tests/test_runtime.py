"""rvd_ros.runtime's teardown watchdog: a node whose middleware teardown hangs still exits, with its own code."""
import subprocess
import sys

SCRIPT = """
import time
from rvd_ros import runtime
runtime.TEARDOWN_S = {teardown_s}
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
    # done at once, then 2.5 s more of the process: the watchdog (2 s) must not fire
    script = SCRIPT.format(code=4, teardown_s=2.0, body="done.set(); time.sleep(2.5)")
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "teardown" not in p.stderr, p.stderr
