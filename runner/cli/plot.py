"""The ``runner plot`` and ``runner animate`` commands.

:func:`add_plot_commands` registers both on the ``runner`` subparsers. The handlers
import matplotlib (through :mod:`runner.viz.plot` / :mod:`runner.viz.animate`) only when they
run, so other commands start without it, and turn every problem with the input into
:class:`runner.errors.InputError` (exit code 2).
"""

from __future__ import annotations

import argparse


def add_plot_commands(subparsers, common: argparse.ArgumentParser) -> None:
    """Register ``plot`` and ``animate`` on the ``runner`` subparsers."""
    plot = subparsers.add_parser(
        "plot", parents=[common], help="draw a run log's figure: responses, effort and limits, observer errors")
    plot.add_argument("log", help="MCAP log written by `runner run`")
    plot.add_argument("-o", "--output", metavar="FIG.png",
                      help="figure file, .png/.pdf/.svg/.jpg (default: the log path with .png)")
    plot.add_argument("--signals", action="append", default=[], metavar="A.OUT,B.OUT",
                      help="plot these signals instead, one axis each ('block.port' or 'block.port[i]'); "
                           "comma-separated, repeatable")
    plot.set_defaults(handler=cmd_plot)

    anim = subparsers.add_parser(
        "animate", parents=[common], help="animate the plant of a run log as a GIF, with a live plot")
    anim.add_argument("log", help="MCAP log written by `runner run`")
    anim.add_argument("-o", "--output", metavar="MOVIE.gif",
                      help="GIF file (default: the log path with .gif); a .png with --frame")
    anim.add_argument("--fps", type=float, default=20.0, help="frames per second (default 20)")
    anim.add_argument("--max-frames", type=int, default=300,
                      help="most frames; a longer run plays faster than real time (default 300)")
    anim.add_argument("--duration", type=float, metavar="SECONDS",
                      help="movie length (default: the simulated time, capped by --max-frames)")
    anim.add_argument("--frame", type=float, metavar="T",
                      help="write only the frame at simulated time T [s] as PNG")
    anim.set_defaults(handler=cmd_animate)


def cmd_plot(args) -> int:
    from runner.cli.exits import EXIT_OK
    from runner.errors import InputError
    from runner.viz.plot import PlotError, plot_log

    from runner.cli.output_path import check_output_path

    try:
        out = plot_log(args.log, args.output and check_output_path(args.output), args.signals)
    except PlotError as exc:
        raise InputError(str(exc)) from None
    print(out)
    return EXIT_OK


def cmd_animate(args) -> int:
    from runner.cli.exits import EXIT_OK
    from runner.errors import InputError
    from runner.viz.animate import animate_log, save_frame
    from runner.viz.plot import PlotError

    from runner.cli.output_path import check_output_path

    output = args.output and check_output_path(args.output)
    try:
        if args.frame is not None:
            out = save_frame(args.log, args.frame, output)
        else:
            out = animate_log(args.log, output, fps=args.fps, duration=args.duration,
                              max_frames=args.max_frames)
    except PlotError as exc:
        raise InputError(str(exc)) from None
    print(out)
    return EXIT_OK
