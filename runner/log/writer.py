"""MCAP run logs: one channel per block, one JSON message per step, readable by Foxglove.

File layout
-----------
Every logged block gets one channel, topic ``"/<block id>"``, message encoding ``"json"``
and a ``"jsonschema"`` schema: an object with one property per output port, a number for
a width-1 port and an array of exactly ``width`` numbers otherwise. This is the form
Foxglove plots directly (message path ``/plant.theta`` or ``/plant.state[2]``).

Each step ``k`` at time ``t`` gives one message per channel with ``sequence = k`` and
``log_time = publish_time = START_NS + round(t * 1e9)`` nanoseconds. ``START_NS`` is 0:
log time is simulation time, not wall-clock time, so a file does not depend on when it
was written. :func:`read_log` rebuilds ``t`` from ``log_time`` (1 ns resolution).

Non-finite values
-----------------
JSON has no NaN or infinity. A NaN, +inf or -inf value is written as the JSON *string*
``"NaN"``, ``"Infinity"`` or ``"-Infinity"``; :func:`read_log` turns them back into
floats. Finite values are written with ``repr``, the shortest text that reads back as the
same float64, so a read-back array equals the logged one exactly. The schema declares
each value ``"type": "number"`` and states the three string tokens in its
``description``: Foxglove's JSON-schema parser accepts only a single type name per
property (a type list such as ``["number", "string"]`` makes it reject the whole
channel), and its plots simply leave a gap where a value is a string.

Records besides the messages
----------------------------
- metadata ``"run"`` (written first): the caller's ``metadata`` strings plus
  ``diagram_name``, ``diagram_sha256`` (SHA-256 of the UTF-8 diagram text), and the
  ``python``, ``numpy`` and ``mcap`` versions;
- attachment ``"diagram.json"`` (``application/json``): the diagram text, with
  ``log_time = create_time = 0``;
- metadata ``"run_status"`` (written by :meth:`McapLog.close`): ``status`` (``"ok"``,
  ``"error"`` or ``"interrupted"``), ``message`` and ``steps``.

Nothing in a file depends on the wall clock, so identical inputs give identical bytes.

Robustness and speed
--------------------
The file is written to ``<path>.part`` and renamed to ``<path>`` only once finalized, so a
killed process never leaves a truncated file under the final name. A run that stops on
an error or Ctrl-C still closes into a complete MCAP (summary and indexes) holding every
step appended before the stop.

Rows are buffered in a preallocated ``(chunk_steps, row_width)`` array and formatted a
chunk at a time: one ``%``-format per step yields every channel's message of that step.
Chunks are lz4-compressed (measured, 10 blocks of 2.8 values: uncompressed 22.8 MB,
lz4 14.8 MB, zstd 10.0 MB for about the same speed).

Formatting and writing cost several times the simulation's own step (the flagship's 14
messages of 19 values: about 10 us of ``repr`` and 6 us of records per step, against
3-9 us for its compiled step), so by default a run that fills its first buffer hands
every full buffer to a writer process (``McapLog(background=...)``):
:meth:`McapLog.append` then only copies the row, and the writer formats and writes on
the other core. The writer ignores SIGINT (a terminal's Ctrl-C reaches the whole process
group, and the writer is started with SIGINT blocked until it ignores it); the
simulation's process turns the Ctrl-C into ``close("interrupted")``, and the writer
finishes the file. A writer that dies or does not answer for ``_WRITER_TIMEOUT`` seconds
makes :meth:`McapLog.append` or :meth:`McapLog.close` raise :class:`LogWriterError`
(naming the process, its exit code and the ``.part`` left behind); every wait for its
answers is bounded and the process is always reaped.

The writer process writes message records through :class:`_MessageAppender` (one
``struct.pack`` per record into the mcap Writer's chunk, 0.5 us per message against
3.5 us for ``Writer.add_message``); the synchronous mode, used for runs shorter than one
buffer, calls ``Writer.add_message`` itself, and the tests check that both write the
same bytes. Measured on 2 shared cores (bench/log_throughput.py, 20001 steps; wall-clock
block-messages per second, construction to close): flagship channels 660k with the
writer process, 164k synchronous; 10 channels of width 1, 2, 6: 750k, 476k, 236k
(synchronous 236k, 211k, 142k). The simulation's process pays 1-3 us per step.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import signal
import struct
import sys
import threading
import time
import weakref
from array import array
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from importlib.metadata import version as _package_version

import numpy as np
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

START_NS = 0
"""log_time (ns) of simulation time t = 0: log time is simulation time."""

_NONFINITE_TOKENS = {"nan": b'"NaN"', "inf": b'"Infinity"', "-inf": b'"-Infinity"'}
_SCHEMA_ENCODING = "jsonschema"
_MESSAGE_ENCODING = "json"
_DIAGRAM_ATTACHMENT = "diagram.json"
_VALUE_DESCRIPTION = 'float64; NaN, +inf and -inf are the strings "NaN", "Infinity", "-Infinity"'
_ADDED_KEYS = ("diagram_name", "diagram_sha256", "python", "numpy", "mcap")
_CHUNK_BYTES = 1024 * 1024
"""MCAP chunk size (uncompressed bytes): the mcap Writer's default, stated so tests can shrink it."""


@dataclass(frozen=True)
class ChannelSpec:
    """One block's channel.

    Parameters
    ----------
    topic : str
        ``"/<block id>"``.
    fields : list of (str, int, int)
        ``(port name, width, column offset in the row)`` per logged output port.
    """

    topic: str
    fields: list[tuple[str, int, int]]


def _json_number(x: float) -> bytes:
    text = repr(x)
    return _NONFINITE_TOKENS.get(text) or text.encode()


def _channel_schema(spec: ChannelSpec) -> dict:
    properties = {}
    for name, width, _ in spec.fields:
        if width == 1:
            properties[name] = {"type": "number", "description": _VALUE_DESCRIPTION}
        else:
            properties[name] = {
                "type": "array",
                "items": {"type": "number", "description": _VALUE_DESCRIPTION},
                "minItems": width,
                "maxItems": width,
            }
    return {
        "title": spec.topic,
        "description": f"outputs of block {spec.topic[1:]!r}, one message per step",
        "type": "object",
        "properties": properties,
        "required": [name for name, _, _ in spec.fields],
        "additionalProperties": False,
    }


def _message_template(spec: ChannelSpec, placeholder: str) -> tuple[str, list[int]]:
    """A %-format of one channel's message and the row columns its placeholders take.

    Keys are ``json.dumps`` output, hence ASCII and free of raw newlines.
    """
    parts, columns = [], []
    for name, width, offset in spec.fields:
        key = json.dumps(name).replace("%", "%%")
        if width == 1:
            parts.append(f"{key}:{placeholder}")
        else:
            parts.append(f"{key}:[{','.join([placeholder] * width)}]")
        columns.extend(range(offset, offset + width))
    return "{" + ",".join(parts) + "}", columns


@contextmanager
def _sigint_deferred():
    """Hold a Ctrl-C until the block is done, then deliver it.

    A KeyboardInterrupt in the middle of ``Writer.add_message`` or ``finish`` leaves a
    half-written record inside the chunk being built and the file could no longer be
    finalized; one in the middle of a send to the writer process leaves half a message
    in the pipe. Deferring it keeps every interrupt at a step boundary.
    """
    previous = signal.getsignal(signal.SIGINT)
    # Handlers can only be set from the main thread, and one installed outside Python
    # (getsignal gives None) could not be restored.
    if previous is None or threading.current_thread() is not threading.main_thread():
        yield
        return
    frames = []
    signal.signal(signal.SIGINT, lambda signum, frame: frames.append(frame))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if frames:
            if callable(previous):
                previous(signal.SIGINT, frames[0])
            elif previous == signal.SIG_DFL:
                signal.raise_signal(signal.SIGINT)


@contextmanager
def _sigint_blocked():
    """Block SIGINT in this thread while the writer process starts.

    The new process inherits the mask (through fork and through exec), so a Ctrl-C cannot
    reach it before it has set SIGINT to ignored; ours stays pending and is delivered
    when the mask is restored.
    """
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class LogWriterError(RuntimeError):
    """The writer process of a log failed, died or stopped answering; the log is incomplete."""


@dataclass(frozen=True, eq=False)
class _FileSpec:
    """Everything needed to write one log file; plain data, so it pickles to a spawned process."""

    part_path: str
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
    ``add_message`` (tests/test_log_background.py) and returns None otherwise. A file is
    written either through this or through ``add_message``, never both.
    """

    VERSIONS = ("1.6.",)

    def __init__(self, writer: Writer):
        self._chunk_builder = writer._Writer__chunk_builder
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


def format_rows(spec: _FileSpec, rows: np.ndarray) -> list[bytes]:
    """Each full row's messages: their JSON payloads in channel order, joined by newlines."""
    if spec.columns is not None:
        rows = rows[:, spec.columns]
    finite = np.isfinite(rows).all(axis=1).tolist()
    finite_fmt, text_fmt = spec.finite_fmt, spec.text_fmt
    return [finite_fmt % tuple(row) if ok else text_fmt % tuple(map(_json_number, row))
            for ok, row in zip(finite, rows.tolist())]


class _McapFile:
    """One log file being written: formats buffered rows into messages, finalizes.

    The same code runs in the simulation's process (synchronous mode) and in the writer
    process. ``fast`` writes messages through :class:`_MessageAppender` where the installed
    mcap supports it, else through ``Writer.add_message``; the bytes are the same.
    """

    def __init__(self, spec: _FileSpec, file=None, *, fast: bool):
        self._spec = spec
        self._file = open(spec.part_path, "wb") if file is None else file
        try:
            self._writer = Writer(self._file, chunk_size=spec.chunk_bytes,
                                  compression=CompressionType.LZ4)
            self._writer.start(library=spec.library)
            self._channel_ids = []
            for topic, name, schema in spec.schemas:
                schema_id = self._writer.register_schema(name, _SCHEMA_ENCODING, schema)
                self._channel_ids.append(
                    self._writer.register_channel(topic, _MESSAGE_ENCODING, schema_id))
            self._writer.add_metadata("run", spec.run)
            self._writer.add_attachment(0, 0, _DIAGRAM_ATTACHMENT, "application/json", spec.diagram)
            self._appender = _MessageAppender.attach(self._writer) if fast else None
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
        if self._appender is not None:
            self._appender.add(self._channel_ids, log_times, seq_list,
                               (text.split(b"\n") for text in texts))
            return
        channel_ids = self._channel_ids
        add_message = self._writer.add_message
        for text, log_time, seq in zip(texts, log_times, seq_list):
            for channel_id, data in zip(channel_ids, text.split(b"\n")):
                add_message(channel_id, log_time, data, log_time, seq)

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


_WRITER_TIMEOUT = 60.0
"""Seconds the simulation waits for the writer process to answer before giving up on it."""
_MAX_PENDING_BYTES = 8 * 2 ** 20
"""Rows held for the writer process beyond which :meth:`McapLog.append` waits for it: enough
to ride out a spawned writer's start, small enough that close() (after a Ctrl-C, say)
drains it in about a second."""
_POLL_STEPS = 64
"""Steps between looks at the writer process's answers while chunks wait for it."""
_BACKGROUND_MIN_CHUNK = 500
"""Smallest ``chunk_steps`` for which the default mode hands chunks to a writer process."""


_START_METHODS = ("fork", "spawn")
"""Start methods under which the writer process is out of reach of Ctrl-C from its start
(a forkserver child gets the server's signal mask and handlers, not ours)."""


def _default_start_method() -> str:
    import multiprocessing

    # fork starts in milliseconds and needs no importable __main__; it is unsafe on macOS.
    if sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods():
        return "fork"
    return "spawn"


def _writer_main(conn, spec: _FileSpec, inherited) -> None:
    """The writer process: rows in from ``conn``, the MCAP file out.

    Messages in: ``("rows", times, seqs, rows)`` or ``("texts", times, seqs, texts)``
    (rows the simulation's process formatted itself), then one ``("finish", status, message,
    steps)``. Out: ``("ready",)`` once the file is started, ``("ack",)`` per rows message,
    ``("done",)`` after finishing, or ``("error", text)``. If the simulation's process
    goes away without finishing, the file stays a ``.part``, as a killed synchronous run
    leaves it.
    """
    import multiprocessing
    from multiprocessing.connection import wait

    # Ctrl-C in a terminal reaches the whole process group; the simulation's process
    # decides what it means and finishes the file through the "finish" message.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if inherited is not None:
        # A forked child holds a copy of the parent's end: closed, so the parent's exit
        # shows here as end of file.
        inherited.close()
    parent = multiprocessing.parent_process()
    watched = [conn] if parent is None else [conn, parent.sentinel]
    out = None
    try:
        out = _McapFile(spec, fast=True)
        conn.send(("ready",))
        while True:
            if conn not in wait(watched):
                return
            try:
                message = conn.recv()
            except EOFError:
                return
            if message[0] == "rows":
                out.write_rows(*message[1:])
                conn.send(("ack",))
            elif message[0] == "texts":
                out.write_texts(*message[1:])
                conn.send(("ack",))
            else:
                done, out = out, None
                done.finish(*message[1:])
                conn.send(("done",))
                return
    except Exception as exc:
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except OSError:
            pass
    finally:
        if out is not None:
            out.close_file()
        conn.close()


class _WriterProcess:
    """The simulation's side of a writer process: the pipe, the rows not yet sent.

    At most one rows message is in flight: the next is sent when the previous one is
    acknowledged, so the process is always reading when a send starts and the pipe never
    holds more than one chunk. Rows the process has not taken yet wait in ``pending``
    (up to ``_MAX_PENDING_BYTES``; beyond that :meth:`submit` waits). Every wait is for
    the pipe or the process's exit, at most ``_WRITER_TIMEOUT`` without an answer.

    The work is shared by load: a chunk submitted while the process is still busy
    with an earlier one is formatted here (:func:`format_rows`, about half of the
    writing), so a fast simulation that would wait for the writer formats instead,
    and a slow one, whose writer keeps up, hands over its rows unformatted.
    """

    def __init__(self, spec: _FileSpec, path: str, start_method: str):
        import multiprocessing

        ctx = multiprocessing.get_context(start_method)
        self._path = path
        self._part_path = spec.part_path
        self._conn, child_conn = ctx.Pipe()
        inherited = self._conn if start_method == "fork" else None
        if start_method == "spawn":
            from multiprocessing import resource_tracker

            # A spawned process needs the resource tracker, and starting that unblocks
            # SIGINT in this thread: started first, it cannot undo the block below.
            resource_tracker.ensure_running()
        self._process = ctx.Process(target=_writer_main, args=(child_conn, spec, inherited),
                                    name=f"McapLog writer ({os.path.basename(path)})", daemon=True)
        try:
            with _sigint_blocked():
                self._process.start()
        except BaseException:
            self._conn.close()
            raise
        finally:
            child_conn.close()
        self.pid = self._process.pid
        self._spec = spec
        self._ready = False
        self._busy = False
        self._done = False
        self._pending: deque = deque()
        self._pending_bytes = 0

    def submit(self, times: np.ndarray, seqs: np.ndarray, rows: np.ndarray) -> None:
        """Queue a chunk (the arrays are taken, not copied) and send what the process can take."""
        self._receive(0.0)
        if self._busy or self._pending:
            texts = format_rows(self._spec, rows)
            item = ("texts", times, seqs, texts), times.nbytes + seqs.nbytes + sum(map(len, texts))
        else:
            item = ("rows", times, seqs, rows), times.nbytes + seqs.nbytes + rows.nbytes
        self._pending.append(item)
        self._pending_bytes += item[1]
        self._advance(lambda: self._pending_bytes <= _MAX_PENDING_BYTES)

    def answered_while_chunks_wait(self) -> bool:
        return bool(self._pending) and self._conn.poll(0)

    def poll(self) -> None:
        """Take the answers and hand the next waiting chunk over now, rather than at the
        next full buffer, so the process does not sit idle."""
        self._advance(lambda: True)

    def finish(self, status: str, message: str, steps: int) -> None:
        """Send every chunk and the finish message, wait until the file is closed, join."""
        self._advance(lambda: not self._pending and not self._busy)
        self._send(("finish", status, message, steps))
        self._busy = True
        self._advance(lambda: self._done)
        self._process.join(_WRITER_TIMEOUT)
        if self._process.exitcode is None:
            raise self._fail(f"did not exit within {_WRITER_TIMEOUT:g} s of closing the log")
        self._conn.close()

    def abandon(self) -> None:
        """Stop the process without finishing the file (it stays a ``.part``) and reap it."""
        self._conn.close()
        self._process.join(1.0)
        if self._process.exitcode is None:
            self._process.kill()
            self._process.join()

    def _advance(self, done) -> None:
        self._receive(0.0)
        deadline = time.monotonic() + _WRITER_TIMEOUT
        while True:
            if self._ready and not self._busy and self._pending:
                message, size = self._pending.popleft()
                self._pending_bytes -= size
                self._send(message)
                self._busy = True
            if done():
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise self._fail(f"did not answer within {_WRITER_TIMEOUT:g} s")
            if self._receive(remaining):
                deadline = time.monotonic() + _WRITER_TIMEOUT

    def _receive(self, timeout: float) -> bool:
        """Take every answer that has arrived, waiting up to ``timeout`` for the first."""
        from multiprocessing.connection import wait

        if not wait([self._conn, self._process.sentinel], timeout):
            return False
        received = False
        while self._conn.poll(0):
            try:
                kind, *rest = self._conn.recv()
            except (EOFError, OSError):
                break
            received = True
            if kind == "ready":
                self._ready = True
            elif kind == "ack":
                self._busy = False
            elif kind == "done":
                self._busy, self._done = False, True
            else:
                raise self._fail(f"failed: {rest[0]}")
        if not received:
            raise self._fail("died")
        return True

    def _send(self, item: tuple) -> None:
        try:
            self._conn.send(item)
        except OSError:
            raise self._fail("died") from None

    def _fail(self, what: str) -> LogWriterError:
        """Stop and reap the process; the error to raise, naming it, its exit code and the file."""
        self._conn.close()
        self._process.join(1.0)
        if self._process.exitcode is None:
            self._process.kill()
            self._process.join()
        return LogWriterError(
            f"MCAP log writer process {self.pid} for {self._path} {what} (exit code "
            f"{self._process.exitcode}); the log is incomplete, left as {self._part_path}")


class McapLog:
    """Write one run's log; see the module docstring for the file layout.

    Parameters
    ----------
    path : str or os.PathLike
        Final file name; the file is written as ``<path>.part`` and renamed on close.
        Missing parent directories are created.
    channels : list of ChannelSpec
        One per logged block; topics must be distinct.
    row_width : int
        Length of the row vector passed to :meth:`append`.
    diagram_text : str
        The diagram JSON, stored as the ``diagram.json`` attachment.
    diagram_name : str
        The diagram's name, stored in the ``run`` metadata.
    metadata : dict of str to str
        Run description (Ts, t_final, seed, ...) for the ``run`` metadata record.
    chunk_steps : int
        Steps buffered before they are formatted and written, or handed to the writer
        process.
    background : bool or None
        ``True``: a writer process formats and writes the file from the start;
        ``False``: this process does (synchronous); ``None`` (default): synchronous until
        the first ``chunk_steps`` buffer is full, then a writer process if
        ``chunk_steps >= 500`` and this process may have children (not a daemonic
        multiprocessing worker). A run shorter than one buffer never starts a process.
    start_method : str or None
        multiprocessing start method of the writer process, ``"fork"`` or ``"spawn"``;
        default ``"fork"`` on Linux, ``"spawn"`` elsewhere (spawn re-imports the main
        module of the program, which must then guard its top-level code with
        ``if __name__ == "__main__"``, and starts multiprocessing's resource tracker).

    Used as a context manager, leaving the block closes the log with status ``"ok"``,
    ``"interrupted"`` (KeyboardInterrupt) or ``"error"`` and the exception text.
    A failing writer process raises :class:`LogWriterError` from :meth:`append` or
    :meth:`close`; the log is then given up (its ``.part`` stays).
    """

    def __init__(self, path: str | os.PathLike, *, channels: list[ChannelSpec], row_width: int,
                 diagram_text: str, diagram_name: str, metadata: dict[str, str],
                 chunk_steps: int = 1000, background: bool | None = None,
                 start_method: str | None = None):
        self.path = os.fspath(path)
        self.part_path = self.path + ".part"
        row_width = int(row_width)
        if row_width < 0:
            raise ValueError(f"row_width must be >= 0, got {row_width}")
        if chunk_steps < 1:
            raise ValueError(f"chunk_steps must be >= 1, got {chunk_steps}")
        if background not in (None, True, False):
            raise ValueError(f"background must be True, False or None, got {background!r}")
        if start_method is not None:
            import multiprocessing

            methods = [m for m in _START_METHODS if m in multiprocessing.get_all_start_methods()]
            if start_method not in methods:
                raise ValueError(f"start_method must be one of {methods}, got {start_method!r}")
        self._check_channels(channels, row_width)
        for key, value in metadata.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"metadata must map str to str, got {key!r}: {value!r}")
        clash = sorted(set(metadata) & set(_ADDED_KEYS))
        if clash:
            raise ValueError(f"metadata keys {clash} are written by the log itself")

        self.row_width = row_width
        self.chunk_steps = int(chunk_steps)
        self.steps = 0
        self._new_buffers()
        self._n = 0
        self._closed = False
        self._failed: LogWriterError | None = None

        finite_parts, text_parts, columns = [], [], []
        for spec in channels:
            finite_fmt, cols = _message_template(spec, "%a")
            text_fmt, _ = _message_template(spec, "%s")
            finite_parts.append(finite_fmt)
            text_parts.append(text_fmt)
            columns.extend(cols)
        all_columns = np.array_equal(columns, np.arange(row_width))

        run = dict(metadata)
        run.update({
            "diagram_name": diagram_name,
            "diagram_sha256": hashlib.sha256(diagram_text.encode("utf-8")).hexdigest(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "mcap": _package_version("mcap"),
        })
        # JSON text of ours never holds a raw newline, so one format per step can carry
        # every channel's message and be split on it.
        self._spec = _FileSpec(
            part_path=self.part_path,
            library=f"runner.log; mcap-python/{run['mcap']}",
            schemas=[(spec.topic, f"runner.block.{spec.topic[1:]}",
                      json.dumps(_channel_schema(spec), separators=(",", ":")).encode())
                     for spec in channels],
            run=run,
            diagram=diagram_text.encode("utf-8"),
            finite_fmt="\n".join(finite_parts).encode("ascii"),
            text_fmt="\n".join(text_parts).encode("ascii"),
            columns=None if all_columns else np.asarray(columns, dtype=np.intp),
            chunk_bytes=_CHUNK_BYTES,
        )
        self._start_method = start_method or _default_start_method()
        self._decide_at_first_chunk = background is None
        self._out: _McapFile | None = None
        self._process: _WriterProcess | None = None

        parent = os.path.dirname(self.part_path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        file = open(self.part_path, "wb")
        if background:
            file.close()
            with _sigint_deferred():
                self._start_process()
        else:
            self._out = _McapFile(self._spec, file, fast=False)

    @staticmethod
    def _check_channels(channels: list[ChannelSpec], row_width: int) -> None:
        topics = [spec.topic for spec in channels]
        duplicated = sorted({topic for topic in topics if topics.count(topic) > 1})
        if duplicated:
            raise ValueError(f"duplicate channel topics {duplicated}")
        for spec in channels:
            if not spec.topic.startswith("/"):
                raise ValueError(f"channel topic {spec.topic!r} must start with '/'")
            names = [name for name, _, _ in spec.fields]
            if len(set(names)) != len(names):
                raise ValueError(f"channel {spec.topic}: duplicate field names {names}")
            for name, width, offset in spec.fields:
                if width < 1 or offset < 0 or offset + width > row_width:
                    raise ValueError(
                        f"channel {spec.topic}: field {name!r} (width {width}, offset "
                        f"{offset}) does not fit in a row of width {row_width}")

    @property
    def writer_pid(self) -> int | None:
        """Process id of the writer process, None while this process writes the file."""
        return None if self._process is None else self._process.pid

    def _new_buffers(self) -> None:
        self._rows = np.empty((self.chunk_steps, self.row_width), dtype=np.float64)
        self._times = np.empty(self.chunk_steps, dtype=np.float64)
        self._seqs = np.empty(self.chunk_steps, dtype=np.int64)

    def _start_process(self) -> None:
        self._process = _WriterProcess(self._spec, self.path, self._start_method)
        # Reaps the process of a log dropped without close(); its file stays a .part.
        self._abandon = weakref.finalize(self, self._process.abandon)

    def append(self, k: int, t: float, row: np.ndarray) -> None:
        """Log step ``k`` at time ``t`` (s, >= 0); ``row`` (length ``row_width``) is copied."""
        if self._closed:
            if self._failed is not None:
                raise self._failed
            raise ValueError(f"append to closed log {self.path}")
        if not (t >= 0 and math.isfinite(t)):
            raise ValueError(f"log time must be finite and >= 0, got t={t!r}")
        if not 0 <= k <= 0xFFFFFFFF:
            raise ValueError(f"step index must fit in uint32, got k={k!r}")
        row = np.asarray(row)
        if row.shape != (self.row_width,):
            raise ValueError(f"row must have shape ({self.row_width},), got {row.shape}")
        n = self._n
        self._rows[n] = row
        self._times[n] = t
        self._seqs[n] = k
        self._n = n + 1
        self.steps += 1
        if self._n == self.chunk_steps:
            with _sigint_deferred():
                self._write_buffered()
        elif (self._process is not None and not self._n % _POLL_STEPS
              and self._process.answered_while_chunks_wait()):
            with _sigint_deferred():
                self._poll_process()

    def _write_buffered(self) -> None:
        if self._decide_at_first_chunk:
            self._decide_at_first_chunk = False
            self._maybe_go_background()
        n = self._n
        if n == 0:
            return
        if self._process is None:
            self._out.write_rows(self._times[:n], self._seqs[:n], self._rows[:n])
            self._n = 0
            return
        self._n = 0
        times, seqs, rows = self._times[:n], self._seqs[:n], self._rows[:n]
        self._new_buffers()
        try:
            self._process.submit(times, seqs, rows)
        except LogWriterError as exc:
            self._give_up(exc)
            raise

    def _poll_process(self) -> None:
        try:
            self._process.poll()
        except LogWriterError as exc:
            self._give_up(exc)
            raise

    def _maybe_go_background(self) -> None:
        import multiprocessing

        if self.chunk_steps < _BACKGROUND_MIN_CHUNK or multiprocessing.current_process().daemon:
            return
        # Nothing but the file's opening records is written yet: the writer process
        # writes them again from the start.
        self._out.close_file()
        self._out = None
        try:
            self._start_process()
        except OSError:
            self._out = _McapFile(self._spec, fast=False)

    def _give_up(self, exc: LogWriterError) -> None:
        self._closed = True
        self._failed = exc

    def close(self, status: str = "ok", message: str = "") -> None:
        """Write buffered steps and the ``run_status`` record, finalize, rename to ``path``.

        With a writer process, waits for it to write every step and close the file, and
        reaps it.

        Parameters
        ----------
        status : str
            ``"ok"``, ``"error"`` or ``"interrupted"``.
        message : str
            Why the run stopped (empty for a run that completed).

        Calling it again does nothing, as does calling it after a :class:`LogWriterError`.
        """
        if self._closed:
            return
        self._closed = True
        with _sigint_deferred():
            if self._process is None:
                try:
                    n = self._n
                    self._out.write_rows(self._times[:n], self._seqs[:n], self._rows[:n])
                    self._out.finish(status, message, self.steps)
                finally:
                    self._out.close_file()
            else:
                try:
                    if self._n:
                        n, self._n = self._n, 0
                        self._process.submit(self._times[:n], self._seqs[:n], self._rows[:n])
                    self._process.finish(status, message, self.steps)
                except LogWriterError as exc:
                    self._give_up(exc)
                    raise
                finally:
                    self._abandon()
            os.replace(self.part_path, self.path)

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close("ok")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("interrupted", str(exc) or "KeyboardInterrupt")
        else:
            self.close("error", f"{exc_type.__name__}: {exc}")


@dataclass
class RunLog:
    """A run log read back by :func:`read_log`.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Step times (s), from the messages' log_time.
    signals : dict of str to ndarray
        ``"block.port"`` to shape ``(n,)`` (width 1) or ``(n, width)``.
    metadata : dict of str to dict
        Metadata records by name (``"run"``, ``"run_status"``).
    diagram : str
        Text of the ``diagram.json`` attachment (``""`` if absent).
    topics : list of str
        Channel topics, in channel order.
    status : str
        ``run_status`` status (``"ok"``, ``"error"``, ``"interrupted"``; ``"unknown"``
        if the record is missing).
    """

    t: np.ndarray
    signals: dict[str, np.ndarray]
    metadata: dict[str, dict[str, str]]
    diagram: str
    topics: list[str]
    status: str

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; logged: {', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals


def _schema_fields(schema) -> list[tuple[str, int]]:
    """(port, width) of a channel schema written by McapLog, in property order."""
    if schema is None or schema.encoding != _SCHEMA_ENCODING:
        return []
    properties = json.loads(schema.data).get("properties", {})
    return [(name, int(prop["maxItems"]) if prop.get("type") == "array" else 1)
            for name, prop in properties.items()]


def _decode_channel(topic: str, fields: list[tuple[str, int]], datas: list[bytes]) -> dict:
    # One json.loads over the whole channel instead of one per message.
    messages = json.loads(b"[" + b",".join(datas) + b"]") if datas else []
    block = topic[1:]
    signals = {}
    for name, width in fields:
        shape = (len(messages),) if width == 1 else (len(messages), width)
        # numpy's float conversion reads "NaN", "Infinity" and "-Infinity" as float64.
        values = np.array([m[name] for m in messages], dtype=np.float64).reshape(shape)
        signals[f"{block}.{name}"] = values
    return signals


def read_log(path: str | os.PathLike) -> RunLog:
    """Read a log written by :class:`McapLog` into numpy arrays (see :class:`RunLog`)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError(f"{os.fspath(path)}: no MCAP summary (not a finalized log)")
        channels = dict(sorted(summary.channels.items()))
        datas: dict[int, list[bytes]] = {cid: [] for cid in channels}
        times: dict[int, list[int]] = {cid: [] for cid in channels}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            datas[channel.id].append(message.data)
            times[channel.id].append(message.log_time)
        metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
        diagram = next((a.data.decode("utf-8") for a in reader.iter_attachments()
                        if a.name == _DIAGRAM_ATTACHMENT), "")

    signals: dict[str, np.ndarray] = {}
    log_times = times[next(iter(channels))] if channels else []
    for cid, channel in channels.items():
        if times[cid] != log_times:
            raise ValueError(f"{os.fspath(path)}: channel {channel.topic} does not have "
                             f"the steps of the first channel")
        fields = _schema_fields(summary.schemas.get(channel.schema_id))
        signals.update(_decode_channel(channel.topic, fields, datas[cid]))
    t = (np.asarray(log_times, dtype=np.int64) - START_NS) * 1e-9
    return RunLog(t=t, signals=signals, metadata=metadata, diagram=diagram,
                  topics=[channel.topic for channel in channels.values()],
                  status=metadata.get("run_status", {}).get("status", "unknown"))


def _format_bytes(size: int) -> str:
    for unit in ("B", "kB", "MB"):
        if size < 1000:
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1000
    return f"{size:.1f} GB"


def describe(path: str | os.PathLike) -> str:
    """The summary ``runner info LOG.mcap`` prints, read from the summary section only."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError(f"{path}: no MCAP summary (not a finalized log)")
        metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
        attachments = [(a.name, a.media_type, len(a.data)) for a in reader.iter_attachments()]
    stats = summary.statistics
    run = metadata.get("run", {})
    run_status = metadata.get("run_status", {})
    counts = stats.channel_message_counts if stats is not None else {}

    lines = [f"{run.get('diagram_name', '?')}  ({path}, {_format_bytes(os.path.getsize(path))})",
             f"status:   {run_status.get('status', 'unknown')}"
             + (f"  ({run_status['message']})" if run_status.get("message") else "")]
    steps = run_status.get("steps", str(max(counts.values(), default=0)))
    lines.append(f"steps:    {steps}")
    if stats is not None and stats.message_count:
        start = (stats.message_start_time - START_NS) * 1e-9
        end = (stats.message_end_time - START_NS) * 1e-9
        lines.append(f"time:     {start:g} s .. {end:g} s")
    else:
        lines.append("time:     (no messages)")
    lines.append(f"channels: {len(summary.channels)}")
    channels = sorted(summary.channels.values(), key=lambda c: c.id)
    topic_width = max((len(c.topic) for c in channels), default=0)
    for channel in channels:
        fields = _schema_fields(summary.schemas.get(channel.schema_id))
        names = ", ".join(name if width == 1 else f"{name}[{width}]" for name, width in fields)
        lines.append(f"  {channel.topic:<{topic_width}}  {counts.get(channel.id, 0):>8} messages"
                     f"  {names}")
    for name, record in metadata.items():
        lines.append(f"metadata {name}:")
        key_width = max((len(key) for key in record), default=0)
        lines.extend(f"  {key:<{key_width}}  {value}".rstrip() for key, value in record.items())
    for name, media_type, size in attachments:
        lines.append(f"attachment {name}: {media_type}, {size} bytes")
    return "\n".join(lines)
