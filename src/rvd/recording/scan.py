"""Walking an MCAP file record by record, resynchronising after damage.

The mcap library reads a file either through its summary (which a damaged or unfinished file
may not have) or as a stream that stops at the first bad byte. :func:`scan_file` walks the
data section itself: every record is parsed strictly; after a record that does not parse or
whose length is wrong, it scans forward for the next plausible record start (a Chunk whose
fields agree with each other and whose data decodes, a Metadata, MessageIndex, Schema or
Channel record that parses exactly, or the DataEnd before the summary) and goes on from there,
naming the bytes it skipped. Chunk offsets from the summary's chunk indexes, where it has them,
are tried first. Each chunk is decoded (:mod:`rvd.recording.chunks`) to learn its state, its
messages per channel and their real time range, and its message indexes are compared with its
records. The summary is parsed too, for :mod:`rvd.recording.check` to compare.

Nothing is kept of the messages themselves: :func:`chunk_records` decodes a chunk again from
its :class:`ChunkEntry` when a reader wants them.
"""
from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from rvd.recording.chunks import (
    CHUNK_FIXED,
    CRC_MISMATCH,
    OK,
    PARSE_ERRORS,
    RECORD_HEADER,
    ChunkHeader,
    ChunkLayout,
    decode_chunk,
    decompress,
    parse_body,
    parse_records,
    read_chunk_header,
    why,
)
from rvd.recording.problems import Problem, hex32

MAGIC = b"\x89MCAP0\r\n"
FOOTER_BYTES = RECORD_HEADER + 20  # [B] a Footer record
_U64 = struct.Struct("<Q")
#: Records found between chunks in a data section, besides Chunk and DataEnd.
_DATA_RECORDS = (Opcode.METADATA, Opcode.MESSAGE_INDEX, Opcode.SCHEMA, Opcode.CHANNEL,
                 Opcode.MESSAGE, Opcode.ATTACHMENT, Opcode.METADATA_INDEX)
#: Records a resynchronising scan accepts as a new start (each must parse exactly).
_RESYNC_RECORDS = (Opcode.CHUNK, Opcode.METADATA, Opcode.MESSAGE_INDEX, Opcode.SCHEMA,
                   Opcode.CHANNEL, Opcode.DATA_END)
_SUMMARY_RECORDS = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.CHUNK_INDEX, Opcode.STATISTICS,
                    Opcode.METADATA_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.SUMMARY_OFFSET)


def record_name(opcode: int) -> str:
    """``Chunk``, ``MessageIndex`` ... for an opcode (``opcode 0x..`` if unknown)."""
    try:
        return "".join(p.capitalize() for p in Opcode(opcode).name.split("_"))
    except ValueError:
        return f"opcode 0x{opcode:02x}"


# --------------------------------------------------------------------------- results

@dataclass
class ChunkEntry:
    """One chunk found in the data section: where, how it decoded, what it holds."""

    offset: int  # [B] of the Chunk record
    end: int  # [B] end of the record as read
    header: ChunkHeader
    layout: ChunkLayout
    status: str  # chunks.OK, CRC_MISMATCH or DAMAGED
    detail: str
    counts: dict[int, int]  # messages per channel id (those parsed)
    first_ns: int | None  # real log-time range of its messages
    last_ns: int | None
    message_indexes: dict[int, int] = field(default_factory=dict)  # channel id -> record offset
    index_counts: dict[int, int] = field(default_factory=dict)  # channel id -> entries listed
    index_length: int = 0  # [B] of the MessageIndex records that follow it

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def lost_counts(self) -> dict[int, int]:
        """Messages per channel that a reader of only verified chunks loses with this chunk."""
        if self.status == OK:
            return {}
        ids = set(self.counts) | set(self.index_counts)
        return {c: max(self.counts.get(c, 0), self.index_counts.get(c, 0)) for c in sorted(ids)}


@dataclass
class MetadataEntry:
    """A Metadata record of the data section: offset, whole record length, the record."""

    offset: int
    length: int
    record: Metadata


@dataclass
class Summary:
    """The records of a summary section, as far as they parse."""

    start: int
    crc: int | None = None  # computed (None: the footer holds no CRC)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    statistics: Statistics | None = None
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    attachment_indexes: int = 0
    offsets: list[SummaryOffset] = field(default_factory=list)
    groups: dict[int, tuple[int, int]] = field(default_factory=dict)  # opcode -> (start, end)
    complete: bool = False  # every record up to the footer parsed


@dataclass
class FileScan:
    """Everything :func:`scan_file` learnt about one .mcap file."""

    path: Path
    size: int
    header: Header | None = None
    chunks: list[ChunkEntry] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)  # data section, verified records
    channels: dict[int, Channel] = field(default_factory=dict)
    unverified_schemas: dict[int, Schema] = field(default_factory=dict)  # from damaged chunks
    unverified_channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[MetadataEntry] = field(default_factory=list)
    loose_messages: list[Message] = field(default_factory=list)  # outside chunks
    salvaged_messages: list[Message] = field(default_factory=list)  # outside chunks, after damage
    attachments: int = 0
    data_end_offset: int | None = None
    data_end: DataEnd | None = None
    data_crc: int | None = None  # computed when DataEnd holds one
    footer_offset: int | None = None
    footer: Footer | None = None
    summary: Summary | None = None
    problems: list[Problem] = field(default_factory=list)
    readable_bytes: int = 0  # [B] covered by records that were read (magic and footer included)

    def problem(self, code: str, text: str, **where) -> None:
        """Record a problem of this file (``text`` without the file name)."""
        self.problems.append(Problem(code, f"{self.path.name}: {text}", file=str(self.path), **where))

    @property
    def finished(self) -> bool:
        """A DataEnd, a footer and the closing magic were found (the writer finished)."""
        return self.data_end is not None and self.footer is not None

    @property
    def summary_verified(self) -> bool:
        """The summary parsed to the footer and its CRC matches."""
        return bool(self.summary and self.summary.complete and self.footer and self.summary.crc is not None
                    and self.summary.crc == self.footer.summary_crc)

    def _layers(self, verified: dict, unverified: dict, in_summary: dict) -> dict:
        """By id, the most trustworthy copy: verified data, a verified summary, unverified data."""
        layers = [unverified, in_summary] if self.summary_verified else [in_summary, unverified]
        out: dict = {}
        for layer in [*layers, verified]:
            out.update(layer)
        return out

    def all_schemas(self) -> dict[int, Schema]:
        """Schemas by id (see :meth:`_layers` for which copy wins)."""
        return self._layers(self.schemas, self.unverified_schemas,
                            self.summary.schemas if self.summary else {})

    def all_channels(self) -> dict[int, Channel]:
        """Channels by id (see :meth:`_layers` for which copy wins)."""
        return self._layers(self.channels, self.unverified_channels,
                            self.summary.channels if self.summary else {})

    def data_schemas(self) -> dict[int, Schema]:
        """Schemas of the data section, verified copies first."""
        return {**self.unverified_schemas, **self.schemas}

    def data_channels(self) -> dict[int, Channel]:
        """Channels of the data section, verified copies first."""
        return {**self.unverified_channels, **self.channels}

    def trusted_schema(self, schema_id: int) -> bool:
        """True if the schema comes from a verified record (data section or summary)."""
        return schema_id in self.schemas or (self.summary_verified and schema_id in self.summary.schemas)

    def verified_times(self) -> list[int]:
        """First and last log time of each verified chunk, and those of messages outside chunks
        (the times of a chunk that failed its CRC may be damaged)."""
        ok = [c for c in self.chunks if c.status == OK]
        times = [t for c in ok for t in (c.first_ns, c.last_ns) if t is not None]
        return times + [m.log_time for m in self.loose_messages]

    def message_counts(self) -> Counter:
        """Messages found per channel id (every chunk's parsed messages and loose ones)."""
        counts: Counter = Counter()
        for chunk in self.chunks:
            counts.update(chunk.counts)
        counts.update(m.channel_id for m in self.loose_messages)
        counts.update(m.channel_id for m in self.salvaged_messages)
        return counts


# --------------------------------------------------------------------------- file access

@contextmanager
def mapped(path: str | os.PathLike[str]) -> Iterator[tuple[mmap.mmap | bytes, int]]:
    """The file's bytes (memory-mapped; ``b""`` for an empty file) and its size."""
    with open(path, "rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        if size == 0:
            yield b"", 0
            return
        with mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            yield mm, size


def _crc(buf, start: int, end: int) -> int:
    crc, pos = 0, start
    while pos < end:
        step = min(end - pos, 1 << 24)
        crc = zlib.crc32(buf[pos:pos + step], crc)
        pos += step
    return crc


# --------------------------------------------------------------------------- footer, summary

def footer_of(buf, size: int) -> tuple[int, Footer] | None:
    """(offset, Footer) of a file that ends with a Footer record and the closing magic."""
    if size < len(MAGIC) + FOOTER_BYTES + len(MAGIC) or bytes(buf[size - len(MAGIC):]) != MAGIC:
        return None
    offset = size - len(MAGIC) - FOOTER_BYTES
    if buf[offset] != Opcode.FOOTER or _U64.unpack_from(buf, offset + 1)[0] != 20:
        return None
    return offset, parse_body(Opcode.FOOTER, bytes(buf[offset + RECORD_HEADER:offset + FOOTER_BYTES]))


def summary_crc(buf, footer_offset: int, footer: Footer) -> int:
    """The CRC of the summary section and the footer's leading fields, as the footer's is computed."""
    return _crc(buf, footer.summary_start or footer_offset, footer_offset + RECORD_HEADER + 16)


def _footer(buf, size: int, scan: FileScan) -> None:
    found = footer_of(buf, size)
    if found is None:
        return
    offset, footer = found
    starts_ok = footer.summary_start == 0 or len(MAGIC) < footer.summary_start <= offset
    offsets_ok = footer.summary_offset_start == 0 or (
        footer.summary_start <= footer.summary_offset_start <= offset)
    if not (starts_ok and offsets_ok):
        scan.problem("footer", f"Footer at offset {offset}: summary start {footer.summary_start} or "
                     f"summary offset start {footer.summary_offset_start} lies outside the file",
                     offset=offset, record="Footer")
        return
    scan.footer, scan.footer_offset = footer, offset
    scan.readable_bytes += FOOTER_BYTES + len(MAGIC)


def _summary(buf, scan: FileScan) -> None:
    footer, end = scan.footer, scan.footer_offset
    assert footer is not None and end is not None
    summary = Summary(start=footer.summary_start)
    if footer.summary_crc:
        summary.crc = summary_crc(buf, end, footer)
    pos = footer.summary_start
    while pos < end:
        opcode = buf[pos]
        length = _U64.unpack_from(buf, pos + 1)[0] if end - pos >= RECORD_HEADER else 0
        stop = pos + RECORD_HEADER + length
        if end - pos < RECORD_HEADER or stop > end or opcode not in _SUMMARY_RECORDS:
            scan.problem("summary_record", f"summary record at offset {pos} ({record_name(opcode)}, "
                         f"{length} bytes) does not fit the summary section", offset=pos,
                         record=record_name(opcode))
            break
        try:
            record = parse_body(opcode, bytes(buf[pos + RECORD_HEADER:stop]))
        except PARSE_ERRORS as exc:
            scan.problem("summary_record", f"summary record {record_name(opcode)} at offset {pos} "
                         f"does not parse: {why(exc)}", offset=pos,
                         record=record_name(opcode))
            break
        scan.readable_bytes += stop - pos
        first, _ = summary.groups.get(opcode, (pos, stop))
        summary.groups[opcode] = (first, stop)
        _absorb_summary(record, summary)
        pos = stop
    else:
        summary.complete = True
    scan.summary = summary


def _absorb_summary(record: McapRecord, summary: Summary) -> None:
    if isinstance(record, Schema):
        summary.schemas[record.id] = record
    elif isinstance(record, Channel):
        summary.channels[record.id] = record
    elif isinstance(record, ChunkIndex):
        summary.chunk_indexes.append(record)
    elif isinstance(record, Statistics):
        summary.statistics = record
    elif isinstance(record, MetadataIndex):
        summary.metadata_indexes.append(record)
    elif isinstance(record, SummaryOffset):
        summary.offsets.append(record)
    else:
        summary.attachment_indexes += 1


def index_layout(index: ChunkIndex) -> ChunkLayout:
    """Where a chunk index says its chunk's data lies."""
    return ChunkLayout(index.chunk_start_offset + RECORD_HEADER + CHUNK_FIXED + len(index.compression),
                       index.compressed_size, index.compression, index.uncompressed_size)


# --------------------------------------------------------------------------- the data section

class _Walk:
    """State of one walk over the data section."""

    def __init__(self, buf, scan: FileScan, limit: int):
        self.buf, self.scan, self.limit = buf, scan, limit
        self.hints: dict[int, list[ChunkLayout]] = {}
        if scan.summary is not None:
            for index in scan.summary.chunk_indexes:
                self.hints.setdefault(index.chunk_start_offset, []).append(index_layout(index))
        self.expected_index: dict[int, list[tuple[int, int]]] | None = None
        self.after_damage = False  # records since the last resynchronisation are unverified

    # ----------------------------------------------------------------- one record
    def chunk_at(self, pos: int, strict: bool) -> ChunkEntry | None:
        """The chunk at ``pos`` if its record is plausible (``strict``: fields agree with its length)."""
        header = read_chunk_header(self.buf, pos, self.limit)
        if header is None:
            return None
        hints = self.hints.get(pos, [])
        if strict and not hints:
            if header.compression is None or header.compressed_size is None:
                return None
            if CHUNK_FIXED + len(header.compression) + header.compressed_size != header.length:
                return None
        decoded = decode_chunk(self.buf, header, self.limit, hints)
        if decoded is None or (strict and not decoded.records):
            return None
        if self.buf[pos] != Opcode.CHUNK and decoded.status != OK:
            return None  # only a verified chunk overrides its opcode byte
        counts: Counter = Counter()
        times = [r.log_time for r in decoded.records if isinstance(r, Message)]
        index: dict[int, list[tuple[int, int]]] = {}
        for record, offset in zip(decoded.records, decoded.offsets):
            if isinstance(record, Message):
                counts[record.channel_id] += 1
                index.setdefault(record.channel_id, []).append((record.log_time, offset))
            elif isinstance(record, Schema):
                (self.scan.schemas if decoded.status == OK else self.scan.unverified_schemas).setdefault(
                    record.id, record)
            elif isinstance(record, Channel):
                (self.scan.channels if decoded.status == OK else self.scan.unverified_channels).setdefault(
                    record.id, record)
        self.expected_index = index if decoded.status == OK else None
        return ChunkEntry(pos, decoded.layout.end, header, decoded.layout, decoded.status,
                          decoded.detail, dict(counts), min(times, default=None),
                          max(times, default=None))

    def record_at(self, pos: int, exact: bool) -> tuple[int, McapRecord] | None:
        """(end, record) of a non-chunk data-section record at ``pos`` that parses, else None."""
        if self.limit - pos < RECORD_HEADER:
            return None
        opcode = self.buf[pos]
        length = _U64.unpack_from(self.buf, pos + 1)[0]
        end = pos + RECORD_HEADER + length
        if end > self.limit:
            return None
        if opcode == Opcode.DATA_END:
            if length != 4 or (exact and end != self.limit and self.scan.footer is not None):
                return None
        elif opcode not in _DATA_RECORDS:
            return None
        try:
            return end, parse_body(opcode, bytes(self.buf[pos + RECORD_HEADER:end]), exact)
        except PARSE_ERRORS:
            return None

    def longer_record_at(self, pos: int) -> tuple[int, McapRecord] | None:
        """A record with bytes after its fields (allowed for newer fields), if a record follows it."""
        found = self.record_at(pos, exact=False)
        if found is None or (found[0] < self.limit and not self.plausible(found[0])):
            return None
        return found

    # ----------------------------------------------------------------- resynchronising
    def resync(self, start: int) -> int | None:
        """The next offset from ``start`` where a plausible record begins (None: none before the end)."""
        hinted = sorted(p for p in self.hints if p >= start)
        nxt = {op: self.buf.find(bytes([op]), start, self.limit) for op in _RESYNC_RECORDS}
        while True:
            found = [p for p in nxt.values() if p >= 0] + hinted[:1]
            if not found:
                return None
            pos = min(found)
            if hinted and pos == hinted[0]:
                hinted.pop(0)
            if self.plausible(pos):
                return pos
            for op, p in nxt.items():
                if p == pos:
                    nxt[op] = self.buf.find(bytes([op]), pos + 1, self.limit)

    def plausible(self, pos: int) -> bool:
        if self.buf[pos] == Opcode.CHUNK or pos in self.hints:
            return self.chunk_at(pos, strict=True) is not None
        return self.record_at(pos, exact=True) is not None

    # ----------------------------------------------------------------- the walk
    def run(self, pos: int) -> None:
        scan = self.scan
        while pos < self.limit:
            opcode = self.buf[pos]
            if opcode == Opcode.CHUNK or pos in self.hints:
                entry = self.chunk_at(pos, strict=False)
                if entry is not None:
                    self.add_chunk(entry)
                    pos = entry.end
                    continue
            else:
                found = self.record_at(pos, exact=True) or self.longer_record_at(pos)
                if found is not None:
                    end, record = found
                    self.absorb(pos, end, record)
                    pos = end
                    if isinstance(record, DataEnd):
                        break
                    continue
            pos = self.skip_damage(pos)
            if pos is None:
                return
        if scan.data_end is not None and pos < self.limit and scan.footer is not None:
            scan.problem("unreadable_bytes", f"{self.limit - pos} bytes between DataEnd and the summary "
                         f"(offsets {pos}..{self.limit})", offset=pos)

    def skip_damage(self, pos: int) -> int | None:
        """Name the bad record at ``pos`` and return where the walk resumes (None: nowhere)."""
        scan, left = self.scan, self.limit - pos
        opcode = self.buf[pos]
        length = _U64.unpack_from(self.buf, pos + 1)[0] if left >= RECORD_HEADER else None
        name = record_name(opcode)
        entry = self.chunk_at(pos, strict=True) if opcode != Opcode.CHUNK else None
        if entry is not None:  # a chunk whose opcode byte is damaged
            self.add_chunk(entry)
            return entry.end
        nxt = self.resync(pos + 1)
        if nxt is None:
            cut = length is not None and pos + RECORD_HEADER + length > scan.size and scan.footer is None
            if cut and opcode in _RESYNC_RECORDS:
                scan.problem("truncated", f"{name} at offset {pos} needs {RECORD_HEADER + length} bytes, "
                             f"the file ends {left} bytes after it (cut short)", offset=pos,
                             record=name, expected=RECORD_HEADER + length, found=left)
            else:
                scan.problem("unreadable_bytes", f"bytes {pos}..{self.limit} ({left} B) hold no readable "
                             f"record (first byte: {name})", offset=pos, record=name)
            return None
        self.after_damage = True
        what = f"{name} of length {length}" if length is not None else name
        scan.problem("unreadable_bytes", f"{what} at offset {pos} does not parse or does not fit: "
                     f"skipped {nxt - pos} bytes to the next readable record at offset {nxt}",
                     offset=pos, record=name, expected="a readable record", found=f"{nxt - pos} bad bytes")
        return nxt

    def add_chunk(self, entry: ChunkEntry) -> None:
        scan = self.scan
        self.after_damage = False
        scan.chunks.append(entry)
        scan.readable_bytes += entry.end - entry.offset
        where = dict(offset=entry.offset, record="Chunk")
        if self.buf[entry.offset] != Opcode.CHUNK:
            scan.problem("chunk_field", f"Chunk at offset {entry.offset}: opcode byte is "
                         f"0x{self.buf[entry.offset]:02x}, not 0x06", expected=Opcode.CHUNK,
                         found=self.buf[entry.offset], **where)
        implied = entry.layout.end - entry.offset - RECORD_HEADER
        if entry.header.length != implied:
            scan.problem("chunk_field", f"Chunk at offset {entry.offset}: record length field says "
                         f"{entry.header.length}, its fields and data say {implied}",
                         expected=implied, found=entry.header.length, **where)
        if entry.header.compression != entry.layout.compression:
            scan.problem("chunk_field", f"Chunk at offset {entry.offset}: compression field unreadable "
                         f"or wrong, the data is {entry.layout.compression or 'uncompressed'}",
                         expected=entry.layout.compression, found=entry.header.compression, **where)
        if entry.header.uncompressed_size != entry.layout.uncompressed_size:
            scan.problem("chunk_field", f"Chunk at offset {entry.offset}: uncompressed size field says "
                         f"{entry.header.uncompressed_size}, the data is {entry.layout.uncompressed_size}",
                         expected=entry.layout.uncompressed_size, found=entry.header.uncompressed_size,
                         **where)
        if entry.status != OK:
            code = "chunk_crc" if entry.status == CRC_MISMATCH else "chunk_damaged"
            lost = sum(entry.lost_counts().values()) - entry.messages
            scan.problem(code, f"Chunk at offset {entry.offset}: {entry.detail}; {entry.messages} messages "
                         f"readable but unverified" + (f", {lost} more lost" if lost > 0 else ""),
                         found=entry.messages, **where)
        elif entry.first_ns is not None and (entry.header.start_ns, entry.header.end_ns) != (
                entry.first_ns, entry.last_ns):
            scan.problem("chunk_field", f"Chunk at offset {entry.offset}: time range field says "
                         f"{entry.header.start_ns}..{entry.header.end_ns}, its messages span "
                         f"{entry.first_ns}..{entry.last_ns}", expected=[entry.first_ns, entry.last_ns],
                         found=[entry.header.start_ns, entry.header.end_ns], **where)

    def absorb(self, pos: int, end: int, record: McapRecord) -> None:
        scan = self.scan
        scan.readable_bytes += end - pos
        if isinstance(record, MessageIndex):
            self.message_index(pos, end, record)
            return
        self.expected_index = None
        if isinstance(record, Metadata):
            scan.metadata.append(MetadataEntry(pos, end - pos, record))
        elif isinstance(record, Schema):
            (scan.unverified_schemas if self.after_damage else scan.schemas).setdefault(record.id, record)
        elif isinstance(record, Channel):
            (scan.unverified_channels if self.after_damage else scan.channels).setdefault(record.id, record)
        elif isinstance(record, Message):
            (scan.salvaged_messages if self.after_damage else scan.loose_messages).append(record)
        elif isinstance(record, DataEnd):
            scan.data_end, scan.data_end_offset = record, pos
            if record.data_section_crc:
                scan.data_crc = _crc(self.buf, 0, pos)
        elif isinstance(record, Attachment):
            scan.attachments += 1

    def message_index(self, pos: int, end: int, record: MessageIndex) -> None:
        scan = self.scan
        chunk = scan.chunks[-1] if scan.chunks else None
        if chunk is None or chunk.end + chunk.index_length != pos:
            scan.problem("message_index", f"MessageIndex at offset {pos} (channel {record.channel_id}) "
                         "does not follow a chunk", offset=pos, record="MessageIndex")
            return
        chunk.message_indexes[record.channel_id] = pos
        chunk.index_counts[record.channel_id] = len(record.records)
        chunk.index_length = end - chunk.end
        if self.expected_index is None:
            return
        want, said = sorted(self.expected_index.get(record.channel_id, [])), sorted(record.records)
        if said != want:
            topic = channel_topic(scan, record.channel_id)
            k = next((i for i, (a, b) in enumerate(zip(said, want)) if a != b), min(len(said), len(want)))
            scan.problem("message_index", f"MessageIndex at offset {pos} ({topic}) disagrees with the chunk "
                         f"at offset {chunk.offset} from entry {k}: {len(said)} entries listed, "
                         f"{len(want)} messages there" + (f"; (log time, offset) {said[k]} listed, "
                                                         f"{want[k]} there" if k < min(len(said), len(want))
                                                         else ""),
                         offset=pos, record="MessageIndex", topic=topic,
                         expected=want[k] if k < len(want) else None,
                         found=said[k] if k < len(said) else None)


def channel_topic(scan: FileScan, channel_id: int) -> str:
    """The topic of a channel id (``channel <id>`` if no channel record defines it)."""
    channel = scan.all_channels().get(channel_id)
    return channel.topic if channel is not None else f"channel {channel_id}"


# --------------------------------------------------------------------------- entry points

def scan_file(path: str | os.PathLike[str]) -> FileScan:
    """Walk one .mcap file (see the module docstring); never raises for what the file holds."""
    path = Path(path)
    with mapped(path) as (buf, size):
        scan = FileScan(path=path, size=size)
        if size < len(MAGIC) or bytes(buf[:len(MAGIC)]) != MAGIC:
            scan.problem("magic", f"does not start with the MCAP magic ({size} bytes)", offset=0,
                         record="Magic")
            if size < len(MAGIC):
                return scan
        _footer(buf, size, scan)
        if scan.footer is None:
            limit = size
        elif scan.footer.summary_start:
            _summary(buf, scan)
            limit = scan.footer.summary_start
        else:
            limit = scan.footer_offset
        walk = _Walk(buf, scan, limit)
        walk.run(_header(buf, scan, walk))
        if scan.footer is None and scan.data_end is None:
            scan.problem("unfinished", "no DataEnd, summary or Footer: the writer did not finish (killed?); "
                         "readable up to its last whole record", offset=size, record="Footer")
        elif scan.footer is None:
            scan.problem("footer", "no readable Footer and closing magic after the summary (the end of the "
                         "file is damaged)", offset=max(0, size - FOOTER_BYTES - len(MAGIC)), record="Footer")
        elif scan.data_end is None:
            scan.problem("data_end", "no readable DataEnd record before the summary", record="DataEnd")
        if scan.data_end is not None and scan.data_crc is not None \
                and scan.data_crc != scan.data_end.data_section_crc:
            scan.problem("data_crc", f"data section CRC mismatch: DataEnd says "
                         f"{hex32(scan.data_end.data_section_crc)}, the bytes give {hex32(scan.data_crc)}",
                         offset=scan.data_end_offset, record="DataEnd",
                         expected=hex32(scan.data_end.data_section_crc), found=hex32(scan.data_crc))
        _unknown_channels(scan)
    return scan


def _header(buf, scan: FileScan, walk: _Walk) -> int:
    """Parse the Header after the magic; the offset where the walk starts."""
    start = len(MAGIC)
    if scan.size - start >= RECORD_HEADER and buf[start] == Opcode.HEADER:
        end = start + RECORD_HEADER + _U64.unpack_from(buf, start + 1)[0]
        if end <= walk.limit:
            try:
                scan.header = parse_body(Opcode.HEADER, bytes(buf[start + RECORD_HEADER:end]))
                scan.readable_bytes += end
                return end
            except PARSE_ERRORS:
                pass
    scan.problem("header", f"no readable Header record at offset {start}", offset=start, record="Header")
    return walk.resync(start) or walk.limit


def _unknown_channels(scan: FileScan) -> None:
    channels = scan.all_channels()
    for channel_id, count in sorted(scan.message_counts().items()):
        if channel_id not in channels:
            scan.problem("unknown_channel", f"{count} messages on channel {channel_id}, which no Channel "
                         "record defines (their topic is lost)", record="Message",
                         topic=f"channel {channel_id}", found=count)


def chunk_records(buf, entry: ChunkEntry) -> list[McapRecord]:
    """The records of a scanned chunk (decoded again with the layout the scan found)."""
    layout = entry.layout
    raw, _ = decompress(bytes(buf[layout.data_start:layout.end]), layout.compression,
                        layout.uncompressed_size)
    return parse_records(raw[:layout.uncompressed_size]).records


__all__ = [
    "ChunkEntry", "FileScan", "MAGIC", "MetadataEntry", "Summary", "channel_topic", "chunk_records",
    "footer_of", "index_layout", "mapped", "record_name", "scan_file", "summary_crc",
]
