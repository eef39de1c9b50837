"""bag_recorder and bag_player of rvd_ros as real processes over real DDS (Fast DDS, localhost only).

What is validated and why:

* a lockstep run of the paper scenario (60 s simulated) through the launcher's command line,
  which records by default (bag_recorder composed into the plant's process), is read back with
  the independent ``rosbags`` package, both as the bare .mcap file and as the rosbag2
  directory: per topic the bag holds exactly as many messages
  as the nodes published (the plant's counters: step 0 goes out once per start-up handshake
  publish, then once per step; the controller's own count of answers and repeated answers, from
  its exit log), and the values are the published ones (truth = the plant's state x, wrench =
  the applied u, status h = the plant's h, every estimate = the truth of its stamp, /clock and
  target carry t_k): a recorder that misses the start of the run or drops messages fails here;
* the bag describes itself as rosbag2 does: metadata.yaml version 9, storage mcap, QoS that
  parses as YAML (the publishers' reliable/volatile), RIHS01 type hashes equal to the installed
  ones, ``ros2msg`` schemas equal to the installed .msg texts with their dependencies; and it
  reproduces the run: its ``scenario`` record is the run's ScenarioConfig, the parameter file
  and the command line are in it;
* offline, ``rvd-replay BAG --rerun-controller`` gives the recorded wrench to 1e-9, and
  ``rvd-report`` gives the launcher's metrics (rtol 1e-9);
* ``bag_player`` drives a fresh adaptive_controller process from the logged /clock, target and
  estimate streams; the wrench it answers (recorded by a second recorder) is the recorded one
  (to 1e-9) for every step;
* SIGKILL of a standalone recorder process mid-run (lockstep): the plant and the others carry
  on to a complete run; SIGKILL of the plant's process with the recorder composed into it: the
  run ends there. Either way the unfinished file reads up to its last finished chunk (a
  gap-free prefix of the run, each truth the plant's state or, the plant being dead, the
  in-process loop's; at most max_chunk_interval_s plus a second of slack lost before the kill),
  and ``rvd-bag repair`` finalizes it so that rosbags reads it;
* the launch file's ``recorder:=composed`` branch, evaluated against stubs of launch's API (not
  installable here), describes a ``compose plant_sim bag_recorder`` command that, run for real,
  takes the launch arguments over the shipped parameter file (mode, timeout, gains, variant,
  output directory);
* invalid recorder parameters stop it at start-up with exit code 2 naming the parameter, also
  when it is composed with the plant (the whole process stops); ``compose`` refuses an unknown
  node name.

Each test runs on a ROS_DOMAIN_ID of its own (leased: rvd.system.domain) and stops every process it
starts, also on failure. No assertion depends on the machine's speed
except the SIGKILL bound, which has a second of slack over the 1 s chunk interval.
"""
import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_harness import (PY, ROOT, Listener, cli_env, fresh_domain, node_command, odometry_to_state, run_system,
                         start_node, wrench_to_array, write_params)
from rosbags.highlevel import AnyReader

from rvd.params.scenario import ScenarioConfig
from rvd.recording import message_schema
from rvd.recording.reading import is_finalized
from rvd.recording.repair import recover_records
from rvd.recording.runs import scenario_from_yaml
from rvd.sim.closed_loop import run_closed_loop
from rvd.system.launcher import RunError, load_results, stop_processes
from rvd.wire.names import CLOCK_TOPIC as CLOCK
from rvd.wire.names import ESTIMATE_TOPIC as ESTIMATE
from rvd.wire.names import STATUS_TOPIC as STATUS
from rvd.wire.names import TARGET_TOPIC as TARGET
from rvd.wire.names import TOPIC_TYPES
from rvd.wire.names import TRUTH_TOPIC as TRUTH
from rvd.wire.names import WRENCH_TOPIC as WRENCH

pytestmark = pytest.mark.ros
BIN = Path(PY).parent
TYPES = {t: TOPIC_TYPES[t] for t in (CLOCK, TARGET, TRUTH, ESTIMATE, WRENCH, STATUS)}
DURATION_S = 60.0


def ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def controller_counts(log_text: str) -> tuple[int, int]:
    """(answered, repeated) from adaptive_controller's exit line."""
    m = re.search(r"answered (\d+) estimates \((\d+) repeated", log_text)
    assert m, f"no answer count in the controller log:\n{log_text[-2000:]}"
    return int(m.group(1)), int(m.group(2))


def read_with_rosbags(path: Path) -> tuple[dict, dict]:
    """({topic: connection}, {topic: [(log_time, msg)]}) read with rosbags."""
    with AnyReader([path]) as reader:
        conns = {c.topic: c for c in reader.connections}
        msgs = {t: [] for t in conns}
        for c, timestamp, raw in reader.messages():
            msgs[c.topic].append((timestamp, reader.deserialize(raw, c.msgtype)))
    return conns, msgs


@pytest.fixture(scope="module")
def recorded(workspace, tmp_path_factory):
    """A lockstep run through the launcher's command line (records by default) and what it left."""
    out = tmp_path_factory.mktemp("rec") / "demo_run"
    cmd = [PY, "-m", "rvd.system.cli", "--duration", str(DURATION_S), "--out", str(out),
           "--workspace-base", str(workspace.install.parent), "--lockstep-timeout", "30", "--timeout", "150"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=200, env=cli_env())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    results = load_results(out / "plant_results.npz")
    answered, repeated = controller_counts((out / "logs" / "adaptive_controller.log").read_text())
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": DURATION_S})
    return {"dir": out, "mcap": out / f"{out.name}_0.mcap", "results": results, "answered": answered,
            "repeated": repeated, "cfg": cfg, "stderr": proc.stderr}


# --- the recorded run -----------------------------------------------------------------------------

@pytest.mark.parametrize("as_file", [True, False], ids=["bare_mcap", "bag_directory"])
def test_rosbags_reads_what_the_nodes_published(recorded, as_file):
    r = recorded["results"]
    K = int(round(DURATION_S / 0.1))
    assert r["complete"] and r["steps"] == K and r["timeouts"] == 0
    assert is_finalized(recorded["mcap"]) and (recorded["dir"] / "metadata.yaml").exists()
    conns, msgs = read_with_rosbags(recorded["mcap"] if as_file else recorded["dir"])
    assert set(TYPES) <= set(conns), sorted(conns)
    # step 0 once per handshake publish, then one per step, and a step again for each retransmission
    step_msgs = int(r["handshake_publishes"]) + K + int(r["retransmissions"])
    expected = {CLOCK: step_msgs, TARGET: step_msgs, TRUTH: step_msgs, ESTIMATE: step_msgs,
                WRENCH: recorded["answered"] + recorded["repeated"]}
    assert recorded["answered"] == K + 1                   # every stamp, the final state's included
    for topic, n in expected.items():
        assert conns[topic].msgtype == TYPES[topic]
        assert conns[topic].msgcount == n, topic
        assert len(msgs[topic]) == n, topic
    # the controller's status: one per answered stamp (with h), and its counters (without h) now and then
    with_h = [m for _, m in msgs[STATUS] if any(kv.key == "h" for kv in m.status[0].values)]
    counters = [m for _, m in msgs[STATUS] if not any(kv.key == "h" for kv in m.status[0].values)]
    assert len(with_h) == recorded["answered"] and conns[STATUS].msgtype == TYPES[STATUS]
    assert counters and {kv.value for kv in counters[-1].status[0].values if kv.key == "answered"} == {str(K + 1)}
    T_ns = 100_000_000
    x, u, h = r["x"], r["u"], r["h"]
    truth = {}
    for _, m in msgs[TRUTH]:
        k, rem = divmod(ns(m.header.stamp), T_ns)
        assert rem == 0 and m.header.frame_id == "target_lvlh" and m.child_frame_id == "pursuer_body"
        state = odometry_to_state(m)
        np.testing.assert_allclose(state, x[k], rtol=0, atol=1e-12 * (1 + np.abs(x[k]).max()), err_msg=f"k={k}")
        truth[k] = state
    assert sorted(truth) == list(range(K + 1))
    for _, m in msgs[ESTIMATE]:                            # the estimator passes truth through
        k = ns(m.header.stamp) // T_ns
        np.testing.assert_allclose(odometry_to_state(m), truth[k], rtol=0, atol=1e-12 * (1 + np.abs(x[k]).max()))
    for _, m in msgs[WRENCH]:
        k = ns(m.header.stamp) // T_ns
        if k < K:                                          # the answer to the final state is not applied
            np.testing.assert_array_equal(wrench_to_array(m), u[k], err_msg=f"wrench k={k}")
    status_h = {}
    for m in with_h:
        values = {kv.key: kv.value for kv in m.status[0].values}
        status_h[ns(m.header.stamp) // T_ns] = float(values["h"])
    np.testing.assert_array_equal([status_h[k] for k in range(K)], h)
    stamps = sorted(set(ns(m.clock) for _, m in msgs[CLOCK]))
    assert stamps == [k * T_ns for k in range(K + 1)]
    assert sorted(set(ns(m.header.stamp) for _, m in msgs[TARGET])) == stamps
    # log time is the recorder's receive time on its simulated clock (it follows /clock)
    assert all(0 <= log_ns <= K * T_ns for v in msgs.values() for log_ns, _ in v)
    assert max(log_ns for log_ns, _ in msgs[TRUTH]) >= (K - 1) * T_ns


def test_bag_carries_rosbag2_metadata_schemas_and_the_run(recorded):
    from mcap.reader import make_reader

    info = yaml.safe_load((recorded["dir"] / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == [recorded["mcap"].name]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    with open(recorded["mcap"], "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    channels = {c.topic: c for c in summary.channels.values()}
    for topic, type_name in TYPES.items():
        schema = message_schema(type_name)
        meta = topics[topic]["topic_metadata"]
        assert meta["type"] == type_name and meta["serialization_format"] == "cdr"
        assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", meta["type_description_hash"])
        assert meta["type_description_hash"] == schema.type_hash
        ch = channels[topic]
        assert ch.message_encoding == "cdr" and ch.metadata["topic_type_hash"] == schema.type_hash
        offered = yaml.safe_load(ch.metadata["offered_qos_profiles"])
        assert offered == meta["offered_qos_profiles"] and len(offered) == 1
        assert offered[0]["reliability"] == "reliable" and offered[0]["durability"] == "volatile"
        s = summary.schemas[ch.schema_id]
        assert s.name == type_name and s.encoding == "ros2msg" and s.data.decode() == schema.text
    assert "\nMSG: std_msgs/Header\n" in summary.schemas[channels[TRUTH].schema_id].data.decode()
    # reproducible from the bag alone
    assert {"scenario", "software", "command_line", "recorder", "params_file_0", "rosbag2"} <= set(records)
    assert scenario_from_yaml(records["scenario"]["yaml"]) == recorded["cfg"]
    assert records["scenario"]["yaml"] == recorded["results"]["scenario_yaml"]
    assert records["params_file_0"]["yaml"] == (recorded["dir"] / "params.yaml").read_text()
    assert records["command_line"]["launch_command"].startswith("demo.sh")
    assert "--duration" in records["command_line"]["launch_command"]
    argv = json.loads(records["command_line"]["argv"])      # recorded from inside the plant's process
    nodes = argv[1:argv.index("--ros-args")]
    assert Path(argv[0]).name == "compose" and nodes[0] == "plant_sim" and "bag_recorder" in nodes, argv
    sw = records["software"]
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    assert sw["version"] and sw["git_commit"] in (head.stdout.strip(), "unknown")
    assert json.loads(records["recorder"]["compression"]) == "zstd"
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}


def test_the_summary_shows_every_non_zero_counter_and_repeats_as_repeats(recorded):
    """Every non-zero counter of the plant is on the console (the issue: late_taken_commands was not);
    the controller's answers to a repeated stamp (the handshake's step 0 again) are counted as
    repeated_commands, never as a refusal (the issue: "plant refused: wrench duplicate")."""
    from rvd.system.launcher import PLANT_COUNTERS

    r, err = recorded["results"], recorded["stderr"]
    shown = [k for k in PLANT_COUNTERS if k in r and int(r[k])]
    for k in shown:
        assert f"{k} {int(r[k])}" in err, (k, err)
    refused = {k: int(v) for k, v in r.items() if k.startswith("refused_commands_") and int(v)}
    assert "duplicate" not in err and not refused, refused
    # each answer the controller gave again to a stamp repeated (the handshake's, a retransmission) is a repeat
    assert int(r["repeated_commands"]) == recorded["repeated"], (int(r["repeated_commands"]), recorded["repeated"])
    assert ("repeated_commands" in shown) == (recorded["repeated"] > 0)


def test_offline_replay_and_report_reproduce_the_live_run(recorded, tmp_path):
    bag = str(recorded["dir"])
    out = subprocess.run([str(BIN / "rvd-replay"), bag, "--rerun-controller", "--tolerance", "1e-9", "--json",
                          str(tmp_path / "replay.json")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    res = json.loads((tmp_path / "replay.json").read_text())
    assert res["steps"] == recorded["answered"] and res["max"] <= 1e-9
    rep = subprocess.run([str(BIN / "rvd-report"), bag, "--out", str(tmp_path / "report")], capture_output=True,
                         text=True, timeout=180)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    live = json.loads((recorded["dir"] / "metrics.json").read_text())
    from_bag = json.loads((tmp_path / "report" / "metrics.json").read_text())
    # the step statuses' values travel with the bag (the counters statuses are no steps): the network's output too
    from rvd.control.backstepping import DIAG_FIELDS
    from rvd.recording.runs import load_run
    series, _, _ = load_run(recorded["dir"])
    assert series.diag_fields == (*DIAG_FIELDS, "compute_time_s") and np.isfinite(series.diag).all()
    np.testing.assert_array_equal(series.h, recorded["results"]["h"])
    assert live.keys() == from_bag.keys()
    for k in live:
        if live[k] is None or isinstance(live[k], dict):
            assert live[k] == from_bag[k], k
        else:
            np.testing.assert_allclose(from_bag[k], live[k], rtol=1e-9, atol=0, err_msg=k)


# --- bag_player ---------------------------------------------------------------------------------------

def _wait_for_line(path: Path, text: str, proc, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        assert proc.poll() is None, path.read_text(errors="replace") if path.exists() else "no log"
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in {path} within {timeout_s} s")


def test_bag_player_drives_a_fresh_controller(recorded, workspace, tmp_path):
    """/clock, target and estimate of the bag into a new adaptive_controller: the same wrenches."""
    cfg = scenario_from_yaml(recorded["results"]["scenario_yaml"])
    # the player paces /clock on the wall clock: a stalled test machine must not make estimates
    # look stale to the controller's guard (0.5 s by default), so the guard's age limit is lifted;
    # the player stands in for the plant and the estimator (graph_guard roles, docs/interfaces.md)
    params = write_params(tmp_path / "params.yaml", cfg, {
        "bag_recorder": {"topics": [WRENCH], "topic_regex": "", "last_topics": [], "output_dir": str(tmp_path),
                         "bag_name": "answers"},
        "adaptive_controller": {"guard.max_age_s": 1e6}},
        common={"graph_guard.plant": ["bag_player"], "graph_guard.estimator": ["bag_player"]})
    env = workspace.environment(fresh_domain())
    logs = tmp_path / "logs"
    procs = {}
    try:
        procs["adaptive_controller"] = start_node(workspace, "adaptive_controller", params, env, logs)
        procs["bag_recorder"] = start_node(workspace, "bag_recorder", params, env, logs)
        _wait_for_line(logs / "bag_recorder.log", "topics of `topics` subscribed and matched", procs["bag_recorder"])
        time.sleep(0.5)          # let the controller's writer see the recorder's reader as well
        player = subprocess.run(
            [str(workspace.executable("rvd_ros", "bag_player")), str(recorded["dir"]),
             "--topics", CLOCK, TARGET, ESTIMATE,
             "--rate", "10", "--wait-for-subscribers"], env=env, capture_output=True, text=True, timeout=120)
        assert player.returncode == 0, player.stdout + player.stderr
        rr = recorded["results"]
        n = int(rr["handshake_publishes"]) + int(rr["steps"]) + int(rr["retransmissions"])
        assert f"played {3 * n} messages" in player.stderr, player.stderr
        codes = stop_processes({"adaptive_controller": procs.pop("adaptive_controller")})
        codes.update(stop_processes({"bag_recorder": procs.pop("bag_recorder")}))
    finally:
        stop_processes(procs)
    assert codes == {"adaptive_controller": 0, "bag_recorder": 0}
    _, new = read_with_rosbags(tmp_path / "answers")
    _, old = read_with_rosbags(recorded["mcap"])
    recorded_u = {ns(m.header.stamp): wrench_to_array(m) for _, m in old[WRENCH]}
    answered = {ns(m.header.stamp): wrench_to_array(m) for _, m in new[WRENCH]}
    assert answered, "the fresh controller answered nothing"
    assert set(answered) == set(recorded_u)        # it answered every step
    for stamp, u in answered.items():
        np.testing.assert_allclose(u, recorded_u[stamp], rtol=0, atol=1e-9, err_msg=f"t = {stamp / 1e9} s")


# --- SIGKILL --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("placement", ["standalone", "composed"])
def test_sigkill_of_the_recorder_mid_run(workspace, tmp_path, placement):
    """standalone: kill -9 the recorder, the loop carries on; composed: kill -9 the plant's process (and so
    the recorder in it). Either way the file reads up to its last finished chunk and is repaired: it holds
    at least every message the recorder had reported durable on its status before the kill (what the design
    guarantees; the seconds lost, about max_chunk_interval_s on a quiet machine, are only printed)."""
    interval_s = 1.0
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 300.0})
    out = tmp_path / "killed"
    killed = {}
    victim = "bag_recorder" if placement == "standalone" else "plant_sim"
    domain = fresh_domain()
    listener = Listener(domain, name="durability_listener")

    def durable() -> int:
        with listener.lock:
            return max((int(v.get("durable_messages", 0)) for _, v in listener.recorder_status), default=0)

    def kill_later(procs):
        def worker():
            plant_log = out / "logs" / "plant_sim.log"
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and procs["plant_sim"].poll() is None:
                if plant_log.exists() and "loop closed" in plant_log.read_text():
                    break
                time.sleep(0.02)
            while time.monotonic() < deadline and procs["plant_sim"].poll() is None and durable() == 0:
                time.sleep(0.02)
            time.sleep(1.5)
            killed["durable"] = durable()
            killed["t_ns"] = time.time_ns()
            procs[victim].send_signal(signal.SIGKILL)
        threading.Thread(target=worker, daemon=True).start()

    outcome = None
    try:
        outcome = run_system(cfg, mode="lockstep", out_dir=out, ws=workspace, timeout_s=150, domain_id=domain,
                             plant={"lockstep_timeout_s": 30.0}, record=True, recorder_placement=placement,
                             recorder={"use_sim_time": False, "max_chunk_interval_s": interval_s},
                             on_started=kill_later)
    except RunError as exc:
        assert placement == "composed" and "plant_sim exited with code -9" in str(exc), exc
    finally:
        listener.close()
        subprocess.run([str(BIN / "fastdds"), "shm", "clean"], capture_output=True, timeout=60)
    assert "t_ns" in killed
    if placement == "standalone":
        r = outcome.results
        assert outcome.exit_codes["bag_recorder"] == -signal.SIGKILL
        assert r["complete"] and r["timeouts"] == 0, "the loop must carry on without the recorder"
        assert all(c == 0 for n, c in outcome.exit_codes.items() if n != "bag_recorder")
        x_ref, steps = r["x"], r["steps"]
    else:                                     # the plant died with it: its states are the in-process run's
        assert outcome is None and not (out / "plant_results.npz").exists()
        x_ref, steps = run_closed_loop(cfg).x, int(round(300.0 / 0.1))
    mcap = out / "killed_0.mcap"
    assert not is_finalized(mcap) and not (out / "metadata.yaml").exists()
    rec = recover_records(mcap)
    topic_of = {cid: c.topic for cid, c in rec.channels.items()}
    truth_id = next(cid for cid, t in topic_of.items() if t == TRUTH)
    last_log = max(m.log_time for m in rec.messages)
    print(f"\n{len(rec.messages)} messages recovered, {killed['durable']} reported durable before the kill; "
          f"{(killed['t_ns'] - last_log) / 1e9:.2f} s lost (max_chunk_interval_s {interval_s})")
    assert killed["durable"] > 0 and len(rec.messages) >= killed["durable"]
    assert last_log <= killed["t_ns"]
    # a gap-free prefix of the run: truth stamps 0 (handshake, h times) then 1..n, each the plant's state
    from mcap_ros2.decoder import DecoderFactory
    decode = DecoderFactory().decoder_for("cdr", rec.schemas[rec.channels[truth_id].schema_id])
    truths = [decode(m.data) for m in rec.messages if m.channel_id == truth_id]
    ks = [ns(t.header.stamp) // 100_000_000 for t in truths]
    hs = ks.index(1) if 1 in ks else len(ks)
    distinct = sorted(set(ks))                     # a step may be published again (a retransmission)
    assert 0 < hs < len(ks) and ks[:hs] == [0] * hs and distinct == list(range(len(distinct))), ks[:10]
    assert ks == sorted(ks), "truth stamps out of order"
    if placement == "standalone":
        assert hs == int(r["handshake_publishes"])
    assert len(distinct) - 1 < steps, "the kill came after the run: nothing tested"
    for k, t in zip(ks, truths):
        np.testing.assert_allclose(odometry_to_state(t), x_ref[k], rtol=0,
                                   atol=1e-12 * (1 + np.abs(x_ref[k]).max()), err_msg=f"k={k}")
    repair = subprocess.run([str(BIN / "rvd-bag"), "repair", str(out)], capture_output=True, text=True, timeout=120)
    assert repair.returncode == 0, repair.stdout + repair.stderr
    assert is_finalized(mcap) and (out / "metadata.yaml").exists()
    conns, msgs = read_with_rosbags(out)
    assert sum(len(v) for v in msgs.values()) == len(rec.messages)
    assert [ns(m.header.stamp) // 100_000_000 for _, m in msgs[TRUTH]] == ks
    with AnyReader([mcap]) as reader:
        assert sum(c.msgcount for c in reader.connections) == len(rec.messages)


# --- the launch file ----------------------------------------------------------------------------------

LAUNCH_STUBS = {      # just enough of launch / launch_ros to evaluate rendezvous.launch.py (not installable here)
    "launch/__init__.py": "class LaunchDescription(list):\n    pass\n",
    "launch/actions.py": "class _A:\n    def __init__(self, *a, **k):\n        self.a, self.k = a, k\n"
                         "DeclareLaunchArgument = EmitEvent = OpaqueFunction = RegisterEventHandler = _A\n",
    "launch/event_handlers.py": "class OnProcessExit:\n    def __init__(self, **k):\n        pass\n",
    "launch/events.py": "class Shutdown:\n    def __init__(self, **k):\n        pass\n",
    "launch/substitutions.py": (
        "import json, os\nVALUES = json.loads(os.environ['LAUNCH_VALUES'])\n"
        "class LaunchConfiguration:\n    def __init__(self, name):\n        self.name = name\n"
        "    def perform(self, context):\n        return VALUES[self.name]\n"),
    "launch_ros/__init__.py": "",
    "launch_ros/actions.py": "class Node:\n    def __init__(self, **k):\n        self.k = k\n",
    "ament_index_python/__init__.py": "",
    "ament_index_python/packages.py": "def get_package_share_directory(p):\n    return '/nonexistent/' + p\n",
}
EVALUATE_LAUNCH = """
import importlib.util, json, sys
spec = importlib.util.spec_from_file_location('rendezvous_launch', sys.argv[1])
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
opaque = [a for a in module.generate_launch_description() if getattr(a, 'k', {}).get('function')]
nodes = [a.k for a in opaque[0].k['function'](None) if 'executable' in getattr(a, 'k', {})]
print(json.dumps(nodes))
"""


def test_launch_file_runs_the_run_description_with_its_arguments(workspace, tmp_path):
    """The launch file's processes are rvd.system.description's; its arguments win over the shipped file.

    launch_ros is not installable here: the launch file is evaluated against stubs of launch's
    API, then the plant's command it describes runs for real (compose plant_sim scene_publisher
    bag_recorder), so
    that what rcl reads from the generated parameter file is what is tested."""
    stubs = tmp_path / "stubs"
    for rel, text in LAUNCH_STUBS.items():
        (stubs / rel).parent.mkdir(parents=True, exist_ok=True)
        (stubs / rel).write_text(text)
    shipped = workspace.share("rvd_ros", "config", "scenario.yaml")
    values = {"params_file": str(shipped), "gains": "30", "controller": "robust", "mode": "realtime",
              "command_lag_s": "0.0", "startup_timeout_s": "4.0", "output_dir": str(tmp_path / "bags"),
              "bag_name": "launched", "record": "true", "recorder": "composed", "auto_activate": "true",
              "pd_params_file": "", "intrusion_policy": "stop", "scene": "true", "view": "false",
              "view_port": "8765", "view_address": "127.0.0.1", "view_placement": "standalone"}
    launch_file = ROOT / "ros2_ws" / "src" / "rvd_ros" / "launch" / "rendezvous.launch.py"
    ev = subprocess.run([PY, "-c", EVALUATE_LAUNCH, str(launch_file)], capture_output=True, text=True, timeout=60,
                        env={**os.environ, "PYTHONPATH": str(stubs), "LAUNCH_VALUES": json.dumps(values)})
    assert ev.returncode == 0, ev.stderr
    nodes = json.loads(ev.stdout)
    assert [(n["package"], n["executable"], n["arguments"]) for n in nodes] == [
        ("rvd_ros", "state_estimator", []), ("rvd_ros", "adaptive_controller", []),
        ("rvd_ros", "compose", ["plant_sim", "scene_publisher", "bag_recorder"])]
    plant = nodes[-1]
    generated = plant["parameters"][0]
    assert all(n["parameters"][0] == generated for n in nodes)          # one parameter file for the run
    cmd = [str(workspace.executable("rvd_ros", "compose")), *plant["arguments"], "--ros-args", "-r", "__ns:=/",
           "--params-file", generated]
    try:
        run = subprocess.run(cmd, env=workspace.environment(fresh_domain()), capture_output=True, text=True,
                             timeout=60)
    finally:
        Path(generated).unlink(missing_ok=True)
    log = run.stdout + run.stderr
    assert "[plant_sim]: realtime:" in log, log            # the shipped file says lockstep
    assert "startup_timeout_s = 4.0 s" in log, log         # no controller: the plant gives up after 4 s
    mcap = tmp_path / "bags" / "launched" / "launched_0.mcap"
    assert is_finalized(mcap), log
    with AnyReader([mcap]) as reader:                      # the plant's topics, no loop without a controller
        assert {CLOCK, TARGET} <= {c.topic for c in reader.connections}
    records = {r.name: r.metadata for r in recover_records(mcap).metadata}
    controller = scenario_from_yaml(records["scenario"]["yaml"]).controller
    assert (controller.gains, controller.variant) == ("30", "robust")      # the shipped file says 29, full
    assert json.loads(records["command_line"]["use_sim_time"]) is True


# --- parameters --------------------------------------------------------------------------------------

def test_invalid_recorder_parameters_stop_it_naming_the_field(workspace, tmp_path):
    """Standalone and composed with the plant (``compose plant_sim bag_recorder``): exit 2, the field named."""
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    cases = [({"compression": "brotli"}, "compression"), ({"topic_regex": "(["}, "topic_regex"),
             ({"queue_depth": 0}, "queue_depth"), ({"output_dir": str(tmp_path), "bag_name": "taken"}, "bag_name")]
    env = workspace.environment(fresh_domain())
    procs = {}
    try:
        for i, (values, _) in enumerate(cases):
            f = write_params(tmp_path / f"bad{i}.yaml", None,
                             {"bag_recorder": {"output_dir": str(tmp_path / "bags"), **values}})
            for placement, cmd in (("standalone", node_command(workspace, "bag_recorder", f)),
                                   ("composed", node_command(workspace, "compose", f,
                                                             args=("plant_sim", "bag_recorder")))):
                procs[i, placement] = subprocess.Popen(cmd, env=env, text=True, stdout=subprocess.PIPE,
                                                       stderr=subprocess.PIPE)
        procs["unknown"] = subprocess.Popen([str(workspace.executable("rvd_ros", "compose")),
                                             "plant_sim", "bag_rekorder",
                                             "--ros-args"], env=env, text=True, stdout=subprocess.PIPE,
                                            stderr=subprocess.PIPE)
        outputs = {key: p.communicate(timeout=60) for key, p in procs.items()}
    finally:
        stop_processes({str(key): p for key, p in procs.items()})
    for (i, placement), (out, err) in ((k, v) for k, v in outputs.items() if k != "unknown"):
        name = cases[i][1]
        code = procs[i, placement].returncode
        assert code == 2, f"{placement} {name}: exit {code}\n{out}\n{err}"
        assert f"invalid parameter: {name}:" in err, f"{placement}: {err}"
    assert procs["unknown"].returncode == 2 and "bag_rekorder" in outputs["unknown"][1], outputs["unknown"]
    assert not (tmp_path / "bags").exists() or not any((tmp_path / "bags").rglob("*.mcap"))
