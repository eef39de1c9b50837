"""ROS 2 message definitions (``ros2msg`` schema text and RIHS01 type hash) from plain files.

No rclpy import: the installed ``share/<pkg>/msg/<Type>.msg`` and ``.json`` files are read
directly, so this works on any machine that has the message packages' share directories.

The full text is built the way rosbag2 Jazzy's MCAP storage plugin builds it
(ros2/rosbag2, ``rosbag2_storage_mcap/src/message_definition_cache.cpp``):

* the root type's ``.msg`` file text, unmodified (comments and constants included);
* then, for every dependency, depth first and each once over the whole tree, ``"\\n"``,
  a line of 80 ``=``, a line ``MSG: <name>`` and that type's ``.msg`` text;
* ``<name>`` is the field type as spelled in the .msg, with the enclosing package prepended
  when it has no package (``Header`` in std_msgs -> ``std_msgs/Header``);
* the dependencies of one file are visited in sorted (``std::set``) order, found with the same
  regular expression rosbag2 uses.

One deliberate difference: ``wstring`` is treated as a builtin type (rosbag2 would fail to find
a ``.msg`` for it and fall back to an IDL schema).
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

SCHEMA_ENCODING = "ros2msg"
DELIMITER = "=" * 80 + "\n"

# Same pattern as rosbag2's MSG_FIELD_TYPE_REGEX: the type at the start of a line,
# optionally followed by an array suffix, then whitespace.
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
# "pkg/Type" or "pkg/msg/Type" (rosbag2's PACKAGE_TYPENAME_REGEX).
_TYPE_NAME_RE = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")

BUILTIN_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})


class MessageDefinitionNotFound(LookupError):
    """No ``.msg`` file for a type name on the search path."""


@dataclass(frozen=True)
class MessageSchema:
    """A topic type's MCAP schema: name (``pkg/msg/Type``), encoding, text and type hash."""

    name: str
    encoding: str
    text: str
    type_hash: str  # "RIHS01_<64 hex>", or "" if no .json is installed


def share_search_paths() -> tuple[Path, ...]:
    """``<prefix>/share`` for each ``AMENT_PREFIX_PATH`` entry, then ``sys.prefix``."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix) / "share"
        if share not in seen:
            seen.append(share)
    return tuple(seen)


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """Split ``'nav_msgs/msg/Odometry'`` or ``'nav_msgs/Odometry'`` into (package, 'msg', type)."""
    match = _TYPE_NAME_RE.match(type_name)
    if match is None:
        raise ValueError(f"not a ROS 2 message type name: {type_name!r}")
    package, namespace, name = match.groups()
    return package, (namespace or "msg/").rstrip("/"), name


def canonical_type_name(type_name: str) -> str:
    """``'std_msgs/Header'`` -> ``'std_msgs/msg/Header'``."""
    package, namespace, name = split_type_name(type_name)
    return f"{package}/{namespace}/{name}"


def _find_file(type_name: str, suffix: str, paths: tuple[Path, ...]) -> Path | None:
    package, namespace, name = split_type_name(type_name)
    for share in paths:
        candidate = share / package / namespace / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None


@functools.lru_cache(maxsize=512)
def _read_msg_text(type_name: str, paths: tuple[Path, ...]) -> str:
    path = _find_file(type_name, ".msg", paths)
    if path is None:
        raise MessageDefinitionNotFound(
            f"no .msg for {type_name!r} under {[str(p) for p in paths]}")
    with open(path, encoding="utf-8", newline="") as handle:
        return handle.read()


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-builtin field types of a .msg text, package-qualified, in rosbag2's (sorted) order."""
    deps: set[str] = set()
    for match in _FIELD_TYPE_RE.finditer(text):
        field_type = match.group(1)
        if field_type in BUILTIN_TYPES:
            continue
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(deps)


def full_message_text(type_name: str, paths: tuple[Path, ...] | None = None) -> str:
    """The ``ros2msg`` schema text of ``type_name`` with all its dependencies appended."""
    paths = share_search_paths() if paths is None else tuple(paths)
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"message definition of {type_name!r} nests too deeply")
        text = _read_msg_text(name, paths)
        parts = [text]
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                parts.append(f"\n{DELIMITER}MSG: {dep}\n")
                parts.append(append(dep, depth - 1))
        return "".join(parts)

    return append(type_name, 50)


@functools.lru_cache(maxsize=512)
def _read_type_hash(type_name: str, paths: tuple[Path, ...]) -> str:
    path = _find_file(type_name, ".json", paths)
    if path is None:
        return ""
    with open(path, encoding="utf-8") as handle:
        hashes = json.load(handle).get("type_hashes", [])
    wanted = canonical_type_name(type_name)
    for entry in hashes:
        if entry.get("type_name") == wanted:
            return str(entry.get("hash_string", ""))
    return ""


def type_hash(type_name: str, paths: tuple[Path, ...] | None = None) -> str:
    """RIHS01 type hash of ``type_name`` from its installed ``.json`` ("" if none)."""
    paths = share_search_paths() if paths is None else tuple(paths)
    return _read_type_hash(type_name, paths)


def message_schema(type_name: str, paths: tuple[Path, ...] | None = None) -> MessageSchema:
    """Schema name, encoding, full text and RIHS01 hash of a topic type, as rosbag2 has them."""
    paths = share_search_paths() if paths is None else tuple(paths)
    return MessageSchema(
        name=canonical_type_name(type_name),
        encoding=SCHEMA_ENCODING,
        text=full_message_text(type_name, paths),
        type_hash=type_hash(type_name, paths),
    )


__all__ = [
    "BUILTIN_TYPES", "DELIMITER", "MessageDefinitionNotFound", "MessageSchema", "SCHEMA_ENCODING",
    "canonical_type_name", "full_message_text", "message_schema", "msg_dependencies",
    "share_search_paths", "split_type_name", "type_hash",
]
