"""``runner fmu info FMU`` and ``runner fmu build``: the command-line side of :mod:`runner.fmu`."""

from __future__ import annotations

import argparse
from pathlib import Path

from blocks.fmu_archive import FMUFileError
from runner.cli.exits import EXIT_INPUT, EXIT_OK, EXIT_SIM, print_error
from runner.fmu.build import FMI_VERSIONS, MODELS, PROJECT_FMUS, BuildError, build_fmus
from runner.fmu.info import fmu_info_text


def add_fmu_commands(subparsers, common: argparse.ArgumentParser) -> None:
    """``runner fmu`` with its sub-commands ``info`` and ``build``."""
    fmu = subparsers.add_parser("fmu", parents=[common], help="inspect and build FMUs")
    fmu_sub = fmu.add_subparsers(dest="fmu_command", metavar="FMU_COMMAND")
    add_info_command(fmu_sub, common)
    add_build_command(fmu_sub, common)


def add_info_command(fmu_subparsers, common=None) -> None:
    """Add ``info`` to the ``runner fmu`` sub-commands (``common``: parent parser with --debug)."""
    parents = [common] if common is not None else []
    info = fmu_subparsers.add_parser(
        "info", parents=parents, help="FMI version, interfaces, platforms and variables of an FMU",
        description="Describe an FMU: FMI version, interfaces, platforms with binaries, default "
                    "experiment, whether this machine can run it, and its variables (with the FMU "
                    "block's port name of each input and output).")
    info.add_argument("fmu", help="the .fmu file")
    info.set_defaults(handler=cmd_fmu_info)


def cmd_fmu_info(args) -> int:
    """Print the report; a bad FMU is one line on stderr and exit code 2."""
    try:
        text = fmu_info_text(args.fmu)
    except FMUFileError as exc:
        print_error(str(exc))
        return EXIT_INPUT
    print(text)
    return EXIT_OK


def add_build_command(fmu_subparsers, common=None) -> None:
    """Add ``build`` to the ``runner fmu`` sub-commands (``common``: parent parser with --debug).

    ``runner fmu build [--out DIR] [--fmi-version V] [MODEL...]``: exit code 0
    when built, 2 for bad input (one line), 1 when the compiler fails (its
    output follows the one-line error).
    """
    parents = [common] if common is not None else []
    build = fmu_subparsers.add_parser(
        "build", parents=parents, help="build the design-study plants as FMUs into fmus/",
        description="Compile the six design-study plants (fmus/src) into FMI 2.0 and FMI 3.0 co-simulation "
                    "FMUs with the C compiler ($CC, else gcc, cc or clang): fmus/<Model>_fmi2.fmu and "
                    "fmus/<Model>_fmi3.fmu.")
    build.add_argument("models", nargs="*", metavar="MODEL", help=f"plants to build (default all: {', '.join(MODELS)})")
    build.add_argument("--out", metavar="DIR", help="output folder (default: the project's fmus/)")
    build.add_argument("--fmi-version", action="append", metavar="VERSION",
                       help="build only this FMI version, 2.0 or 3.0 (repeatable; default both)")
    build.set_defaults(handler=cmd_fmu_build)


def cmd_fmu_build(args) -> int:
    """Build and print one line per FMU; errors are one line on stderr."""
    out = Path(args.out).resolve() if args.out else PROJECT_FMUS
    try:
        paths = build_fmus(out, args.models, args.fmi_version or FMI_VERSIONS)
    except ValueError as exc:
        print_error(str(exc))
        return EXIT_INPUT
    except BuildError as exc:
        print_error(str(exc))
        return EXIT_SIM
    for path in paths:
        print(f"built {_display(path)}")
    return EXIT_OK


def _display(path: Path) -> str:
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)
