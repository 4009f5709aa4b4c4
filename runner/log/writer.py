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
was written. :func:`~runner.log.reader.read_log` rebuilds ``t`` from ``log_time`` (1 ns
resolution).

Non-finite values
-----------------
JSON has no NaN or infinity. A NaN, +inf or -inf value is written as the JSON *string*
``"NaN"``, ``"Infinity"`` or ``"-Infinity"``; :func:`~runner.log.reader.read_log` turns
them back into floats. Finite values are written with ``repr``, the shortest text that reads
back as the same float64, so a read-back array equals the logged one exactly. The schema
declares each value ``"type": "number"`` and states the three string tokens in its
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
The file is written to a temporary ``<path>.<random>.part`` of its own and renamed to
``<path>`` only once finalized, so a killed process never leaves a truncated file under the
final name and logs written to one path at once each end whole (the last rename wins). A
run that stops on an error, Ctrl-C or SIGTERM still closes into a complete MCAP (summary
and indexes) holding every step appended before the stop. A step waits in the buffer at
most ``_HOLD_SECONDS`` before it goes to the writer process.

Rows are buffered in a preallocated ``(chunk_steps, row_width)`` array and formatted a
chunk at a time: one ``%``-format per step yields every channel's message of that step.
Chunks are lz4-compressed (measured, 10 blocks of 2.8 values: uncompressed 22.8 MB,
lz4 14.8 MB, zstd 10.0 MB for about the same speed).

Formatting and writing cost several times the simulation's own step (the flagship's 14
messages of 19 values: about 10 us of ``repr`` and 6 us of records per step, against
3-9 us for its compiled step), so by default a run that fills its first buffer hands
every full buffer to a writer process (``McapLog(background=...)``):
:meth:`McapLog.append` then only copies the row, and the writer formats and writes on
the other core. The writer ignores SIGINT and SIGTERM (a terminal's Ctrl-C and a
group-wide SIGTERM reach every process of the group, and the writer is started with them
blocked until it ignores them); the simulation's process turns them into
``close("interrupted")``, and the writer finishes the file. If the simulation's process
dies without closing the log (SIGKILL, a crash in native code), the writer finalizes the
file itself with every step it was handed. A writer that dies or does not answer for
``_WRITER_TIMEOUT`` seconds (:mod:`runner.log.writer_process`) makes :meth:`McapLog.append`
or :meth:`McapLog.close` raise :class:`LogWriterError`, after the log is finalized from the
``.part``'s complete chunks and the steps this process still holds
(:mod:`runner.log.salvage`); a file that cannot be written (a full disk) is removed. Every
wait for the writer's answers is bounded and the process is always reaped.

The writer process writes message records through
:class:`~runner.log.mcap_file._MessageAppender` (one ``struct.pack`` per record into the
mcap Writer's chunk, 0.5 us per message against 3.5 us for ``Writer.add_message``); the
synchronous mode, used for runs shorter than one
buffer, calls ``Writer.add_message`` itself, and the tests check that both write the
same bytes. Measured on 2 shared cores (bench/log_throughput.py, 20001 steps; wall-clock
block-messages per second, construction to close): flagship channels 660k with the
writer process, 164k synchronous; 10 channels of width 1, 2, 6: 750k, 476k, 236k
(synchronous 236k, 211k, 142k). The simulation's process pays 1-3 us per step.

Modules
-------
This module is the writer API: :class:`McapLog`, with :class:`ChannelSpec` (from
:mod:`runner.log.encoding`, the JSON of messages and schemas) and :class:`LogWriterError`
(from :mod:`runner.log.writer_process`, the writer process). :mod:`runner.log.mcap_file`
writes one file; :mod:`runner.log.reader` holds :func:`~runner.log.reader.read_log` and
:func:`~runner.log.reader.describe`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import time
import weakref
from importlib.metadata import version as _package_version

import numpy as np

from runner.errors import OutputError
from runner.log.encoding import ChannelSpec, channel_schema, message_template
from runner.log.mcap_file import FileSpec, McapFile, part_file_beside
from runner.log.writer_process import (
    START_METHODS,
    LogWriterError,
    WriterProcess,
    default_start_method,
)
from runner.signals import stops_deferred

__all__ = ["ChannelSpec", "LogWriterError", "McapLog"]

_ADDED_KEYS = ("diagram_name", "diagram_sha256", "python", "numpy", "mcap")
_CHUNK_BYTES = 1024 * 1024
"""MCAP chunk size (uncompressed bytes): the mcap Writer's default, stated so tests can shrink it."""
_POLL_STEPS = 64
"""Steps between looks at the writer process's answers while chunks wait for it."""
DEFAULT_CHUNK_STEPS = 1000
"""Steps buffered before they are written or handed to the writer process."""
_HOLD_SECONDS = 0.5
"""Longest time a step waits in the buffer before it is written or handed to the writer
process, so a slow run (an FMU taking a second per step) loses little to a crash."""
_BACKGROUND_MIN_CHUNK = 500
"""Smallest ``chunk_steps`` for which the default mode hands chunks to a writer process."""


class McapLog:
    """Write one run's log; see the module docstring for the file layout.

    Parameters
    ----------
    path : str or os.PathLike
        Final file name; the file is written as ``<path>.<random>.part`` and renamed on close.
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
    :meth:`close`, the log finalized as far as it could be (or removed, if the disk is
    full); the log is then closed.
    """

    def __init__(self, path: str | os.PathLike, *, channels: list[ChannelSpec], row_width: int,
                 diagram_text: str, diagram_name: str, metadata: dict[str, str],
                 chunk_steps: int = DEFAULT_CHUNK_STEPS, background: bool | None = None,
                 start_method: str | None = None):
        self.path = os.fspath(path)
        row_width = int(row_width)
        if row_width < 0:
            raise ValueError(f"row_width must be >= 0, got {row_width}")
        if chunk_steps < 1:
            raise ValueError(f"chunk_steps must be >= 1, got {chunk_steps}")
        if background not in (None, True, False):
            raise ValueError(f"background must be True, False or None, got {background!r}")
        if start_method is not None:
            import multiprocessing

            methods = [m for m in START_METHODS if m in multiprocessing.get_all_start_methods()]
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
        self._first_held = 0.0  # when the oldest buffered step came
        self._closed = False
        self._failed: LogWriterError | None = None

        finite_parts, text_parts, columns = [], [], []
        for spec in channels:
            finite_fmt, cols = message_template(spec, "%a")
            text_fmt, _ = message_template(spec, "%s")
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
        self.part_path = _new_part_file(self.path)
        self._spec = FileSpec(
            part_path=self.part_path,
            path=self.path,
            library=f"runner.log; mcap-python/{run['mcap']}",
            schemas=[(spec.topic, f"runner.block.{spec.topic[1:]}",
                      json.dumps(channel_schema(spec), separators=(",", ":")).encode())
                     for spec in channels],
            run=run,
            diagram=diagram_text.encode("utf-8"),
            finite_fmt="\n".join(finite_parts).encode("ascii"),
            text_fmt="\n".join(text_parts).encode("ascii"),
            columns=None if all_columns else np.asarray(columns, dtype=np.intp),
            chunk_bytes=_CHUNK_BYTES,
        )
        self._start_method = start_method or default_start_method()
        self._decide_at_first_chunk = background is None
        self._out: McapFile | None = None
        self._process: WriterProcess | None = None

        if background:
            with stops_deferred():
                self._start_process()
        else:
            try:
                self._out = McapFile(self._spec, open(self.part_path, "wb"), fast=False)
            except OSError as exc:
                raise self._write_failed(exc) from None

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
        self._process = WriterProcess(self._spec, self.path, self._start_method)
        # Reaps the process of a log dropped without close(); the process finalizes its file.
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
        now = time.monotonic()
        if n == 0:
            self._first_held = now
        if self._n == self.chunk_steps or now - self._first_held > _HOLD_SECONDS:
            with stops_deferred():
                self._write_buffered()
        elif (self._process is not None and not self._n % _POLL_STEPS
              and self._process.answered_while_chunks_wait()):
            with stops_deferred():
                self._poll_process()

    def _write_buffered(self) -> None:
        if self._decide_at_first_chunk:
            self._decide_at_first_chunk = False
            self._maybe_go_background()
        n = self._n
        if n == 0:
            return
        if self._process is None:
            try:
                self._out.write_rows(self._times[:n], self._seqs[:n], self._rows[:n])
            except OSError as exc:
                raise self._write_failed(exc) from None
            self._n = 0
            return
        self._n = 0
        times, seqs, rows = self._times[:n], self._seqs[:n], self._rows[:n]
        self._new_buffers()
        try:
            self._process.submit(times, seqs, rows)
        except LogWriterError as exc:
            raise self._salvaged(exc) from None

    def _poll_process(self, drain: bool = False) -> None:
        try:
            (self._process.drain if drain else self._process.poll)()
        except LogWriterError as exc:
            raise self._salvaged(exc) from None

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
            self._out = McapFile(self._spec, fast=False)

    def _give_up(self, exc: LogWriterError) -> LogWriterError:
        self._closed = True
        self._failed = exc
        return exc

    def _write_failed(self, exc: OSError) -> LogWriterError:
        """This process could not write the file (a full disk, say): the file is removed, the
        log given up; the error to raise."""
        if self._out is not None:
            self._out.close_file()
            self._out = None
        _remove(self.part_path)
        return self._give_up(
            LogWriterError(f"cannot write the log {self.path}: {exc.strerror or exc}; the partial log was removed"))

    def _salvaged(self, exc: LogWriterError, message: str = "") -> LogWriterError:
        """The writer process failed: finalize the log from its ``.part`` and the steps this
        process still holds (:func:`~runner.log.salvage.salvage`), status ``"error"``, the
        run's own ``message`` (if it was closing) and the writer's failure; the log is given
        up, and the error to raise returned."""
        from runner.log.salvage import salvage

        process, self._process = self._process, None
        self._abandon.detach()
        held = process.held()
        if self._n:
            held.append(("rows", self._times[:self._n].copy(), self._seqs[:self._n].copy(), self._rows[:self._n].copy()))
            self._n = 0
        try:
            steps = salvage(self._spec, process.durable or 0, held, "error",
                            "; ".join(m for m in (message, str(exc)) if m))
        except OSError as err:
            _remove(self.part_path)
            return self._give_up(
                LogWriterError(f"{exc}; the log could not be finalized ({err.strerror or err}) and was removed"))
        return self._give_up(LogWriterError(f"{exc}; the log was finalized with its {steps} steps"))

    def flush(self) -> None:
        """Write the buffered steps now; with a writer process, wait until it has them all, so
        that they are in the file even if this process is killed or crashes next."""
        if self._closed:
            if self._failed is not None:
                raise self._failed
            return
        with stops_deferred():
            self._write_buffered()
            if self._process is not None:
                self._poll_process(drain=True)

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
        with stops_deferred():
            if self._process is None:
                try:
                    n = self._n
                    self._out.write_rows(self._times[:n], self._seqs[:n], self._rows[:n])
                    self._out.finish(status, message, self.steps)
                except OSError as exc:
                    raise self._write_failed(exc) from None
                finally:
                    if self._out is not None:
                        self._out.close_file()
            else:
                try:
                    if self._n:
                        n, self._n = self._n, 0
                        self._process.submit(self._times[:n], self._seqs[:n], self._rows[:n])
                    self._process.finish(status, message, self.steps)
                except LogWriterError as exc:
                    raise self._salvaged(exc, message) from None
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


def _new_part_file(path: str) -> str:
    """Create the log's temporary file beside ``path``, a name no other run uses; its path.

    Every run writes its own ``<name>.<random>.part`` and renames it over ``path`` when
    finalized, so runs writing the same ``-o`` at once each leave a whole file (the last
    one to finish wins). Raises :class:`OutputError` naming ``path`` if the folder cannot be
    made or written.
    """
    try:
        folder = os.path.dirname(path)
        if folder:
            os.makedirs(folder, exist_ok=True)
        return part_file_beside(path)
    except OSError as exc:
        raise OutputError(f"cannot write the log '{path}': {exc.strerror or exc}") from None


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
