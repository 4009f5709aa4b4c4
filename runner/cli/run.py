"""``runner run DIAGRAM``: simulate, log every signal to MCAP, print the response summary."""

from __future__ import annotations

import argparse
import sys
import time
from itertools import accumulate
from pathlib import Path

from runner.cli.diagram_args import add_diagram_arguments, load_diagram
from runner.cli.exits import EXIT_OK
from runner.cli.output_path import check_output_path
from runner.cli.validate import native_code
from runner.errors import InputError, LogFailed


def add_run_command(subparsers, common: argparse.ArgumentParser) -> None:
    run = subparsers.add_parser("run", parents=[common], help="simulate a diagram and log every signal to MCAP")
    add_diagram_arguments(run)
    run.add_argument("-o", "--output", help="MCAP log path (default runs/<name>.mcap)")
    run.add_argument("--t-final", type=float, help="simulated time [s], overriding the diagram's t_final")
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
    run.add_argument("--live", action="store_true",
                     help="serve the run to the Foxglove app over WebSocket while it runs (needs the 'live' extra); "
                          "starts at the first subscription, writes a Foxglove layout beside the log")
    run.add_argument("--live-port", type=int, default=8765, help="WebSocket port of --live (default 8765)")
    run.add_argument("--realtime", type=float, metavar="X", help="with --live: pace the run at X times real time")
    run.set_defaults(handler=cmd_run)


def cmd_run(args) -> int:
    from runner.analysis.metrics import format_table, spec_failures
    from runner.simulation import simulate

    diagram = load_diagram(args)
    out = None
    if not args.no_log:
        out = check_output_path(args.output if args.output is not None else Path("runs") / f"{diagram.name}.mcap")
    if not args.quiet:
        for line in native_code(diagram):
            print(line)
    taps = [] if args.quiet else [_ResponseTap(r, diagram) for r in diagram.responses]
    live = _start_live(args, diagram, out)
    taps = taps + ([live] if live else [])
    bar = None if args.quiet else ProgressBar(diagram.n_steps, diagram.Ts)
    start = time.perf_counter()
    try:
        result = simulate(diagram, log_path=out, taps=taps, progress=bar, progress_every=max(diagram.n_steps // 200, 1),
                          metadata={"overrides": ";".join(args.set),
                                                "block_overrides": ";".join(args.set_block)}, engine=args.engine)
    except KeyboardInterrupt:
        if out is not None and out.exists():
            print(f"log: {out} (finalized up to the stop)", file=sys.stderr)
        raise
    finally:
        if bar is not None:
            bar.close()
        if live is not None:
            live.close()
    elapsed = time.perf_counter() - start
    if result.error is not None:
        if out is not None and not isinstance(result.error, LogFailed):
            print(f"log: {out} ({result.steps} steps, finalized up to the failure)", file=sys.stderr)
        raise result.error
    if not args.quiet:
        us = result.loop_seconds / max(result.steps, 1) * 1e6
        load = f"; machine code loaded in {result.load_seconds:.2f} s" if result.engine == "numba" else ""
        print(f"{diagram.name}: {result.steps} steps of {diagram.Ts:g} s to t = {result.t[-1]:g} s "
              f"in {elapsed:.2f} s (the step loop {result.loop_seconds:.2f} s, {us:.1f} us/step{load}; "
              f"{_engine_text(result)})")
        if diagram.responses:
            metrics = [tap.tracker.result() for tap in taps]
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


def _start_live(args, diagram, out):
    """The Foxglove server of ``--live`` (with its layout written beside the log), or None."""
    if args.realtime is not None and (not args.live or not args.realtime > 0):
        raise InputError("--realtime X paces a --live run: add --live, with X > 0")
    if not args.live:
        return None
    try:
        from runner.live import LiveServer
    except ImportError as exc:
        raise InputError(f"--live needs foxglove-sdk ({exc}): pip install 'fmu-runner[live]'") from None
    from runner.viz.foxglove_layout import write_layout

    layout = write_layout(diagram, (out or Path("runs") / diagram.name).with_suffix(".layout.json"))
    try:
        live = LiveServer(diagram, port=args.live_port, realtime=args.realtime)
    except RuntimeError as exc:  # the SDK's error when the port is taken
        raise InputError(f"--live: cannot serve on port {args.live_port}: {exc}") from None
    print(f"live: {live.url} (Foxglove: Open connection -> Foxglove WebSocket); the run starts at the first "
          f"subscription; layout: {layout}", file=sys.stderr, flush=True)
    return live


def _engine_text(result) -> str:
    if not result.fallback:
        return f"{result.engine} engine"
    names = ", ".join(result.fallback)
    return f"compiled engine; without a compiled form, run as numpy: {names}"


class _ResponseTap:
    """A response's metrics as the run goes (:class:`~runner.simulation.Tap`): its signals'
    first components, batch row 0, fed to a :class:`~runner.analysis.metrics.ResponseTracker`."""

    def __init__(self, response, diagram):
        from runner.analysis.metrics import ResponseTracker

        self.ports = [p for p in (response.reference, response.output, response.effort) if p is not None]
        widths = [diagram.blocks[b].out_width[q] for b, q in self.ports]
        self._first = list(accumulate(widths[:-1], initial=0))
        self.tracker = ResponseTracker(response.name, response.limit)

    def feed(self, t, values):
        self.tracker.feed(t, *(values[:, 0, c] for c in self._first))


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
