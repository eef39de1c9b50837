"""ROS-free rosbag2 (Jazzy) compatible MCAP bag writer.

What a bag looks like, and where the layout comes from (ros2/rosbag2, read for Jazzy):

* ``rosbag2_storage_mcap/src/mcap_storage.cpp``: profile ``ros2``; one ``ros2msg`` schema per
  type, named ``pkg/msg/Type``; one ``cdr`` channel per topic with metadata
  ``offered_qos_profiles`` (``YAML::Dump`` of the QoS list) and ``topic_type_hash``; at close,
  ``update_metadata`` writes a metadata record ``rosbag2`` with key ``serialized_metadata``
  holding ``YAML::Dump`` of the BagMetadata node (the mapping under
  ``rosbag2_bagfile_information``); chunked, with message indexes, chunk indexes, statistics.
* ``rosbag2_storage/include/rosbag2_storage/yaml.hpp``: BagMetadata key order (version,
  storage_identifier, duration, starting_time, message_count, topics_with_message_count,
  compression_format, compression_mode, relative_file_paths, files, custom_data, ros_distro);
  topic_metadata (name, type, serialization_format, offered_qos_profiles, type_description_hash);
  in version 9 ``offered_qos_profiles`` is a YAML sequence in metadata.yaml.
* ``rosbag2_storage/src/rosbag2_storage/qos.cpp``: QoS key order and version-9 string policies
  (``keep_last``, ``reliable``, ``volatile``, ``automatic`` ...), durations as ``{sec, nsec}``;
  "infinite" is RMW_DURATION_INFINITE = {sec: 9223372036, nsec: 854775807}.
* ``rosbag2_storage`` metadata_io: ``metadata.yaml`` beside the file, root key
  ``rosbag2_bagfile_information``. MCAP chunk compression is internal to the storage plugin, so
  ``compression_format``/``compression_mode`` stay empty (they describe rosbag2-level compression).

YAML (``metadata.yaml``, the ``rosbag2`` record, ``offered_qos_profiles``) is written with PyYAML
in yaml-cpp's block layout (:mod:`rvd.recording.metadata_yaml`). The data section carries a CRC
(DataEnd), every chunk and the summary too, so ``rvd-bag check`` can verify all of it.

Crash safety: the open chunk is closed and everything is flushed to the OS (``write`` +
``flush``, no ``fsync`` unless ``fsync=True``) at least every ``max_chunk_interval_s`` of
**wall time** (``time.monotonic``), both from ``write`` and from a background thread while no
messages arrive. Wall time, not log time, because what a crash loses is bounded in wall time and
log time may be simulated. After SIGKILL the file is readable up to the last finished chunk;
``rvd.recording.repair.repair_bag`` finalizes it.
"""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from rvd import __version__ as _RVD_VERSION
from rvd.recording.metadata_yaml import METADATA_FILE, dump_yaml, write_metadata_yaml
from rvd.recording.schemas import SCHEMA_ENCODING, canonical_type_name, message_schema

try:
    _MCAP_VERSION = version("mcap")
except PackageNotFoundError:  # pragma: no cover
    _MCAP_VERSION = "unknown"

LIBRARY = f"rvd.recording.BagWriter {_RVD_VERSION} (mcap-python {_MCAP_VERSION})"
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
ROSBAG2_RECORD = "rosbag2"
ROSBAG2_RECORD_KEY = "serialized_metadata"
DEFAULT_CHUNK_SIZE = 768 * 1024  # [B] libmcap's (and so rosbag2's) default chunk size

INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE
# Version <= 8 integer enums (rmw_qos_*_policy_e) -> version 9 strings.
_QOS_INT_NAMES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
                   "best_available"),
}
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}


# --------------------------------------------------------------------------- QoS

def qos_profile(
    *, history: str = "keep_last", depth: int = 10, reliability: str = "reliable",
    durability: str = "volatile", deadline: Mapping[str, int] | None = None,
    lifespan: Mapping[str, int] | None = None, liveliness: str = "automatic",
    liveliness_lease_duration: Mapping[str, int] | None = None,
    avoid_ros_namespace_conventions: bool = False,
) -> dict[str, Any]:
    """One QoS profile in rosbag2 metadata version 9 form (durations default to infinite)."""
    return normalize_qos({
        "history": history, "depth": depth, "reliability": reliability,
        "durability": durability, "deadline": deadline, "lifespan": lifespan,
        "liveliness": liveliness, "liveliness_lease_duration": liveliness_lease_duration,
        "avoid_ros_namespace_conventions": avoid_ros_namespace_conventions,
    })


def _policy_name(key: str, value: Any, default: str) -> str:
    if value is None:
        return default
    if isinstance(value, bool):
        raise ValueError(f"QoS {key}: {value!r} is not a policy")
    if isinstance(value, int):
        names = _QOS_INT_NAMES[key]
        return names[value] if 0 <= value < len(names) else "unknown"
    return str(value).lower()


def _duration(value: Mapping[str, int] | None) -> dict[str, int]:
    if value is None:
        return dict(INFINITE_DURATION)
    return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}


def normalize_qos(profile: Mapping[str, Any]) -> dict[str, Any]:
    """Fill missing QoS keys with defaults, convert integer policies, use rosbag2's key order."""
    return {
        "history": _policy_name("history", profile.get("history"), "keep_last"),
        "depth": int(profile.get("depth", 10)),
        "reliability": _policy_name("reliability", profile.get("reliability"), "reliable"),
        "durability": _policy_name("durability", profile.get("durability"), "volatile"),
        "deadline": _duration(profile.get("deadline")),
        "lifespan": _duration(profile.get("lifespan")),
        "liveliness": _policy_name("liveliness", profile.get("liveliness"), "automatic"),
        "liveliness_lease_duration": _duration(profile.get("liveliness_lease_duration")),
        "avoid_ros_namespace_conventions": bool(
            profile.get("avoid_ros_namespace_conventions", False)),
    }


def dump_qos_profiles(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The channel-metadata ``offered_qos_profiles`` text (a YAML list, yaml-cpp's layout)."""
    return dump_yaml([normalize_qos(p) for p in profiles])


# --------------------------------------------------------------------------- metadata

@dataclass
class TopicRecord:
    """A registered topic: channel id, type, QoS, hash and message count."""

    name: str
    type_name: str
    channel_id: int
    qos_profiles: list[dict[str, Any]]
    type_hash: str
    message_count: int = 0


def bag_metadata(
    topics: Sequence[TopicRecord], file_name: str, start_ns: int, end_ns: int,
    custom_data: Mapping[str, str] | None = None, ros_distro: str = ROS_DISTRO,
) -> dict[str, Any]:
    """The BagMetadata mapping (the part under ``rosbag2_bagfile_information``)."""
    count = sum(t.message_count for t in topics)
    duration = max(0, end_ns - start_ns) if count else 0
    start = start_ns if count else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type_name,
                    "serialization_format": MESSAGE_ENCODING,
                    "offered_qos_profiles": t.qos_profiles,
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{
            "path": file_name,
            "starting_time": {"nanoseconds_since_epoch": start},
            "duration": {"nanoseconds": duration},
            "message_count": count,
        }],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


# --------------------------------------------------------------------------- writer

def _check_target(bag_dir: Path, allow_other_files: bool) -> None:
    """Refuse a target that is a file, holds a bag, or (unless allowed) holds anything."""
    if not bag_dir.exists():
        return
    if not bag_dir.is_dir():
        raise NotADirectoryError(f"bag directory {bag_dir} is not a directory")
    held = sorted(p.name for p in bag_dir.iterdir() if p.name == METADATA_FILE or p.suffix == ".mcap")
    if held:
        raise FileExistsError(f"bag directory {bag_dir} already holds a bag ({', '.join(held)})")
    if not allow_other_files and any(bag_dir.iterdir()):
        raise FileExistsError(f"bag directory {bag_dir} exists and is not empty")



class BagWriter:
    """Write a rosbag2 directory ``<bag_dir>/`` holding ``<name>_0.mcap`` and ``metadata.yaml``.

    ``bag_dir`` is the target: created if missing, else it must be empty, or, with
    ``allow_other_files``, hold no bag (no ``metadata.yaml`` and no ``.mcap``) among its other
    files (a run directory with its logs and parameter file). The file is
    ``<bag_dir>/<file_name>`` (default ``<bag_dir name>_0.mcap``) and is never overwritten.
    ``metadata`` is written at once as MCAP metadata records (name -> {key: value}).
    ``qos_by_topic`` gives the offered QoS list of topics added without one; otherwise a
    reliable, volatile, keep-last-10 profile is recorded. Thread-safe.
    """

    def __init__(
        self, bag_dir: str | os.PathLike[str], *, compression: str = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE, max_chunk_interval_s: float | None = 1.0,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        qos_by_topic: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
        custom_data: Mapping[str, str] | None = None, file_name: str | None = None,
        fsync: bool = False, background_flush: bool = True, allow_other_files: bool = False,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of zstd, lz4, none, not {compression!r}")
        self.bag_dir = Path(bag_dir)
        _check_target(self.bag_dir, allow_other_files)
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.file_name = file_name or f"{self.bag_dir.resolve().name}_0.mcap"
        self.path = self.bag_dir / self.file_name
        self.compression = compression
        self.custom_data = dict(custom_data or {})
        self._qos_by_topic = {k: [normalize_qos(p) for p in v]
                              for k, v in (qos_by_topic or {}).items()}
        self._interval_s = max_chunk_interval_s if max_chunk_interval_s else None
        self._fsync = fsync
        self._lock = threading.Lock()
        self._topics: dict[str, TopicRecord] = {}
        self._schema_ids: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._dirty = False
        self._closed = False
        self._stream = open(self.path, "xb")
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=_COMPRESSION[compression], enable_data_crcs=True)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._flush_locked()
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self._interval_s is not None and background_flush:
            self._thread = threading.Thread(target=self._flush_loop, name="BagWriter-flush",
                                            daemon=True)
            self._thread.start()

    # ----------------------------------------------------------------- topics and records
    def add_topic(
        self, topic: str, type_name: str,
        qos_profiles: Sequence[Mapping[str, Any]] | None = None, *,
        schema_text: str | None = None, type_hash: str | None = None,
        schema_encoding: str = SCHEMA_ENCODING,
        channel_metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Register a topic (schema once per type, one cdr channel); return its channel id.

        ``schema_text``/``type_hash`` default to the installed definition (``schemas``).
        Adding a topic again with the same type returns the existing channel.
        """
        type_name = canonical_type_name(type_name)
        with self._lock:
            self._check_open()
            known = self._topics.get(topic)
            if known is not None:
                if known.type_name != type_name:
                    raise ValueError(f"{topic} already has type {known.type_name}")
                return known.channel_id
            if schema_text is None or type_hash is None:
                schema = message_schema(type_name)
                schema_text = schema.text if schema_text is None else schema_text
                type_hash = schema.type_hash if type_hash is None else type_hash
            schema_id = self._schema_ids.get(type_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=type_name, encoding=schema_encoding, data=schema_text.encode("utf-8"))
                self._schema_ids[type_name] = schema_id
            if qos_profiles is None:
                qos = self._qos_by_topic.get(topic) or [qos_profile()]
            else:
                qos = [normalize_qos(p) for p in qos_profiles]
            meta = dict(channel_metadata or {})
            meta.update({"offered_qos_profiles": dump_qos_profiles(qos),
                         "topic_type_hash": type_hash})
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
                metadata=meta)
            self._topics[topic] = TopicRecord(topic, type_name, channel_id, qos, type_hash)
            self._dirty = True
            return channel_id

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one CDR-serialized message (times in integer nanoseconds)."""
        record = self._topics.get(topic)
        if record is None:
            raise KeyError(f"topic {topic!r} was not added")
        with self._lock:
            self._check_open()
            self._writer.add_message(
                record.channel_id, log_time_ns, data,
                log_time_ns if publish_time_ns is None else publish_time_ns, sequence)
            record.message_count += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            if log_time_ns > self._end_ns:
                self._end_ns = log_time_ns
            self._dirty = True
            if self._interval_s is not None and time.monotonic() >= self._deadline:
                self._flush_locked()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write an MCAP metadata record (e.g. scenario YAML, version, git commit, command line)."""
        if name == ROSBAG2_RECORD:
            raise ValueError(f"metadata name {ROSBAG2_RECORD!r} is reserved for the bag summary")
        clean = {str(k): str(v) for k, v in data.items()}
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, clean)
            self._dirty = True
            self._flush_locked()

    def flush(self) -> None:
        """Close the open chunk and hand everything written so far to the OS."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    # ----------------------------------------------------------------- closing
    def metadata(self) -> dict[str, Any]:
        """The BagMetadata mapping for what has been written so far."""
        with self._lock:
            return self._metadata_locked()

    def close(self) -> dict[str, Any]:
        """Finish the file (rosbag2 record, summary, indexes, statistics), write metadata.yaml.

        The file is closed even when finishing it fails (a full disk): the error propagates.
        """
        with self._lock:
            if self._closed:
                return self._metadata_locked()
            self._closed = True
        self._stop_thread()
        meta = self._metadata_locked()
        try:
            self._writer.add_metadata(ROSBAG2_RECORD, {ROSBAG2_RECORD_KEY: dump_yaml(meta)})
            self._writer.finish()
            self._stream.flush()
            if self._fsync:
                os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
        write_metadata_yaml(self.bag_dir, meta)
        return meta

    def abort(self) -> None:
        """Stop writing and close the file as it is (no summary, no metadata.yaml): after an error."""
        with self._lock:
            self._closed = True
        self._stop_thread()
        try:
            self._stream.close()
        except OSError:
            pass

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- properties
    @property
    def topics(self) -> dict[str, TopicRecord]:
        """Registered topics by name."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(t.message_count for t in self._topics.values())

    @property
    def durable_messages(self) -> int:
        """Messages known to be in finished chunks handed to the OS (at the last flush): what a
        SIGKILL from now on cannot take. At least the first ``durable_messages`` of the file are
        safe; later ones may be in the open chunk."""
        return self._durable

    @property
    def closed(self) -> bool:
        """True once ``close`` ran."""
        return self._closed

    # ----------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"bag {self.path} is closed")

    def _metadata_locked(self) -> dict[str, Any]:
        start = self._start_ns if self._start_ns is not None else 0
        return bag_metadata(list(self._topics.values()), self.file_name, start, self._end_ns,
                            self.custom_data)

    def _flush_locked(self) -> None:
        self._writer.flush()
        if self._fsync:
            os.fsync(self._stream.fileno())
        self._durable = self.message_count
        self._dirty = False
        if self._interval_s is not None:
            self._deadline = time.monotonic() + self._interval_s

    def _flush_loop(self) -> None:
        assert self._interval_s is not None
        while not self._stop.wait(max(0.0, self._deadline - time.monotonic())):
            with self._lock:
                if self._closed:
                    return
                if time.monotonic() >= self._deadline:
                    if self._dirty:
                        self._flush_locked()
                    else:
                        self._deadline = time.monotonic() + self._interval_s

    def _stop_thread(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None


__all__ = [
    "BagWriter", "INFINITE_DURATION", "LIBRARY", "METADATA_FILE", "METADATA_VERSION",
    "ROSBAG2_RECORD", "ROSBAG2_RECORD_KEY", "TopicRecord", "bag_metadata", "dump_qos_profiles",
    "normalize_qos", "qos_profile",
]
