"""``runner blocks [TYPE ...]``: the block library's equations, ports, parameters and units."""

from __future__ import annotations

import argparse

from runner.cli.exits import EXIT_OK
from runner.errors import InputError


def add_blocks_command(subparsers, common: argparse.ArgumentParser) -> None:
    blk = subparsers.add_parser("blocks", parents=[common], help="list every block type with its ports and parameters")
    blk.add_argument("names", nargs="*", help="only these types")
    blk.set_defaults(handler=cmd_blocks)


def cmd_blocks(args) -> int:
    from runner.diagram.blockdoc import describe_blocks

    try:
        text = describe_blocks(args.names)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    print(text)
    return EXIT_OK
