"""Checking a bag's integrity: records, CRCs, summary and ``metadata.yaml`` against what the data holds.

:func:`check_bag` verifies, for each .mcap file, the magic, every record of the data section
and each chunk's CRC (:func:`rvd.recording.scan.scan_file`), the DataEnd's data-section CRC
where set, the footer's summary CRC, and the summary's schemas, channels, chunk indexes,
statistics, metadata indexes and summary offsets against the records really found; then the
``rosbag2`` record and ``metadata.yaml`` (present, readable, the right shape, the files it
lists exist, per-topic and total message counts, start and duration) against the .mcap files.
Each finding is a :class:`~rvd.recording.problems.Problem`; the report is clean when there is
none.
"""
from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode

from rvd.recording.bag_files import bag_directory, mcap_files
from rvd.recording.bag_writer import ROSBAG2_RECORD, ROSBAG2_RECORD_KEY
from rvd.recording.chunks import OK
from rvd.recording.metadata_yaml import METADATA_FILE, BagInfo, bag_info_from_text, read_bag_info
from rvd.recording.problems import Problem, hex32
from rvd.recording.scan import FileScan, channel_topic, record_name, scan_file

REPAIR_RECORD = "rvd_repair"  # written by rvd-bag repair (rvd.recording.repair)


@dataclass
class FileReport:
    """One .mcap file as found."""

    path: str
    size: int
    finished: bool
    chunks: int
    chunks_ok: int
    messages: int  # parsed, verified or not
    verified_messages: int  # in chunks whose CRC matched (what the readers use)
    topics: dict[str, int]  # parsed messages per topic
    start_ns: int | None
    end_ns: int | None


@dataclass
class CheckReport:
    """Everything :func:`check_bag` found: per-file figures, problems, notes."""

    bag: str
    files: list[FileReport] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def codes(self) -> list[str]:
        """The problem codes, in the order found."""
        return [p.code for p in self.problems]

    def as_dict(self) -> dict[str, Any]:
        return {"bag": self.bag, "ok": self.ok,
                "files": [vars(f) for f in self.files],
                "problems": [p.as_dict() for p in self.problems], "notes": list(self.notes)}


# --------------------------------------------------------------------------- summary vs data

class _Compare:
    """Comparisons of one file's summary with its data section."""

    def __init__(self, scan: FileScan):
        self.scan = scan
        self.summary = scan.summary

    def differ(self, code: str, record: str, text: str, expected: Any, found: Any, **where) -> None:
        self.scan.problem(code, text, record=record, expected=expected, found=found, **where)

    def run(self) -> None:
        scan, summary = self.scan, self.summary
        if scan.footer is None:
            return
        if summary is None:
            scan.problem("no_summary", "the footer points to no summary section (no chunk indexes, no "
                         "statistics)", offset=scan.footer_offset, record="Footer")
            return
        if summary.crc is not None and summary.crc != scan.footer.summary_crc:
            self.differ("summary_crc", "Footer", f"summary CRC mismatch: the footer says "
                        f"{hex32(scan.footer.summary_crc)}, the summary bytes give {hex32(summary.crc)}",
                        hex32(scan.footer.summary_crc), hex32(summary.crc), offset=scan.footer_offset)
        self.definitions("Schema", summary.schemas, scan.data_schemas())
        self.definitions("Channel", summary.channels, scan.data_channels())
        self.chunk_indexes()
        self.statistics()
        self.metadata_indexes()
        self.summary_offsets()

    def definitions(self, kind: str, in_summary: dict, in_data: dict) -> None:
        for key in sorted(set(in_summary) | set(in_data)):
            a, b = in_summary.get(key), in_data.get(key)
            if a == b or (b is None and not self.used(kind, key)):
                continue  # equal, or only in the summary and used by no message (an empty bag)
            if b is None:
                text = f"summary {kind} {key} is in no readable record of the data section"
            elif a is None:
                text = f"{kind} {key} of the data section is missing from the summary"
            else:
                text = f"summary {kind} {key} differs from the data section's"
            name = getattr(a or b, "topic", getattr(a or b, "name", ""))
            self.differ(f"summary_{kind.lower()}", kind, f"{text} ({name})", "present" if b else "absent",
                        "present" if a else "absent", topic=name if kind == "Channel" else "")

    def used(self, kind: str, key: int) -> bool:
        """True if a message of the data section needs this schema or channel."""
        counts = self.scan.message_counts()
        if kind == "Channel":
            return counts.get(key, 0) > 0
        return any(counts.get(cid, 0) for cid, c in self.scan.all_channels().items() if c.schema_id == key)

    def chunk_indexes(self) -> None:
        chunks = {c.offset: c for c in self.scan.chunks}
        indexes = {i.chunk_start_offset: i for i in self.summary.chunk_indexes}
        for offset in sorted(set(chunks) | set(indexes)):
            chunk, index = chunks.get(offset), indexes.get(offset)
            if chunk is None:
                self.differ("chunk_index", "ChunkIndex", f"a chunk index names a chunk at offset {offset}, "
                            "the data section has no readable chunk there", "a chunk", "none", offset=offset)
                continue
            if index is None:
                self.differ("chunk_index", "ChunkIndex", f"the chunk at offset {offset} has no chunk index",
                            "an index", "none", offset=offset)
                continue
            timed = chunk.status == OK and chunk.first_ns is not None  # else its times are unverified
            real = {
                "chunk_length": chunk.end - chunk.offset,
                "compression": chunk.layout.compression,
                "compressed_size": chunk.layout.compressed_size,
                "uncompressed_size": chunk.layout.uncompressed_size,
                "message_start_time": chunk.first_ns if timed else index.message_start_time,
                "message_end_time": chunk.last_ns if timed else index.message_end_time,
                "message_index_offsets": chunk.message_indexes,
                "message_index_length": chunk.index_length,
            }
            for name, value in real.items():
                said = getattr(index, name)
                if said != value:
                    self.differ("chunk_index", "ChunkIndex", f"chunk index of the chunk at offset {offset}: "
                                f"{name} is {_short(said)}, the chunk has {_short(value)}", _short(value),
                                _short(said), offset=offset)

    def statistics(self) -> None:
        stats, scan = self.summary.statistics, self.scan
        if stats is None:
            scan.problem("statistics", "the summary has no Statistics record", record="Statistics")
            return
        counts = scan.message_counts()
        times = scan.verified_times()
        real = {
            "message_count": sum(counts.values()), "chunk_count": len(scan.chunks),
            "schema_count": len(scan.all_schemas()), "channel_count": len(scan.all_channels()),
            "metadata_count": len(scan.metadata), "attachment_count": scan.attachments,
        }
        if times:
            real.update(message_start_time=min(times), message_end_time=max(times))
        for name, value in real.items():
            said = getattr(stats, name)
            if said != value:
                self.differ("statistics", "Statistics", f"statistics: {name} is {said}, the data section "
                            f"holds {value}", value, said)
        for channel_id in sorted(set(counts) | set(stats.channel_message_counts)):
            said, value = stats.channel_message_counts.get(channel_id, 0), counts.get(channel_id, 0)
            if said != value:
                topic = channel_topic(scan, channel_id)
                self.differ("statistics", "Statistics", f"statistics: {topic} has {said} messages, the data "
                            f"section holds {value}", value, said, topic=topic)

    def metadata_indexes(self) -> None:
        entries = {m.offset: m for m in self.scan.metadata}
        indexes = self.summary.metadata_indexes
        for index in indexes:
            entry = entries.get(index.offset)
            if entry is None or entry.length != index.length or entry.record.name != index.name:
                self.differ("metadata_index", "MetadataIndex", f"metadata index {index.name!r} points to "
                            f"offset {index.offset} (length {index.length}): no such Metadata record there",
                            "the record", "none", offset=index.offset)
        if len(indexes) != len(entries):
            self.differ("metadata_index", "MetadataIndex", f"{len(indexes)} metadata indexes for "
                        f"{len(entries)} readable Metadata records", len(entries), len(indexes))

    def summary_offsets(self) -> None:
        groups = self.summary.groups
        for offset in self.summary.offsets:
            start, end = groups.get(offset.group_opcode, (None, None))
            said = (offset.group_start, offset.group_start + offset.group_length)
            if start is None and offset.group_length == 0:
                continue  # an empty group (no attachments)
            if (start, end) != said:
                name = record_name(offset.group_opcode)
                self.differ("summary_offset", "SummaryOffset", f"summary offset of the {name} group says "
                            f"bytes {said[0]}..{said[1]}, the group is at {start}..{end}", [start, end],
                            list(said))
        unlisted = set(groups) - {o.group_opcode for o in self.summary.offsets} - {Opcode.SUMMARY_OFFSET}
        if self.summary.offsets and unlisted:
            missing = ", ".join(record_name(op) for op in sorted(unlisted))
            self.differ("summary_offset", "SummaryOffset", f"no summary offset for the {missing} group",
                        "an offset", "none")


def _short(value: Any) -> Any:
    return value if not isinstance(value, dict) or len(value) <= 8 else f"{len(value)} entries"


# --------------------------------------------------------------------------- rosbag2 metadata

def _found_by_topic(scans: list[FileScan]) -> tuple[dict[str, int], dict[str, str]]:
    counts: Counter = Counter()
    types: dict[str, str] = {}
    for scan in scans:
        channels, schemas = scan.all_channels(), scan.all_schemas()
        for channel_id, n in scan.message_counts().items():
            counts[channel_topic(scan, channel_id)] += n
        for channel in channels.values():
            counts.setdefault(channel.topic, 0)
            schema = schemas.get(channel.schema_id)
            types.setdefault(channel.topic, schema.name if schema else "")
    return dict(counts), types


def compare_bag_info(info: BagInfo, scans: list[FileScan], problems: list[Problem],
                     bag_dir: Path | None) -> None:
    """Problems where a BagMetadata (metadata.yaml or the rosbag2 record) disagrees with the files."""
    problems.extend(info.problems)
    src, where = info.source, dict(record=info.source, file=str(bag_dir / METADATA_FILE) if bag_dir else "")

    def add(code: str, text: str, expected: Any, found: Any, topic: str = "") -> None:
        problems.append(Problem(code, f"{src}: {text}", topic=topic, expected=expected, found=found, **where))

    names = [s.path.name for s in scans]
    if info.files is not None and bag_dir is not None:
        for name in info.files:
            if not (bag_dir / Path(name).name).is_file() or not Path(name).name:
                add("metadata_files", f"lists {name!r}, which is not in {bag_dir}", "the file", "missing")
        for name in sorted(set(names) - {Path(n).name for n in info.files}):
            add("metadata_files", f"does not list {name}, which is in {bag_dir}", name, "not listed")
    counts, types = _found_by_topic(scans)
    for topic in sorted(set(counts) | set(info.topics)):
        type_name, said = info.topics.get(topic, ("", None))
        if said is None:
            add("metadata_topic", f"topic {topic} of the .mcap is not listed", "listed", "absent", topic)
        elif topic not in counts:
            add("metadata_topic", f"lists topic {topic}, which the .mcap does not hold", "absent", "listed",
                topic)
        elif said != counts[topic]:
            add("metadata_count", f"{topic}: message_count {said}, the .mcap holds {counts[topic]}",
                counts[topic], said, topic)
        elif type_name and types.get(topic) and type_name != types[topic]:
            add("metadata_topic", f"{topic}: type {type_name}, the .mcap has {types[topic]}",
                types[topic], type_name, topic)
    total = sum(counts.values())
    if info.message_count is not None and info.message_count != total:
        add("metadata_count", f"message_count {info.message_count}, the .mcap files hold {total}",
            total, info.message_count)
    by_file = {s.path.name: sum(s.message_counts().values()) for s in scans}
    for name, said in info.file_counts.items():
        if Path(name).name in by_file and by_file[Path(name).name] != said:
            add("metadata_count", f"files: {name} message_count {said}, it holds {by_file[Path(name).name]}",
                by_file[Path(name).name], said)
    times = [t for s in scans for t in s.verified_times()]
    if times and total:
        start, duration = min(times), max(times) - min(times)
        if info.start_ns is not None and info.start_ns != start:
            add("metadata_time", f"starting_time {info.start_ns} ns, the first message is at {start} ns",
                start, info.start_ns)
        if info.duration_ns is not None and info.duration_ns != duration:
            add("metadata_time", f"duration {info.duration_ns} ns, the messages span {duration} ns",
                duration, info.duration_ns)


def _rosbag2_record(scan: FileScan) -> BagInfo | None:
    records = [m.record for m in scan.metadata if m.record.name == ROSBAG2_RECORD]
    if not records or ROSBAG2_RECORD_KEY not in records[-1].metadata:
        return None
    return bag_info_from_text(records[-1].metadata[ROSBAG2_RECORD_KEY], "the rosbag2 record", str(scan.path))


# --------------------------------------------------------------------------- the check

def _file_report(scan: FileScan) -> FileReport:
    topics: Counter = Counter()
    for channel_id, n in scan.message_counts().items():
        topics[channel_topic(scan, channel_id)] += n
    times = scan.verified_times()
    verified = sum(c.messages for c in scan.chunks if c.status == OK) + len(scan.loose_messages)
    return FileReport(
        path=str(scan.path), size=scan.size, finished=scan.finished, chunks=len(scan.chunks),
        chunks_ok=sum(c.status == OK for c in scan.chunks), messages=sum(topics.values()),
        verified_messages=verified, topics=dict(sorted(topics.items())),
        start_ns=min(times, default=None), end_ns=max(times, default=None))


def check_scans(bag: str | os.PathLike[str], scans: list[FileScan]) -> CheckReport:
    """The check of a bag whose files were scanned already (see :func:`check_bag`)."""
    report = CheckReport(bag=str(bag))
    for scan in scans:
        _Compare(scan).run()
        report.problems.extend(scan.problems)
        report.files.append(_file_report(scan))
        record = _rosbag2_record(scan) if len(scans) == 1 else None
        if record is not None:
            compare_bag_info(record, [scan], report.problems, None)
        repaired = [m.record for m in scan.metadata if m.record.name == REPAIR_RECORD]
        for r in repaired:
            report.notes.append(f"{scan.path.name}: repaired by {r.metadata.get('tool', 'rvd-bag repair')} "
                                f"on {r.metadata.get('time_utc', '?')}: {r.metadata.get('summary', '')}")
    bag_dir = bag_directory(bag)
    if bag_dir is None:
        report.notes.append("a bare .mcap file: no metadata.yaml checked")
        return report
    info = read_bag_info(bag_dir)
    if Path(bag).is_file() and info is not None and [Path(n).name for n in info.files or []] != [
            Path(bag).name]:
        report.notes.append(f"{METADATA_FILE} describes other files too: not compared with {Path(bag).name}")
        return report
    if info is None:
        report.problems.append(Problem("metadata_missing", f"{METADATA_FILE}: missing from {bag_dir} "
                                       "(rosbag2 tools cannot open the directory)", file=str(bag_dir),
                                       record=METADATA_FILE))
    else:
        compare_bag_info(info, scans, report.problems, bag_dir)
    return report


def check_bag(path: str | os.PathLike[str]) -> CheckReport:
    """Check a bag (directory or .mcap file); FileNotFoundError if there is none at ``path``."""
    return check_scans(path, [scan_file(f) for f in mcap_files(path)])


__all__ = ["CheckReport", "FileReport", "REPAIR_RECORD", "check_bag", "check_scans", "compare_bag_info"]
