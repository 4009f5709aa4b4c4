"""``runner sweep``: Monte Carlo and parameter sweeps (the work is in :mod:`runner.analysis.sweep`).

::

    runner sweep DIAGRAM -o OUTDIR [--samples N] [--seed S] [--alpha A] [--vary NAME=DIST]...
                 [--batch-size B] [--set NAME=VALUE]... [--t-final T]
                 [--workers N | --scheduler tcp://HOST:PORT] [--format csv|parquet] [--band-points P]

Writes ``OUTDIR/samples.csv`` (or ``.parquet``), ``OUTDIR/bands.mcap`` and
``OUTDIR/summary.json``, and prints the pass rate, the metric percentiles and
the worst sample with the ``runner run`` command that re-runs it alone.
Exit codes as ``runner run``: 2 for bad input (option, parameter name,
unreachable scheduler), 1 for a cluster that failed during the sweep. A
sample that fails does not fail the sweep; it is a row of the table.
"""

from __future__ import annotations

import argparse
import shlex
import sys


def add_sweep_command(subparsers, common: argparse.ArgumentParser) -> None:
    """Register ``runner sweep`` on the ``runner`` subparsers."""
    p = subparsers.add_parser(
        "sweep", parents=[common], help="run many samples of a diagram (alpha uncertainty, parameter sweeps)",
        description="Run N samples of a diagram batched (alpha uncertainty, --vary parameters) and write a "
                    "per-sample table, percentile bands and a summary.")
    p.add_argument("diagram", help="diagram JSON file")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory")
    p.add_argument("--samples", type=int, metavar="N",
                   help="number of samples (default: the list/grid combinations, once each)")
    p.add_argument("--seed", type=int, metavar="S", help="sweep seed (default: the diagram's seed)")
    p.add_argument("--alpha", type=float, metavar="A",
                   help="the book's uncertainty: alpha = A on every block with an 'alpha' parameter (the "
                        "plants); each sample draws its own plant")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=DIST",
                   help="vary a diagram parameter: uniform(a,b), normal(mu,sigma) (random), list(v1,...), "
                        "grid(a,b,n) (cartesian product of all lists/grids, cycled over the samples); repeatable")
    p.add_argument("--batch-size", type=int, metavar="B",
                   help="samples per chunk: one batch, the unit of work on a cluster, part of the seeding "
                        "(default 1000; use at most N/workers on Dask, less for long runs: a chunk keeps its "
                        "response signals at every step)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a diagram parameter for every sample; repeatable")
    p.add_argument("--t-final", type=float, metavar="T", help="simulated time [s] of each sample")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N", help="run on a local Dask cluster of N worker processes")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on the Dask cluster of this scheduler")
    p.add_argument("--format", choices=("csv", "parquet"), default="csv", help="sample table format (default csv)")
    p.add_argument("--band-points", type=int, metavar="P",
                   help="at most P time points in the percentile bands (default 1000)")
    p.add_argument("--engine", choices=("auto", "numba", "interpreted"), default="auto",
                   help="how batches run: numba (the compiled step for every row at once; needs numba and "
                        "every block compiled), interpreted (numpy on the batch dimension), auto (numba "
                        "where it can run; default)")
    p.add_argument("--allow-user-blocks", action="store_true",
                   help="allow block types given as 'module:Class' (runs that Python code)")
    p.add_argument("--allow-outside-data", action="store_true",
                   help="allow data files (a Table's path) outside the diagram's folder")
    p.set_defaults(handler=cmd_sweep)


def cmd_sweep(args) -> int:
    from pathlib import Path

    from runner.cli.exits import EXIT_OK, EXIT_SIM
    from runner.errors import InputError
    from runner.analysis.sweep import DEFAULT_BAND_POINTS, DEFAULT_BATCH_SIZE, SweepSpec
    from runner.analysis.sweep_cluster import ClusterError
    from runner.analysis.sweep_design import SweepError, parse_vary

    try:
        if args.format == "parquet":
            _require_pyarrow()
        spec = SweepSpec(diagram=args.diagram, samples=args.samples, seed=args.seed, alpha=args.alpha,
                         vary=tuple(parse_vary(v) for v in args.vary), set_items=tuple(args.set),
                         t_final=args.t_final,
                         batch_size=DEFAULT_BATCH_SIZE if args.batch_size is None else args.batch_size,
                         band_points=DEFAULT_BAND_POINTS if args.band_points is None else args.band_points,
                         allow_user_blocks=args.allow_user_blocks, allow_outside_data=args.allow_outside_data,
                         engine=args.engine)
        out = Path(args.output)
        if out.exists() and not out.is_dir():
            raise SweepError(f"-o {out}: exists and is not a directory")
        result = _run(spec, args)
    except SweepError as exc:
        raise InputError(str(exc)) from None
    except ClusterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_SIM
    _write_and_report(result, out, args.format)
    return EXIT_OK


def _require_pyarrow() -> None:
    from importlib.util import find_spec

    from runner.analysis.sweep_design import SweepError

    if find_spec("pyarrow") is None:
        raise SweepError("--format parquet needs pyarrow (pip install pyarrow), or use --format csv")


def _run(spec, args):
    from runner.analysis.sweep import run_sweep

    tty = sys.stderr.isatty()

    def progress(done: int, total: int) -> None:
        if tty:
            sys.stderr.write(f"\rchunk {done}/{total}")
            sys.stderr.flush()

    try:
        return run_sweep(spec, workers=args.workers, scheduler=args.scheduler, progress=progress)
    finally:
        if tty:
            sys.stderr.write("\r" + " " * 30 + "\r")


def _write_and_report(result, out, fmt: str) -> None:
    from runner.analysis.sweep_output import rerun_command, unsettled_counts, write_bands, write_summary, write_table

    spec = result.spec
    out.mkdir(parents=True, exist_ok=True)
    table = write_table(result, out / f"samples.{fmt}", fmt)
    bands = write_bands(result, out / "bands.mcap")
    rerun = rerun_command(result, result.worst)
    summary = write_summary(result, out / "summary.json", rerun)
    d = result.diagram
    n = result.n_samples
    per = result.elapsed / n * 1e3
    what = [f"alpha {spec.alpha:g}"] if spec.alpha is not None else []
    what += [f"{name}={dist.text}" for name, dist in spec.vary]
    print(f"{d.name}: {n} samples of {d.t_final:g} s ({', '.join(what) or 'no variation'}), "
          f"{result.n_chunks} chunk{'s' if result.n_chunks > 1 else ''} of <= {min(spec.batch_size, n)}, "
          f"{result.mode}: {result.elapsed:.2f} s ({per:.2f} ms/sample)")
    table_text = _metric_table(result)
    if table_text:
        print(table_text)
    failed = sum(1 for r in result.rows if r["status"] != "ok")
    for name, count in unsettled_counts(result).items():
        if count:
            print(f"{name}: {count} of {n - failed} samples did not settle within 2 % by t = {d.t_final:g} s "
                  "(settle percentiles over the others)")
    passed = result.pass_count
    spec_word = "met the declared spec" if d.responses else "ran to the end (no responses declared)"
    print(f"pass rate: {passed}/{n} ({passed / n:.1%}) {spec_word}")
    if failed:
        print(f"{failed} sample{'s' if failed > 1 else ''} did not run to the end (status non-finite/error, "
              "excluded from the bands)")
    row = result.rows[result.worst]
    if row["met_spec"]:
        verdict = "met its spec" if d.responses else "ran to the end"
    else:
        verdict = row["failures"] or row["status"]
    print(f"worst sample: {row['sample']} (chunk {row['chunk']}, seed {row['seed']}, row {row['row']}): {verdict}")
    errors = ", ".join(f"{r.name} {row[f'{r.name}.ss_error']:.3g}" for r in d.responses
                       if row.get(f"{r.name}.ss_error") is not None)
    if errors:
        print(f"  steady-state error: {errors}")
    params = [f"{name}={row[name]!r}" for name, _ in spec.vary]
    params += [f"{b}.{p}={row[f'{b}.{p}']!r}" for b, p in result.plant_columns]
    if params:
        print(f"  parameters: {', '.join(params)}")
    print(f"  re-run alone: {shlex.join(rerun)}")
    print(f"wrote {table} ({n} rows), {bands} (p5/p50/p95 of {len(result.band_ports)} ports at "
          f"{len(result.band_steps)} times from {result.n_band_samples} samples), {summary}")


def _metric_table(result) -> str:
    """p5/p50/p95 over the samples that ran, per response metric."""
    import numpy as np

    from runner.analysis.sweep import METRICS

    labels = {"rise_time": "rise [s]", "overshoot": "overshoot [%]", "settling_time": "settle [s]",
              "ss_error": "ss error", "peak_effort": "peak |u|"}
    lines = []
    for r in result.diagram.responses:
        cells = []
        for m in METRICS:
            values = [row[f"{r.name}.{m}"] for row in result.rows if row["status"] == "ok"]
            values = [v for v in values if v is not None]
            cells.append("-" if not values else
                         " / ".join(f"{v:.3g}" for v in np.percentile(values, (5, 50, 95))))
        lines.append((r.name, *cells))
    if not lines:
        return ""
    header = ("response (p5 / p50 / p95)", *(labels[m] for m in METRICS))
    rows = [header, *lines]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    text = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in rows]
    return "\n".join(text)
