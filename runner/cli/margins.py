"""``runner margins DIAGRAM --at BLOCK.PORT``: gain and phase margins of the loop opened at a signal."""

from __future__ import annotations

import argparse
import json

from runner.cli.diagram_args import add_diagram_arguments, load_diagram
from runner.cli.exits import EXIT_OK
from runner.errors import InputError


def add_margins_command(subparsers, common: argparse.ArgumentParser) -> None:
    cmd = subparsers.add_parser("margins", parents=[common],
                                help="gain and phase margins of the loop opened at a signal (closed loop 1/(1+L))")
    add_diagram_arguments(cmd)
    cmd.add_argument("--at", required=True, metavar="BLOCK.PORT",
                     help="signal where the loop is opened (an output or an input port, width 1)")
    cmd.add_argument("--time", type=float, default=0.0, metavar="T",
                     help="time of the operating point on the run's trajectory [s] (default 0)")
    cmd.add_argument("--json", action="store_true", help="print the margins as JSON")
    cmd.add_argument("--plot", metavar="FILE.png", help="write the Bode plot of L with its margins")
    cmd.set_defaults(handler=cmd_margins)


def cmd_margins(args) -> int:
    from runner.analysis.linearize import loop_transfer
    from runner.analysis.margins import margins

    diagram = load_diagram(args)
    L = loop_transfer(diagram, args.at, args.time)
    result = margins(L)
    if args.plot is not None:
        from runner.viz.bode import plot_bode
        from runner.viz.plot import PlotError

        try:
            plot_bode(L, result, args.plot, f"{diagram.name}: loop at {args.at}, t = {args.time:g} s")
        except PlotError as exc:
            raise InputError(str(exc)) from None
    if args.json:
        print(json.dumps({"loop_at": args.at, "t": args.time, "Ts": diagram.Ts, **result.as_json()}))
        return EXIT_OK
    print(f"{diagram.name}: loop opened at {args.at}, t = {args.time:g} s, Ts = {diagram.Ts:g} s "
          f"(L with negative feedback, closed loop 1/(1+L))")
    print(f"gain margin:  {result.gain_margin_db:.4g} dB" + _at(result.phase_crossover_rad_s,
                                                              result.gain_margins_db, result.gain_margin_db))
    print(f"phase margin: {result.phase_margin_deg:.4g} deg" + _at(result.gain_crossover_rad_s,
                                                                result.phase_margins_deg, result.phase_margin_deg))
    print("phase crossovers [rad/s]: " + _list(result.phase_crossover_rad_s, result.gain_margins_db, "dB"))
    print("gain crossovers [rad/s]:  " + _list(result.gain_crossover_rad_s, result.phase_margins_deg, "deg"))
    if args.plot is not None:
        print(f"plot: {args.plot}")
    return EXIT_OK


def _at(frequencies: list[float], values: list[float], smallest: float) -> str:
    return next((f" at {w:.4g} rad/s" for w, v in zip(frequencies, values) if v == smallest), "")


def _list(frequencies: list[float], values: list[float], unit: str) -> str:
    return ", ".join(f"{w:.4g} ({v:.4g} {unit})" for w, v in zip(frequencies, values)) or "none"
