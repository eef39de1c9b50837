"""``rvd-mc run --engine dds``: campaigns through the flight code path (the nodes over DDS), as a user runs it.

What is validated and why (one campaign, to keep the suite's cost down):

* determinism at campaign scale: 13 runs of the adaptive controller (the variant drawn per run, sensor
  noise with a new seed per run, a 0.1 s transport delay and so a command lag) on 2 lanes; every row
  of the DDS engine equals the in-process engine's row on the same campaign (every metric <= 1e-9
  relative, status, parameters and counters equal; the retained series too), except the one run whose
  controller the test kills;
* faults are data: the controller of run 2 is killed with SIGKILL while its run is going on; that
  run is one ``error`` row naming the node and its exit, and the campaign goes on;
* Ctrl-C: SIGINT to ``rvd-mc`` mid-campaign stops it with exit 130, leaving no node of its runs
  alive; ``--resume`` finishes it, and the result is the uninterrupted campaign's (the in-process
  table, run for run);
* the table says which engine and which controller node produced each row;
* warm starts (D88): every node of the campaign is forked from its lane's warm server (run.json's
  ``warm_started``), so the equality above is of nodes so started; the servers are gone at the end;
* ``retain: {bags: failed}``: every run not ``ok`` keeps its directory, a bag that rosbags reads (the
  killed run's only if the plant had opened its recorder), every ``ok`` run leaves nothing; the
  in-process engine says it records none;
* an ``extract``ed run re-run alone with ``demo.sh --config`` (its module, ``rvd.system.cli``) gives
  its row's metrics;
* a controller the user runs (``--controller external``): a node started outside the campaign, given
  each run through its ``~/reset``, and a command that starts one per run (``--controller-command``);
* lanes on a Dask cluster (a scheduler and two worker processes) give one lane's table.
"""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from rosbags.highlevel import AnyReader

pytestmark = pytest.mark.ros

MC = str(Path(sys.executable).parent / "rvd-mc")
KILLED = 2
RUNS = 13                               # 12 compared with the in-process rows, and the killed one
CAMPAIGN = {
    "runs": RUNS,
    "seed": 11,
    "base": {"/**": {"ros__parameters": {"scenario": {"timing": {"duration_s": 2.0}}}},
             "state_estimator": {"ros__parameters": {"estimator": {
                 "position_noise_m": 0.005, "attitude_noise_rad": 0.002, "delay_s": 0.1}}}},
    "dispersions": {
        "scenario.initial_state.r_m": {"dist": "box", "half_width": 5.0, "mode": "offset"},
        "scenario.spacecraft.mass_kg": {"dist": "normal", "mean": 60.0, "std": 3.0, "low": 50.0, "high": 70.0},
        "scenario.controller.variant": {"dist": "choice", "values": ["full", "robust", "nn", "nominal"]},
    },
    "criteria": {"final_position_error_m": {"lt": 23.0}},       # 2 s runs: both outcomes occur
    "retain": {"period_s": 0.5, "bags": "failed"},
}


def env():
    e = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}   # the lanes lease their own
    e["RVD_PROGRESS"] = "lines"
    return e


def rows(d: Path) -> list[dict]:
    return [json.loads(line) for line in (d / "runs.jsonl").read_text().splitlines() if line.strip()]


def assert_same_rows(a: dict, b: dict, runs, skip=("wall_s",)) -> None:
    """Two tables' rows ``runs`` agree: every metric within 1e-9 relative, everything else equal. A DDS row's
    reason may end with the D87 note of a node whose teardown hung after the run (about 1 run in 200-400, the
    middleware's; the run is whole): that note is what else happened, not the run, and is left out."""
    from rvd.system.lanes import without_teardown_note

    for k in a:
        if k in skip:
            continue
        for i in runs:
            x, y = a[k][i], b[k][i]
            if k == "reason" and isinstance(x, str):
                x = without_teardown_note(x)
            if isinstance(y, float) and isinstance(x, float) and math.isfinite(y):
                assert abs(x - y) <= 1e-9 * abs(y), (k, i, x, y)
            else:
                assert x == y, (k, i, x, y)


def cmdline(p: Path) -> bytes:
    try:
        return p.read_bytes()
    except OSError:                              # the process ended meanwhile
        return b""


def warm_servers(mark: str) -> list[int]:
    """The warm servers (rvd.system.warm_start) of the campaign whose environment holds ``mark``."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            environ = Path(f"/proc/{pid}/environ").read_bytes()
        except OSError:
            continue
        if b"rvd.system.warm_start" in cmd and f"RVD_TEST_MARK={mark}".encode() in environ.split(b"\0"):
            found.append(int(pid))
    return found


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_dds_campaign_equals_in_process_with_a_killed_controller_and_a_resume(workspace, tmp_path):
    c = tmp_path / "c.yaml"
    c.write_text(yaml.safe_dump(CAMPAIGN, sort_keys=False))
    ref = subprocess.run([MC, "run", c, "--out", tmp_path / "inproc", "--workers", "1"], capture_output=True,
                         text=True, timeout=300, env=env())
    assert ref.returncode == 0, ref.stderr
    assert "retain.bags: failed: the in-process engine records no bags" in ref.stderr
    d = tmp_path / "dds"
    cmd = [MC, "run", str(c), "--out", str(d), "--engine", "dds", "--lanes", "2", "--lockstep-timeout", "30",
           "--workspace-base", str(workspace.install.parent)]
    # SIGINT as a terminal gives it, also when this test runs in a background job (SIGINT ignored, inherited)
    mark = str(tmp_path)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**env(), "RVD_TEST_MARK": mark},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    killed = None
    servers = []
    try:
        deadline = time.monotonic() + 240
        while True:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the campaign did not get far enough"
            record = d / "dds" / f"run_{KILLED:06d}" / "run.json"
            if killed is None and record.exists():
                pid = json.loads(record.read_text())["pids"]["adaptive_controller"]
                os.kill(pid, signal.SIGKILL)
                killed = pid
            servers = servers or warm_servers(mark)
            if killed is not None and (d / "runs.jsonl").exists() and len(rows(d)) >= 4:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "--resume" in err
    done = {r["run"] for r in rows(d)}
    assert 4 <= len(done) < RUNS
    for record in (d / "dds").glob("run_*/run.json"):      # every node of every run it started is gone
        pids = json.loads(record.read_text())["pids"]
        assert not [n for n, p in pids.items() if alive(p)], record
    assert 1 <= len(servers) <= 2 and not [p for p in servers if alive(p)]    # a warm server per lane, stopped
    res = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300,
                         env={**env(), "RVD_TEST_MARK": mark})
    assert res.returncode == 0, res.stderr
    assert not warm_servers(mark)                                   # the resumed campaign's are gone too
    assert f"{RUNS - len(done)} of {RUNS} runs to do" in res.stderr

    a = pq.read_table(d / "runs.parquet").to_pydict()
    b = pq.read_table(tmp_path / "inproc" / "runs.parquet").to_pydict()
    assert a["run"] == b["run"] == list(range(RUNS)) and set(a) == set(b)
    assert a["status"][KILLED] == "error" and "adaptive_controller exited with code -9" in a["reason"][KILLED]
    assert set(a["engine"]) == {"dds"} and set(b["engine"]) == {"inprocess"}
    same = [i for i in range(RUNS) if i != KILLED]
    assert all(a["controller_node"][i] == "/adaptive_controller" for i in same)
    assert {b["status"][i] for i in same} >= {"ok", "failed"}            # the comparison covers both
    assert_same_rows(a, b, same, skip=("wall_s", "engine", "controller_node"))
    bags = 0
    for i in range(RUNS):                     # retain: {bags: failed}
        run_dir = d / "dds" / f"run_{i:06d}"
        if a["status"][i] == "ok":
            assert not run_dir.exists(), i
            continue
        assert (run_dir / "run.json").exists(), i
        started = json.loads((run_dir / "run.json").read_text())["warm_started"]    # D88: forked, not cold
        assert sorted(started) == ["adaptive_controller", "plant_sim", "state_estimator"], (i, started)
        if i == KILLED and not (run_dir / "metadata.yaml").exists():
            continue              # killed before the plant's recorder opened, or its recorder stopped unfinalized
        with AnyReader([run_dir]) as reader:
            topics = {c.topic: c.msgcount for c in reader.connections}
        assert topics.get("/rvd/relative/truth", 0) > 0, (i, topics)
        assert i == KILLED or topics.get("/rvd/wrench_cmd", 0) > 0, (i, topics)
        bags += 1
    assert bags >= sum(s != "ok" for s in a["status"]) - 1 >= 4, a["status"]    # every failed run that flew
    sa, sb = np.load(d / "series.npy"), np.load(tmp_path / "inproc" / "series.npy")
    np.testing.assert_allclose(sa[same], sb[same], rtol=1e-9, atol=1e-12)
    assert np.isnan(sa[KILLED]).all()

    rep = subprocess.run([MC, "report", d], capture_output=True, text=True, timeout=120, env=env())
    assert rep.returncode == 0, rep.stderr
    summ = json.loads((d / "summary.json").read_text())
    assert summ["engine"]["engine"] == "dds" and summ["controller_nodes"] == ["/adaptive_controller"]
    assert "engine dds (the nodes over DDS), controller adaptive: /adaptive_controller" in (
        d / "report.html").read_text()

    f = tmp_path / "run5.yaml"
    assert subprocess.run([MC, "extract", d, "--run", "5", "-o", f], capture_output=True, timeout=60).returncode == 0
    demo = subprocess.run([sys.executable, "-m", "rvd.system.cli", "--config", str(f), "--no-record",
                           "--no-scene", "--lockstep-timeout", "30", "--json", str(tmp_path / "m.json"),
                           "--out", str(tmp_path / "r5"), "--workspace-base", str(workspace.install.parent)],
                          capture_output=True, text=True, timeout=180, env=env())
    assert demo.returncode == 0, demo.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    for k in ("final_position_error_m", "final_attitude_error_mrp", "force_impulse_Ns", "torque_impulse_Nms"):
        assert abs(m[k] - a[k][5]) <= 1e-9 * abs(a[k][5]), (k, m[k], a[k][5])


def test_external_controller_started_outside_the_campaign(workspace, tmp_path):
    """A controller the user started (here adaptive_controller, its rig naming the lane's caller) runs a whole
    campaign: each run announced through its ~/reset; the table equals the in-process one."""
    from ros_harness import start_node, write_params

    from rvd.params.scenario import ScenarioConfig
    from rvd.system import domain
    from rvd.system.launcher import stop_processes

    base = {"/**": {"ros__parameters": {"scenario": {"timing": {"duration_s": 2.0}}}},
            "state_estimator": {"ros__parameters": {"estimator": {"position_noise_m": 0.005}}}}
    doc = {"runs": 3, "seed": 5, "base": base, "criteria": {"final_position_error_m": {"lt": 23.0}},
           "dispersions": {k: v for k, v in CAMPAIGN["dispersions"].items() if k != "scenario.controller.variant"}}
    c = tmp_path / "c.yaml"
    c.write_text(yaml.safe_dump(doc, sort_keys=False))
    lease = domain.lease()
    params = write_params(tmp_path / "ctl.yaml", ScenarioConfig().with_overrides(timing={"duration_s": 2.0}),
                          common={"graph_guard.rig": ["rvd_mc_lane"]})
    ctl = start_node(workspace, "adaptive_controller", params, workspace.environment(lease.domain_id), tmp_path)
    lease.release()                           # the campaign's lane takes the domain of the running controller
    try:
        res = subprocess.run([MC, "run", c, "--out", tmp_path / "dds", "--engine", "dds", "--controller", "external",
                              "--controller-node", "adaptive_controller", "--domain-id", str(lease.domain_id),
                              "--lockstep-timeout", "30", "--workspace-base", str(workspace.install.parent)],
                             capture_output=True, text=True, timeout=300, env=env())
        assert ctl.poll() is None, (tmp_path / "adaptive_controller.log").read_text()
    finally:
        code = stop_processes({"ctl": ctl})["ctl"]
    assert res.returncode == 0, res.stderr
    ref = subprocess.run([MC, "run", c, "--out", tmp_path / "inproc", "--workers", "1"], capture_output=True,
                         text=True, timeout=300, env=env())
    assert ref.returncode == 0, ref.stderr
    a = pq.read_table(tmp_path / "dds" / "runs.parquet").to_pydict()
    b = pq.read_table(tmp_path / "inproc" / "runs.parquet").to_pydict()
    assert a["controller_node"] == ["/adaptive_controller"] * 3, a["reason"]
    # the network's coverage is computed by the campaign from its own controller's network: an external
    # node's network is not known to it, so those metrics are none (docs/plant.md)
    coverage = ("coverage_exit_s", "uncovered_fraction", "coverage_min")
    assert all(v is None for k in coverage for v in a[k]), {k: a[k] for k in coverage}
    assert_same_rows(a, b, range(3), skip=("wall_s", "engine", "controller_node") + coverage)
    assert code == 0
    assert (tmp_path / "adaptive_controller.log").read_text().count("~/reset at t = ") == 3


def test_dask_lanes_equal_the_in_process_rows(workspace, tmp_path):
    """``--engine dds --scheduler ADDR``: a Dask cluster of two worker processes (a scheduler and two workers,
    as on a rack of bench machines, here on this one) runs the campaign's runs as lanes, each run on a domain
    leased by its worker; the table equals the in-process engine's, run for run, as one lane's does (the first
    test), with runs on both workers at once and no node left. Refused before anything is written: --lanes or a
    running external controller with --scheduler, a scheduler that does not answer."""
    doc = {**CAMPAIGN, "runs": 4, "seed": 7, "retain": {"period_s": 0.5}}
    c = tmp_path / "c.yaml"
    c.write_text(yaml.safe_dump(doc, sort_keys=False))
    common = ["--engine", "dds", "--lockstep-timeout", "30", "--workspace-base", str(workspace.install.parent)]
    ref = subprocess.run([MC, "run", c, "--out", tmp_path / "inproc", "--workers", "1"], capture_output=True,
                         text=True, timeout=300, env=env())
    assert ref.returncode == 0, ref.stderr
    sched_file = tmp_path / "scheduler.json"
    py_m = [sys.executable, "-m"]
    procs = [subprocess.Popen([*py_m, "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env(), start_new_session=True)]
    try:
        deadline = time.monotonic() + 60
        while not (sched_file.exists() and sched_file.read_text().rstrip().endswith("}")):
            assert procs[0].poll() is None and time.monotonic() < deadline, "the Dask scheduler did not start"
            time.sleep(0.1)
        for k in range(2):
            procs.append(subprocess.Popen(
                [*py_m, "distributed.cli.dask_worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                 "--no-dashboard", "--local-directory", str(tmp_path / f"w{k}"), "--name", f"bench{k}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env(), start_new_session=True))
        address = json.loads(sched_file.read_text())["address"]
        for extra, message in ((["--lanes", "2"], "--lanes: not with --scheduler"),
                               (["--controller", "external", "--controller-node", "x", "--domain-id", "5"],
                                "--controller external: one lane on the controller's domain")):
            bad = subprocess.run([MC, "run", c, "--out", tmp_path / "bad", *common, "--scheduler", address, *extra],
                                 capture_output=True, text=True, timeout=120, env=env())
            assert bad.returncode == 2 and message in bad.stderr, bad.stderr
        from distributed import Client
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=60)
        res = subprocess.run([MC, "run", c, "--out", tmp_path / "dask", *common, "--scheduler", address,
                              "--keep-runs", "all"], capture_output=True, text=True, timeout=300, env=env())
        assert res.returncode == 0, res.stderr
        assert f"2 lanes: the worker threads of {address}" in res.stderr
    finally:
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    gone = subprocess.run([MC, "run", c, "--out", tmp_path / "gone", *common, "--scheduler", "nope://127.0.0.1:1"],
                          capture_output=True, text=True, timeout=120, env=env())
    assert gone.returncode == 1 and "no Dask scheduler answers" in gone.stderr, gone.stderr
    assert not (tmp_path / "gone" / "campaign.yaml").exists()
    assert "Traceback" not in gone.stderr
    a = pq.read_table(tmp_path / "dask" / "runs.parquet").to_pydict()
    b = pq.read_table(tmp_path / "inproc" / "runs.parquet").to_pydict()
    assert a["run"] == b["run"] == list(range(4)) and set(a) == set(b)
    assert set(a["engine"]) == {"dds"} and a["controller_node"] == ["/adaptive_controller"] * 4, a["reason"]
    assert_same_rows(a, b, range(4), skip=("wall_s", "engine", "controller_node"))
    spans = []
    for i in range(4):
        record = json.loads((tmp_path / "dask" / "dds" / f"run_{i:06d}" / "run.json").read_text())
        assert not [n for n, p in record["pids"].items() if alive(p)], record["pids"]
        spans.append((record["started_utc"], record["ended_utc"]))
    spans.sort()
    assert any(start < end for (_, end), (start, _) in zip(spans, spans[1:])), spans    # two lanes at once


def test_controller_command_started_per_run(workspace, tmp_path):
    """``--controller external --controller-command CMD``: the user's command (here rvd_example_pd's executable
    with its parameter file) is started for each run on the run's domain, on 2 lanes, and stopped at its end;
    the table equals the one of the same node started by the campaign (``--controller pd``). Refused: an
    unclosed quote; a command that cannot start is that run's error row."""
    doc = {"runs": 3, "seed": 3, "base": {"/**": {"ros__parameters": {"scenario": {"timing": {"duration_s": 2.0}}}}},
           "criteria": {"final_position_error_m": {"lt": 23.0}},
           "dispersions": {"scenario.initial_state.r_m": CAMPAIGN["dispersions"]["scenario.initial_state.r_m"]}}
    c = tmp_path / "c.yaml"
    c.write_text(yaml.safe_dump(doc, sort_keys=False))
    common = ["--engine", "dds", "--lockstep-timeout", "30", "--workspace-base", str(workspace.install.parent)]
    pd_params = workspace.share("rvd_example_pd", "config", "pd.yaml")
    # through a wrapper, as `ros2 run` is one: the node is the shell's child, and stopping the shell alone
    # would leave it running (the check of survivors below)
    command = (f"sh -c '\"$@\"; exit $?' wrapper '{workspace.executable('rvd_example_pd', 'pd_controller')}' "
               f"--ros-args --params-file '{pd_params}' -p use_sim_time:=true")
    user = [MC, "run", c, "--out", tmp_path / "cmd", *common, "--lanes", "2", "--keep-runs", "all",
            "--controller", "external", "--controller-node", "pd_controller", "--controller-command", command]
    res = subprocess.run(user, capture_output=True, text=True, timeout=300, env=env())
    assert res.returncode == 0, res.stderr
    ref = subprocess.run([MC, "run", c, "--out", tmp_path / "pd", *common, "--lanes", "2", "--controller", "pd"],
                         capture_output=True, text=True, timeout=300, env=env())
    assert ref.returncode == 0, ref.stderr
    a = pq.read_table(tmp_path / "cmd" / "runs.parquet").to_pydict()
    b = pq.read_table(tmp_path / "pd" / "runs.parquet").to_pydict()
    # the PD publishes no step status: its steps are its by the graph alone, which a loaded machine may not
    # have named yet when a 20-step run decides them ("unknown", no name: D70), in either campaign
    assert set(a["controller_node"]) <= {"/pd_controller", None}, a["controller_node"]
    assert a["status"] == ["ok"] * 3, a["reason"]
    assert_same_rows(a, b, range(3), skip=("wall_s", "controller_node"))
    domains = set()
    for i in range(3):
        run_dir = tmp_path / "cmd" / "dds" / f"run_{i:06d}"
        assert "pd_controller" in (run_dir / "controller_command.log").read_text(), i
        domains.add(json.loads((run_dir / "run.json").read_text())["domain_id"])
    assert len(domains) >= 2                         # two lanes, each its own domain
    assert not [p for p in Path("/proc").glob("[0-9]*/cmdline") if str(pd_params).encode() in cmdline(p)]

    bad = subprocess.run([*user[:-1], '"unclosed'], capture_output=True, text=True, timeout=120, env=env())
    assert bad.returncode == 2 and "--controller-command: No closing quotation" in bad.stderr, bad.stderr
    gone = subprocess.run([*user[:4], tmp_path / "gone", *user[5:-1], str(tmp_path / "no_such_node"), "--runs", "1"],
                          capture_output=True, text=True, timeout=120, env=env())
    assert gone.returncode == 0, gone.stderr
    row = rows(tmp_path / "gone")[0]
    assert row["status"] == "error" and "cannot start it" in row["reason"], row
