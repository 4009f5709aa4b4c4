"""The FMU's own log: per-instance message sinks, the FMI loggers, status names.

An FMU reports through a logger callback. :class:`blocks.fmu.FMU` keeps each
instance's last messages in a sink, a bounded deque of ``(status, text)``
(:func:`_new_sink`, :func:`_drop_sink`), and puts the warnings and worse among
them into its error messages (:func:`_log_text`). :func:`_fmi2_callbacks`
builds the FMI 2.0 callbacks struct whose logger files into the sink of the
component environment id the instance got; :func:`_fmi3_logger` is the FMI 3.0
logger, a plain callback appending to one sink. :func:`_debug_logging` chooses
what the FMU logs (:data:`_STATUS_CATEGORIES`, the standard FMI 2.0 categories
for warnings and worse, where it declares them). :data:`_STATUS` names the FMI
status codes.

fmpy is imported only when FMI 2.0 callbacks are built, i.e. when an FMU is
instantiated.
"""

from __future__ import annotations

import ctypes
import itertools
from collections import deque

_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
_STATUS_CATEGORIES = ("logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal")
_SINKS: dict[int, deque] = {}


def status_text(status: int) -> str:
    """The FMI name of status code ``status`` ("error"), or the number for an unknown code."""
    return _STATUS[status] if 0 <= status < len(_STATUS) else str(status)

_ENV_IDS = itertools.count(1)
_FMI2_LOGGER = None


def _new_sink() -> tuple[int, deque]:
    """A fresh component environment id and the sink its instance's messages go to."""
    log = deque(maxlen=50)
    env_id = next(_ENV_IDS)
    _SINKS[env_id] = log
    return env_id, log


def _drop_sink(env_id: int) -> None:
    """Forget the sink of ``env_id`` (its instance is freed)."""
    _SINKS.pop(env_id, None)


def _debug_logging(md, fmi3: bool) -> tuple[bool, list[str]]:
    """Whether to turn the FMU's logging on, and for which categories (empty: all).

    Log what explains a failure, not every call: an FMI 2.0 FMU that declares
    the standard status categories gets those (OpenModelica logs each call
    otherwise); an FMI 3.0 FMU logs all its categories (PythonFMU3 files
    its errors under no category); other FMI 2.0 FMUs log at their default.
    """
    categories = [c.name for c in md.logCategories if c.name in _STATUS_CATEGORIES]
    if fmi3:
        categories = []
    logging_on = fmi3 or bool(categories)
    return logging_on, categories


def _fmi2_log(env, instance_name, status, category, message) -> None:
    sink = _SINKS.get(env or 0)
    text = (message or b"").decode("utf-8", "replace")
    if sink is None:
        # an instance created with fmpy's default callbacks: behave like fmpy
        print(f"[{status_text(status).upper()}] {text}")
        return
    sink.append((status, text))


def _fmi2_callbacks(env_id: int):
    """A callbacks struct whose logger files messages under ``env_id``.

    fmpy's native proxy formats the variadic FMI 2.0 log message, but it keeps
    one Python logger for the whole process; that logger is this module's
    dispatcher, which routes by the component environment each instance got.
    """
    global _FMI2_LOGGER
    from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    from fmpy.logging import addLoggerProxy

    if _FMI2_LOGGER is None:
        _FMI2_LOGGER = fmi2CallbackLoggerTYPE(_fmi2_log)
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _FMI2_LOGGER
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory
    callbacks.componentEnvironment = env_id
    addLoggerProxy(ctypes.byref(callbacks))
    return callbacks


def _fmi3_logger(log: deque):
    """An FMI 3.0 ``logMessage`` callback that appends ``(status, text)`` to ``log``."""

    def log_message(env, status, category, message):
        log.append((status, (message or b"").decode("utf-8", "replace")))

    return log_message


def _log_text(log) -> str:
    """The FMU's last warning-or-worse log messages as one line ("" if none)."""
    serious = [m for status, m in log if status >= 1 and m.strip()]
    text = " | ".join(" ".join(m.split()) for m in serious[-5:])
    if len(text) > 600:
        text = text[:597] + "..."
    return f"; FMU log: {text}" if text else ""
