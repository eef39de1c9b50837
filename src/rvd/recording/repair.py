"""Repairing a bag without ever having less readable data than before.

:func:`repair_bag` first checks the bag (:func:`rvd.recording.check.check_bag`):

* clean: nothing is written (the files stay byte-identical);
* only ``metadata.yaml`` is wrong (missing, unreadable, stale): a new one is built from the
  .mcap, which stays byte-identical (what ``ros2 bag reindex`` does);
* the .mcap is damaged or unfinished: every record the resynchronising scan found
  (:mod:`rvd.recording.scan`) is written into a new finalized .mcap: every intact chunk,
  including those after a damaged one; the readable records of a chunk that fails its CRC or
  is cut short (kept unverified, and counted); schemas and channels from the summary where the
  data section lost them. An ``rvd_repair`` metadata record in the new file says what was done.

The new bag is written into a staging directory beside the original, then checked (it must be
clean and hold every message written). Only then is it moved into place: the original .mcap
and ``metadata.yaml`` stay beside it as ``<name>.orig`` (hard links, so no copy of the data is
needed), never deleted. With ``out_dir`` the repaired bag becomes a new directory and the
input is not touched at all. Any failure (a full disk included) removes the staging directory
and leaves the original exactly as it was.
"""
from __future__ import annotations

import errno
import json
import os
import shutil
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema

from rvd import __version__ as _RVD_VERSION
from rvd.base.yamlio import YamlError
from rvd.recording.bag_files import mcap_files
from rvd.recording.bag_writer import (
    DEFAULT_CHUNK_SIZE,
    ROSBAG2_RECORD,
    ROSBAG2_RECORD_KEY,
    BagWriter,
    TopicRecord,
    bag_metadata,
)
from rvd.recording.check import REPAIR_RECORD, CheckReport, check_bag, compare_bag_info
from rvd.recording.chunks import OK
from rvd.recording.metadata_yaml import METADATA_FILE, read_bag_info, read_yaml_text, write_metadata_yaml
from rvd.recording.reading import BagReader, channel_qos
from rvd.recording.scan import FileScan, chunk_records, mapped
from rvd.recording.schemas import message_schema

STAGING_PREFIX = ".rvd-repair-"
BACKUP_SUFFIX = ".orig"
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


class RepairError(Exception):
    """A repair that could not be done; the original bag is untouched. ``usage``: a bad request."""

    def __init__(self, text: str, usage: bool = False):
        super().__init__(text)
        self.usage = usage


@dataclass
class RepairResult:
    """What :func:`repair_bag` found and did."""

    path: Path  # the bag's .mcap now (in place, or in out_dir)
    action: str  # "nothing", "metadata" (metadata.yaml rebuilt) or "rewritten"
    messages: int  # messages in the repaired file
    unverified: int  # of them, from chunks that failed their CRC or were damaged
    lost: dict[str, int]  # per topic, messages seen but not recoverable
    topics: int
    schemas: int
    metadata_records: int  # user metadata records kept (not the rosbag2 one)
    chunks_recovered: int
    bytes_dropped: int  # [B] of the input not in any readable record
    was_finalized: bool
    problems: list[str] = field(default_factory=list)  # what the check found before
    backups: list[Path] = field(default_factory=list)  # the originals, kept

    def as_dict(self) -> dict:
        out = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(self).items()}
        out["backups"] = [str(p) for p in self.backups]
        return out


@dataclass
class Recovered:
    """Everything readable from one .mcap file, verified or not, in file order."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[Message]
    metadata: list[Metadata]
    chunks: int
    compression: str
    finalized: bool
    bytes_read: int
    file_size: int


def recover_records(mcap_path: str | os.PathLike[str]) -> Recovered:
    """Every readable record of a (possibly damaged or unfinished) .mcap file."""
    scan = BagReader(mcap_path).scans[0]
    return Recovered(scan.all_schemas(), scan.all_channels(), list(_messages(scan)),
                     [m.record for m in scan.metadata], len(scan.chunks), _compression(scan),
                     scan.finished, scan.readable_bytes, scan.size)


# --------------------------------------------------------------------------- reading what is there

def _messages(scan: FileScan):
    """Every parsed message, chunk by chunk in file order, then those outside chunks."""
    with mapped(scan.path) as (buf, _):
        for chunk in scan.chunks:
            for record in chunk_records(buf, chunk):
                if isinstance(record, Message):
                    yield record
    yield from scan.loose_messages
    yield from scan.salvaged_messages


def _compression(scan: FileScan) -> str:
    names = Counter(c.layout.compression for c in scan.chunks)
    return names.most_common(1)[0][0] if names else ""


def _old_bag_info(scan: FileScan) -> dict:
    """The previous ``rosbag2`` record's mapping, if it is readable (else {})."""
    for entry in reversed(scan.metadata):
        if entry.record.name == ROSBAG2_RECORD and ROSBAG2_RECORD_KEY in entry.record.metadata:
            try:
                doc = read_yaml_text(entry.record.metadata[ROSBAG2_RECORD_KEY], "the rosbag2 record")
            except YamlError:
                return {}
            return doc if isinstance(doc, dict) else {}
    return {}


def _custom_data(scan: FileScan) -> dict[str, str]:
    custom = _old_bag_info(scan).get("custom_data")
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def _topic_records(scan: FileScan) -> list[TopicRecord]:
    schemas, counts = scan.all_schemas(), scan.message_counts()
    out = []
    for cid, channel in sorted(scan.all_channels().items()):
        schema = schemas.get(channel.schema_id)
        out.append(TopicRecord(channel.topic, schema.name if schema else "", cid, channel_qos(channel),
                               channel.metadata.get("topic_type_hash", ""), counts.get(cid, 0)))
    return out


def metadata_from_scan(scan: FileScan, file_name: str) -> dict:
    """The BagMetadata (metadata.yaml content) of a clean .mcap file, from its records."""
    times = scan.verified_times()
    meta = bag_metadata(_topic_records(scan), file_name, min(times, default=0), max(times, default=0),
                        _custom_data(scan) or None)
    distro = _old_bag_info(scan).get("ros_distro")
    if isinstance(distro, str) and distro:
        meta["ros_distro"] = distro
    return meta


# --------------------------------------------------------------------------- writing

@dataclass
class _Written:
    """What a rewrite wrote, and what it saw but could not keep (per topic)."""

    messages: int = 0
    unverified: int = 0
    topics: int = 0
    schemas: int = 0
    metadata_records: int = 0
    lost: Counter = field(default_factory=Counter)


def _repair_record(scan: FileScan, report: CheckReport, done: _Written) -> dict[str, str]:
    lost = dict(sorted(done.lost.items()))
    summary = (f"{done.messages} messages kept ({done.unverified} unverified: from chunks that failed "
               f"their CRC or were damaged), {sum(lost.values())} lost")
    return {
        "tool": f"rvd-bag repair (rvd {_RVD_VERSION})",
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "source": scan.path.name, "source_bytes": str(scan.size), "summary": summary,
        "unverified_messages": str(done.unverified), "lost_messages": json.dumps(lost),
        "problems": "\n".join(p.text for p in report.problems[:100]),
    }


def _write_rebuilt(scan: FileScan, report: CheckReport, stage: Path, file_name: str) -> _Written:
    """Write every readable record of ``scan`` as a finalized bag in ``stage``."""
    done = _Written()
    user_meta = [m.record for m in scan.metadata if m.record.name != ROSBAG2_RECORD]
    sizes = [c.layout.uncompressed_size for c in scan.chunks if c.status == OK]
    writer = BagWriter(stage, compression=_compression(scan) or "none", file_name=file_name,
                       chunk_size=max(sizes, default=DEFAULT_CHUNK_SIZE), max_chunk_interval_s=None,
                       background_flush=False, custom_data=_custom_data(scan))
    try:
        for record in user_meta:
            writer.add_metadata(record.name, record.metadata)
        topic_of = _add_topics(writer, scan, done)
        with mapped(scan.path) as (buf, _):
            for chunk in scan.chunks:
                span = None if chunk.status == OK else _time_span(scan, chunk)
                for record in chunk_records(buf, chunk):
                    if isinstance(record, Message):
                        _write_message(writer, topic_of, record, done, span)
        for record in scan.loose_messages:
            _write_message(writer, topic_of, record, done, None)
        for record in scan.salvaged_messages:
            _write_message(writer, topic_of, record, done, (0, 1 << 64))
        for chunk in scan.chunks:  # what was seen in the message indexes but did not parse
            for cid, n in chunk.lost_counts().items():
                if n > chunk.counts.get(cid, 0):
                    done.lost[topic_of.get(cid, f"channel {cid}")] += n - chunk.counts.get(cid, 0)
        done.metadata_records = len(user_meta)
        writer.add_metadata(REPAIR_RECORD, _repair_record(scan, report, done))
    except BaseException:
        writer.abort()
        raise
    writer.close()
    return done


def _schema_text(scan: FileScan, schema: Schema, type_hash: str) -> tuple[str, str]:
    """(encoding, text) of a schema; one that only a damaged chunk holds is replaced by the
    installed definition when that has the type hash the channel recorded."""
    if not scan.trusted_schema(schema.id) and type_hash:
        try:
            installed = message_schema(schema.name)
        except (LookupError, ValueError, OSError):
            installed = None
        if installed is not None and installed.type_hash == type_hash:
            return installed.encoding, installed.text
    return schema.encoding, schema.data.decode("utf-8", errors="replace")


def _add_topics(writer: BagWriter, scan: FileScan, done: _Written) -> dict[int, str]:
    schemas = scan.all_schemas()
    topic_of: dict[int, str] = {}
    used_schemas = set()
    for cid, channel in sorted(scan.all_channels().items()):
        schema = schemas.get(channel.schema_id)
        if schema is None:
            continue
        extra = {k: v for k, v in channel.metadata.items()
                 if k not in ("offered_qos_profiles", "topic_type_hash")}
        type_hash = channel.metadata.get("topic_type_hash", "")
        encoding, text = _schema_text(scan, schema, type_hash)
        try:
            writer.add_topic(channel.topic, schema.name, channel_qos(channel), schema_text=text,
                             type_hash=type_hash, schema_encoding=encoding, channel_metadata=extra)
        except ValueError:  # a second type on one topic, or not a ROS type name
            continue
        topic_of[cid] = channel.topic
        used_schemas.add(schema.name)
    done.topics, done.schemas = len(set(topic_of.values())), len(used_schemas)
    return topic_of


def _time_span(scan: FileScan, chunk) -> tuple[int, int]:
    """The log times an unverified chunk's messages may have: its header's range, widened by
    its chunk index's (a message outside both has a damaged time and is not kept)."""
    spans = [(chunk.header.start_ns, chunk.header.end_ns)]
    if scan.summary is not None:
        spans += [(i.message_start_time, i.message_end_time) for i in scan.summary.chunk_indexes
                  if i.chunk_start_offset == chunk.offset]
    return min(a for a, _ in spans), max(b for _, b in spans)


def _write_message(writer: BagWriter, topic_of: dict[int, str], msg: Message, done: _Written,
                   span: tuple[int, int] | None) -> None:
    """Write one recovered message; ``span``: the time range of an unverified one (None: verified)."""
    topic = topic_of.get(msg.channel_id)
    if topic is None:
        done.lost[f"channel {msg.channel_id}"] += 1
        return
    if span is not None and not span[0] <= msg.log_time <= span[1]:
        done.lost[topic] += 1
        return
    writer.write(topic, msg.data, msg.log_time, msg.publish_time, msg.sequence)
    done.messages += 1
    done.unverified += span is not None


# --------------------------------------------------------------------------- placing the result

def _unique(path: Path) -> Path:
    candidate, i = path, 1
    while candidate.exists():
        candidate = path.with_name(f"{path.name}.{i}")
        i += 1
    return candidate


def _keep_original(path: Path) -> Path:
    """Keep ``path`` as ``<path>.orig`` (a hard link; a rename where links are refused)."""
    backup = _unique(path.with_name(path.name + BACKUP_SUFFIX))
    try:
        os.link(path, backup)
    except OSError:
        os.rename(path, backup)
    return backup


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _verify(stage: Path, expected: int) -> None:
    report = check_bag(stage)
    reader = BagReader(stage)
    count = sum(1 for _ in reader.messages())
    if not report.ok or count != expected or reader.losses:
        first = report.problems[0].text if report.problems else f"{count} messages read back"
        raise RepairError(f"the repaired bag did not verify ({first}; {expected} written); "
                          "the original is untouched")


def _verify_metadata(stage: Path, scan: FileScan) -> None:
    info = read_bag_info(stage)
    problems: list = []
    if info is None:
        raise RepairError(f"the rebuilt {METADATA_FILE} was not written; the original is untouched")
    compare_bag_info(info, [scan], problems, None)
    if problems:
        raise RepairError(f"the rebuilt {METADATA_FILE} did not verify ({problems[0].text}); "
                          "the original is untouched")


def _install(stage: Path, mcap_path: Path, bag_dir: Path) -> list[Path]:
    backups = [_keep_original(mcap_path)]
    os.replace(stage / mcap_path.name, mcap_path)
    if (bag_dir / METADATA_FILE).exists():
        backups.append(_keep_original(bag_dir / METADATA_FILE))
    os.replace(stage / METADATA_FILE, bag_dir / METADATA_FILE)
    _fsync_dir(bag_dir)
    return backups


def _out_dir_ok(out_dir: Path) -> None:
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise RepairError(f"--out {out_dir}: exists and is not an empty directory", usage=True)


def _disk_error(exc: OSError, where: Path, needed: int) -> RepairError:
    if exc.errno in _DISK_FULL:
        return RepairError(f"no space left on the device of {where} for the repaired bag (about "
                           f"{needed / 1e6:.1f} MB needed); the original is untouched (free space, "
                           "or write the repaired bag elsewhere with --out DIR)")
    return RepairError(f"cannot write the repaired bag in {where}: {exc.strerror or exc}; "
                       "the original is untouched")


# --------------------------------------------------------------------------- the repair

def repair_bag(path: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None) -> RepairResult:
    """Repair a bag (directory or .mcap file); see the module docstring for what it promises.

    Raises FileNotFoundError when there is no bag at ``path`` and :class:`RepairError` when
    the repair cannot be done (the original is then untouched).
    """
    files = mcap_files(path)
    if len(files) != 1:
        raise RepairError(f"{path} holds {len(files)} .mcap files; repair them one at a time", usage=True)
    mcap_path = files[0]
    bag_dir = mcap_path.parent
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        _out_dir_ok(out)
    reader = BagReader(path)
    scan, report = reader.scans[0], reader.check()
    result = RepairResult(
        path=mcap_path, action="nothing", messages=sum(scan.message_counts().values()), unverified=0,
        lost={}, topics=len({c.topic for c in scan.all_channels().values()}),
        schemas=len(scan.all_schemas()),
        metadata_records=sum(m.record.name != ROSBAG2_RECORD for m in scan.metadata),
        chunks_recovered=len(scan.chunks), bytes_dropped=scan.size - scan.readable_bytes,
        was_finalized=scan.finished, problems=[p.text for p in report.problems])
    if report.ok:
        return result
    mcap_damaged = any(p.record != METADATA_FILE for p in report.problems)
    target = out if out is not None else bag_dir
    file_name = f"{out.name}_0.mcap" if out is not None else mcap_path.name
    stage = target.parent / f"{STAGING_PREFIX}{os.getpid()}-{target.name}" if out is not None \
        else bag_dir / f"{STAGING_PREFIX}{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    try:
        stage.mkdir(parents=True)
        if mcap_damaged:
            done = _write_rebuilt(scan, report, stage, file_name)
            result.action, result.messages, result.unverified = "rewritten", done.messages, done.unverified
            result.lost, result.topics, result.schemas = dict(done.lost), done.topics, done.schemas
            result.metadata_records = done.metadata_records
        else:
            if out is not None:
                shutil.copyfile(mcap_path, stage / file_name)
            write_metadata_yaml(stage, metadata_from_scan(scan, file_name))
            _verify_metadata(stage, scan)
            result.action = "metadata"
        if mcap_damaged or out is not None:
            _verify(stage, result.messages)
        if out is not None:
            os.replace(stage, out)
            result.path = out / file_name
        elif mcap_damaged:
            result.backups = _install(stage, mcap_path, bag_dir)
        else:
            if (bag_dir / METADATA_FILE).exists():
                result.backups.append(_keep_original(bag_dir / METADATA_FILE))
            os.replace(stage / METADATA_FILE, bag_dir / METADATA_FILE)
            _fsync_dir(bag_dir)
    except OSError as exc:
        raise _disk_error(exc, stage, scan.size) from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return result


__all__ = ["Recovered", "RepairError", "RepairResult", "metadata_from_scan", "recover_records", "repair_bag"]
