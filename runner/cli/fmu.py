"""``runner fmu info FMU``: the command-line side of :mod:`runner.fmu_info`."""

from __future__ import annotations

import sys

EXIT_OK, EXIT_INPUT = 0, 2


def add_fmu_commands(subparsers, common=None) -> None:
    """Add ``info`` to the ``runner fmu`` sub-commands (``common``: parent parser with --debug)."""
    parents = [common] if common is not None else []
    info = subparsers.add_parser(
        "info", parents=parents, help="FMI version, interfaces, platforms and variables of an FMU",
        description="Describe an FMU: FMI version, interfaces, platforms with binaries, default "
                    "experiment, whether this machine can run it, and its variables (with the FMU "
                    "block's port name of each input and output).")
    info.add_argument("fmu", help="the .fmu file")
    info.set_defaults(handler=cmd_fmu_info)


def cmd_fmu_info(args) -> int:
    """Print the report; a bad FMU is one line on stderr and exit code 2."""
    from blocks.fmu_archive import FMUFileError
    from runner.fmu_info import fmu_info_text

    try:
        text = fmu_info_text(args.fmu)
    except FMUFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    print(text)
    return EXIT_OK
