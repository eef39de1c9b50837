"""``metadata.yaml`` of a rosbag2 directory: written with PyYAML in rosbag2's layout, read without trust.

Writing: block style, keys in the order given (rosbag2's, see ``bag_writer``), sequences
indented under their key as yaml-cpp (rosbag2's emitter) writes them, no line folding
(:func:`rvd.base.yamlio.dumps_yaml_cpp`).

Reading: :func:`read_bag_info` never raises for what the file holds; a missing, unreadable,
non-YAML or wrongly shaped file gives :class:`~rvd.recording.problems.Problem` entries naming
the key, and only the parts that have the right shape are returned.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rvd.base.yamlio import YamlError, dumps_yaml_cpp, load_fast, loads_fast
from rvd.recording.problems import Problem

METADATA_FILE = "metadata.yaml"
ROOT_KEY = "rosbag2_bagfile_information"
read_yaml_text = loads_fast          # (the YAML of a bag: one reader, rvd.base.yamlio)
read_yaml_file = load_fast
dump_yaml = dumps_yaml_cpp


def metadata_yaml_text(metadata: Mapping[str, Any]) -> str:
    """Text of ``metadata.yaml`` for a BagMetadata mapping (the part under the root key)."""
    return dump_yaml({ROOT_KEY: dict(metadata)}) + "\n"


def write_metadata_yaml(bag_dir: str | os.PathLike[str], metadata: Mapping[str, Any]) -> Path:
    """Write ``<bag_dir>/metadata.yaml`` atomically (temporary file, fsync, then rename)."""
    path = Path(bag_dir) / METADATA_FILE
    tmp = path.with_name(f".{METADATA_FILE}.tmp")
    with open(tmp, "w", encoding="utf-8") as handle:
        handle.write(metadata_yaml_text(metadata))
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    return path


# --------------------------------------------------------------------------- reading

@dataclass
class BagInfo:
    """What a BagMetadata mapping says, the parts that have the right shape."""

    source: str  # "metadata.yaml" or "the rosbag2 record"
    files: list[str] | None = None  # relative_file_paths
    file_counts: dict[str, int] = field(default_factory=dict)  # files[].path -> message_count
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)  # name -> (type, count)
    message_count: int | None = None
    start_ns: int | None = None
    duration_ns: int | None = None
    problems: list[Problem] = field(default_factory=list)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


class _Shape:
    """Checks of one mapping's keys, each failure a ``<code>_shape`` problem naming the key."""

    def __init__(self, info: BagInfo, file: str):
        self.info, self.file = info, file

    def bad(self, key: str, want: str, value: Any) -> None:
        shown = type(value).__name__ if not isinstance(value, (str, int, float)) else repr(value)[:40]
        self.info.problems.append(Problem(
            "metadata_shape", f"{self.info.source}: {key} should be {want}, found {shown}",
            file=self.file, record=self.info.source, expected=want, found=shown))

    def get(self, mapping: Mapping, key: str, check, want: str, where: str = "") -> Any:
        name = f"{where}{key}"
        if key not in mapping:
            self.bad(name, want, "nothing")
            return None
        value = mapping[key]
        if not check(value):
            self.bad(name, want, value)
            return None
        return value

    def time(self, mapping: Mapping, key: str, inner: str) -> int | None:
        value = self.get(mapping, key, lambda v: isinstance(v, Mapping), f"a mapping with {inner}")
        if value is None:
            return None
        return self.get(value, inner, _is_int, "an integer", f"{key}.")


def bag_info_from_mapping(doc: Any, source: str, file: str = "") -> BagInfo:
    """The checked content of a document holding (under ``ROOT_KEY``) or being a BagMetadata."""
    info = BagInfo(source=source)
    shape = _Shape(info, file)
    if isinstance(doc, Mapping) and ROOT_KEY in doc:
        doc = doc[ROOT_KEY]
    if not isinstance(doc, Mapping):
        shape.bad(ROOT_KEY, "a mapping", doc)
        return info
    info.message_count = shape.get(doc, "message_count", _is_int, "an integer")
    info.start_ns = shape.time(doc, "starting_time", "nanoseconds_since_epoch")
    info.duration_ns = shape.time(doc, "duration", "nanoseconds")
    names = shape.get(doc, "relative_file_paths",
                      lambda v: isinstance(v, list) and all(isinstance(n, str) for n in v),
                      "a list of file names")
    info.files = list(names) if names is not None else None
    files = shape.get(doc, "files", lambda v: isinstance(v, list), "a list of mappings")
    for i, entry in enumerate(files or []):
        if not isinstance(entry, Mapping):
            shape.bad(f"files[{i}]", "a mapping", entry)
            continue
        path = shape.get(entry, "path", lambda v: isinstance(v, str), "a file name", f"files[{i}].")
        count = shape.get(entry, "message_count", _is_int, "an integer", f"files[{i}].")
        if path is not None and count is not None:
            info.file_counts[path] = count
    topics = shape.get(doc, "topics_with_message_count", lambda v: isinstance(v, list),
                       "a list of mappings")
    for i, entry in enumerate(topics or []):
        where = f"topics_with_message_count[{i}]."
        meta = entry.get("topic_metadata") if isinstance(entry, Mapping) else None
        if not isinstance(meta, Mapping):
            shape.bad(f"{where}topic_metadata", "a mapping", meta)
            continue
        inner = f"{where}topic_metadata."
        name = shape.get(meta, "name", lambda v: isinstance(v, str), "a topic name", inner)
        type_name = shape.get(meta, "type", lambda v: isinstance(v, str), "a type name", inner)
        count = shape.get(entry, "message_count", _is_int, "an integer", where)
        if name is not None and count is not None:
            info.topics[name] = (type_name or "", count)
    return info


def read_bag_info(bag_dir: str | os.PathLike[str]) -> BagInfo | None:
    """The checked content of ``<bag_dir>/metadata.yaml``; None if there is no such file."""
    path = Path(bag_dir) / METADATA_FILE
    if not path.exists():
        return None
    try:
        doc = read_yaml_file(path)
    except YamlError as exc:
        info = BagInfo(source=METADATA_FILE)
        info.problems.append(Problem("metadata_unreadable", f"{METADATA_FILE}: {exc}", file=str(path),
                                     record=METADATA_FILE))
        return info
    return bag_info_from_mapping(doc, METADATA_FILE, str(path))


def bag_info_from_text(text: str, source: str, file: str = "") -> BagInfo:
    """The checked content of a BagMetadata YAML text (e.g. the ``rosbag2`` record's)."""
    try:
        doc = read_yaml_text(text, source)
    except YamlError as exc:
        info = BagInfo(source=source)
        info.problems.append(Problem("metadata_unreadable", str(exc), file=file, record=source))
        return info
    return bag_info_from_mapping(doc, source, file)


__all__ = [
    "BagInfo", "METADATA_FILE", "ROOT_KEY", "bag_info_from_mapping", "bag_info_from_text",
    "dump_yaml", "metadata_yaml_text", "read_bag_info", "read_yaml_file", "read_yaml_text",
    "write_metadata_yaml",
]
