"""One progress display (rvd.base.progress): a tqdm bar on a terminal, plain lines otherwise, nothing when off.

* On a pseudo-terminal (``pty``) a child process that feeds the plant's progress lines to
  :class:`rvd.system.run_progress.RunProgress` draws a tqdm bar (carriage returns, ``%|``,
  the unit, the real-time factor and the counters); with its stderr on a pipe the same child
  prints plain ``[run] ...`` lines instead, one at least every line period and one at the end;
  with ``RVD_PROGRESS=0`` it prints nothing.
* The lines are the plant's own records (:mod:`rvd.sim.progress_record`, written by
  :meth:`rvd.sim.plant_session.PlantSession.progress`, so a change of either fails here):
  simulated time of the duration, the real-time factor, the watchdog state and the counters
  that are not zero; a sentence of the log is never taken for progress.
* A total that is not known (an unfinished bag's replay) shows the amount without a percentage.
"""

import fcntl
import io
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

from rvd.base.progress import Progress
from rvd.sim import progress_record
from rvd.system.run_progress import parse


def plant_line(t: float, wall: float, trips: int = 0, active: bool = False, refused: int = 0) -> str:
    """A log line of the plant's progress record, as rclpy's logger writes it."""
    rec = {"phase": "running", "t_s": t, "duration_s": 100.0, "wall_s": wall, "timeouts": 0,
           "watchdog_trips": trips, "watchdog_active": active, "refused": refused, "intrusions": 0}
    return f"[INFO] [1797347689.7] [plant_sim]: {progress_record.line(rec)}"


CHILD = r"""
import sys, time
from rvd.system.run_progress import RunProgress
sys.path.insert(0, sys.argv[1])
from test_progress import plant_line
p = RunProgress(100.0, line_period_s=0.2)
for i in range(1, 11):
    p.line(plant_line(10.0 * i, 0.1 * i, trips=1 if i > 5 else 0, active=i == 6))
    time.sleep(0.06)
p.close()
"""


def run_child(on_pty: bool, env_extra=None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "RVD_PROGRESS"}
    env.update(env_extra or {})
    cmd = [sys.executable, "-c", CHILD, str(Path(__file__).parent)]
    if not on_pty:
        return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60).stderr
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))    # a terminal 120 columns wide
    proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    out = b""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    proc.wait(timeout=10)
    os.close(master)
    return out.decode("utf-8", "replace")


def test_the_plant_writes_the_format_parsed_here():
    from rvd.params.nodes import PLANT_PARAMETERS
    from rvd.params.scenario import ScenarioConfig
    from rvd.sim.plant_session import PlantSession

    class Quiet:
        def info(self, text):
            pass
        warning = error = info

    now = iter([0.0, 10.0, 10.0])                      # made at 0 s, asked at 10 s: past the first record's time
    session = PlantSession(ScenarioConfig(), {n: spec.default for n, spec in PLANT_PARAMETERS.items()}, Quiet(),
                           clock=lambda: next(now))
    v = parse(f"[INFO] [1.0] [plant_sim]: {session.progress()}")
    assert v is not None and v["phase"] == "discovery" and v["duration_s"] == 200.0 and v["t_s"] == 0.0
    v = parse(plant_line(12.5, 0.25))
    assert v["t_s"] == 12.5 and v["wall_s"] == 0.25 and v["phase"] == "running"
    assert parse("[INFO] [1.0] [plant_sim]: loop closed after 2.50 s") is None
    assert parse("[INFO] [1.0] [plant_sim]: progress: phase=running t_s=1.0") is None   # a sentence: never
    assert parse(plant_line(1.0, 1.0).replace('"t_s":1.0', '"t_s":"x"')) is None         # a bad record: never


def test_a_bar_on_a_pseudo_terminal():
    out = run_child(on_pty=True)
    assert "\r" in out and "%|" in out, out
    assert "s simulated" in out and "x real time=100.0" in out and "watchdog trips=1" in out, out
    assert "100/100" in out or "100.0/100" in out or "100%" in out, out
    assert "[run] " not in out  # no plain lines on a terminal


def test_plain_lines_when_not_a_terminal():
    out = run_child(on_pty=False)
    lines = [ln for ln in out.splitlines() if ln.startswith("[run] ")]
    assert len(lines) >= 2 and "\r" not in out, out
    assert re.search(
        r"\[run\] \d+\.\d / 100\.0 s simulated \(\d+ %\), phase running, x real time 100\.0", out
    )
    assert "WATCHDOG zero wrench" in out and "watchdog trips 1" in out
    assert lines[-1].startswith("[run] 100.0 / 100.0 s simulated (100 %)") and "done in" in lines[-1]


def test_nothing_when_turned_off():
    assert run_child(on_pty=False, env_extra={"RVD_PROGRESS": "0"}).strip() == ""


def test_an_unknown_total_shows_the_amount_only(monkeypatch):
    monkeypatch.setenv("RVD_PROGRESS", "lines")
    buf = io.StringIO()
    p = Progress(None, "replay", "s of the bag", stream=buf, line_period_s=0.0, fmt=lambda v: f"{v:.1f}")
    p.set(3.25, messages=40)
    p.close()
    first = buf.getvalue().splitlines()[0]
    assert (
        first.startswith("[replay] 3.2 s of the bag, messages 40; ")
        and "%" not in first
        and "ETA" not in first
    )
