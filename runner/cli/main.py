"""The `runner` command line; the only module that prints or exits.

Exit codes: 0 success, 1 simulation failure, 2 invalid input (diagram, file,
option), 130 interrupted. Errors are one line each, without a traceback
unless ``--debug``.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

from runner.errors import InputError

EXIT_OK, EXIT_SIM, EXIT_INPUT, EXIT_INTERRUPT = 0, 1, 2, 130

__all__ = ["main", "InputError", "ProgressBar"]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help(sys.stderr)
        return EXIT_INPUT
    from runner.errors import DiagramError, SimulationError, raise_interrupted

    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, raise_interrupted) if in_main_thread else None
    try:
        return args.handler(args)
    except DiagramError as exc:
        for problem in exc.problems:
            print(f"error: {problem}", file=sys.stderr)
        if args.debug:
            raise
        return EXIT_INPUT
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except SimulationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        if args.debug:
            raise
        return EXIT_SIM
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except BrokenPipeError:
        # The reader went away (`runner fmu info X | head`): not an error of ours.
        sys.stderr.close()
        return EXIT_OK
    except Exception as exc:  # an unexpected failure still gets one line, not a traceback
        if args.debug:
            raise
        print(f"error: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return EXIT_SIM
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", help="show Python tracebacks on errors")
    parser = argparse.ArgumentParser(prog="runner", parents=[common],
                                     description="Block-diagram and FMU co-simulation runtime for control design.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser("run", parents=[common], help="simulate a diagram and log every signal to MCAP")
    run.add_argument("diagram", help="diagram JSON file")
    run.add_argument("-o", "--output", help="MCAP log path (default runs/<name>.mcap)")
    run.add_argument("--t-final", type=float, help="simulated time [s], overriding the diagram's t_final")
    run.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="override a diagram parameter (JSON value or expression); repeatable")
    run.add_argument("--set-block", action="append", default=[], metavar="BLOCK.PARAM=VALUE",
                     help="override one block's parameter (JSON value or expression over the diagram "
                          "parameters), e.g. satellite.Js=4.5; repeatable")
    run.add_argument("--seed", type=int, help="seed of noise and parameter draws (overrides the diagram's)")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    run.add_argument("--no-log", action="store_true", help="do not write an MCAP log")
    run.add_argument("--engine", choices=("auto", "compiled", "numba", "interpreted"), default="auto",
                     help="step loop: compiled (generated float code run by Python), numba (the same code "
                          "compiled by numba; needs numba and every block compiled), interpreted (numpy "
                          "blocks), auto (compiled; numba from 500000 steps where it can run; default)")
    run.add_argument("--compile", dest="engine", action="store_const", const="compile",
                     help="the compiled step: on numba where it is installed and every block compiles, "
                          "else as generated Python (whatever the run's length)")
    run.add_argument("--allow-user-blocks", action="store_true",
                     help="allow block types given as 'module:Class' (runs that Python code)")
    run.set_defaults(handler=cmd_run)

    val = sub.add_parser("validate", parents=[common], help="check a diagram without running it")
    val.add_argument("diagram")
    val.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    val.add_argument("--set-block", action="append", default=[], metavar="BLOCK.PARAM=VALUE")
    val.add_argument("--allow-user-blocks", action="store_true")
    val.set_defaults(handler=cmd_validate)

    blk = sub.add_parser("blocks", parents=[common], help="list every block type with its ports and parameters")
    blk.add_argument("names", nargs="*", help="only these types")
    blk.set_defaults(handler=cmd_blocks)

    info = sub.add_parser("info", parents=[common], help="describe an MCAP log written by `runner run`")
    info.add_argument("log")
    info.set_defaults(handler=cmd_info)

    _add_fmu_commands(sub, common)
    from runner.plot_cli import add_plot_commands

    add_plot_commands(sub, common)
    from runner.sweep_cli import add_sweep_command

    add_sweep_command(sub, common)
    return parser


def _add_fmu_commands(sub, common) -> None:
    fmu = sub.add_parser("fmu", parents=[common], help="inspect and build FMUs")
    fmu_sub = fmu.add_subparsers(dest="fmu_command", metavar="FMU_COMMAND")
    from runner import fmu_build, fmu_cli

    fmu_cli.add_fmu_commands(fmu_sub, common)
    fmu_build.add_build_command(fmu_sub, common)


def _overrides(items: list[str]) -> dict:
    from runner.diagram import parse_override

    return dict(parse_override(item) for item in items)


def _load(args):
    from runner.diagram import load, parse_block_override

    return load(args.diagram, overrides=_overrides(args.set), t_final=getattr(args, "t_final", None),
                seed=getattr(args, "seed", None), allow_user_blocks=args.allow_user_blocks,
                block_overrides=dict(parse_block_override(item) for item in args.set_block))


def cmd_validate(args) -> int:
    diagram = _load(args)
    n_ports = sum(len(b.output_ports) for b in diagram.blocks.values())
    print(f"{args.diagram}: valid ({len(diagram.blocks)} blocks, {n_ports} output ports, "
          f"{diagram.n_steps} steps of {diagram.Ts:g} s)")
    print("order: " + " -> ".join(diagram.order))
    return EXIT_OK


def cmd_run(args) -> int:
    from runner.engine import simulate
    from runner.metrics import format_table, response_metrics, spec_failures

    diagram = _load(args)
    out = None
    if not args.no_log:
        out = Path(args.output) if args.output else Path("runs") / f"{diagram.name}.mcap"
        if out.is_dir():
            raise InputError(f"output '{out}' is a directory")
    record = [p for r in diagram.responses for p in (r.reference, r.output, r.effort) if p is not None]
    bar = None if args.quiet else ProgressBar(diagram.n_steps, diagram.Ts)
    start = time.perf_counter()
    try:
        result = simulate(diagram, log_path=out, record=record, progress=bar, progress_every=max(diagram.n_steps // 200, 1),
                          metadata={"overrides": ";".join(args.set),
                                                "block_overrides": ";".join(args.set_block)}, engine=args.engine)
    finally:
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - start
    if result.error is not None:
        if out is not None:
            print(f"log: {out} ({result.steps} steps, finalized up to the failure)", file=sys.stderr)
        raise result.error
    if not args.quiet:
        us = elapsed / max(result.steps, 1) * 1e6
        print(f"{diagram.name}: {result.steps} steps of {diagram.Ts:g} s to t = {result.t[-1]:g} s "
              f"in {elapsed:.2f} s ({us:.1f} us/step, {_engine_text(result)})")
        if diagram.responses:
            metrics = [
                response_metrics(r.name, result.t, _first(result.signals[r.reference]),
                                 _first(result.signals[r.output]),
                                 _first(result.signals[r.effort]) if r.effort else None, r.limit)
                for r in diagram.responses]
            print(format_table(metrics))
            for r, m in zip(diagram.responses, metrics):
                failures = spec_failures(m, r.tr, r.tolerance)
                verdict = "meets its spec" if not failures else "misses its spec: " + "; ".join(failures)
                print(f"{r.name}: {verdict}")
        else:
            print("(declare \"responses\" in the diagram for a response summary)")
        if out is not None:
            print(f"log: {out}")
    return EXIT_OK


def _engine_text(result) -> str:
    if not result.fallback:
        return f"{result.engine} engine"
    names = ", ".join(result.fallback)
    return f"compiled engine; without a compiled form, run as numpy: {names}"


def _first(signal):
    """Batch row 0, first component: the scalar signal of a response."""
    return signal[:, 0, 0]


def cmd_blocks(args) -> int:
    from runner.blockdoc import describe_blocks

    try:
        text = describe_blocks(args.names)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    print(text)
    return EXIT_OK


def cmd_info(args) -> int:
    path = Path(args.log)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    from runner.log import describe

    try:
        print(describe(path))
    except Exception as exc:  # the mcap reader raises several types for a file that is not MCAP
        raise InputError(f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})") from None
    return EXIT_OK


class ProgressBar:
    """A one-line progress bar on stderr, shown once a run has taken more than ``delay`` seconds."""

    def __init__(self, n_steps: int, Ts: float, stream=None, delay: float = 0.5, width: int = 30):
        self.n = max(n_steps, 1)
        self.Ts = Ts
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = stream is not None or (hasattr(self.stream, "isatty") and self.stream.isatty())
        self.start = time.perf_counter()
        self.delay = delay
        self.width = width
        self.shown = False

    def __call__(self, k: int) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        if elapsed < self.delay:
            return
        frac = k / self.n
        filled = int(self.width * frac)
        eta = elapsed * (1 - frac) / frac if frac > 0 else 0.0
        self.stream.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {frac * 100:5.1f} %  "
                          f"t = {k * self.Ts:.4g} s  eta {eta:.1f} s")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\r" + " " * (self.width + 50) + "\r")
            self.stream.flush()


if __name__ == "__main__":
    sys.exit(main())
