"""One MCAP log file being written: :class:`FileSpec` (everything the file needs, plain
data that pickles to a writer process), :func:`format_rows` (a chunk of rows to each step's
JSON messages) and :class:`McapFile`, which writes the opening records, the messages, the
``run_status`` record and the summary through mcap-python's ``Writer``, its messages either
through ``Writer.add_message`` or through :class:`_MessageAppender` (the same bytes at a
seventh of the cost). The same code runs in the simulation's process (synchronous mode) and
in the writer process (:mod:`runner.log.writer_process`).
"""

from __future__ import annotations

import os
import struct
import sys
import tempfile
from array import array
from dataclasses import dataclass
from importlib.metadata import version as _package_version

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from runner.log.encoding import (
    DIAGRAM_ATTACHMENT,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    START_NS,
    json_number,
)


@dataclass(frozen=True, eq=False)
class FileSpec:
    """Everything needed to write one log file; plain data, so it pickles to a spawned process."""

    part_path: str
    path: str  # where the finalized file goes
    library: str
    schemas: list[tuple[str, str, bytes]]  # (topic, schema name, schema JSON) per channel
    run: dict[str, str]
    diagram: bytes
    finite_fmt: bytes
    text_fmt: bytes
    columns: np.ndarray | None  # row columns in message order; None when that is every column
    chunk_bytes: int


_MESSAGE_RECORD = struct.Struct("<BQHIQQ")
"""A Message record up to its data: opcode, record length, channel_id, sequence, log_time,
publish_time (MCAP spec; the layout ``mcap.records.Message.write`` produces)."""
_MESSAGE_FIXED = _MESSAGE_RECORD.size - 9  # record length = this + len(data)


class _PackedMessageIndex(MessageIndex):
    """A MessageIndex keeping its entries flat (log_time, offset, log_time, offset, ...),
    written as one block; the record bytes are those of ``MessageIndex.write``."""

    def write(self, stream) -> None:
        entries = array("Q", self.records)
        if sys.byteorder == "big":
            entries.byteswap()
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(entries) * 8)
        stream.write(entries.tobytes())
        stream.finish_record()


class _MessageAppender:
    """``Writer.add_message(cid, t, data, t, seq)`` for many messages, giving the same bytes.

    ``add_message`` costs about 3.5 us per message in mcap-python (a Message dataclass,
    five ``struct.pack`` calls and two seeks per record, two more calls per message index
    entry). This packs each record with one ``struct.pack`` straight into the chunk the
    writer is building and keeps the message indexes, the chunk's time range and the
    statistics exactly as ``add_message`` would, closing a chunk after the same message
    (the first that takes it past ``chunk_size``) through the writer's own chunk
    finalization. It relies on private attributes of mcap-python's Writer, so
    :meth:`attach` accepts only the versions checked byte for byte against
    ``add_message`` (tests/log/test_log_background.py) and returns None otherwise. A file is
    written either through this or through ``add_message``, never both.
    """

    VERSIONS = ("1.6.",)

    def __init__(self, writer: Writer):
        self._chunk_builder = writer._Writer__chunk_builder
        self.open_messages = lambda: self._chunk_builder.num_messages
        self._statistics = writer._Writer__statistics
        self._chunk_size = writer._Writer__chunk_size
        self._finalize_chunk = writer._Writer__finalize_chunk

    @classmethod
    def attach(cls, writer: Writer) -> _MessageAppender | None:
        if not _package_version("mcap").startswith(cls.VERSIONS):
            return None
        try:
            return cls(writer)
        except AttributeError:
            return None

    def add(self, channel_ids: list[int], times: list[int], seqs: list[int], steps) -> None:
        """Per step ``i``: one message per channel, data ``steps[i][j]`` on ``channel_ids[j]``."""
        builder = self._chunk_builder
        indexes = builder.message_indices
        limit = self._chunk_size
        pack = _MESSAGE_RECORD.pack
        opcode = Opcode.MESSAGE
        header = _MESSAGE_RECORD.size
        fixed = _MESSAGE_FIXED
        n_channels = len(channel_ids)
        parts: list[bytes] = []
        append = parts.append
        offset = builder.count
        in_segment = 0  # messages in ``parts``, not yet handed to the chunk builder
        lo = hi = 0
        entries = self._entries(channel_ids)
        for t, seq, datas in zip(times, seqs, steps):
            if in_segment:
                lo, hi = min(lo, t), max(hi, t)
            else:
                lo = hi = t
            if entries is not None and offset + sum(map(len, datas)) + header * n_channels <= limit:
                # The whole step fits in the chunk: no message of it can close the chunk.
                for cid, data, entry in zip(channel_ids, datas, entries):
                    entry += (t, offset)
                    size = len(data)
                    append(pack(opcode, fixed + size, cid, seq, t, t))
                    append(data)
                    offset += header + size
                in_segment += n_channels
                continue
            for cid, data in zip(channel_ids, datas):
                index = indexes.get(cid)
                if index is None:
                    index = indexes[cid] = _PackedMessageIndex(channel_id=cid, records=[])
                index.records += (t, offset)
                size = len(data)
                append(pack(opcode, fixed + size, cid, seq, t, t))
                append(data)
                offset += header + size
                in_segment += 1
                if offset > limit:
                    self._hand_over(parts, in_segment, lo, hi)
                    self._finalize_chunk()
                    offset = builder.count
                    in_segment = 0
                    lo = hi = t
            entries = self._entries(channel_ids)
        self._hand_over(parts, in_segment, lo, hi)
        if times:
            stats = self._statistics
            first, last = min(times), max(times)
            stats.message_start_time = (first if stats.message_count == 0
                                        else min(first, stats.message_start_time))
            stats.message_end_time = max(last, stats.message_end_time)
            for cid in channel_ids:
                stats.channel_message_counts[cid] += len(times)
            stats.message_count += len(times) * n_channels

    def _entries(self, channel_ids: list[int]) -> list[list[int]] | None:
        """Per channel, the index entries of the open chunk; None until every channel has some."""
        indexes = self._chunk_builder.message_indices
        if len(indexes) < len(channel_ids):
            return None
        return [indexes[cid].records for cid in channel_ids]

    def _hand_over(self, parts: list[bytes], count: int, lo: int, hi: int) -> None:
        if not count:
            return
        builder = self._chunk_builder
        builder.record_writer.write(b"".join(parts))
        parts.clear()
        builder.message_start_time = (lo if builder.num_messages == 0
                                      else min(lo, builder.message_start_time))
        builder.message_end_time = max(hi, builder.message_end_time)
        builder.num_messages += count


def part_file_beside(path: str) -> str:
    """A new, empty ``<path>.<random>.part`` in ``path``'s folder, a name no other writer uses."""
    fd, part = tempfile.mkstemp(dir=os.path.dirname(path) or ".", prefix=os.path.basename(path) + ".",
                                suffix=".part")
    os.close(fd)
    return part


def format_rows(spec: FileSpec, rows: np.ndarray) -> list[bytes]:
    """Each full row's messages: their JSON payloads in channel order, joined by newlines."""
    if spec.columns is not None:
        rows = rows[:, spec.columns]
    finite = np.isfinite(rows).all(axis=1).tolist()
    finite_fmt, text_fmt = spec.finite_fmt, spec.text_fmt
    return [finite_fmt % tuple(row) if ok else text_fmt % tuple(map(json_number, row))
            for ok, row in zip(finite, rows.tolist())]


class McapFile:
    """One log file being written: formats buffered rows into messages, finalizes.

    The same code runs in the simulation's process (synchronous mode) and in the writer
    process. ``fast`` writes messages through :class:`_MessageAppender` where the installed
    mcap supports it, else through ``Writer.add_message``; the bytes are the same.
    """

    def __init__(self, spec: FileSpec, file=None, *, fast: bool):
        self._spec = spec
        self._file = open(spec.part_path, "wb") if file is None else file
        try:
            self._writer = Writer(self._file, chunk_size=spec.chunk_bytes,
                                  compression=CompressionType.LZ4)
            self._writer.start(library=spec.library)
            self._channel_ids = []
            for topic, name, schema in spec.schemas:
                schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, schema)
                self._channel_ids.append(
                    self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id))
            self._writer.add_metadata("run", spec.run)
            self._writer.add_attachment(0, 0, DIAGRAM_ATTACHMENT, "application/json", spec.diagram)
            self._appender = _MessageAppender.attach(self._writer) if fast else None
            self._messages = 0
        except BaseException:
            self._file.close()
            raise

    def write_rows(self, times: np.ndarray, seqs: np.ndarray, rows: np.ndarray) -> None:
        """Steps with times ``times`` (s), sequence numbers ``seqs`` and full rows ``rows``."""
        self.write_texts(times, seqs, format_rows(self._spec, rows))

    def write_texts(self, times: np.ndarray, seqs: np.ndarray, texts: list[bytes]) -> None:
        """Steps already formatted by :func:`format_rows`."""
        if len(times) == 0:
            return
        log_times = (np.rint(times * 1e9).astype(np.int64) + START_NS).tolist()
        seq_list = seqs.tolist()
        self._messages += len(seq_list) * len(self._channel_ids)
        if self._appender is not None:
            self._appender.add(self._channel_ids, log_times, seq_list,
                               (text.split(b"\n") for text in texts))
            return
        channel_ids = self._channel_ids
        add_message = self._writer.add_message
        for text, log_time, seq in zip(texts, log_times, seq_list):
            for channel_id, data in zip(channel_ids, text.split(b"\n")):
                add_message(channel_id, log_time, data, log_time, seq)

    def durable_steps(self) -> int | None:
        """Steps whose messages are all in chunks handed to the operating system (they outlive
        this process), after flushing; None where the mcap version does not tell."""
        if self._appender is None or not self._channel_ids:
            return None
        self._file.flush()
        return (self._messages - self._appender.open_messages()) // len(self._channel_ids)

    def finish(self, status: str, message: str, steps: int) -> None:
        """Write the ``run_status`` record and the summary, close the file."""
        try:
            self._writer.add_metadata(
                "run_status", {"status": status, "message": message, "steps": str(steps)})
            self._writer.finish()
        finally:
            self._file.close()

    def close_file(self) -> None:
        self._file.close()
