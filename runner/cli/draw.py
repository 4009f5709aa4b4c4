"""``runner draw DIAGRAM -o FILE.svg|png``: a picture of the diagram (blocks, ports, wires, feedback)."""

from __future__ import annotations

import argparse

from runner.cli.diagram_args import add_diagram_arguments, load_diagram
from runner.cli.exits import EXIT_OK


def add_draw_command(subparsers, common: argparse.ArgumentParser) -> None:
    draw = subparsers.add_parser("draw", parents=[common],
                                 help="draw a diagram: blocks, ports, wires, feedback returning below")
    add_diagram_arguments(draw)
    draw.add_argument("-o", "--output", metavar="FILE.svg",
                      help="picture file, .svg or .png (default: the diagram's name with .svg)")
    draw.set_defaults(handler=cmd_draw)


def cmd_draw(args) -> int:
    from pathlib import Path

    from runner.viz.draw import check_format, draw_diagram

    from runner.cli.output_path import check_output_path

    # before loading: a typo costs nothing
    out = check_format(check_output_path(args.output or f"{Path(args.diagram).stem}.svg"))
    diagram = load_diagram(args)
    print(draw_diagram(diagram, out))
    return EXIT_OK
