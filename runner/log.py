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
Chunks are lz4-compressed. Measured (CPU time, 10 blocks, 2.8 values per message,
smooth full-precision signals): uncompressed 201k messages/s and 22.8 MB, lz4 196k
and 14.8 MB, zstd 184k and 10.0 MB. lz4 costs little speed for a third off the size;
the mcap writer's own per-message work (about 3.5 us) is the bulk of the time.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from importlib.metadata import version as _package_version

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

START_NS = 0
"""log_time (ns) of simulation time t = 0: log time is simulation time."""

_NONFINITE_TOKENS = {"nan": b'"NaN"', "inf": b'"Infinity"', "-inf": b'"-Infinity"'}
_SCHEMA_ENCODING = "jsonschema"
_MESSAGE_ENCODING = "json"
_DIAGRAM_ATTACHMENT = "diagram.json"
_VALUE_DESCRIPTION = 'float64; NaN, +inf and -inf are the strings "NaN", "Infinity", "-Infinity"'
_ADDED_KEYS = ("diagram_name", "diagram_sha256", "python", "numpy", "mcap")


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
    finalized; deferring it keeps every interrupt at a step boundary.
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
        Steps buffered before they are formatted and handed to the MCAP writer.

    Used as a context manager, leaving the block closes the log with status ``"ok"``,
    ``"interrupted"`` (KeyboardInterrupt) or ``"error"`` and the exception text.
    """

    def __init__(self, path: str | os.PathLike, *, channels: list[ChannelSpec], row_width: int,
                 diagram_text: str, diagram_name: str, metadata: dict[str, str],
                 chunk_steps: int = 1000):
        self.path = os.fspath(path)
        self.part_path = self.path + ".part"
        row_width = int(row_width)
        if row_width < 0:
            raise ValueError(f"row_width must be >= 0, got {row_width}")
        if chunk_steps < 1:
            raise ValueError(f"chunk_steps must be >= 1, got {chunk_steps}")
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
        self._rows = np.empty((self.chunk_steps, row_width), dtype=np.float64)
        self._times = np.empty(self.chunk_steps, dtype=np.float64)
        self._seqs = np.empty(self.chunk_steps, dtype=np.int64)
        self._n = 0
        self._closed = False

        finite_parts, text_parts, columns = [], [], []
        for spec in channels:
            finite_fmt, cols = _message_template(spec, "%a")
            text_fmt, _ = _message_template(spec, "%s")
            finite_parts.append(finite_fmt)
            text_parts.append(text_fmt)
            columns.extend(cols)
        # JSON text of ours never holds a raw newline, so one format per step can carry
        # every channel's message and be split on it.
        self._finite_fmt = "\n".join(finite_parts).encode("ascii")
        self._text_fmt = "\n".join(text_parts).encode("ascii")
        self._columns = np.asarray(columns, dtype=np.intp)
        self._all_columns = np.array_equal(self._columns, np.arange(row_width))

        run = dict(metadata)
        run.update({
            "diagram_name": diagram_name,
            "diagram_sha256": hashlib.sha256(diagram_text.encode("utf-8")).hexdigest(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "mcap": _package_version("mcap"),
        })

        parent = os.path.dirname(self.part_path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        self._file = open(self.part_path, "wb")
        try:
            self._writer = Writer(self._file, compression=CompressionType.LZ4)
            self._writer.start(library=f"runner.log; mcap-python/{run['mcap']}")
            self._channel_ids = []
            for spec in channels:
                schema = json.dumps(_channel_schema(spec), separators=(",", ":")).encode()
                schema_id = self._writer.register_schema(
                    f"runner.block.{spec.topic[1:]}", _SCHEMA_ENCODING, schema)
                self._channel_ids.append(
                    self._writer.register_channel(spec.topic, _MESSAGE_ENCODING, schema_id))
            self._writer.add_metadata("run", run)
            self._writer.add_attachment(0, 0, _DIAGRAM_ATTACHMENT, "application/json",
                                        diagram_text.encode("utf-8"))
        except BaseException:
            self._file.close()
            raise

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

    def append(self, k: int, t: float, row: np.ndarray) -> None:
        """Log step ``k`` at time ``t`` (s, >= 0); ``row`` (length ``row_width``) is copied."""
        if self._closed:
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

    def _write_buffered(self) -> None:
        n = self._n
        if n == 0:
            return
        rows = self._rows[:n] if self._all_columns else self._rows[:n, self._columns]
        finite = np.isfinite(rows).all(axis=1).tolist()
        values = rows.tolist()
        times = (np.rint(self._times[:n] * 1e9).astype(np.int64) + START_NS).tolist()
        seqs = self._seqs[:n].tolist()
        finite_fmt, text_fmt = self._finite_fmt, self._text_fmt
        channel_ids = self._channel_ids
        add_message = self._writer.add_message
        for i in range(n):
            if finite[i]:
                text = finite_fmt % tuple(values[i])
            else:
                text = text_fmt % tuple(map(_json_number, values[i]))
            log_time, seq = times[i], seqs[i]
            for channel_id, data in zip(channel_ids, text.split(b"\n")):
                add_message(channel_id, log_time, data, log_time, seq)
        self._n = 0

    def close(self, status: str = "ok", message: str = "") -> None:
        """Write buffered steps and the ``run_status`` record, finalize, rename to ``path``.

        Parameters
        ----------
        status : str
            ``"ok"``, ``"error"`` or ``"interrupted"``.
        message : str
            Why the run stopped (empty for a run that completed).

        Calling it again does nothing.
        """
        if self._closed:
            return
        self._closed = True
        with _sigint_deferred():
            try:
                self._write_buffered()
                self._writer.add_metadata(
                    "run_status", {"status": status, "message": message, "steps": str(self.steps)})
                self._writer.finish()
            finally:
                self._file.close()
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
