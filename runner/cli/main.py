"""The `runner` command line: the parser of every command, and the one place that turns errors into exit codes.

Exit codes (:mod:`runner.cli.exits`): 0 success, 1 simulation failure, 2 invalid input
(diagram, file, option), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM), 129 hung up
(SIGHUP). Errors are one line each, without a
traceback unless ``--debug``.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import warnings

from runner.cli.blocks import add_blocks_command
from runner.cli.draw import add_draw_command
from runner.cli.exits import EXIT_INPUT, EXIT_INTERRUPT, EXIT_OK, EXIT_SIM, print_error
from runner.cli.fmu import add_fmu_commands
from runner.cli.info import add_info_command
from runner.cli.linearize import add_linearize_command
from runner.cli.margins import add_margins_command
from runner.cli.plot import add_plot_commands
from runner.cli.run import add_run_command
from runner.cli.ssp import add_ssp_commands
from runner.cli.sweep import add_sweep_command
from runner.cli.validate import add_validate_command
from runner.errors import DiagramError, InputError, Interrupted, LogWriterError, SimulationError
from runner.signals import STOPS, raise_interrupted


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help(sys.stderr)
        return EXIT_INPUT
    in_main_thread = threading.current_thread() is threading.main_thread()
    stops = STOPS if in_main_thread else ()
    previous = {signum: signal.signal(signum, raise_interrupted) for signum in stops}
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _print_warning
            return args.handler(args)
    except DiagramError as exc:
        for problem in exc.problems:
            print_error(str(problem))
        if args.debug:
            raise
        return EXIT_INPUT
    except InputError as exc:
        print_error(str(exc))
        return EXIT_INPUT
    except (SimulationError, LogWriterError) as exc:
        print_error(str(exc))
        if args.debug:
            raise
        return EXIT_SIM
    except Interrupted as exc:
        print(f"\n{exc.reason}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except BrokenPipeError:
        # The reader went away (`runner fmu info X | head`): not an error of ours.
        sys.stderr.close()
        return EXIT_OK
    except OSError as exc:
        if exc.filename is None or args.debug:
            raise
        # a file named on the command line or in the diagram that cannot be read or written
        print_error(f"'{exc.filename}': {exc.strerror or exc}")
        return EXIT_INPUT
    except Exception as exc:  # an unexpected failure still gets one line, not a traceback
        if args.debug:
            raise
        print_error(f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)")
        return EXIT_SIM
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _print_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line, ``warning: <text>``, not Python's file, line and source."""
    print(f"warning: {' '.join(str(message).split())}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", help="show Python tracebacks on errors")
    parser = argparse.ArgumentParser(prog="runner", parents=[common],
                                     description="Block-diagram and FMU co-simulation runtime for control design.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (add_run_command, add_validate_command, add_blocks_command, add_info_command, add_fmu_commands,
                add_plot_commands, add_sweep_command, add_draw_command, add_ssp_commands,
                add_linearize_command, add_margins_command):
        add(sub, common)
    return parser
