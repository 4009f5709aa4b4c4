"""The one check every command makes of a file it is told to write (``-o``)."""

from __future__ import annotations

from pathlib import Path

from runner.errors import OutputError


def check_output_path(path) -> Path:
    """``path`` as the file a command writes, or :class:`OutputError` (exit code 2) naming it.

    Files are written to a temporary name beside the target and renamed over it (or
    written in place by a library), so the target must be a regular file or not exist: a
    device node, a FIFO or a socket given as ``-o`` would otherwise be replaced by a file
    (``-o /dev/null`` as root) or read from forever. A name ending in ``/`` names a folder.
    """
    if str(path) == "":
        raise OutputError("output path is empty")
    if str(path).endswith(("/", "\\")):
        raise OutputError(f"output '{path}' names a folder; give a file path")
    path = Path(path)
    try:
        if path.is_dir():
            raise OutputError(f"output '{path}' is a directory")
        if path.exists() and not path.is_file():
            raise OutputError(f"output '{path}' is not a regular file (a device, FIFO or socket); give a file path")
        for folder in path.parents:
            if folder.exists():
                if not folder.is_dir():
                    raise OutputError(f"output '{path}': '{folder}' is not a folder")
                break
    except OSError as exc:  # a name too long, a folder that cannot be searched
        raise OutputError(f"output '{path}': {exc.strerror or exc}") from None
    return path
