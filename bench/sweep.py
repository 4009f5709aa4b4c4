"""Monte Carlo sweep of the flagship against the hand-written numpy loop run once per sample.

    python bench/sweep.py [--samples 1000] [--t-final 200] [--alpha 0.2] [--workers 2]
                          [--hand-runs 3] [--json bench/results/sweep.json]

Rows: ``runner sweep`` of ``satellite_loopshape`` (``--alpha``, every sample
its own plant) in-process with the default chunks (1000) and with chunks of
500 and 250 (on the numba backend where numba is installed; the first row
includes numba's compile or cache load), the default chunks on numpy's batch
dimension (``--engine interpreted``), with a continuously varied design
parameter on top (every sample its own diagram), and on a local Dask cluster of ``--workers`` processes (one
chunk per worker; the time includes starting the cluster and importing the
runtime in each worker). Each time covers the sweep and writing its outputs
(table, bands, summary), not Python's start. The sequential baseline is
bench/flagship.py's hand-written numpy loop of the same design, timed over
``--hand-runs`` runs (mean) and extrapolated to ``--samples`` runs. Prints
wall-clock seconds, ms per sample and the speed-up over the sequential loop,
and for the in-process rows the CPU seconds and the same ratio in CPU time
(a fair comparison on a machine other processes are loading); nothing
asserts a time. The issue's targets: 1000 samples of 200 s in under 10 s on 2 cores,
and at least 100x the sequential loop.

:func:`measure` returns the rows as a dict for bench/run.py.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"


def _sweep_seconds(spec, workers: int | None) -> tuple[float, float, object]:
    """Wall-clock and this process's CPU seconds of one sweep with its outputs."""
    from runner.analysis.sweep import run_sweep
    from runner.analysis.sweep_output import rerun_command, write_bands, write_summary, write_table

    start, cpu = time.perf_counter(), time.process_time()
    result = run_sweep(spec, workers=workers)
    with tempfile.TemporaryDirectory() as tmp:
        write_table(result, Path(tmp) / "samples.csv")
        write_bands(result, Path(tmp) / "bands.mcap")
        write_summary(result, Path(tmp) / "summary.json", rerun_command(result, result.worst))
    return time.perf_counter() - start, time.process_time() - cpu, result


def measure(samples: int = 1000, t_final: float = 200.0, alpha: float = 0.2, workers: int = 2,
            hand_runs: int = 3) -> dict:
    """Time the sweep rows and the sequential hand loop; see the module docstring."""
    from flagship import hand_loop

    from runner.diagram.load import load
    from runner.analysis.sweep import DEFAULT_BATCH_SIZE, SweepSpec
    from runner.analysis.sweep_design import parse_vary

    diagram = load(FLAGSHIP, t_final=t_final)
    # the hand loop reads python-control's coefficient layout (G.num[0][0])
    params = {name: v.to_control() if hasattr(v, "to_control") else v for name, v in diagram.parameters.items()}
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(hand_runs):
        hand_loop(params, diagram.Ts, diagram.n_steps)
    hand_one = (time.perf_counter() - start) / hand_runs
    hand_one_cpu = (time.process_time() - cpu) / hand_runs
    hand_all = hand_one * samples

    base = dict(diagram=str(FLAGSHIP), samples=samples, seed=0, alpha=alpha, t_final=t_final)
    variants = [
        (f"in-process, default chunks of {DEFAULT_BATCH_SIZE}", SweepSpec(**base), None),
        ("in-process, chunks of 500", SweepSpec(**base, batch_size=500), None),
        ("in-process, chunks of 250", SweepSpec(**base, batch_size=250), None),
        (f"in-process, numpy batches of {DEFAULT_BATCH_SIZE} (--engine interpreted)",
         SweepSpec(**base, engine="interpreted"), None),
        ("in-process, also --vary tr_th=uniform(0.8,1.2) (a diagram per sample)",
         SweepSpec(**base, vary=(parse_vary("tr_th=uniform(0.8,1.2)"),)), None),
        (f"{workers} local Dask workers, chunks of {-(-samples // workers)}",
         SweepSpec(**base, batch_size=-(-samples // workers)), workers),
    ]
    rows = {}
    for name, spec, n_workers in variants:
        seconds, cpu, result = _sweep_seconds(spec, n_workers)
        rows[name] = {"seconds": seconds, "ms_per_sample": seconds / samples * 1e3,
                      "speedup_vs_sequential_hand_loop": hand_all / seconds,
                      # CPU time of this process: the whole cost in-process, not the workers' on Dask
                      "cpu_seconds_this_process": cpu,
                      "cpu_speedup_vs_sequential_hand_loop":
                          hand_one_cpu * samples / cpu if n_workers is None else None,
                      "pass_rate": result.pass_count / result.n_samples}
    return {
        "samples": samples, "t_final": t_final, "steps_per_sample": diagram.n_steps + 1, "alpha": alpha,
        "cpus": os.cpu_count(),
        "hand_loop_seconds_per_run": hand_one, "hand_loop_cpu_seconds_per_run": hand_one_cpu,
        "hand_loop_runs_timed": hand_runs, "load_average_1min": os.getloadavg()[0],
        "sequential_hand_loop_seconds_extrapolated": hand_all,
        "rows": rows,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--t-final", type=float, default=200.0)
    ap.add_argument("--alpha", type=float, default=0.2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--hand-runs", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "results" / "sweep.json"))
    args = ap.parse_args()
    res = measure(args.samples, args.t_final, args.alpha, args.workers, args.hand_runs)
    print(f"sweep of satellite_loopshape: {res['samples']} samples x {res['steps_per_sample']} steps "
          f"(t_final {res['t_final']:g} s, alpha {res['alpha']:g}), {res['cpus']} CPUs")
    print(f"hand-written numpy loop: {res['hand_loop_seconds_per_run']:.2f} s per run "
          f"(mean of {res['hand_loop_runs_timed']}), x{res['samples']} sequential = "
          f"{res['sequential_hand_loop_seconds_extrapolated']:.0f} s (extrapolated)")
    print(f"load average at the start: {res['load_average_1min']:.2f} (wall times include other processes' use "
          "of the cores; CPU times do not)")
    print(f"{'variant':70s} {'wall s':>8s} {'ms/sample':>10s} {'x sequential':>13s} {'CPU s':>8s} {'x (CPU)':>8s}")
    for name, row in res["rows"].items():
        cpu_ratio = row["cpu_speedup_vs_sequential_hand_loop"]
        print(f"{name:70s} {row['seconds']:8.2f} {row['ms_per_sample']:10.2f} "
              f"{row['speedup_vs_sequential_hand_loop']:13.1f} {row['cpu_seconds_this_process']:8.2f} "
              f"{'-' if cpu_ratio is None else f'{cpu_ratio:.1f}':>8s}")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
