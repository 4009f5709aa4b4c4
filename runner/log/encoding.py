"""The JSON of a run log, shared by its writer and its reader: log time zero, the MCAP
encoding names, the name of the diagram attachment, the text of one number (``repr``, and
the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"`` for the non-finite values) and, per
channel (:class:`ChannelSpec`, which :mod:`runner.log.writer` exports), its JSON schema and
the ``%``-format of its message; the layout is described in :mod:`runner.log.writer`.
Nothing here imports mcap.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

START_NS = 0
"""log_time (ns) of simulation time t = 0: log time is simulation time."""

_NONFINITE_TOKENS = {"nan": b'"NaN"', "inf": b'"Infinity"', "-inf": b'"-Infinity"'}
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
DIAGRAM_ATTACHMENT = "diagram.json"
_VALUE_DESCRIPTION = 'float64; NaN, +inf and -inf are the strings "NaN", "Infinity", "-Infinity"'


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


def json_number(x: float) -> bytes:
    text = repr(x)
    return _NONFINITE_TOKENS.get(text) or text.encode()


def channel_schema(spec: ChannelSpec) -> dict:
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


def message_template(spec: ChannelSpec, placeholder: str) -> tuple[str, list[int]]:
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
