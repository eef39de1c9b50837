"""Decoding one MCAP Chunk record whose fields or data may be damaged.

A Chunk record is ``start, end, uncompressed_size (u64), crc (u32), compression (string),
compressed_size (u64), data``; only the uncompressed data is covered by the CRC. Several of the
fields say the same thing twice (the record length and ``compressed_size``; the compression
string and its length; the summary's chunk index repeats them all), so a damaged field can be
outvoted: :func:`decode_chunk` tries each reading of the fields (a :class:`ChunkLayout`) and
keeps the one whose decompressed data matches the CRC. When none does, the data that
decompresses to the declared size and parses to the end is kept as ``crc_mismatch``; failing
that, the records before the damage are kept as ``damaged``.

Decompression is bounded by the declared size (a damaged size field cannot make it allocate
more than :data:`MAX_CHUNK_BYTES`).
"""
from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field

import lz4.frame
import zstandard
from mcap import records
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import McapRecord, Message

RECORD_HEADER = 9  # [B] opcode (1) + length (8)
CHUNK_FIXED = 40  # [B] start, end, uncompressed size, crc, compression length, compressed size
MESSAGE_FIXED = 22  # [B] channel id, sequence, log time, publish time
COMPRESSIONS = ("zstd", "lz4", "")
MAX_CHUNK_BYTES = 1 << 30  # [B] the largest uncompressed chunk decoded
_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_U64 = struct.Struct("<Q")
_MESSAGE = struct.Struct("<HIQQ")

OK = "ok"
CRC_MISMATCH = "crc_mismatch"
DAMAGED = "damaged"
PARSE_ERRORS = (McapError, EOFError, struct.error, UnicodeDecodeError, ValueError, OverflowError)


def why(exc: BaseException) -> str:
    """An exception as one line (its class name when it has no message)."""
    return " ".join(str(exc).split()) or type(exc).__name__


class StrictStream(ReadDataStream):
    """A ReadDataStream that refuses short reads (mcap's returns what is there)."""

    def read(self, length: int) -> bytes:
        data = super().read(length)
        if len(data) != length:
            raise EndOfFile()
        return data


def parse_body(opcode: int, body: bytes, exact: bool = True) -> McapRecord:
    """One record (not a Chunk) from its body; ``exact``: the body must end with the record."""
    if opcode == Opcode.MESSAGE:
        if len(body) < MESSAGE_FIXED:
            raise ValueError(f"a Message needs {MESSAGE_FIXED} bytes, this one has {len(body)}")
        channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(body, 0)
        return Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                       publish_time=publish_time, data=bytes(body[MESSAGE_FIXED:]))
    reader = RECORD_READERS.get(opcode)
    if reader is None:
        raise ValueError(f"opcode 0x{opcode:02x} is not a record here")
    stream = StrictStream(io.BytesIO(body))
    record = reader(stream)
    if exact and stream.count != len(body):
        raise ValueError(f"{len(body) - stream.count} bytes after the record's fields")
    return record


#: The mcap library's reader of each record kind (Message and Chunk are read apart).
RECORD_READERS = {
    Opcode.SCHEMA: records.Schema.read, Opcode.CHANNEL: records.Channel.read,
    Opcode.METADATA: records.Metadata.read, Opcode.MESSAGE_INDEX: records.MessageIndex.read,
    Opcode.CHUNK_INDEX: records.ChunkIndex.read, Opcode.STATISTICS: records.Statistics.read,
    Opcode.METADATA_INDEX: records.MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: records.SummaryOffset.read,
    Opcode.ATTACHMENT_INDEX: records.AttachmentIndex.read, Opcode.HEADER: records.Header.read,
    Opcode.FOOTER: records.Footer.read, Opcode.DATA_END: records.DataEnd.read,
    Opcode.ATTACHMENT: records.Attachment.read,
}


# --------------------------------------------------------------------------- fields

@dataclass(frozen=True)
class ChunkHeader:
    """A Chunk record's fields as written (any of them may be damaged)."""

    offset: int  # [B] of the record's opcode
    length: int  # the record length field
    start_ns: int
    end_ns: int
    uncompressed_size: int
    crc: int
    compression: str | None  # None: not one of COMPRESSIONS
    compressed_size: int | None  # None: the field lies beyond the file


@dataclass(frozen=True)
class ChunkLayout:
    """One reading of where a chunk's data lies and how to decompress it."""

    data_start: int  # [B]
    compressed_size: int
    compression: str
    uncompressed_size: int

    @property
    def end(self) -> int:
        """[B] end of the chunk record under this reading."""
        return self.data_start + self.compressed_size


def read_chunk_header(buf, offset: int, limit: int) -> ChunkHeader | None:
    """The fields of a Chunk record at ``offset`` (None if its fixed part passes ``limit``)."""
    fixed = offset + RECORD_HEADER + _HEAD.size
    if fixed > limit:
        return None
    length = _U64.unpack_from(buf, offset + 1)[0]
    start, end, usize, crc, clen = _HEAD.unpack_from(buf, offset + RECORD_HEADER)
    compression = None
    csize = None
    if clen <= 4 and fixed + clen + 8 <= limit:
        try:
            text = bytes(buf[fixed:fixed + clen]).decode("ascii")
        except UnicodeDecodeError:
            text = None
        compression = text if text in COMPRESSIONS else None
        csize = _U64.unpack_from(buf, fixed + clen)[0]
    return ChunkHeader(offset, length, start, end, usize, crc, compression, csize)


def layouts(header: ChunkHeader, hints: Iterable[ChunkLayout] = ()) -> list[ChunkLayout]:
    """Candidate readings: the fields as written, the hints (chunk indexes), the record length."""
    out: list[ChunkLayout] = []
    base = header.offset + RECORD_HEADER + CHUNK_FIXED
    if header.compression is not None and header.compressed_size is not None:
        out.append(ChunkLayout(base + len(header.compression), header.compressed_size,
                               header.compression, header.uncompressed_size))
    out.extend(hints)
    for name in COMPRESSIONS:
        csize = header.length - CHUNK_FIXED - len(name)
        if csize >= 0:
            for usize in {header.uncompressed_size, *(h.uncompressed_size for h in hints)}:
                out.append(ChunkLayout(base + len(name), csize, name, usize))
    return list(dict.fromkeys(out))


# --------------------------------------------------------------------------- decompression

def decompress(data: bytes, compression: str, size: int) -> tuple[bytes, str]:
    """At most ``size`` + 1 bytes of the decompressed data, and "" or why decompression stopped."""
    limit = min(size, MAX_CHUNK_BYTES) + 1
    if compression == "":
        return data[:limit], ""
    out = bytearray()
    try:
        if compression == "zstd":
            reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data))
            while len(out) < limit:
                piece = reader.read(min(1 << 20, limit - len(out)))
                if not piece:
                    break
                out += piece
        elif compression == "lz4":
            decoder = lz4.frame.LZ4FrameDecompressor()
            pending = data
            while len(out) < limit and not decoder.eof:
                piece = decoder.decompress(pending, max_length=min(1 << 20, limit - len(out)))
                pending = b""
                if not piece and decoder.needs_input:
                    return bytes(out), "lz4 data ends early"
                out += piece
        else:
            return b"", f"unknown compression {compression!r}"
    except (zstandard.ZstdError, RuntimeError, ValueError, OSError) as exc:
        return bytes(out), f"{compression}: {' '.join(str(exc).split())}"
    return bytes(out), ""


# --------------------------------------------------------------------------- records inside

@dataclass
class ChunkRecords:
    """The records parsed from a chunk's uncompressed data, and where parsing stopped."""

    records: list[McapRecord] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)  # [B] of each record in the data
    error: str = ""  # why parsing stopped before the end ("" if it reached the end)


_IN_CHUNK = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)


def parse_records(raw: bytes) -> ChunkRecords:
    """Schema, Channel and Message records of a chunk's data, up to the first that does not parse."""
    out = ChunkRecords()
    pos, size = 0, len(raw)
    while pos < size:
        if size - pos < RECORD_HEADER:
            out.error = f"{size - pos} stray bytes at data offset {pos}"
            return out
        opcode = raw[pos]
        length = _U64.unpack_from(raw, pos + 1)[0]
        end = pos + RECORD_HEADER + length
        if end > size:
            out.error = f"record at data offset {pos} claims {length} bytes, {size - pos - 9} left"
            return out
        if opcode in _IN_CHUNK:
            try:
                record = parse_body(opcode, raw[pos + RECORD_HEADER:end])
            except PARSE_ERRORS as exc:
                out.error = f"record at data offset {pos} does not parse: {why(exc)}"
                return out
            out.records.append(record)
            out.offsets.append(pos)
        elif opcode < 0x80:  # 0x80-0xff are private records, skipped by length
            out.error = f"opcode 0x{opcode:02x} at data offset {pos} does not belong in a chunk"
            return out
        pos = end
    return out


# --------------------------------------------------------------------------- one chunk

@dataclass
class DecodedChunk:
    """A chunk as read: the layout used, its state, its records and what was wrong."""

    layout: ChunkLayout
    status: str  # OK, CRC_MISMATCH or DAMAGED
    records: list[McapRecord]
    offsets: list[int]
    crc_found: int
    detail: str = ""


def _try(buf, header: ChunkHeader, layout: ChunkLayout) -> tuple[bytes, str, ChunkRecords]:
    data = bytes(buf[layout.data_start:layout.end])
    raw, error = decompress(data, layout.compression, layout.uncompressed_size)
    if not error and len(raw) != layout.uncompressed_size:
        error = f"decompresses to {len(raw)} bytes, not {layout.uncompressed_size}"
    return raw, error, parse_records(raw)


def decode_chunk(buf, header: ChunkHeader, limit: int,
                 hints: Iterable[ChunkLayout] = ()) -> DecodedChunk | None:
    """The best reading of a chunk (see the module docstring); None if no reading fits ``limit``."""
    fitting = [lay for lay in layouts(header, list(hints)) if lay.end <= limit]
    best: tuple[int, DecodedChunk] | None = None
    for layout in fitting:
        raw, error, parsed = _try(buf, header, layout)
        crc = zlib.crc32(raw)
        whole = not error and not parsed.error
        if whole and (header.crc == 0 or crc == header.crc):
            return DecodedChunk(layout, OK, parsed.records, parsed.offsets, crc)
        rank = 2 if whole else (1 if parsed.records else 0)
        if whole:
            detail = f"CRC mismatch: expected 0x{header.crc:08x}, found 0x{crc:08x}"
        else:
            detail = error or parsed.error
        if best is None or (rank, len(parsed.records)) > (best[0], len(best[1].records)):
            status = CRC_MISMATCH if whole else DAMAGED
            best = (rank, DecodedChunk(layout, status, parsed.records, parsed.offsets, crc, detail))
    return None if best is None else best[1]


__all__ = [
    "CHUNK_FIXED", "COMPRESSIONS", "CRC_MISMATCH", "ChunkHeader", "ChunkLayout", "ChunkRecords",
    "DAMAGED", "DecodedChunk", "MAX_CHUNK_BYTES", "OK", "PARSE_ERRORS", "RECORD_HEADER",
    "RECORD_READERS", "StrictStream", "decode_chunk", "decompress", "layouts", "parse_body",
    "parse_records", "read_chunk_header", "why",
]
