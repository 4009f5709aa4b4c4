"""The writer process of a log and the Ctrl-C handling around it: :class:`WriterProcess`
(the simulation's side: the pipe, the chunks waiting for the process, every wait bounded by
``_WRITER_TIMEOUT``, :class:`LogWriterError` when the process fails, dies or stops
answering), :func:`_writer_main` (the process: chunks in, an :class:`McapFile` out), the
start methods it may use, and :func:`_stops_blocked`, which keeps a Ctrl-C or SIGTERM from
reaching the process as it starts.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections import deque
from contextlib import contextmanager

import numpy as np

from runner.errors import LogWriterError
from runner.log.mcap_file import FileSpec, McapFile, format_rows
from runner.signals import STOPS

__all__ = ["LogWriterError", "WriterProcess"]


_WRITER_TIMEOUT = 60.0
"""Seconds the simulation waits for the writer process to answer before giving up on it."""
_MAX_PENDING_BYTES = 8 * 2 ** 20
"""Rows held for the writer process beyond which :meth:`~runner.log.writer.McapLog.append`
waits for it: enough to ride out a spawned writer's start, small enough that close() (after
a Ctrl-C, say) drains it in about a second."""


START_METHODS = ("fork", "spawn")
"""Start methods under which the writer process is out of reach of Ctrl-C from its start
(a forkserver child gets the server's signal mask and handlers, not ours)."""


def default_start_method() -> str:
    import multiprocessing

    # fork starts in milliseconds and needs no importable __main__; it is unsafe on macOS.
    if sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods():
        return "fork"
    return "spawn"


@contextmanager
def _stops_blocked():
    """Block SIGINT and SIGTERM in this thread while the writer process starts.

    The new process inherits the mask (through fork and through exec), so a Ctrl-C cannot
    reach it before it has set them to ignored; ours stay pending and are delivered
    when the mask is restored.
    """
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, set(STOPS))
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


ORPHANED = "the simulation's process ended without closing the log (killed or crashed)"
"""The ``run_status`` message of a log its writer process finalized on its own."""


def _writer_main(conn, spec: FileSpec, inherited) -> None:
    """The writer process: rows in from ``conn``, the MCAP file out.

    Messages in: ``("rows", times, seqs, rows)`` or ``("texts", times, seqs, texts)``
    (rows the simulation's process formatted itself), then one ``("finish", status, message,
    steps)``. Out: ``("ready",)`` once the file is started, ``("ack", durable)`` per rows
    message (``durable``: the steps whose messages are all in chunks on disk, or None where
    the mcap version does not tell), ``("done",)`` after finishing, or ``("error", text)``.

    If the simulation's process goes away without finishing (SIGKILL, a crash inside an
    FMU's native code), the file is finalized with every step received, status
    ``"error"`` and :data:`ORPHANED`, and renamed to the log's path.
    """
    import multiprocessing
    from multiprocessing.connection import wait

    # Ctrl-C in a terminal and a SIGTERM to the group reach every process of it; the
    # simulation's process decides what they mean and finishes the file through "finish".
    for signum in STOPS:
        signal.signal(signum, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, set(STOPS))
    if inherited is not None:
        # A forked child holds a copy of the parent's end: closed, so the parent's exit
        # shows here as end of file.
        inherited.close()
    parent = multiprocessing.parent_process()
    watched = [conn] if parent is None else [conn, parent.sentinel]
    out = None
    steps = 0
    try:
        out = McapFile(spec, fast=True)
        _tell(conn, ("ready",))
        while True:
            message = None
            if conn in wait(watched):
                try:
                    message = conn.recv()
                except (EOFError, OSError):  # the other end closed, or reset as its process died
                    pass
            if message is None:
                done, out = out, None
                done.finish("error", f"{ORPHANED} after step {steps - 1}", steps)
                os.replace(spec.part_path, spec.path)
                return
            if message[0] in ("rows", "texts"):
                (out.write_rows if message[0] == "rows" else out.write_texts)(*message[1:])
                steps += len(message[1])
                _tell(conn, ("ack", out.durable_steps()))
            else:
                done, out = out, None
                done.finish(*message[1:])
                _tell(conn, ("done",))
                return
    except Exception as exc:
        _tell(conn, ("error", f"{type(exc).__name__}: {exc}"))
    finally:
        if out is not None:
            out.close_file()
        conn.close()


def _tell(conn, answer: tuple) -> None:
    """Answer the simulation's process; if it is gone, the loop meets the end of the pipe next
    and finishes the file."""
    try:
        conn.send(answer)
    except OSError:
        pass


class WriterProcess:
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

    def __init__(self, spec: FileSpec, path: str, start_method: str):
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
            with _stops_blocked():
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
        # Sent and not yet durable (in chunks on disk), kept for salvage, with the index of
        # their first step; ``durable`` is None where the writer cannot tell (nothing kept).
        self._sent: deque = deque()
        self._sent_steps = 0
        self.durable: int | None = 0

    def submit(self, times: np.ndarray, seqs: np.ndarray, rows: np.ndarray) -> None:
        """Queue a chunk (the arrays are taken, not copied) and send what the process can take.

        Queued first, so a writer found dead leaves the chunk among the :meth:`held` ones."""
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

    def drain(self) -> None:
        """Wait until the process has taken every chunk."""
        self._advance(lambda: not self._pending and not self._busy)

    def finish(self, status: str, message: str, steps: int) -> None:
        """Send every chunk and the finish message, wait until the file is closed, join."""
        self.drain()
        self._send(("finish", status, message, steps))
        self._busy = True
        self._advance(lambda: self._done)
        self._process.join(_WRITER_TIMEOUT)
        if self._process.exitcode is None:
            raise self._fail(f"did not exit within {_WRITER_TIMEOUT:g} s of closing the log")
        self._conn.close()

    def abandon(self) -> None:
        """Hand the process the chunks still waiting, close the pipe, so that it finalizes the
        file with them, and reap it."""
        if not self._conn.closed:
            try:
                self.drain()
            except LogWriterError:
                pass
        self._conn.close()
        self._process.join(_WRITER_TIMEOUT)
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
                # kept before the send: a send that finds the process dead loses nothing
                if self.durable is not None:
                    self._sent.append((self._sent_steps, message))
                self._sent_steps += len(message[1])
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
                self._forget(rest[0])
            elif kind == "done":
                self._busy, self._done = False, True
            else:
                raise self._fail(f"failed: {rest[0]}")
        if not received:
            raise self._fail("died")
        return True

    def _forget(self, durable: int | None) -> None:
        """Drop the kept chunks whose every step is now durable."""
        self.durable = durable
        if durable is None:
            self._sent.clear()
            return
        while self._sent and self._sent[0][0] + len(self._sent[0][1][1]) <= durable:
            self._sent.popleft()

    def held(self) -> list[tuple]:
        """``(kind, times, seqs, data)`` of every step after the durable ones, in order: the
        chunks the process took but may not have written, then those waiting for it."""
        if self.durable is None:
            return []
        items = []
        for first, (kind, times, seqs, data) in self._sent:
            skip = max(self.durable - first, 0)
            items.append((kind, times[skip:], seqs[skip:], data[skip:]))
        return items + [message for message, _ in self._pending]

    def _send(self, item: tuple) -> None:
        try:
            self._conn.send(item)
        except OSError:
            raise self._fail("died") from None

    def _fail(self, what: str) -> LogWriterError:
        """Stop and reap the process; the error to raise, naming it and its exit code.

        Killed before the pipe is closed: a process that sees the pipe close finalizes the
        file on its own, which would race the salvage of the simulation's process.
        """
        if self._process.exitcode is None:
            self._process.kill()
        self._process.join()
        self._conn.close()
        return LogWriterError(
            f"MCAP log writer process {self.pid} for {self._path} {what} (exit code {self._process.exitcode})")
