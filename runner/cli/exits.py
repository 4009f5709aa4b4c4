"""Exit codes of every `runner` command, and the one way an error reaches the user."""

from __future__ import annotations

import sys

#: 0 success, 1 simulation failure (the log finalized up to the failing step), 2 invalid
#: input (diagram, file, option), 130 interrupted (Ctrl-C); 143 (SIGTERM) and 129 (SIGHUP) come
#: from :mod:`runner.errors` (``Interrupted.exit_code``).
EXIT_OK, EXIT_SIM, EXIT_INPUT, EXIT_INTERRUPT = 0, 1, 2, 130


def print_error(message: str) -> None:
    """One line on stderr, ``error: ...``."""
    print(f"error: {message}", file=sys.stderr)
