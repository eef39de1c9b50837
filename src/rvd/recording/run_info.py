"""What a bag records about the run that wrote it, and the recorder's byte-level helpers (no ROS).

The recorder node (``rvd_ros.bag_recorder``) calls these; they take plain values (policy
names, bytes, argv), so they are tested without rclpy.
"""
from __future__ import annotations

import os
import platform
import struct
import subprocess
import sys
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import rvd
from rvd.base.keys import KeyTable, keys
from rvd.recording.bag_writer import normalize_qos
from rvd.wire.names import NS_PER_S

#: The keys of /rvd/recorder/status (``bag_recorder``, every status_period_s; docs/recordings.md).
RECORDER_STATUS_KEYS = KeyTable("/rvd/recorder/status", keys(
    ("state", "`recording`, `stopped` (after a write error) or `closed`"),
    ("messages", "messages written"),
    ("durable_messages", "the first messages of the file, in chunks already handed to the OS: what a SIGKILL from "
                         "then on cannot take"),
    ("topics", "topics subscribed"),
    ("path", "the .mcap file"),
    ("error", "the write error that stopped the recording (empty: none)"),
    ("intrusions", "publishers outside the run's description seen on loop topics"),
    ("intruders", "who, and on which topic"),
    ("callback_errors", "exceptions caught in a callback"),
))

#: CDR encapsulation flag byte -> the struct of a leading builtin_interfaces/Time (sec, nanosec).
_STAMP = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}
_STAMP_TYPES = ("std_msgs/Header", "builtin_interfaces/Time")


def leading_stamp_ns(data: bytes | memoryview) -> int | None:
    """The builtin_interfaces/Time at the start of a plain CDR message body, in ns (None if the
    body is not plain CDR or the time is invalid)."""
    if len(data) < 12 or data[0] != 0 or data[1] not in _STAMP or data[2] != 0 or data[3] != 0:
        return None
    sec, nsec = _STAMP[data[1]].unpack_from(data, 4)
    if sec < 0 or nsec >= NS_PER_S:
        return None
    return sec * NS_PER_S + nsec


def starts_with_stamp(schema_text: str, type_name: str) -> bool:
    """True when the type's first field (constants and comments skipped) is a Header or a Time."""
    package = type_name.split("/")[0]
    own_text = schema_text.split("\n" + "=" * 80)[0]
    for line in own_text.splitlines():
        line = line.split("#", 1)[0].strip()
        parts = line.split()
        if len(parts) < 2 or "=" in line:  # blank, or a constant such as "uint8 OK=0"
            continue
        field_type = parts[0].split("[")[0]
        if "/" not in field_type:
            field_type = f"{package}/{field_type}"
        return field_type.replace("/msg/", "/") in _STAMP_TYPES
    return False


def params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` arguments of a ROS command line, in order."""
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]


def qos_from_names(*, history: str, depth: int, reliability: str, durability: str, deadline_ns: int,
                   lifespan_ns: int, liveliness: str, liveliness_lease_duration_ns: int,
                   avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """A QoS profile in rosbag2 metadata-9 form from policy names in any case (rclpy's
    ``profile.history.name`` gives ``KEEP_LAST``) and durations in integer nanoseconds."""
    return normalize_qos({
        "history": history, "depth": int(depth), "reliability": reliability, "durability": durability,
        "deadline": _duration(deadline_ns), "lifespan": _duration(lifespan_ns), "liveliness": liveliness,
        "liveliness_lease_duration": _duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    })


def _duration(ns: int) -> dict[str, int]:
    ns = int(ns)
    return {"sec": ns // NS_PER_S, "nsec": ns % NS_PER_S}


def _git(*args: str) -> str:
    here = Path(rvd.__file__).resolve().parent
    try:
        out = subprocess.run(["git", "--no-optional-locks", "-C", str(here), *args], capture_output=True,
                             text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def _version(dist: str) -> str:
    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


def software_info() -> dict[str, str]:
    """rvd version, git commit (and whether tracked files differ from it), Python, rclpy, platform."""
    commit = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=no") if commit else ""
    return {"name": "rvd", "version": rvd.__version__, "rvd_ros_version": _version("rvd_ros"),
            "git_commit": commit or "unknown",
            "git_dirty": ("true" if dirty else "false") if commit else "unknown",
            "python": sys.version.split()[0], "rclpy": _version("ros-jazzy-rclpy"),
            "ros_distro": os.environ.get("ROS_DISTRO", "jazzy"), "platform": platform.platform()}


def run_metadata(*, scenario_yaml: str, scenario_given: bool, argv: Sequence[str], launch_command: str,
                 node: str, use_sim_time: bool, rmw: str, recorder: dict) -> dict[str, dict[str, str]]:
    """The MCAP metadata records a bag starts with: ``scenario``, ``software``, ``command_line``,
    ``recorder`` (its parameters) and ``params_file_<i>`` (path and text of each ``--params-file``):
    a run can be reproduced from its bag alone."""
    import json
    import socket
    from datetime import datetime, timezone

    meta = {
        "scenario": {"yaml": scenario_yaml,
                     "source": "parameters" if scenario_given else "defaults (no scenario.* parameter given)"},
        "software": software_info(),
        "command_line": {
            "argv": json.dumps(list(argv)), "cwd": os.getcwd(), "launch_command": launch_command, "node": node,
            "start_time_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "hostname": socket.gethostname(), "use_sim_time": json.dumps(use_sim_time),
            "ros_domain_id": os.environ.get("ROS_DOMAIN_ID", ""),
            "ros_automatic_discovery_range": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", ""),
            "rmw_implementation": rmw},
        "recorder": {k: json.dumps(v) for k, v in recorder.items()},
    }
    for i, f in enumerate(params_files(argv)):
        path = Path(f).expanduser().absolute()
        try:
            meta[f"params_file_{i}"] = {"path": str(path), "yaml": path.read_text()}
        except OSError as exc:
            meta[f"params_file_{i}"] = {"path": str(path), "error": str(exc)}
    return meta


class BatchLogger:
    """Writes batches of taken messages into a BagWriter with their log and publish times.

    A batch is a list of (reception time [ns], topic (None: a /clock taken only for the time),
    bytes, publication sequence). Log time: the reception time, or in simulated time the last
    /clock received before the message; publish time: the message's leading header stamp where
    its type starts with one (:meth:`add_topic`), else the log time.
    """

    def __init__(self, writer, sim_time: bool, clock_topic: str):
        self.writer, self.sim_time, self.clock_topic = writer, sim_time, clock_topic
        self.sim_ns = 0
        self.written = 0
        self._stamped: dict[str, bool] = {}

    def add_topic(self, topic: str, type_name: str, schema_text: str) -> None:
        self._stamped[topic] = starts_with_stamp(schema_text, type_name)

    def write(self, batch: list) -> int:
        batch.sort(key=lambda item: item[0])
        write, stamped, sim = self.writer.write, self._stamped, self.sim_time
        n = 0
        for received, topic, data, sequence in batch:
            if sim and (topic == self.clock_topic or topic is None):
                t = leading_stamp_ns(data)
                if t is not None:
                    self.sim_ns = t
            if topic is None:
                continue
            log_time = self.sim_ns if sim else received
            stamp = leading_stamp_ns(data) if stamped[topic] else None
            write(topic, data, log_time, log_time if stamp is None else stamp, sequence)
            n += 1
        self.written += n
        return n


def renice_process(increment: int) -> None:
    """Lower the priority of every thread of this process (Linux nice is per thread)."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment))
        except OSError:
            pass


__all__ = ["BatchLogger", "leading_stamp_ns", "params_files", "qos_from_names", "renice_process", "run_metadata",
           "software_info", "starts_with_stamp"]
