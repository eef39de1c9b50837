"""Reading rosbag2 MCAP bags in whatever state they are: every verified message, the rest counted.

:class:`BagReader` scans each file once (:func:`rvd.recording.scan.scan_file`) and then reads
messages chunk by chunk in log-time order, merging chunks by the real time range of their
messages (not by fields that may be damaged). Only chunks whose CRC matched are read: the
messages of a chunk that fails its CRC, does not decompress or does not parse, and those on a
channel no record defines, are skipped and counted per topic and reason in
:attr:`BagReader.losses` (a killed writer's unfinished file reads up to its last whole chunk).
A bad ``metadata.yaml`` never stops reading: the .mcap files win (:func:`mcap_files`).
"""
from __future__ import annotations

import heapq
import itertools
import os
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from mcap.records import Message, Schema

from rvd.base.yamlio import YamlError
from rvd.recording.bag_files import mcap_files
from rvd.recording.check import CheckReport, check_scans
from rvd.recording.chunks import CRC_MISMATCH, OK
from rvd.recording.losses import Losses
from rvd.recording.metadata_yaml import read_yaml_text
from rvd.recording.scan import FileScan, chunk_records, footer_of, mapped, scan_file, summary_crc


class BagMessage(NamedTuple):
    """One recorded message."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass(frozen=True)
class TopicInfo:
    """A recorded topic: name, type and the offered QoS profiles (rosbag2 metadata form)."""

    name: str
    type_name: str
    offered: list


def is_finalized(mcap_path: str | os.PathLike[str]) -> bool:
    """True if the file ends with a footer and the closing magic and its summary CRC matches."""
    with mapped(mcap_path) as (buf, size):
        found = footer_of(buf, size)
        if found is None:
            return False
        offset, footer = found
        if not len(b"\x89MCAP0\r\n") < (footer.summary_start or offset) <= offset:
            return False
        return footer.summary_crc == 0 or summary_crc(buf, offset, footer) == footer.summary_crc


def channel_qos(channel) -> list:
    """The ``offered_qos_profiles`` list of a channel's metadata ([] if absent or not a YAML list)."""
    text = channel.metadata.get("offered_qos_profiles", "")
    try:
        loaded = read_yaml_text(text, "offered_qos_profiles") if text else []
    except YamlError:
        return []
    return [p for p in loaded if isinstance(p, dict)] if isinstance(loaded, list) else []


class BagReader:
    """A bag (directory or .mcap file) opened for reading; ``losses`` counts what was skipped."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.files = mcap_files(path)
        self.scans: list[FileScan] = [scan_file(f) for f in self.files]
        self.losses = Losses()

    def check(self) -> CheckReport:
        """The integrity check of this bag (:func:`rvd.recording.check.check_bag`), no rescan."""
        return check_scans(self.path, self.scans)

    def schemas(self) -> dict[str, Schema]:
        """Schemas by type name (the first file that has one wins)."""
        out: dict[str, Schema] = {}
        for scan in self.scans:
            for schema in scan.all_schemas().values():
                out.setdefault(schema.name, schema)
        return out

    def topics(self) -> dict[str, TopicInfo]:
        """Recorded topics by name, with their type and offered QoS."""
        out: dict[str, TopicInfo] = {}
        for scan in self.scans:
            schemas = scan.all_schemas()
            for channel in scan.all_channels().values():
                schema = schemas.get(channel.schema_id)
                if schema is not None and channel.topic not in out:
                    out[channel.topic] = TopicInfo(channel.topic, schema.name, channel_qos(channel))
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        """MCAP metadata records by name (a later record of the same name wins)."""
        result: dict[str, dict[str, str]] = {}
        for scan in self.scans:
            for entry in scan.metadata:
                result[entry.record.name] = dict(entry.record.metadata)
        return result

    def messages(self, topics: Iterable[str] | None = None,
                 losses: Losses | None = None) -> Iterator[BagMessage]:
        """Messages (of ``topics``, default all) in log-time order.

        What is skipped is counted in ``losses`` (default :attr:`losses`) when reading starts.
        """
        wanted = None if topics is None else frozenset(topics)
        losses = self.losses if losses is None else losses
        streams = [self._file_messages(scan, wanted, losses) for scan in self.scans]
        if len(streams) == 1:
            yield from streams[0]
        else:
            yield from heapq.merge(*streams, key=lambda m: m.log_time_ns)

    # ----------------------------------------------------------------- one file
    @staticmethod
    def _count_losses(scan: FileScan, wanted: frozenset | None, losses: Losses) -> None:
        """Count what a reader of this file skips (of the ``wanted`` topics)."""
        channels = scan.all_channels()
        for msg in scan.salvaged_messages:
            channel = channels.get(msg.channel_id)
            topic = channel.topic if channel is not None else f"channel {msg.channel_id}"
            if wanted is None or topic in wanted:
                losses.add(topic, "chunk_damaged", 1, f"{scan.path.name}: found after damaged bytes")
        for chunk in scan.chunks:
            reason = "chunk_crc_mismatch" if chunk.status == CRC_MISMATCH else "chunk_damaged"
            detail = f"{scan.path.name}, chunk at offset {chunk.offset}: {chunk.detail}"
            for channel_id, n in chunk.lost_counts().items():
                topic = channels[channel_id].topic if channel_id in channels else f"channel {channel_id}"
                if wanted is None or topic in wanted:
                    losses.add(topic, reason, n, detail)
            if chunk.status == OK and wanted is None:
                for channel_id, n in chunk.counts.items():
                    if channel_id not in channels:
                        losses.add(f"channel {channel_id}", "unknown_channel", n,
                                        f"{scan.path.name}, chunk at offset {chunk.offset}")

    def _file_messages(self, scan: FileScan, wanted: frozenset | None,
                       losses: Losses) -> Iterator[BagMessage]:
        self._count_losses(scan, wanted, losses)
        channels, schemas = scan.all_channels(), scan.all_schemas()
        keep = {cid: (c.topic, schemas[c.schema_id].name if c.schema_id in schemas else "")
                for cid, c in channels.items() if wanted is None or c.topic in wanted}
        chunks = deque(sorted((c for c in scan.chunks if c.status == OK and c.first_ns is not None
                               and any(cid in keep for cid in c.counts)), key=lambda c: c.first_ns))
        order = itertools.count()
        heap: list[tuple[int, int, Message]] = [(m.log_time, next(order), m) for m in scan.loose_messages
                                                if m.channel_id in keep]
        heapq.heapify(heap)
        with mapped(scan.path) as (buf, _):
            while chunks or heap:
                while chunks and (not heap or chunks[0].first_ns <= heap[0][0]):
                    for record in chunk_records(buf, chunks.popleft()):
                        if isinstance(record, Message) and record.channel_id in keep:
                            heapq.heappush(heap, (record.log_time, next(order), record))
                if not heap:
                    continue
                _, _, msg = heapq.heappop(heap)
                topic, type_name = keep[msg.channel_id]
                yield BagMessage(topic, type_name, msg.data, msg.log_time, msg.publish_time)


# --------------------------------------------------------------------------- functions

def read_bag_messages(path: str | os.PathLike[str], losses: Losses | None = None,
                      topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Yield (topic, type_name, cdr_bytes, log_time_ns, publish_time_ns) in log-time order.

    ``path`` is a bag directory or an .mcap file, finished or not; what is skipped (see the
    module docstring) is added to ``losses`` when given.
    """
    yield from BagReader(path).messages(topics, losses)


def read_bag_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """MCAP metadata records by name (the ``rosbag2`` record included)."""
    return BagReader(path).metadata()


def bag_topics(path: str | os.PathLike[str]) -> dict[str, TopicInfo]:
    """Topics of a bag from its channels and schemas (finished or not, damaged or not)."""
    return BagReader(path).topics()


__all__ = [
    "BagMessage", "BagReader", "TopicInfo", "bag_topics", "channel_qos", "is_finalized", "mcap_files",
    "read_bag_messages", "read_bag_metadata",
]
