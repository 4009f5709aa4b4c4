"""Waiting in tests for a condition, never for a fixed time.

A test that sleeps a fixed time passes on a fast machine and fails on a loaded one;
these helpers poll a condition instead, with a bound that only catches a stuck process
(it is never a pace the test relies on).
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path
from typing import Callable

from mcap.records import Message, MessageIndex
from mcap.stream_reader import StreamReader

POLL = 0.02  # s between two looks at the condition


def wait_until(condition: Callable[[], bool], timeout: float = 60.0) -> bool:
    """Whether ``condition()`` became true within ``timeout`` seconds (it may raise to fail at once)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return condition()
        time.sleep(POLL)
    return True


def part_files(path: Path) -> list[Path]:
    """The temporary files of logs being written to ``path`` (``<name>.<random>.part``)."""
    return sorted(path.parent.glob(f"{path.name}.*.part"))


def messages_written(path: Path, enough: int | None = None) -> int:
    """Complete messages in an MCAP file that may still be growing (0 if it is not there).

    ``path`` is the log's final path: while the log is written, its ``.part`` is read.

    Reads the records one by one up to the first one not yet whole, so a file whose
    writer has not finished (no footer, a chunk half written) counts what it holds. A
    chunk's messages are counted from its message index, without decompressing it, and
    the count stops once it reaches ``enough``: a look costs little however large the
    file, so a busy machine still sees a run while it is running.
    """
    count = 0
    parts = part_files(path)
    try:
        with open(parts[0] if parts else path, "rb") as f:
            for record in StreamReader(f, emit_chunks=True).records:
                if isinstance(record, MessageIndex):
                    count += len(record.records)
                elif isinstance(record, Message):
                    count += 1
                if enough is not None and count >= enough:
                    break
    except Exception:  # not there yet, or the record being written: the end of what is readable so far
        pass
    return count


def wait_for_messages(path: Path, n: int, proc: subprocess.Popen, timeout: float = 120.0) -> int:
    """Wait until ``path`` holds at least ``n`` messages while ``proc`` runs; the count reached.

    Fails the test if ``proc`` exits first or ``timeout`` passes.
    """
    def enough() -> bool:
        if proc.poll() is not None:
            raise AssertionError(f"the run exited ({proc.returncode}) with {messages_written(path)} "
                                 f"messages in {path.name}")
        return messages_written(path, n) >= n

    assert wait_until(enough, timeout), f"{path.name} held {messages_written(path)} < {n} messages after {timeout:g} s"
    return messages_written(path)


STEP_MARKER = '''
from pathlib import Path

from blocks.base import FunctionBlock, Param


class StepMarker(FunctionBlock):
    """Test block: creates the file ``path`` at the first sample with t >= ``t_mark``."""

    parameters = {"path": Param("", "", "file to create", kind="str"),
                  "t_mark": Param(1.0, "s", "time of the mark")}

    def setup(self):
        self.declare_input("in")

    def output(self, t, u):
        if t >= self.p["t_mark"] and not Path(self.p["path"]).exists():
            Path(self.p["path"]).write_text(repr(t))
        return ()
'''


def step_marker(folder: Path, t_mark: float) -> tuple[dict, Path]:
    """A user block (module written into ``folder``, beside the diagram) and the file it
    creates once the run reaches ``t_mark``: the run has taken its steps up to there.

    The block type needs ``--allow-user-blocks``; it has no output, so no log channel.
    """
    (folder / "step_marker.py").write_text(STEP_MARKER)
    mark = folder / "step_marker.mark"
    return {"type": "step_marker:StepMarker", "params": {"path": str(mark), "t_mark": t_mark}}, mark


def wait_for_file(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Wait until ``path`` exists while ``proc`` runs (fails if it exits first)."""
    def there() -> bool:
        if proc.poll() is not None:
            raise AssertionError(f"the run exited ({proc.returncode}) before {path.name} appeared")
        return path.exists()

    assert wait_until(there, timeout), f"{path.name} did not appear within {timeout:g} s"
