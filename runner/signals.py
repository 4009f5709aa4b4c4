"""The signals that stop a run (Ctrl-C's SIGINT, SIGTERM, SIGHUP) and how a run keeps them at a step boundary.

:func:`raise_interrupted` turns them into :class:`~runner.errors.Interrupted` and
:class:`~runner.errors.Terminated` (the command line installs it); :func:`stops_deferred`
holds them while a record, a message to the writer process or a chunk of steps being
logged would otherwise be cut in half.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

from runner.errors import HungUp, Interrupted, Terminated

_RAISED = {name: cls for name, cls in (("SIGINT", Interrupted), ("SIGTERM", Terminated), ("SIGHUP", HungUp))
           if hasattr(signal, name)}
STOPS = tuple(getattr(signal, name) for name in _RAISED)
"""The signals a run turns into a finalized log (SIGTERM and SIGHUP may be missing on a platform)."""
_BY_NUMBER = {getattr(signal, name): cls for name, cls in _RAISED.items()}


def raise_interrupted(signum, frame) -> None:
    """Handler of :data:`STOPS`: raise :class:`Interrupted`, :class:`Terminated` or
    :class:`HungUp` where the main thread is."""
    raise _BY_NUMBER.get(signum, Interrupted)()


@contextmanager
def stops_deferred():
    """Hold a Ctrl-C or SIGTERM until the block is done, then deliver it.

    A KeyboardInterrupt in the middle of ``Writer.add_message`` or ``finish`` leaves a
    half-written record inside the chunk being built and the file could no longer be
    finalized; one in the middle of a send to the writer process leaves half a message
    in the pipe; one while a chunk of steps is handed to the log drops the chunk's later
    steps. Deferring it keeps every interrupt at a step boundary.
    """
    # Handlers can only be set from the main thread, and one installed outside Python
    # (getsignal gives None) could not be restored.
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.getsignal(signum) for signum in STOPS}
    previous = {signum: handler for signum, handler in previous.items() if handler is not None}
    caught = []
    for signum in previous:
        signal.signal(signum, lambda signum, frame: caught.append((signum, frame)))
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if caught:
            signum, frame = caught[0]
            handler = previous[signum]
            if callable(handler):
                handler(signum, frame)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(signum)
