"""Error types that carry where a problem is: file, JSON path, block, port, time."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Problem:
    """One problem found in a diagram, at a JSON path such as ``$.blocks.sum1.params.K``."""

    file: str
    path: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file}: {self.path}" if self.path else self.file
        return f"{where}: {self.message}"


class DiagramError(Exception):
    """A diagram that cannot run; holds every problem found (validation collects all)."""

    def __init__(self, problems: list[Problem]):
        self.problems = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class SimulationError(Exception):
    """A run that stopped: a non-finite signal, a block failing, at a known step."""

    def __init__(self, message: str, *, block: str | None = None, port: str | None = None,
                 t: float | None = None, step: int | None = None):
        super().__init__(message)
        self.block = block
        self.port = port
        self.t = t
        self.step = step


class LogFailed(SimulationError):
    """A run stopped because its log could not be written (its writer died, the disk is
    full); the message says what became of the file."""


class InputError(Exception):
    """A bad command-line input (missing file, bad option value): exit code 2."""


class OutputError(InputError):
    """An output path that cannot be written (not a regular file, a folder that cannot be
    created or written): exit code 2, before anything runs."""


class LogWriterError(RuntimeError):
    """A log that could not be written (its writer process failed, died or stopped
    answering, or the disk is full); the message says what became of the file."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT), raised by the command line's own handler.

    A subclass, so every ``except KeyboardInterrupt`` still finalizes the log, but not
    KeyboardInterrupt itself: CPython marks a *bare* KeyboardInterrupt that passes through
    certain C entry points as unhandled and then ends the process by SIGINT at exit
    (return code -2) even after the command caught it and chose exit code 130.
    """

    #: How the run's log and the command line name the stop.
    reason = "interrupted (Ctrl-C)"
    #: The command's exit code (128 + the signal's number, as a shell reports it).
    exit_code = 130


class Terminated(Interrupted):
    """SIGTERM (what ``kill``, ``timeout`` and a cancelled CI job send): handled as Ctrl-C,
    the log finalized, exit code 143."""

    reason = "terminated (SIGTERM)"
    exit_code = 143


class HungUp(Interrupted):
    """SIGHUP (the terminal that ran the command was closed): handled as Ctrl-C, the log
    finalized, exit code 129."""

    reason = "hung up (SIGHUP)"
    exit_code = 129
