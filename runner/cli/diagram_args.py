"""The options every command that loads a diagram shares, and the loading itself."""

from __future__ import annotations

import argparse


def add_diagram_arguments(parser: argparse.ArgumentParser) -> None:
    """``DIAGRAM``, ``--set``, ``--set-block``, ``--allow-user-blocks`` and ``--allow-outside-data``."""
    parser.add_argument("diagram", help="diagram JSON file")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override a diagram parameter (JSON value or expression); repeatable")
    parser.add_argument("--set-block", action="append", default=[], metavar="BLOCK.PARAM=VALUE",
                        help="override one block's parameter (JSON value or expression over the diagram "
                             "parameters), e.g. satellite.Js=4.5; repeatable")
    parser.add_argument("--allow-user-blocks", action="store_true",
                        help="allow block types given as 'module:Class' (runs that Python code)")
    parser.add_argument("--allow-outside-data", action="store_true",
                        help="allow data files (a Table's path) outside the diagram's folder")


def parameter_overrides(items: list[str]) -> dict:
    from runner.diagram.load import parse_override

    return dict(parse_override(item) for item in items)


def load_diagram(args):
    """The diagram of ``args`` with its overrides (``--t-final`` and ``--seed`` where the command has them)."""
    from runner.diagram.load import load, parse_block_override

    return load(args.diagram, overrides=parameter_overrides(args.set), t_final=getattr(args, "t_final", None),
                seed=getattr(args, "seed", None), allow_user_blocks=args.allow_user_blocks,
                block_overrides=dict(parse_block_override(item) for item in args.set_block),
                allow_outside_data=args.allow_outside_data)
