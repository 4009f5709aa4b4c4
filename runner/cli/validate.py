"""``runner validate DIAGRAM``: every problem with its JSON path, or the schedule."""

from __future__ import annotations

import argparse
from pathlib import Path

from runner.cli.diagram_args import add_diagram_arguments, load_diagram
from runner.cli.exits import EXIT_OK


def add_validate_command(subparsers, common: argparse.ArgumentParser) -> None:
    val = subparsers.add_parser("validate", parents=[common], help="check a diagram without running it")
    add_diagram_arguments(val)
    val.set_defaults(handler=cmd_validate)


def native_code(diagram) -> list[str]:
    """What native code a run of ``diagram`` loads: one line per FMU block (binary, SHA-256)."""
    return [blk.native_code() for blk in diagram.blocks.values() if hasattr(blk, "native_code")]


def cmd_validate(args) -> int:
    diagram = load_diagram(args)
    n_ports = sum(len(b.output_ports) for b in diagram.blocks.values())
    print(f"{args.diagram}: valid ({len(diagram.blocks)} blocks, {n_ports} output ports, "
          f"{diagram.n_steps} steps of {diagram.Ts:g} s)")
    print("order: " + " -> ".join(diagram.order))
    for line in native_code(diagram):
        print(line)
    print(f"picture: runner draw {args.diagram} -o {Path(args.diagram).stem}.svg")
    return EXIT_OK
