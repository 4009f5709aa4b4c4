"""Reading a run log back: :func:`read_log` (every channel into numpy arrays, a
:class:`RunLog`) and :func:`describe` (the summary ``runner info`` prints, from the file's
summary section only), for files written by :class:`runner.log.writer.McapLog`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np
from mcap.reader import make_reader

from runner.log.encoding import DIAGRAM_ATTACHMENT, SCHEMA_ENCODING, START_NS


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
    if schema is None or schema.encoding != SCHEMA_ENCODING:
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
    """Read a log written by :class:`~runner.log.writer.McapLog` into numpy arrays (see
    :class:`RunLog`)."""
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
                        if a.name == DIAGRAM_ATTACHMENT), "")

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
