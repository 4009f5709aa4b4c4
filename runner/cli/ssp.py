"""``runner ssp import SYSTEM.ssp -o DIAGRAM.json``: an SSP of connected FMUs as a diagram."""

from __future__ import annotations

import argparse

from runner.cli.exits import EXIT_OK


def add_ssp_commands(subparsers, common: argparse.ArgumentParser) -> None:
    ssp = subparsers.add_parser("ssp", parents=[common], help="SSP (System Structure and Parameterization) tools")
    sub = ssp.add_subparsers(dest="ssp_command", metavar="COMMAND", required=True)
    imp = sub.add_parser("import", parents=[common],
                         help="turn an SSP into a diagram: components as FMU blocks, connections as wires")
    imp.add_argument("ssp", help="the .ssp archive")
    imp.add_argument("-o", "--output", required=True, metavar="DIAGRAM.json",
                     help="diagram to write; the FMUs are extracted beside it")
    imp.add_argument("--ts", type=float, help="sample time [s] (default: the FMUs' default experiment step)")
    imp.add_argument("--t-final", type=float, help="simulated time [s] (default: the SSP's default experiment)")
    imp.set_defaults(handler=cmd_ssp_import)


def cmd_ssp_import(args) -> int:
    from runner.fmu.ssp import import_ssp

    from runner.cli.output_path import check_output_path

    out = import_ssp(args.ssp, check_output_path(args.output), Ts=args.ts, t_final=args.t_final)
    print(f"{out}: run it with `runner run {out}`")
    return EXIT_OK
