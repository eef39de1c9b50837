"""Read rosbag2 MCAP bags, and repair bags whose writer was killed.

A killed ``BagWriter`` leaves ``<bag>/<name>_0.mcap`` without summary and footer (maybe with a
partial record at the end) and no ``metadata.yaml``. ``recover_records`` walks the file record
by record, keeps every record whose full length is on disk (chunks only if they decompress and
their CRC matches) and stops at the first incomplete or corrupt one. ``repair_bag`` rewrites what
was recovered into a fresh, finalized file with ``BagWriter`` and replaces the original.
"""
from __future__ import annotations

import heapq
import io
import mmap
import os
import shutil
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from rvd.recording.bag_writer import METADATA_FILE, ROSBAG2_RECORD, ROSBAG2_RECORD_KEY, BagWriter

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = 9  # [B] opcode (1) + length (8)


class BagMessage(NamedTuple):
    """One recorded message."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class Recovered:
    """Everything readable from an MCAP file, in file order."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    chunks: int = 0
    compression: str = ""
    finalized: bool = False  # a footer was found
    bytes_read: int = 0  # [B] end of the last good record
    file_size: int = 0  # [B]


@dataclass(frozen=True)
class RepairResult:
    """What ``repair_bag`` found and wrote."""

    path: Path
    messages: int
    topics: int
    schemas: int
    metadata_records: int
    chunks_recovered: int
    bytes_dropped: int  # [B] incomplete tail of the original file
    was_finalized: bool


# --------------------------------------------------------------------------- paths

def mcap_files(path: str | os.PathLike[str]) -> list[Path]:
    """The .mcap file(s) of a bag directory (per metadata.yaml if present) or the file itself."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"no bag at {path}")
    meta_path = path / METADATA_FILE
    if meta_path.is_file():
        info = yaml.safe_load(meta_path.read_text(encoding="utf-8")) or {}
        names = info.get("rosbag2_bagfile_information", {}).get("relative_file_paths", [])
        files = [path / Path(n).name for n in names]
        if files and all(f.is_file() for f in files):
            return files
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"no .mcap file in {path}")
    return files


def _bag_dir_and_file(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    files = mcap_files(path)
    if len(files) != 1:
        raise ValueError(f"{path} holds {len(files)} .mcap files; repair one file at a time")
    return files[0].parent, files[0]


# --------------------------------------------------------------------------- recovery

def _iter_complete(view: memoryview) -> Iterator[tuple[int, memoryview, int]]:
    """(opcode, body, end offset) of every record fully present after the magic."""
    pos, size = len(MAGIC), len(view)
    while pos + _RECORD_HEADER <= size:
        opcode = view[pos]
        (length,) = struct.unpack_from("<Q", view, pos + 1)
        end = pos + _RECORD_HEADER + length
        if end > size:
            return
        yield opcode, view[pos + _RECORD_HEADER:end], end
        pos = end


def _stream(body: memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _absorb(record: McapRecord, out: Recovered) -> None:
    if isinstance(record, Schema):
        out.schemas.setdefault(record.id, record)
    elif isinstance(record, Channel):
        out.channels.setdefault(record.id, record)
    elif isinstance(record, Message):
        out.messages.append(record)
    elif isinstance(record, Metadata):
        out.metadata.append(record)


def _read_record(opcode: int, body: memoryview, out: Recovered) -> bool:
    """Parse one data-section record into ``out``; False at the end of the data section."""
    if opcode in (Opcode.DATA_END, Opcode.FOOTER):
        return False
    if opcode == Opcode.CHUNK:
        chunk = Chunk.read(_stream(body))
        records = breakup_chunk(chunk, validate_crc=True)
        out.chunks += 1
        out.compression = out.compression or chunk.compression
        for record in records:
            _absorb(record, out)
    elif opcode == Opcode.SCHEMA:
        _absorb(Schema.read(_stream(body)), out)
    elif opcode == Opcode.CHANNEL:
        _absorb(Channel.read(_stream(body)), out)
    elif opcode == Opcode.MESSAGE:
        _absorb(Message.read(_stream(body), len(body)), out)
    elif opcode == Opcode.METADATA:
        _absorb(Metadata.read(_stream(body)), out)
    return True


def recover_records(mcap_path: str | os.PathLike[str]) -> Recovered:
    """Every complete, valid record of a (possibly truncated) MCAP file."""
    out = Recovered()
    with open(mcap_path, "rb") as handle:
        out.file_size = os.fstat(handle.fileno()).st_size
        if out.file_size < len(MAGIC) or handle.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{mcap_path} is not an MCAP file")
        out.bytes_read = len(MAGIC)
        if out.file_size == len(MAGIC):
            return out
        with mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as mapped:
            view = memoryview(mapped)
            try:
                _walk(view, out)
            finally:
                view.release()
    return out


def _walk(view: memoryview, out: Recovered) -> None:
    for opcode, body, end in _iter_complete(view):
        try:
            more = _read_record(opcode, body, out)
        except Exception:  # corrupt tail (bad CRC, bad compression, garbage): stop here
            return
        finally:
            body.release()
        out.bytes_read = end
        if not more:  # end of the data section: the file is finished if it has a footer
            out.finalized = _has_footer(view)
            return


def _has_footer(view: memoryview) -> bool:
    size = len(view)
    if size < 2 * len(MAGIC) + 29 or bytes(view[size - len(MAGIC):]) != MAGIC:
        return False
    return view[size - len(MAGIC) - 29] == Opcode.FOOTER


# --------------------------------------------------------------------------- reading

def is_finalized(mcap_path: str | os.PathLike[str]) -> bool:
    """True if the file ends with a footer and the closing magic (its writer finished)."""
    with open(mcap_path, "rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        if size < 2 * len(MAGIC) + 29:
            return False
        handle.seek(size - len(MAGIC) - 29)
        tail = handle.read()
    return tail[-len(MAGIC):] == MAGIC and tail[0] == Opcode.FOOTER


def _file_messages(mcap_path: Path) -> Iterator[BagMessage]:
    """Messages of one file in log-time order (index-based when finalized, else recovered)."""
    if is_finalized(mcap_path):
        with open(mcap_path, "rb") as handle:
            reader = make_reader(handle)
            for schema, channel, msg in reader.iter_messages(log_time_order=True):
                yield BagMessage(channel.topic, schema.name if schema else "", bytes(msg.data),
                                 msg.log_time, msg.publish_time)
        return
    rec = recover_records(mcap_path)
    names = {cid: rec.schemas[c.schema_id].name if c.schema_id in rec.schemas else ""
             for cid, c in rec.channels.items()}
    for msg in sorted(rec.messages, key=lambda m: m.log_time):
        channel = rec.channels.get(msg.channel_id)
        if channel is not None:
            yield BagMessage(channel.topic, names[msg.channel_id], bytes(msg.data),
                             msg.log_time, msg.publish_time)


def read_bag_messages(path: str | os.PathLike[str]) -> Iterator[BagMessage]:
    """Yield (topic, type_name, cdr_bytes, log_time_ns, publish_time_ns) in log-time order.

    ``path`` is a bag directory or an .mcap file; an unfinished file is read up to its last
    complete chunk.
    """
    files = mcap_files(path)
    if len(files) == 1:
        yield from _file_messages(files[0])
    else:
        yield from heapq.merge(*(_file_messages(f) for f in files), key=lambda m: m.log_time_ns)


def read_bag_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """MCAP metadata records by name (the ``rosbag2`` record included)."""
    result: dict[str, dict[str, str]] = {}
    for mcap_path in mcap_files(path):
        if is_finalized(mcap_path):
            with open(mcap_path, "rb") as handle:
                records = list(make_reader(handle).iter_metadata())
        else:
            records = recover_records(mcap_path).metadata
        for record in records:
            result[record.name] = dict(record.metadata)
    return result


# --------------------------------------------------------------------------- repair

def _qos_list(channel: Channel) -> list[dict]:
    text = channel.metadata.get("offered_qos_profiles", "")
    loaded = yaml.safe_load(text) if text else []
    return list(loaded) if isinstance(loaded, list) else []


def _old_custom_data(rec: Recovered) -> dict[str, str]:
    """``custom_data`` of a previous ``rosbag2`` record (a finished bag), else empty."""
    for record in rec.metadata:
        if record.name == ROSBAG2_RECORD:
            text = record.metadata.get(ROSBAG2_RECORD_KEY, "")
            custom = (yaml.safe_load(text) or {}).get("custom_data") if text else None
            if isinstance(custom, dict):
                return {str(k): str(v) for k, v in custom.items()}
    return {}


def _rewrite(rec: Recovered, out_dir: Path, file_name: str) -> tuple[int, int]:
    """Write the recovered records as a finalized bag in ``out_dir``; return (topics, schemas)."""
    compression = rec.compression or "none"
    user_meta = {m.name: dict(m.metadata) for m in rec.metadata if m.name != ROSBAG2_RECORD}
    writer = BagWriter(out_dir, compression=compression, max_chunk_interval_s=None,
                       metadata=user_meta, custom_data=_old_custom_data(rec),
                       file_name=file_name, background_flush=False)
    try:
        topic_of: dict[int, str] = {}
        for cid, channel in rec.channels.items():
            schema = rec.schemas.get(channel.schema_id)
            if schema is None:
                continue
            extra = {k: v for k, v in channel.metadata.items()
                     if k not in ("offered_qos_profiles", "topic_type_hash")}
            writer.add_topic(channel.topic, schema.name, _qos_list(channel),
                             schema_text=schema.data.decode("utf-8"),
                             type_hash=channel.metadata.get("topic_type_hash", ""),
                             schema_encoding=schema.encoding, channel_metadata=extra)
            topic_of[cid] = channel.topic
        for msg in rec.messages:
            topic = topic_of.get(msg.channel_id)
            if topic is not None:
                writer.write(topic, msg.data, msg.log_time, msg.publish_time, msg.sequence)
    finally:
        writer.close()
    return len(topic_of), len({c.schema_id for c in rec.channels.values()
                               if c.schema_id in rec.schemas})


def repair_bag(path: str | os.PathLike[str]) -> RepairResult:
    """Rewrite a (killed) bag's readable records into a finalized .mcap plus metadata.yaml.

    ``path`` is the bag directory or its .mcap file. The original file is replaced.
    """
    bag_dir, mcap_path = _bag_dir_and_file(path)
    rec = recover_records(mcap_path)
    tmp_dir = bag_dir / f".repair-{os.getpid()}-{mcap_path.stem}"
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    try:
        topics, schemas = _rewrite(rec, tmp_dir, mcap_path.name)
        os.replace(tmp_dir / mcap_path.name, mcap_path)
        os.replace(tmp_dir / METADATA_FILE, bag_dir / METADATA_FILE)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    user_records = sum(1 for m in rec.metadata if m.name != ROSBAG2_RECORD)
    return RepairResult(
        path=mcap_path, messages=len(rec.messages), topics=topics, schemas=schemas,
        metadata_records=user_records, chunks_recovered=rec.chunks,
        bytes_dropped=rec.file_size - rec.bytes_read if not rec.finalized else 0,
        was_finalized=rec.finalized,
    )


__all__ = [
    "BagMessage", "Recovered", "RepairResult", "is_finalized", "mcap_files", "read_bag_messages",
    "read_bag_metadata", "recover_records", "repair_bag",
]
