"""The live view (live_view, Foxglove's WebSocket protocol) and the 3D scene, with real processes over DDS.

What is validated and why:

* ``demo.sh --view`` (realtime x5, 30 s simulated, recorded by default): a WebSocket client that
  speaks Foxglove's protocol (``tests/foxglove_ws.py``: subprotocol foxglove.sdk.v1, serverInfo,
  advertise, subscribe, binary message frames) first behaves badly (garbage frames, a non-HTTP
  handshake, a client that vanishes mid-subscription), then subscribes to every channel. Every
  topic of rvd.wire is advertised with encoding cdr and the ros2msg schema rosbag2 writes; the
  messages decode with mcap_ros2's reader built from the *advertised* schema (truth, wrench and
  scene with their frames); each forwarded truth and scene is byte for byte (up to the transport's
  trailing padding) the message of the same stamp in the run's bag (the view forwards the wire
  bytes); the server time follows the stamps; the run still ends with exit 0 and the node
  counted what it refused.
* The bag of that default run holds ``/rvd/scene``, read with ``rosbags`` (independent of the
  codec that wrote it): one MarkerArray per 0.5 s of simulated time, frame target_lvlh, both
  bodies, docking axis and cone, trail and force; the pursuer's box is at R^T r with the
  attitude of the truth of the same stamp (1e-9), the trail grows by one point per scene and
  the force arrow is the recorded wrench of that stamp, rotated into target_lvlh.
* A port already in use: ``demo.sh --view`` stops before starting anything, with one line and
  exit 2; ``live_view`` started alone on that port exits 2 naming the parameter ``port``.
"""

import os
import re
import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest
from foxglove_ws import collect, decoders, hostile, wait_for_port
from ros_harness import PY, cli_env, fresh_domain, start_node, write_params
from rosbags.highlevel import AnyReader

from rvd.dynamics.attitude import mrp_to_dcm
from rvd.recording.schemas import message_schema
from rvd.system.launcher import stop_processes
from rvd.wire.names import SCENE_TOPIC, TOPIC_TYPES, TRUTH_TOPIC, WRENCH_TOPIC

pytestmark = pytest.mark.ros
DURATION_S = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def demo(workspace, out: Path, *extra) -> list[str]:
    return [
        PY,
        "-m",
        "rvd.system.cli",
        "--duration",
        str(DURATION_S),
        "--out",
        str(out),
        "--workspace-base",
        str(workspace.install.parent),
        "--timeout",
        "120",
        *extra,
    ]


def read_bag(path: Path) -> dict:
    """{topic: [(log_time, raw, msg)]} read with rosbags."""
    out = {}
    with AnyReader([path]) as reader:
        for c, t, raw in reader.messages():
            out.setdefault(c.topic, []).append((t, bytes(raw), reader.deserialize(raw, c.msgtype)))
    return out


def same_cdr(a: bytes, b: bytes) -> bool:
    """The same serialized message: equal bytes up to the trailing alignment padding a transport may add."""
    n = min(len(a), len(b))
    return a[:n] == b[:n] and abs(len(a) - len(b)) < 4 and not any(a[n:] + b[n:])


def ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@pytest.fixture(scope="module")
def viewed(workspace, tmp_path_factory):
    """A realtime run with --view, a hostile client and then a subscribing one; the bag it left."""
    import asyncio

    port = free_port()
    out = tmp_path_factory.mktemp("view") / "run"
    proc = subprocess.Popen(
        demo(workspace, out, "--mode", "realtime", "--speed-factor", "5", "--view", "--view-port", str(port)),
        env=cli_env(RVD_PROGRESS="lines"),
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        wait_for_port(port, 90, alive=lambda: proc.poll() is None)
        bad = asyncio.run(hostile(port))
        got = collect(port, None, 60, until=lambda: proc.poll() is not None)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        stop_processes({"demo": proc})
    return {
        "code": proc.returncode,
        "stderr": stderr,
        "ws": got,
        "bad": bad,
        "out": out,
        "port": port,
        "bag": read_bag(out),
        "log": (out / "logs" / "live_view.log").read_text(),
    }


def test_foxglove_client_gets_the_loop_and_the_scene_as_on_the_wire(viewed):
    assert viewed["code"] == 0, viewed["stderr"]
    assert f"ws://127.0.0.1:{viewed['port']}" in viewed["stderr"] and "app.foxglove.dev" in viewed["stderr"]
    ws = viewed["ws"]
    assert re.search(r"\[run\] [\d.]+ / 30\.0 s simulated \(\d+ %\), phase \w+", viewed["stderr"])  # progress
    assert "time" in ws["server_info"]["capabilities"]
    advertised = {ch["topic"]: ch for ch in ws["channels"].values()}
    assert set(advertised) == set(TOPIC_TYPES)
    for topic, ch in advertised.items():
        schema = message_schema(TOPIC_TYPES[topic])
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"], ch["schema"]) == (
            "cdr",
            TOPIC_TYPES[topic],
            "ros2msg",
            schema.text,
        ), topic
    dec = decoders(ws["channels"])
    ids = {t: ch["id"] for t, ch in advertised.items()}
    by_topic = {}
    for topic, log_time, payload in ws["messages"]:
        by_topic.setdefault(topic, []).append((log_time, payload, dec[ids[topic]](payload)))
    for topic in (TRUTH_TOPIC, WRENCH_TOPIC, SCENE_TOPIC, "/clock", "/rvd/plant/status"):
        assert by_topic.get(topic), f"nothing forwarded on {topic}"
    truth = by_topic[TRUTH_TOPIC]
    assert {m.header.frame_id for _, _, m in truth} == {"target_lvlh"}
    assert {m.header.frame_id for _, _, m in by_topic[WRENCH_TOPIC]} == {"pursuer_body"}
    scenes = by_topic[SCENE_TOPIC]
    assert {mk.header.frame_id for _, _, m in scenes for mk in m.markers} == {"target_lvlh"}
    assert {mk.ns for mk in scenes[-1][2].markers} == {"bodies", "docking", "trail", "force", "label"}
    # the view forwards the wire bytes: each is the bag's message of that stamp, and log time = stamp
    for topic, got in ((TRUTH_TOPIC, truth), (SCENE_TOPIC, scenes)):
        recorded = {}
        for _, raw, m in viewed["bag"][topic]:
            recorded.setdefault(
                ns(m.header.stamp) if topic == TRUTH_TOPIC else ns(m.markers[0].header.stamp), set()
            ).add(raw)
        for log_time, payload, m in got:
            stamp = ns(m.header.stamp) if topic == TRUTH_TOPIC else ns(m.markers[0].header.stamp)
            assert log_time == stamp and any(same_cdr(payload, raw) for raw in recorded[stamp]), (
                topic,
                stamp,
            )
    assert ws["times"] == sorted(ws["times"]) and ws["times"][-1] >= truth[-1][0]
    # the bad clients were refused and counted; the run went on to its end
    assert viewed["bad"] == ["garbage", "bad handshake", "vanished"]
    assert "invalid_message" in viewed["log"] and "handshake_failed" in viewed["log"]
    assert "Traceback" not in viewed["log"] and "live view closed: " in viewed["log"]


def test_default_bag_holds_the_scene_for_an_independent_reader(viewed):
    bag = viewed["bag"]
    scenes = [m for _, _, m in bag[SCENE_TOPIC]]
    stamps = [ns(m.markers[0].header.stamp) for m in scenes]
    assert stamps == sorted(set(stamps)) and stamps[0] == 0
    assert len(scenes) == int(DURATION_S / 0.5) + 1, stamps
    truth = {ns(m.header.stamp): m for _, _, m in bag[TRUTH_TOPIC]}
    wrench = {}
    for _, _, m in bag[WRENCH_TOPIC]:
        wrench.setdefault(ns(m.header.stamp), m)
    for i, (stamp, m) in enumerate(zip(stamps, scenes)):
        mk = {(k.ns, k.id): k for k in m.markers}
        assert all(k.header.frame_id == "target_lvlh" and k.action == 0 for k in m.markers)
        t = truth[stamp]
        p, q = t.pose.pose.position, t.pose.pose.orientation
        body = mk[("bodies", 1)]
        assert body.type == 1 and np.allclose(
            [body.pose.position.x, body.pose.position.y, body.pose.position.z], [p.x, p.y, p.z], atol=1e-9
        )
        assert np.allclose(
            [
                body.pose.orientation.x,
                body.pose.orientation.y,
                body.pose.orientation.z,
                body.pose.orientation.w,
            ],
            [q.x, q.y, q.z, q.w],
            atol=1e-9,
        )
        assert len(mk[("trail", 0)].points) == i + 1
        arrow = mk[("force", 0)]
        a, b = (np.array([pt.x, pt.y, pt.z]) for pt in arrow.points)
        qv = np.array([q.x, q.y, q.z])
        sigma = qv / (1.0 + q.w)
        f = wrench[stamp].wrench.force
        assert np.allclose(b - a, 0.1 * mrp_to_dcm(sigma).T @ np.array([f.x, f.y, f.z]), atol=1e-9)
        assert mk[("docking", 0)].type == 0 and mk[("docking", 1)].type == 5 and mk[("bodies", 0)].type == 1


def test_a_view_port_in_use_is_one_line_and_exit_2(workspace, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run(
            demo(workspace, tmp_path / "run", "--view", "--view-port", str(port)),
            env=cli_env(),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, proc.stderr
        assert f"--view: cannot listen on 127.0.0.1:{port}" in proc.stderr and "Traceback" not in proc.stderr
        assert not (tmp_path / "run" / "logs").exists()  # nothing was started
        params = write_params(tmp_path / "p.yaml", nodes={"live_view": {"port": port}})
        env = workspace.environment(fresh_domain())
        node = start_node(workspace, "live_view", params, env, tmp_path / "logs")
        try:
            assert node.wait(timeout=60) == 2
        finally:
            stop_processes({"live_view": node})
        text = (tmp_path / "logs" / "live_view.log").read_text()
        assert f"live_view: invalid parameter: port: cannot listen on 127.0.0.1:{port}" in text, text
        assert "Traceback" not in text
    assert os.environ.get("ROS_DOMAIN_ID") != "0"
