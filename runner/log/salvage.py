"""A log whose writer failed, finalized from what survives: :func:`salvage`.

When a run's writer process dies (killed, out of memory) the simulation's process still
holds the steps the writer had not yet put in chunks on disk
(:class:`~runner.log.writer_process.WriterProcess` keeps them until the writer reports
them durable). The ``.part`` file holds the rest as complete, CRC-checked chunks. This
module reads the first ``durable`` steps back from the ``.part``, writes them and the
held steps into a new file, finalizes it with a ``run_status`` record and renames it to
the log's path, so the log ends at the last step the run took.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
from mcap.records import Message
from mcap.stream_reader import StreamReader

from runner.log.encoding import START_NS
from runner.log.mcap_file import FileSpec, McapFile, part_file_beside

_BATCH = 1000
"""Steps read back from the ``.part`` between writes to the new file."""


def salvage(spec: FileSpec, durable: int, held, status: str, message: str) -> int:
    """Finalize the log of ``spec`` from its ``.part`` and the steps ``held``; the steps written.

    ``durable``: the steps to take from the ``.part`` (all their messages are in complete
    chunks there); ``held``: ``(kind, times, seqs, data)`` items for the steps after them,
    in order, ``kind`` ``"rows"`` or ``"texts"``. If the ``.part`` holds fewer whole steps
    than ``durable``, the log ends there and its message says so. Raises OSError if the
    new file cannot be written; the ``.part`` is then left as it was and the new file
    removed.
    """
    new_part = part_file_beside(spec.path)
    try:
        out = McapFile(replace(spec, part_path=new_part), fast=True)
        try:
            steps = _copy_steps(spec.part_path, durable, len(spec.schemas), out)
            if steps == durable:
                for kind, times, seqs, data in held:
                    (out.write_rows if kind == "rows" else out.write_texts)(times, seqs, data)
                    steps += len(times)
            else:
                message += f"; the steps after {steps - 1} were lost with the writer"
            out.finish(status, message, steps)
        except BaseException:
            out.close_file()
            raise
        os.replace(new_part, spec.path)
    except BaseException:
        if os.path.exists(new_part):
            os.unlink(new_part)
        raise
    os.unlink(spec.part_path)
    return steps


def _copy_steps(part_path: str, durable: int, channels: int, out: McapFile) -> int:
    """Copy the first ``durable`` steps of the ``.part`` (fewer if fewer are whole) to ``out``."""
    steps = 0
    times, seqs, texts, step = [], [], [], []

    def write() -> None:
        out.write_texts((np.asarray(times, dtype=np.int64) - START_NS) / 1e9, np.asarray(seqs, dtype=np.int64), texts)
        times.clear(), seqs.clear(), texts.clear()

    with open(part_path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        try:
            for record in records:
                if steps == durable:
                    break
                if not isinstance(record, Message):
                    continue
                step.append(record.data)
                if len(step) == channels:
                    times.append(record.log_time)
                    seqs.append(record.sequence)
                    texts.append(b"\n".join(step))
                    step = []
                    steps += 1
                    if len(texts) == _BATCH:
                        write()
        except Exception:  # the end of what the dead writer got on disk: a truncated record
            pass
    if texts:
        write()
    return steps
