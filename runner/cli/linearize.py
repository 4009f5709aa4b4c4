"""``runner linearize DIAGRAM --input B.P --output B.P``: the diagram's discrete-time linear model."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from runner.cli.diagram_args import add_diagram_arguments, load_diagram
from runner.cli.exits import EXIT_OK
from runner.cli.output_path import check_output_path


def add_linearize_command(subparsers, common: argparse.ArgumentParser) -> None:
    cmd = subparsers.add_parser("linearize", parents=[common],
                                help="linearize the diagram's step around its trajectory (A, B, C, D at Ts)")
    add_diagram_arguments(cmd)
    cmd.add_argument("--input", action="append", required=True, metavar="BLOCK.PORT",
                     help="signal where an additive perturbation enters (an output or an input port); repeatable")
    cmd.add_argument("--output", action="append", required=True, metavar="BLOCK.PORT",
                     help="signal read (an output or an input port); repeatable")
    cmd.add_argument("--at", type=float, default=0.0, metavar="T",
                     help="time of the operating point on the run's trajectory [s] (default 0)")
    out = cmd.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print the model as JSON")
    out.add_argument("-o", dest="out", metavar="FILE.json", help="write the model as JSON to FILE")
    cmd.set_defaults(handler=cmd_linearize)


def model_json(sys, diagram, at: float) -> dict:
    """The model as JSON: Ts, the operating time, names (``block.port``) and A, B, C, D."""
    def names(labels):
        return [label.replace(":", ".", 1) for label in labels]

    return {"diagram": diagram.name, "Ts": diagram.Ts, "t": at, "inputs": names(sys.input_labels),
            "outputs": names(sys.output_labels), "states": names(sys.state_labels),
            **{key: np.asarray(getattr(sys, key)).tolist() for key in "ABCD"}}


def cmd_linearize(args) -> int:
    from runner.analysis.linearize import linearize

    if args.out is not None:
        check_output_path(args.out)
    diagram = load_diagram(args)
    sys = linearize(diagram, args.input, args.output, args.at)
    model = model_json(sys, diagram, args.at)
    if args.json:
        print(json.dumps(model))
    elif args.out is not None:
        Path(args.out).write_text(json.dumps(model, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.out}")
    else:
        print(_text(model, sys))
    return EXIT_OK


def _text(model: dict, sys) -> str:
    poles = np.linalg.eigvals(sys.A) if sys.nstates else np.zeros(0)
    radius = float(np.max(np.abs(poles), initial=0.0))
    lines = [f"{model['diagram']}: linearized at t = {model['t']:g} s, Ts = {model['Ts']:g} s, "
             f"{sys.nstates} states, largest |pole| = {radius:.6g} "
             f"({'stable' if radius < 1 else 'not stable'})",
             "inputs:  " + ", ".join(model["inputs"]),
             "outputs: " + ", ".join(model["outputs"]),
             "states:  " + ", ".join(model["states"])]
    with np.printoptions(precision=6, suppress=True, linewidth=110):
        for key in "ABCD":
            lines.append(f"{key} =\n{np.asarray(model[key])}")
    return "\n".join(lines)
