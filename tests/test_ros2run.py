"""``scripts/ros2run PKG EXECUTABLE [ARGS...]``: ``ros2 run`` where it exists, else the workspace's.

* Where ``ros2`` is on PATH (a stand-in script here, recording its arguments) the script is
  ``ros2 run`` with the same arguments; without it, an unknown executable or package is one line
  and exit 2, an invalid ROS_DOMAIN_ID too.
* DDS: ``demo.sh --controller external`` (lockstep, 20 s, recorded) prints the command to start a
  controller; the PD example started with exactly that command through ``ros2run`` (the
  run's ROS_DOMAIN_ID exported, as printed) closes the loop: the run completes with exit 0, the
  plant adopts pd_controller as its controller, and SIGINT to ros2run stops the node (exit 0).
"""

import os
import re
import signal
import subprocess
import sys
import time

import pytest
from ros_harness import ROOT, cli_env

from rvd.system.launcher import load_results, stop_processes

ROS2RUN = str(ROOT / "scripts" / "ros2run")


def test_ros2run_is_ros2_run_where_ros2_exists(tmp_path):
    fake = tmp_path / "bin" / "ros2"
    fake.parent.mkdir()
    fake.write_text(f"#!/bin/sh\necho \"ros2 $*\" > {tmp_path / 'called'}\n")
    fake.chmod(0o755)
    env = cli_env(PATH=f"{fake.parent}:{os.environ['PATH']}")
    done = subprocess.run(
        [ROS2RUN, "rvd_example_pd", "pd_controller", "--ros-args", "-p", "a:=1"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert (
        tmp_path / "called"
    ).read_text().strip() == "ros2 run rvd_example_pd pd_controller --ros-args -p a:=1"


@pytest.mark.parametrize(
    "argv,env,text",
    [
        (["rvd_ros", "no_such_node"], {}, "no executable 'no_such_node' in package 'rvd_ros' (it has: "),
        (["no_such_pkg", "x"], {}, "no executable 'x' in package 'no_such_pkg' (no such package"),
        (["rvd_ros", "plant_sim"], {"ROS_DOMAIN_ID": "500"}, "ROS_DOMAIN_ID 500: must be in 0..232"),
        (["rvd_ros"], {}, "usage: ros2run PKG EXECUTABLE"),
    ],
)
def test_ros2run_refuses_in_one_line(workspace, argv, env, text):
    done = subprocess.run(
        [sys.executable, "-m", "rvd.system.ros2run", *argv],
        capture_output=True,
        text=True,
        timeout=60,
        env=cli_env(RVD_WORKSPACE_BASE=str(workspace.install.parent), **env),
    )
    assert done.returncode == 2 and text in done.stderr and "Traceback" not in done.stderr, done.stderr


@pytest.mark.ros
def test_pd_example_through_ros2run_closes_the_loop_of_an_external_run(workspace, tmp_path):
    out = tmp_path / "run"
    env = cli_env(RVD_WORKSPACE_BASE=str(workspace.install.parent))
    demo = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rvd.system.cli",
            "--controller",
            "external",
            "--duration",
            "20",
            "--out",
            str(out),
            "--workspace-base",
            str(workspace.install.parent),
            "--timeout",
            "150",
        ],
        env=env,
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    procs = {"demo": demo}
    try:
        printed = []
        deadline = time.monotonic() + 90
        while not any("./scripts/ros2run" in ln for ln in printed):
            assert demo.poll() is None and time.monotonic() < deadline, "".join(printed)
            printed.append(demo.stderr.readline())
        line = next(ln for ln in printed if "./scripts/ros2run" in ln).strip()
        m = re.fullmatch(r"ROS_DOMAIN_ID=(\d+) \./scripts/ros2run (.*)", line)
        assert m, line
        pd = subprocess.Popen(
            [ROS2RUN, *m.group(2).split()],
            env={**env, "ROS_DOMAIN_ID": m.group(1)},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=ROOT,
        )
        procs["pd"] = pd
        rest, _ = demo.communicate(timeout=150)
        assert demo.returncode == 0, "".join(printed) + demo.stderr.read()
        pd.send_signal(signal.SIGINT)
        pd_out, _ = pd.communicate(timeout=30)
        assert pd.returncode == 0, pd_out
        assert f"[ros2run] ROS_DOMAIN_ID={m.group(1)} (exported)" in pd_out
    finally:
        stop_processes(procs)
    r = load_results(out / "plant_results.npz")
    assert r["complete"] and r["timeouts"] == 0
    assert "the controller of this run: /pd_controller" in (out / "logs" / "plant_sim.log").read_text()
