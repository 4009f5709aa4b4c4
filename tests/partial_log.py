"""Waiting on a run that is still writing its log: conditions, never fixed sleeps."""

from __future__ import annotations

import io
import subprocess
import time
from pathlib import Path

from mcap.records import Message
from mcap.stream_reader import StreamReader


def messages_written(path: Path) -> int:
    """Complete messages in an MCAP file that may still be growing (0 if it is not there).

    Reads the records one by one up to the first one not yet whole, so a file whose
    writer has not finished (no footer, a chunk half written) counts what it holds.
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return 0
    count = 0
    try:
        for record in StreamReader(io.BytesIO(data)).records:
            if isinstance(record, Message):
                count += 1
    except Exception:  # the record being written: the end of what is readable so far
        pass
    return count


def wait_for_messages(path: Path, n: int, proc: subprocess.Popen, timeout: float = 120.0) -> int:
    """Wait until ``path`` holds at least ``n`` messages while ``proc`` runs; the count reached.

    Fails the test if ``proc`` exits first or ``timeout`` (a bound for a stuck run, not a
    pace) passes.
    """
    deadline = time.monotonic() + timeout
    while True:
        count = messages_written(path)
        if count >= n:
            return count
        if proc.poll() is not None:
            raise AssertionError(f"the run exited ({proc.returncode}) with {count} messages in {path.name}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{path.name} held {count} < {n} messages after {timeout:g} s")
        time.sleep(0.02)
