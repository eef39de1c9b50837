"""rvd_ros.runtime's teardown watchdog: a node whose middleware teardown hangs still exits, with its own code."""
import subprocess
import sys
import time

SCRIPT = """
import time
from rvd_ros import runtime
runtime.TEARDOWN_S = 0.3
done = runtime._exit_if_stuck({code})
{body}
"""


def test_a_stuck_teardown_exits_with_the_nodes_code():
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", SCRIPT.format(code=4, body="time.sleep(30)")], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 4 and "teardown did not finish" in p.stderr, p.stderr
    assert time.monotonic() - t0 < 20


def test_a_teardown_that_finishes_is_left_alone():
    p = subprocess.run([sys.executable, "-c", SCRIPT.format(code=4, body="done.set(); time.sleep(0.6)")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "teardown" not in p.stderr, p.stderr
