"""A minimal MCAP reader written from the MCAP specification, for checking our logs.

It shares no code with the ``mcap`` package: it walks the records byte by byte
(https://mcap.dev/spec), checks magic, record framing, the Data End record, chunk CRCs
and sizes, message indexes, chunk/attachment/metadata indexes, statistics, summary
offsets and the summary CRC, and raises :class:`McapFormatError` on the first violation.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

MAGIC = b"\x89MCAP0\r\n"

HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX = range(9, 14)
SUMMARY_OFFSET, DATA_END = 14, 15

DATA_SECTION_OPCODES = {SCHEMA, CHANNEL, MESSAGE, ATTACHMENT, CHUNK, MESSAGE_INDEX, METADATA,
                        DATA_END}
SUMMARY_OPCODES = {SCHEMA, CHANNEL, CHUNK_INDEX, ATTACHMENT_INDEX, STATISTICS, METADATA_INDEX}


class McapFormatError(AssertionError):
    """The bytes break the MCAP specification."""


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise McapFormatError(message)


class _Cursor:
    """Little-endian field reader over one record body."""

    def __init__(self, data: bytes, pos: int = 0, end: int | None = None):
        self.data, self.pos = data, pos
        self.end = len(data) if end is None else end

    def take(self, n: int) -> bytes:
        _check(self.pos + n <= self.end, f"field runs past the end of its record at {self.pos}")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def sized_end(self) -> int:
        """Read a uint32 byte length (Array, Map) and return where that field ends."""
        length = self.u32()
        _check(self.pos + length <= self.end, f"sized field at {self.pos} overruns its record")
        return self.pos + length

    def str_map(self) -> dict[str, str]:
        end = self.sized_end()
        out = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        return out


def _records(data: bytes, start: int, end: int):
    """(opcode, record start, body start, body end) for the records in data[start:end]."""
    pos = start
    while pos < end:
        _check(pos + 9 <= end, f"truncated record header at {pos}")
        opcode = data[pos]
        length = struct.unpack("<Q", data[pos + 1:pos + 9])[0]
        _check(pos + 9 + length <= end, f"record at {pos} (opcode {opcode:#x}) overruns")
        yield opcode, pos, pos + 9, pos + 9 + length
        pos += 9 + length


@dataclass
class McapContents:
    profile: str = ""
    library: str = ""
    schemas: dict[int, dict] = field(default_factory=dict)
    channels: dict[int, dict] = field(default_factory=dict)
    messages: list[dict] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[dict] = field(default_factory=list)
    statistics: dict | None = None


def _decompress(compression: str, payload: bytes, size: int) -> bytes:
    if compression == "":
        return payload
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(payload)
    raise McapFormatError(f"unknown chunk compression {compression!r}")


def _parse_schema(c: _Cursor) -> dict:
    return {"id": c.u16(), "name": c.string(), "encoding": c.string(), "data": c.take(c.u32())}


def _parse_channel(c: _Cursor) -> dict:
    return {"id": c.u16(), "schema_id": c.u16(), "topic": c.string(),
            "message_encoding": c.string(), "metadata": c.str_map()}


def _parse_message(c: _Cursor) -> dict:
    return {"channel_id": c.u16(), "sequence": c.u32(), "log_time": c.u64(),
            "publish_time": c.u64(), "data": c.take(c.end - c.pos)}


def read_mcap(data: bytes) -> McapContents:
    """Parse and check a whole MCAP file held in memory."""
    out = McapContents()
    _check(data[:8] == MAGIC, "missing leading magic")
    _check(data[-8:] == MAGIC, "missing trailing magic")

    footer_start = len(data) - 8 - (9 + 20)
    _check(data[footer_start] == FOOTER, "no Footer record before the trailing magic")
    footer = _Cursor(data, footer_start + 9, footer_start + 29)
    summary_start, summary_offset_start, summary_crc = footer.u64(), footer.u64(), footer.u32()

    data_end = summary_start if summary_start else (summary_offset_start or footer_start)
    records = list(_records(data, 8, data_end))
    _check(records and records[0][0] == HEADER, "first record is not a Header")
    header = _Cursor(data, records[0][2], records[0][3])
    out.profile, out.library = header.string(), header.string()
    _check(records[-1][0] == DATA_END, "last data-section record is not Data End")

    chunks: dict[int, dict] = {}
    message_indexes: dict[int, tuple[int, list[tuple[int, int]]]] = {}
    attachment_offsets: dict[int, int] = {}
    metadata_offsets: dict[int, tuple[int, str]] = {}
    for opcode, start, body, end in records[1:]:
        _check(opcode in DATA_SECTION_OPCODES, f"opcode {opcode:#x} not allowed in data section")
        c = _Cursor(data, body, end)
        if opcode == SCHEMA:
            schema = _parse_schema(c)
            out.schemas[schema["id"]] = schema
        elif opcode == CHANNEL:
            channel = _parse_channel(c)
            out.channels[channel["id"]] = channel
        elif opcode == MESSAGE:
            out.messages.append(_parse_message(c))
        elif opcode == CHUNK:
            chunks[start] = _read_chunk(c, out, end - start)
        elif opcode == MESSAGE_INDEX:
            channel_id = c.u16()
            entries_end = c.sized_end()
            entries = []
            while c.pos < entries_end:
                entries.append((c.u64(), c.u64()))
            message_indexes[start] = (channel_id, entries)
        elif opcode == ATTACHMENT:
            attachment = {"log_time": c.u64(), "create_time": c.u64(), "name": c.string(),
                          "media_type": c.string()}
            attachment["data"] = c.take(c.u64())
            crc_covered = data[body:c.pos]
            crc = c.u32()
            _check(crc == 0 or crc == zlib.crc32(crc_covered),
                   f"attachment {attachment['name']!r}: CRC mismatch")
            out.attachments.append(attachment)
            attachment_offsets[start] = end - start
        elif opcode == METADATA:
            name = c.string()
            out.metadata.append((name, c.str_map()))
            metadata_offsets[start] = (end - start, name)
        elif opcode == DATA_END:
            crc = c.u32()
            _check(crc == 0 or crc == zlib.crc32(data[:start]), "data section CRC mismatch")

    if summary_start:
        _read_summary(data, out, summary_start, summary_offset_start, footer_start, summary_crc,
                      chunks, message_indexes, attachment_offsets, metadata_offsets)
    return out


def _read_chunk(c: _Cursor, out: McapContents, record_length: int) -> dict:
    start_time, end_time = c.u64(), c.u64()
    uncompressed_size, uncompressed_crc = c.u64(), c.u32()
    compression = c.string()
    payload = c.take(c.u64())
    raw = _decompress(compression, payload, uncompressed_size)
    _check(len(raw) == uncompressed_size, "chunk uncompressed_size mismatch")
    _check(uncompressed_crc == 0 or zlib.crc32(raw) == uncompressed_crc, "chunk CRC mismatch")
    messages_at: dict[int, dict] = {}
    for opcode, start, body, end in _records(raw, 0, len(raw)):
        inner = _Cursor(raw, body, end)
        if opcode == SCHEMA:
            schema = _parse_schema(inner)
            out.schemas[schema["id"]] = schema
        elif opcode == CHANNEL:
            channel = _parse_channel(inner)
            out.channels[channel["id"]] = channel
        elif opcode == MESSAGE:
            message = _parse_message(inner)
            _check(message["channel_id"] in out.channels,
                   f"message on channel {message['channel_id']} before its Channel record")
            out.messages.append(message)
            messages_at[start] = message
        else:
            raise McapFormatError(f"opcode {opcode:#x} not allowed inside a chunk")
    times = [m["log_time"] for m in messages_at.values()]
    if times:
        _check(min(times) == start_time and max(times) == end_time, "chunk time range wrong")
    return {"length": record_length, "compression": compression, "compressed": len(payload),
            "uncompressed": uncompressed_size, "start": start_time, "end": end_time,
            "messages_at": messages_at}


def _read_summary(data, out, summary_start, summary_offset_start, footer_start, summary_crc,
                  chunks, message_indexes, attachment_offsets, metadata_offsets) -> None:
    summary_end = summary_offset_start or footer_start
    crc_end = footer_start + 9 + 16
    _check(summary_crc == 0 or zlib.crc32(data[summary_start:crc_end]) == summary_crc,
           "summary CRC mismatch")
    groups: list[tuple[int, int, int]] = []  # (opcode, start, length)
    chunk_indexes = []
    for opcode, start, body, end in _records(data, summary_start, summary_end):
        _check(opcode in SUMMARY_OPCODES, f"opcode {opcode:#x} not allowed in summary section")
        if groups and groups[-1][0] == opcode:
            groups[-1] = (opcode, groups[-1][1], end - groups[-1][1])
        else:
            _check(all(g[0] != opcode for g in groups), f"summary opcode {opcode:#x} not grouped")
            groups.append((opcode, start, end - start))
        c = _Cursor(data, body, end)
        if opcode == SCHEMA:
            schema = _parse_schema(c)
            _check(out.schemas.get(schema["id"]) == schema, "summary Schema differs from data")
        elif opcode == CHANNEL:
            channel = _parse_channel(c)
            _check(out.channels.get(channel["id"]) == channel, "summary Channel differs from data")
        elif opcode == CHUNK_INDEX:
            index = {"start": c.u64(), "end": c.u64(), "offset": c.u64(), "length": c.u64()}
            offsets_end = c.sized_end()
            index["message_index_offsets"] = {}
            while c.pos < offsets_end:
                channel_id = c.u16()
                index["message_index_offsets"][channel_id] = c.u64()
            index["message_index_length"] = c.u64()
            index["compression"] = c.string()
            index["compressed"], index["uncompressed"] = c.u64(), c.u64()
            chunk_indexes.append(index)
        elif opcode == ATTACHMENT_INDEX:
            offset, length = c.u64(), c.u64()
            _check(attachment_offsets.get(offset) == length, "attachment index points nowhere")
        elif opcode == METADATA_INDEX:
            offset, length, name = c.u64(), c.u64(), c.string()
            _check(metadata_offsets.get(offset) == (length, name), "metadata index points nowhere")
        elif opcode == STATISTICS:
            stats = {"message_count": c.u64(), "schema_count": c.u16(), "channel_count": c.u32(),
                     "attachment_count": c.u32(), "metadata_count": c.u32(),
                     "chunk_count": c.u32(), "message_start_time": c.u64(),
                     "message_end_time": c.u64()}
            counts_end = c.sized_end()
            counts = {}
            while c.pos < counts_end:
                channel_id = c.u16()
                counts[channel_id] = c.u64()
            stats["channel_message_counts"] = counts
            out.statistics = stats

    _check_chunk_indexes(chunk_indexes, chunks, message_indexes)
    if out.statistics is not None:
        _check_statistics(out, chunks)
    if summary_offset_start:
        offsets = []
        for opcode, start, body, end in _records(data, summary_offset_start, footer_start):
            _check(opcode == SUMMARY_OFFSET, "non-Summary-Offset record in the offset section")
            c = _Cursor(data, body, end)
            offsets.append((c.u8(), c.u64(), c.u64()))
        nonempty = [g for g in offsets if g[2] > 0]
        _check(nonempty == groups, f"summary offsets {offsets} do not match groups {groups}")


def _check_chunk_indexes(chunk_indexes, chunks, message_indexes) -> None:
    _check(sorted(i["offset"] for i in chunk_indexes) == sorted(chunks),
           "chunk indexes do not cover exactly the chunks")
    for index in chunk_indexes:
        chunk = chunks[index["offset"]]
        _check(index["length"] == chunk["length"], "chunk index length wrong")
        for key in ("start", "end", "compression", "compressed", "uncompressed"):
            _check(index[key] == chunk[key], f"chunk index {key} wrong")
        indexed = 0
        for channel_id, offset in index["message_index_offsets"].items():
            _check(offset in message_indexes, "message index offset points nowhere")
            index_channel, entries = message_indexes[offset]
            _check(index_channel == channel_id, "message index for the wrong channel")
            for log_time, message_offset in entries:
                message = chunk["messages_at"].get(message_offset)
                _check(message is not None and message["channel_id"] == channel_id
                       and message["log_time"] == log_time, "message index entry wrong")
            indexed += len(entries)
        _check(indexed == len(chunk["messages_at"]), "message indexes miss messages")


def _check_statistics(out: McapContents, chunks) -> None:
    stats = out.statistics
    counts: dict[int, int] = {}
    for message in out.messages:
        counts[message["channel_id"]] = counts.get(message["channel_id"], 0) + 1
    times = [m["log_time"] for m in out.messages]
    expected = {"message_count": len(out.messages), "schema_count": len(out.schemas),
                "channel_count": len(out.channels), "attachment_count": len(out.attachments),
                "metadata_count": len(out.metadata), "chunk_count": len(chunks),
                "message_start_time": min(times, default=0),
                "message_end_time": max(times, default=0)}
    for key, value in expected.items():
        _check(stats[key] == value, f"statistics {key} = {stats[key]}, file has {value}")
    _check(stats["channel_message_counts"] == counts, "statistics channel_message_counts wrong")
