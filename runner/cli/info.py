"""``runner info LOG``: channels, message counts, metadata and run status of an MCAP log."""

from __future__ import annotations

import argparse
from pathlib import Path

from runner.cli.exits import EXIT_OK
from runner.errors import InputError


def add_info_command(subparsers, common: argparse.ArgumentParser) -> None:
    info = subparsers.add_parser("info", parents=[common], help="describe an MCAP log written by `runner run`")
    info.add_argument("log")
    info.set_defaults(handler=cmd_info)


def cmd_info(args) -> int:
    path = Path(args.log)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    from runner.log.reader import describe

    try:
        text = describe(path)
    except Exception as exc:  # the mcap reader raises several types for a file that is not MCAP
        raise InputError(f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})") from None
    print(text)  # a closed pipe (`runner info LOG | head`) is not a bad file: main() ends quietly
    return EXIT_OK
