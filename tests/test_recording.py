"""Tests of rvd.recording: rosbag2-compatible MCAP bags written without ROS, read back by
independent readers (rosbags, the mcap library, mcap_ros2's decoder), and crash repair.

Messages are real ROS 2 messages serialized by rclpy (no ROS graph, no DDS). Values are
compared field by field after deserialization, never as raw bytes (rclpy can leave padding
uninitialised).
"""
from __future__ import annotations

import json
import math
import select
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_types_from_msg
from rosgraph_msgs.msg import Clock

from rvd.cli.bag import main as bag_main
from rvd.recording import (
    BagWriter,
    message_schema,
    qos_profile,
    read_bag_messages,
    read_bag_metadata,
    recover_records,
    repair_bag,
)
from rvd.recording.reading import is_finalized
from rvd.recording.schemas import full_message_text, share_search_paths

T0_NS = 1_750_000_000_000_000_000  # [ns] an arbitrary epoch time for log stamps
DT_NS = 10_000_000  # [ns] 100 Hz


# --------------------------------------------------------------------------- message factories

def _stamp(msg, t_ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)


def make_odom(i: int, t_ns: int) -> Odometry:
    msg = Odometry()
    _stamp(msg, t_ns)
    msg.header.frame_id = "lvlh"
    msg.child_frame_id = "chaser/base_link"
    p = msg.pose.pose.position
    p.x, p.y, p.z = -100.0 + 0.25 * i, 3.0 * math.sin(0.01 * i), 1e-3 * i
    half = 0.005 * i
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = 0.0, 0.0, math.sin(half), math.cos(half)
    msg.twist.twist.linear.x = 0.25
    msg.twist.twist.angular.z = 0.01
    msg.pose.covariance = [float(i + k) for k in range(36)]
    msg.twist.covariance = [float(i - k) * 1e-3 for k in range(36)]
    return msg


def make_wrench(i: int, t_ns: int) -> WrenchStamped:
    msg = WrenchStamped()
    _stamp(msg, t_ns)
    msg.header.frame_id = "chaser/base_link"
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = 0.1 * i, -0.2 * i, 0.5
    msg.wrench.torque.x, msg.wrench.torque.z = 1e-3 * i, -1e-4 * i
    return msg


def make_clock(i: int, t_ns: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
    return msg


def make_diag(i: int, t_ns: int) -> DiagnosticArray:
    msg = DiagnosticArray()
    _stamp(msg, t_ns)
    levels = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)
    for k in range(1 + i % 3):
        status = DiagnosticStatus()
        status.level = levels[(i + k) % 3]
        status.name = f"gnc/controller_{k}"
        status.message = f"cycle {i}"
        status.hardware_id = "obc-1"
        status.values = [KeyValue(key="margin_s", value=f"{0.001 * i:.6f}"),
                         KeyValue(key="mode", value=["idle", "approach", "dock"][k])]
        msg.status.append(status)
    return msg


TOPICS = {
    "/chaser/odom": ("nav_msgs/msg/Odometry", make_odom, 240),
    "/chaser/wrench": ("geometry_msgs/msg/WrenchStamped", make_wrench, 240),
    "/clock": ("rosgraph_msgs/msg/Clock", make_clock, 240),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", make_diag, 24),
}
CUSTOM_DATA = {"mission": "v-bar approach: 100 m -> 0 m", "seed": "3", "odd key: #1": "true"}
USER_METADATA = {
    "scenario": {"config_yaml": "scenario:\n  name: v-bar approach\n  dt_s: 0.01\n"},
    "software": {"version": "0.1.0", "git_commit": "0123456789abcdef"},
    "command_line": {"argv": "rvd-sim --scenario vbar.yaml --seed 3"},
}


def _plain(value):
    """rclpy 'byte' fields are 1-byte bytes; rosbags gives ints. Compare as ints."""
    if isinstance(value, (bytes, bytearray)) and len(value) == 1:
        return value[0]
    return value


def assert_same_fields(decoded, original, path: str = "msg") -> None:
    """Recursively compare a deserialized message (any library) with an rclpy original."""
    for name in original.get_fields_and_field_types():
        want, got = getattr(original, name), getattr(decoded, name)
        where = f"{path}.{name}"
        if hasattr(want, "get_fields_and_field_types"):
            assert_same_fields(got, want, where)
        elif isinstance(want, (list, tuple)) or hasattr(want, "__array__"):
            want, got = list(want), list(got)
            assert len(got) == len(want), where
            for k, (g, w) in enumerate(zip(got, want)):
                if hasattr(w, "get_fields_and_field_types"):
                    assert_same_fields(g, w, f"{where}[{k}]")
                else:
                    assert _plain(g) == _plain(w), f"{where}[{k}]"
        else:
            assert _plain(got) == _plain(want), where


# --------------------------------------------------------------------------- fixtures

def write_sample_bag(bag_dir: Path, compression: str, chunk_size: int = 16 * 1024):
    """Write all TOPICS interleaved at 100 Hz; return {topic: [(log_ns, message)]}."""
    originals: dict[str, list] = {t: [] for t in TOPICS}
    qos = {"/clock": [qos_profile(reliability="best_effort", depth=1)]}
    with BagWriter(bag_dir, compression=compression, chunk_size=chunk_size,
                   metadata=USER_METADATA, qos_by_topic=qos, custom_data=CUSTOM_DATA) as writer:
        for topic, (type_name, _, _) in TOPICS.items():
            if topic == "/diagnostics":
                writer.add_topic(topic, type_name, [qos_profile(durability="transient_local")])
            else:
                writer.add_topic(topic, type_name)
        for i in range(max(n for _, _, n in TOPICS.values())):
            for k, (topic, (_, factory, count)) in enumerate(TOPICS.items()):
                if i >= count:
                    continue
                log_ns = T0_NS + i * DT_NS + k * 1000
                msg = factory(i, log_ns)
                writer.write(topic, serialize_message(msg), log_ns, log_ns - 500)
                originals[topic].append((log_ns, msg))
    return originals


@pytest.fixture(scope="module", params=["zstd", "lz4", "none"])
def sample_bag(request, tmp_path_factory):
    bag_dir = tmp_path_factory.mktemp(f"bags_{request.param}") / "sample"
    originals = write_sample_bag(bag_dir, request.param)
    return bag_dir, originals, request.param


def mcap_path_of(bag_dir: Path) -> Path:
    return bag_dir / f"{bag_dir.name}_0.mcap"


# --------------------------------------------------------------------------- schemas

def test_schema_text_has_rosbag2_layout():
    """Odometry schema: .msg text, then each dependency once, depth first in sorted order,
    delimited by a blank line, 80 '=' and 'MSG: pkg/Type' (never pkg/msg/Type)."""
    schema = message_schema("nav_msgs/msg/Odometry")
    share = Path(sys.prefix) / "share"
    odom_text = (share / "nav_msgs/msg/Odometry.msg").read_text()
    assert schema.name == "nav_msgs/msg/Odometry" and schema.encoding == "ros2msg"
    assert schema.text.startswith(odom_text + "\n" + "=" * 80 + "\nMSG: ")
    names = [line[5:] for line in schema.text.splitlines() if line.startswith("MSG: ")]
    assert names == [
        "geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose", "geometry_msgs/Point",
        "geometry_msgs/Quaternion", "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist",
        "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time",
    ]
    header_text = (share / "std_msgs/msg/Header.msg").read_text()
    assert f"\n{'=' * 80}\nMSG: std_msgs/Header\n{header_text}" in schema.text
    assert schema.text.count("=" * 80 + "\n") == len(names)
    installed = json.loads((share / "nav_msgs/msg/Odometry.json").read_text())
    assert schema.type_hash.startswith("RIHS01_")
    assert schema.type_hash == installed["type_hashes"][0]["hash_string"]
    # Both independent parsers accept the text and find every type.
    types = get_types_from_msg(schema.text, schema.name)
    assert {"nav_msgs/msg/Odometry", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"} \
        <= set(types)


def test_schema_handles_builtins_arrays_bounded_strings_constants(tmp_path):
    """A made-up package exercising constants, comments, bounded strings and arrays,
    same-package and other-package types; a type without .json gets an empty hash."""
    msg_dir = tmp_path / "share" / "rvd_test_msgs" / "msg"
    msg_dir.mkdir(parents=True)
    outer = (
        "# Outer: a comment mentioning Inner inner and geometry_msgs/Point p\n"
        "uint8 MODE_IDLE=0\n"
        "uint8 MODE_DOCK=2  # trailing comment\n"
        "string NAME=\"chaser one\"\n"
        "string<=16 short_name\n"
        "string[<=4] labels\n"
        "wstring note\n"
        "float64[3] r_m\n"
        "int32[] counts\n"
        "Inner[] inners\n"
        "Inner[<=2] spare\n"
        "geometry_msgs/Vector3[2] axes\n"
        "builtin_interfaces/Time stamp\n"
    )
    inner = "builtin_interfaces/Time t\nbyte flags\nchar c\nbool ok true\n"
    (msg_dir / "Outer.msg").write_text(outer)
    (msg_dir / "Inner.msg").write_text(inner)
    paths = (tmp_path / "share",) + share_search_paths()
    text = full_message_text("rvd_test_msgs/msg/Outer", paths)
    names = [line[5:] for line in text.splitlines() if line.startswith("MSG: ")]
    assert names == ["builtin_interfaces/Time", "geometry_msgs/Vector3", "rvd_test_msgs/Inner"]
    assert text.startswith(outer + "\n")
    assert text.endswith(f"MSG: rvd_test_msgs/Inner\n{inner}")
    assert message_schema("rvd_test_msgs/Outer", paths).type_hash == ""
    types = get_types_from_msg(text, "rvd_test_msgs/msg/Outer")
    assert {"rvd_test_msgs/msg/Outer", "rvd_test_msgs/msg/Inner"} <= set(types)


# --------------------------------------------------------------------------- reading back

def _check_with_rosbags(path: Path, originals) -> None:
    with AnyReader([path]) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        assert set(by_topic) == set(TOPICS)
        for topic, (type_name, _, count) in TOPICS.items():
            assert by_topic[topic].msgtype == type_name
            assert by_topic[topic].msgcount == count
        seen: dict[str, int] = {t: 0 for t in TOPICS}
        for connection, timestamp, raw in reader.messages():
            log_ns, original = originals[connection.topic][seen[connection.topic]]
            assert timestamp == log_ns
            assert_same_fields(reader.deserialize(raw, connection.msgtype), original)
            seen[connection.topic] += 1
        assert seen == {t: n for t, (_, _, n) in TOPICS.items()}
        qos = by_topic["/clock"].ext.offered_qos_profiles[0]
        assert qos.reliability.name == "BEST_EFFORT" and qos.depth == 1
        qos = by_topic["/diagnostics"].ext.offered_qos_profiles[0]
        assert qos.durability.name == "TRANSIENT_LOCAL"


def test_rosbags_reads_bare_mcap(sample_bag):
    """rosbags reads the .mcap alone (summary, channel metadata, schemas, hash check)."""
    bag_dir, originals, _ = sample_bag
    _check_with_rosbags(mcap_path_of(bag_dir), originals)


def test_rosbags_reads_bag_directory(sample_bag):
    """rosbags reads the rosbag2 directory through metadata.yaml."""
    bag_dir, originals, _ = sample_bag
    _check_with_rosbags(bag_dir, originals)


def test_mcap_records_are_what_rosbag2_writes(sample_bag):
    """Header profile, schemas, cdr channels with QoS YAML and RIHS01 hash, chunk and message
    indexes, statistics, metadata records."""
    bag_dir, _, compression = sample_bag
    with open(mcap_path_of(bag_dir), "rb") as handle:
        reader = make_reader(handle)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2" and "rvd" in header.library
    assert summary is not None and summary.statistics is not None
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {t for t, _, _ in TOPICS.values()}
    for name, schema in schemas.items():
        text = schema.data.decode()
        assert schema.encoding == "ros2msg"
        assert text == message_schema(name).text
        assert not [ln for ln in text.splitlines() if ln.startswith("MSG: ") and "/msg/" in ln]
        if name != "rosgraph_msgs/msg/Clock":
            assert "\nMSG: std_msgs/Header\n" in text
    installed = Path(sys.prefix) / "share"
    for channel in summary.channels.values():
        type_name = summary.schemas[channel.schema_id].name
        assert channel.message_encoding == "cdr"
        qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert isinstance(qos, list) and len(qos) == 1
        assert qos[0]["history"] == "keep_last"
        assert qos[0]["reliability"] == ("best_effort" if channel.topic == "/clock" else "reliable")
        assert qos[0]["durability"] == (
            "transient_local" if channel.topic == "/diagnostics" else "volatile")
        assert qos[0]["liveliness"] == "automatic"
        assert qos[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
        assert qos[0]["avoid_ros_namespace_conventions"] is False
        pkg, _, typ = type_name.split("/")
        hashes = json.loads((installed / pkg / "msg" / f"{typ}.json").read_text())
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        assert channel.metadata["topic_type_hash"] == hashes["type_hashes"][0]["hash_string"]
    stats = summary.statistics
    counts = {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()}
    assert counts == {t: n for t, (_, _, n) in TOPICS.items()}
    assert len(summary.chunk_indexes) == stats.chunk_count > 1
    assert all(ci.message_index_length > 0 for ci in summary.chunk_indexes)
    assert {ci.compression for ci in summary.chunk_indexes} == {
        "" if compression == "none" else compression}
    for name, data in USER_METADATA.items():
        assert metadata[name] == data
    assert set(metadata["rosbag2"]) == {"serialized_metadata"}


def test_metadata_yaml_matches_rosbag2_v9(sample_bag):
    """metadata.yaml: version 9, mcap, counts, times, files, QoS list; the rosbag2 record
    holds the same mapping."""
    bag_dir, originals, _ = sample_bag
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert list(info) == [
        "version", "storage_identifier", "duration", "starting_time", "message_count",
        "topics_with_message_count", "compression_format", "compression_mode",
        "relative_file_paths", "files", "custom_data", "ros_distro"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy" and info["custom_data"] == CUSTOM_DATA
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    log_times = [t for msgs in originals.values() for t, _ in msgs]
    assert info["message_count"] == len(log_times)
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(log_times)
    assert info["duration"]["nanoseconds"] == max(log_times) - min(log_times)
    file_name = mcap_path_of(bag_dir).name
    assert info["relative_file_paths"] == [file_name]
    assert info["files"] == [{"path": file_name, "starting_time": info["starting_time"],
                              "duration": info["duration"],
                              "message_count": info["message_count"]}]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    for topic, (type_name, _, count) in TOPICS.items():
        meta = topics[topic]["topic_metadata"]
        assert topics[topic]["message_count"] == count
        assert meta["type"] == type_name and meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == message_schema(type_name).type_hash
        assert isinstance(meta["offered_qos_profiles"], list)
        assert meta["offered_qos_profiles"][0]["history"] == "keep_last"
    record = read_bag_metadata(bag_dir)["rosbag2"]["serialized_metadata"]
    assert yaml.safe_load(record) == info


def test_mcap_ros2_decoder_decodes_every_message(sample_bag):
    """mcap_ros2's dynamic decoder, built from our schema text, decodes every message."""
    bag_dir, originals, _ = sample_bag
    seen: dict[str, int] = {t: 0 for t in TOPICS}
    with open(mcap_path_of(bag_dir), "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            _, original = originals[channel.topic][seen[channel.topic]]
            assert_same_fields(decoded, original)
            seen[channel.topic] += 1
    assert seen == {t: n for t, (_, _, n) in TOPICS.items()}


# --------------------------------------------------------------------------- helpers and QoS

def test_read_helpers_order_by_log_time_and_return_metadata(tmp_path):
    """read_bag_messages sorts by log time across topics (written out of order) and the
    bytes deserialize with rclpy to the originals; read_bag_metadata returns the records."""
    bag = tmp_path / "order"
    written = []
    with BagWriter(bag, chunk_size=2048, metadata=USER_METADATA) as writer:
        writer.add_topic("/a", "nav_msgs/msg/Odometry")
        writer.add_topic("/b", "geometry_msgs/msg/WrenchStamped")
        for i in range(200):
            t_a, t_b = T0_NS + (199 - i) * DT_NS, T0_NS + i * DT_NS + 1
            odom, wrench = make_odom(i, t_a), make_wrench(i, t_b)
            writer.write("/a", serialize_message(odom), t_a, t_a - 7)
            writer.write("/b", serialize_message(wrench), t_b)
            written += [("/a", t_a, odom, t_a - 7), ("/b", t_b, wrench, t_b)]
    expected = sorted(written, key=lambda w: w[1])
    for path in (bag, mcap_path_of(bag)):
        got = list(read_bag_messages(path))
        assert len(got) == len(expected)
        for msg, (topic, t_ns, original, pub_ns) in zip(got, expected):
            assert (msg.topic, msg.log_time_ns, msg.publish_time_ns) == (topic, t_ns, pub_ns)
            assert msg.type_name == {"/a": "nav_msgs/msg/Odometry",
                                     "/b": "geometry_msgs/msg/WrenchStamped"}[topic]
            assert deserialize_message(msg.data, type(original)) == original
        meta = read_bag_metadata(path)
        assert {k: meta[k] for k in USER_METADATA} == USER_METADATA


def test_time_based_flush_puts_chunks_on_disk_before_close(tmp_path):
    """With a chunk size never reached, the background flush still closes a chunk and hands
    it to the OS within max_chunk_interval_s; an independent reader sees it while open."""
    writer = BagWriter(tmp_path / "flush", chunk_size=64 * 2**20, max_chunk_interval_s=0.2)
    try:
        writer.add_topic("/odom", "nav_msgs/msg/Odometry")
        originals = [make_odom(i, T0_NS + i * DT_NS) for i in range(50)]
        for i, msg in enumerate(originals):
            writer.write("/odom", serialize_message(msg), T0_NS + i * DT_NS)
        time.sleep(0.5)
        assert not is_finalized(writer.path)
        decoded = [deserialize_message(m.data, Odometry) for m in _stream_messages(writer.path)]
        assert decoded == originals
    finally:
        writer.close()
    assert is_finalized(writer.path)


def _stream_messages(path: Path) -> list[Message]:
    """Messages of every complete chunk, read with mcap's own StreamReader (tail tolerated)."""
    messages = []
    with open(path, "rb") as handle:
        try:
            for record in StreamReader(handle, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    messages += [r for r in breakup_chunk(record, validate_crc=True)
                                 if isinstance(r, Message)]
        except (McapError, struct.error, EOFError):
            pass  # the truncated tail
    return messages


def test_writer_rejects_misuse(tmp_path):
    bag = tmp_path / "misuse"
    with BagWriter(bag) as writer:
        writer.add_topic("/odom", "nav_msgs/msg/Odometry")
        assert writer.add_topic("/odom", "nav_msgs/Odometry") == 1  # same type: same channel
        with pytest.raises(ValueError):
            writer.add_topic("/odom", "geometry_msgs/msg/WrenchStamped")
        with pytest.raises(KeyError):
            writer.write("/nope", b"", 0)
        with pytest.raises(ValueError):
            writer.add_metadata("rosbag2", {})
    with pytest.raises(FileExistsError):
        BagWriter(bag)
    with pytest.raises(ValueError):
        BagWriter(tmp_path / "other", compression="gzip")


# --------------------------------------------------------------------------- crash and repair

CHILD = r"""
import sys, time
from rclpy.serialization import serialize_message
from nav_msgs.msg import Odometry
from rvd.recording import BagWriter

bag, rate_hz, interval_s = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
writer = BagWriter(bag, chunk_size=64 * 2**20, max_chunk_interval_s=interval_s,
                   metadata={"scenario": {"config_yaml": "crash: true\n"}})
writer.add_topic("/chaser/odom", "nav_msgs/msg/Odometry")
msg = Odometry()
msg.header.frame_id = "lvlh"
t0 = time.monotonic()
n, next_report = 0, t0
while True:
    now = time.monotonic()
    if now >= next_report:
        print(f"count {n} {time.time_ns()} {writer.durable_messages}", flush=True)
        next_report += 1.0
    while n < int((now - t0) * rate_hz):
        msg.pose.pose.position.x = float(n)
        writer.write("/chaser/odom", serialize_message(msg), time.time_ns(), sequence=n)
        n += 1
    time.sleep(0.002)
"""


def _read_line(proc: subprocess.Popen, timeout_s: float) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    assert ready, "child printed nothing"
    return proc.stdout.readline()


def test_sigkill_keeps_finished_chunks_and_repair_finalizes(tmp_path):
    """A child writes 5000 Odometry/s with huge chunks (only time-based chunk closing) and is
    SIGKILLed 1.2 s after it reported a finished chunk. Complete chunks read with mcap's
    StreamReader; repair_bag gives a bag rosbags reads, holding every message the writer had
    reported durable before the kill (what the design guarantees; the seconds lost, about
    max_chunk_interval_s on a quiet machine, are the machine's and only printed)."""
    interval_s, rate_hz = 0.5, 5000.0
    bag = tmp_path / "crash"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(bag), str(rate_hz), str(interval_s)],
                            stdout=subprocess.PIPE, text=True)
    try:
        lines = [_read_line(proc, 30.0)]
        while int(lines[-1].split()[3]) == 0:          # until the writer reports a finished chunk (an event)
            lines.append(_read_line(proc, 60.0))
        time.sleep(1.2)                                 # then kill it in the middle of a later chunk
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        rest, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    reports = [(int(n), int(t), int(d)) for _, n, t, d in (ln.split() for ln in [*lines, *rest.splitlines()])]
    assert reports[-1][0] > 0

    mcap_path = bag / "crash_0.mcap"
    assert not is_finalized(mcap_path) and not (bag / "metadata.yaml").exists()
    streamed = _stream_messages(mcap_path)
    recovered = recover_records(mcap_path)
    assert len(recovered.messages) == len(streamed) > 0 and not recovered.finalized
    assert [m.sequence for m in streamed] == list(range(len(streamed)))  # a gap-free prefix
    durable = max(d for _, _, d in reports)
    print(f"\n{len(streamed)} messages kept of {reports[-1][0]}+ written, {durable} reported durable; "
          f"{(kill_ns - streamed[-1].log_time) / 1e9:.2f} s lost before the kill (interval {interval_s} s)")
    assert durable > 0 and len(streamed) >= durable
    result = repair_bag(bag)
    assert result.messages == len(streamed) and result.topics == 1
    assert result.metadata_records == 1 and not result.was_finalized
    assert is_finalized(mcap_path)
    for path in (bag, mcap_path):
        with AnyReader([path]) as reader:
            assert [c.msgcount for c in reader.connections] == [len(streamed)]
            last = None
            for connection, timestamp, raw in reader.messages():
                last = reader.deserialize(raw, connection.msgtype), timestamp
            assert last[0].pose.pose.position.x == float(len(streamed) - 1)
            assert last[1] == streamed[-1].log_time
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(streamed)
    assert read_bag_metadata(bag)["scenario"] == {"config_yaml": "crash: true\n"}


def test_repair_of_finished_bag_keeps_everything(sample_bag, tmp_path):
    bag_dir, originals, _ = sample_bag
    copy = tmp_path / bag_dir.name
    copy.mkdir()
    for f in bag_dir.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    before = list(read_bag_messages(copy))
    result = repair_bag(mcap_path_of(copy))
    assert result.was_finalized and result.bytes_dropped == 0
    assert result.messages == sum(len(v) for v in originals.values())
    assert list(read_bag_messages(copy)) == before
    assert {k: v for k, v in read_bag_metadata(copy).items() if k != "rosbag2"} == USER_METADATA
    info = yaml.safe_load((copy / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"] == CUSTOM_DATA
    _check_with_rosbags(copy, originals)


# --------------------------------------------------------------------------- CLI

def test_cli_info_and_repair(tmp_path, capsys):
    bag = tmp_path / "cli"
    write_sample_bag(bag, "zstd")
    assert bag_main(["info", str(bag)]) == 0
    out = capsys.readouterr().out
    for topic, (type_name, _, count) in TOPICS.items():
        assert any(topic in ln and type_name in ln and ln.split()[-1] == str(count)
                   for ln in out.splitlines())
    assert "scenario" in out and "finalized" in out
    assert bag_main(["info", "--json", str(mcap_path_of(bag))]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["message_count"] == sum(n for _, _, n in TOPICS.values())
    assert bag_main(["repair", "--json", str(bag)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["messages"] == info["message_count"] and result["action"] == "nothing"
    assert bag_main(["info", str(tmp_path / "missing")]) == 1


# --------------------------------------------------------------------------- metadata.yaml text

def test_metadata_yaml_text_keeps_yaml_cpp_layout(tmp_path):
    """PyYAML writes metadata.yaml as rosbag2's yaml-cpp does: block style, sequences indented
    under their key, version 9, policies as strings, empty strings quoted, no folded lines."""
    from rvd.recording.bag_writer import TopicRecord, bag_metadata
    from rvd.recording.metadata_yaml import metadata_yaml_text

    long_value = "x" * 300
    meta = bag_metadata([TopicRecord("/a", "nav_msgs/msg/Odometry", 1, [qos_profile()], "RIHS01_00", 3)],
                        "b_0.mcap", 10, 30, {"note": long_value, "odd: key": "true"})
    text = metadata_yaml_text(meta)
    assert text.startswith("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n")
    assert ("  topics_with_message_count:\n    - topic_metadata:\n        name: /a\n"
            "        type: nav_msgs/msg/Odometry\n        serialization_format: cdr\n"
            "        offered_qos_profiles:\n          - history: keep_last\n            depth: 10\n"
            "            reliability: reliable\n") in text
    assert "  relative_file_paths:\n    - b_0.mcap\n" in text
    assert "  compression_format: ''\n" in text and f"    note: {long_value}\n" in text
    assert yaml.safe_load(text)["rosbag2_bagfile_information"] == meta


# --------------------------------------------------------------------------- run_info

def test_run_info_helpers():
    """The recorder's ROS-free helpers, on real rclpy-serialized messages and schema texts."""
    from rvd.recording.run_info import leading_stamp_ns, params_files, qos_from_names, software_info, starts_with_stamp

    t_ns = T0_NS + 123_456_789
    for msg in (make_wrench(1, t_ns), make_odom(2, t_ns), make_clock(3, t_ns)):
        assert leading_stamp_ns(serialize_message(msg)) == t_ns
    data = serialize_message(make_wrench(1, t_ns))
    big = b"\x00\x00\x00\x00" + struct.pack(">iI", *divmod(t_ns, 1_000_000_000)) + data[12:]
    assert leading_stamp_ns(big) == t_ns
    assert leading_stamp_ns(data[:11]) is None and leading_stamp_ns(b"\x01" + data[1:]) is None
    assert leading_stamp_ns(data[:4] + struct.pack("<iI", 1, 1_000_000_000) + data[12:]) is None
    for type_name, stamped in (("nav_msgs/msg/Odometry", True), ("rosgraph_msgs/msg/Clock", True),
                               ("diagnostic_msgs/msg/DiagnosticArray", True),
                               ("diagnostic_msgs/msg/DiagnosticStatus", False),
                               ("geometry_msgs/msg/Vector3", False)):
        assert starts_with_stamp(message_schema(type_name).text, type_name) is stamped, type_name
    argv = ["x", "--ros-args", "--params-file", "a.yaml", "-p", "b:=1", "--params-file", "c.yaml"]
    assert params_files(argv) == ["a.yaml", "c.yaml"] and params_files(["--params-file"]) == []
    infinite = 9_223_372_036_854_775_807
    got = qos_from_names(history="KEEP_LAST", depth=1, reliability="BEST_EFFORT", durability="VOLATILE",
                         deadline_ns=infinite, lifespan_ns=infinite, liveliness="AUTOMATIC",
                         liveliness_lease_duration_ns=1_500_000_000)
    assert got == qos_profile(reliability="best_effort", depth=1,
                              liveliness_lease_duration={"sec": 1, "nsec": 500_000_000})
    info = software_info()
    head = subprocess.run(["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    assert info["git_commit"] in (head, "unknown") and info["git_dirty"] in ("true", "false", "unknown")
    assert set(info) >= {"version", "python", "platform", "rclpy"}
