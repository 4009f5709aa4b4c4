"""`runner sweep` as a user runs it: output files, the summary, the worst sample's re-run, Dask modes."""

from __future__ import annotations

import csv
import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest

from runner import read_log
from tests.waiting import wait_until
from runner.analysis.sweep import SweepSpec, run_sweep
from runner.analysis.sweep_design import parse_vary
from tests.e2e.python_block import flagship_with_a_python_block

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"
needs_dask = pytest.mark.skipif(find_spec("distributed") is None,
                                reason="needs dask[distributed] (the sweep extra)")
SMALL = ["--samples", "24", "--seed", "5", "--alpha", "0.2", "--t-final", "10", "--batch-size", "8",
         "--vary", "tr_th=list(0.9,1.1)", "--band-points", "200"]


def cli(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "runner.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def rerun_line(stdout: str) -> list[str]:
    line = next(l for l in stdout.splitlines() if l.strip().startswith("re-run alone: "))
    return shlex.split(line.split("re-run alone: ", 1)[1])


def test_sweep_writes_table_bands_summary_and_the_worst_sample_reruns_exactly(tmp_path):
    out = tmp_path / "out"
    proc = cli("sweep", FLAGSHIP, "-o", out, *SMALL)
    assert proc.returncode == 0, proc.stderr
    assert "pass rate: " in proc.stdout and "worst sample: " in proc.stdout
    with open(out / "samples.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["sample"]) for r in rows] == list(range(24))
    assert [float(r["tr_th"]) for r in rows] == [0.9, 1.1] * 12
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples"] == 24 and summary["passed"] == sum(r["met_spec"] == "True" for r in rows)
    worst = summary["worst"]["sample"]
    assert f"worst sample: {worst} " in proc.stdout

    bands = read_log(out / "bands.mcap")
    assert bands.status == "ok" and len(bands.t) <= 200
    assert {"p5/satellite.phi", "p50/satellite.phi", "p95/satellite.phi"} <= set(bands.signals)
    assert np.all(bands["p5/satellite.phi"] <= bands["p50/satellite.phi"])
    assert np.all(bands["p50/satellite.phi"] <= bands["p95/satellite.phi"])

    argv = rerun_line(proc.stdout)
    assert argv[:3] == ["runner", "run", str(FLAGSHIP)]
    log_path = tmp_path / "rerun.mcap"
    rerun = cli(*argv[1:], "-o", log_path, "--quiet")
    assert rerun.returncode == 0, rerun.stderr
    log = read_log(log_path)
    # the same sample from the library, with its whole trajectory kept
    spec = SweepSpec(str(FLAGSHIP), samples=24, seed=5, alpha=0.2, t_final=10.0, batch_size=8,
                     vary=(parse_vary("tr_th=list(0.9,1.1)"),), band_points=200)
    result = run_sweep(spec, trace=[worst])
    col = 0
    for (b, p), w in zip(result.band_ports, result.band_widths):
        np.testing.assert_array_equal(log[f"{b}.{p}"].reshape(len(log.t), -1), result.traces[worst][:, col:col + w],
                                      err_msg=f"{b}.{p}")
        col += w
    assert float(rows[worst]["phi.ss_error"]) == result.rows[worst]["phi.ss_error"]


def test_parquet_table(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    proc = cli("sweep", FLAGSHIP, "-o", tmp_path, "--samples", "3", "--alpha", "0.2", "--t-final", "2",
               "--format", "parquet")
    assert proc.returncode == 0, proc.stderr
    table = pq.read_table(tmp_path / "samples.parquet")
    assert table.num_rows == 3
    assert {"satellite.Js", "phi.ss_error", "met_spec"} <= set(table.column_names)


@pytest.mark.parametrize("args, message", [
    (["--samples", "5", "--vary", "Js=uniform(4)"],
     "error: --vary Js=uniform(4): uniform takes 2 numbers (a, b), got 1"),
    (["--samples", "5", "--vary", "Jss=uniform(4,6)"],
     "error: --vary Jss: the diagram has no parameter 'Jss' (did you mean 'Js'"),
    (["--samples", "0"], "error: --samples must be at least 1, got 0"),
    (["--samples", "5", "--set", "Jz=3"], "--set Jz: the diagram has no parameter 'Jz'"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    proc = cli("sweep", FLAGSHIP, "-o", tmp_path / "o", *args)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@needs_dask
def test_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    start = time.monotonic()
    proc = cli("sweep", FLAGSHIP, "-o", tmp_path / "o", "--samples", "2", "--t-final", "1",
               "--scheduler", f"tcp://127.0.0.1:{free_port()}", timeout=90)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: --scheduler tcp://127.0.0.1:")
    assert "cannot connect" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert time.monotonic() - start < 60


# -- the same numbers in every execution mode -----------------------------------------------

def start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=15)


def scheduler_with_workers(tmp_path, n: int) -> tuple[str, list[subprocess.Popen]]:
    """A Dask scheduler and n workers on loopback, as subprocesses of the test."""
    info = tmp_path / "scheduler.json"
    procs = [start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                    "--no-dashboard", "--scheduler-file", str(info)])]
    try:
        def written() -> bool:
            assert procs[0].poll() is None, "the scheduler exited"
            return info.exists() and bool(info.read_text().strip())

        assert wait_until(written), "the scheduler did not write its address within 60 s"
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs += [start([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                         "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{i}"]) for i in range(n)]
    except BaseException:
        stop(procs)
        raise
    return address, procs


@pytest.mark.slow
@needs_dask
def test_in_process_local_workers_and_a_scheduler_give_identical_results(tmp_path):
    outs = {mode: tmp_path / mode for mode in ("inproc", "workers", "scheduler")}
    proc = cli("sweep", FLAGSHIP, "-o", outs["inproc"], *SMALL)
    assert proc.returncode == 0, proc.stderr
    assert "in-process" in proc.stdout
    proc = cli("sweep", FLAGSHIP, "-o", outs["workers"], *SMALL, "--workers", "2", timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "2 local Dask workers" in proc.stdout
    address, procs = scheduler_with_workers(tmp_path, 2)
    try:
        proc = cli("sweep", FLAGSHIP, "-o", outs["scheduler"], *SMALL, "--scheduler", address, timeout=300)
    finally:
        stop(procs)
    assert proc.returncode == 0, proc.stderr
    assert f"Dask scheduler {address}" in proc.stdout
    reference = {name: (outs["inproc"] / name).read_bytes() for name in ("samples.csv", "bands.mcap")}
    for mode in ("workers", "scheduler"):
        for name, data in reference.items():
            assert (outs[mode] / name).read_bytes() == data, f"{mode}: {name} differs from in-process"


@pytest.mark.slow
@needs_dask
def test_fmu_sweep_is_identical_on_local_workers(tmp_path):
    from runner.fmu.build import build_fmus

    build_fmus(tmp_path / "fmus", ["Satellite"], ["2.0"])
    (tmp_path / "diagrams").mkdir()
    diagram = tmp_path / "diagrams" / "satellite_loopshape_fmu.json"
    diagram.write_text((ROOT / "diagrams" / "satellite_loopshape_fmu.json").read_text())
    args = ["--samples", "6", "--seed", "2", "--t-final", "3", "--batch-size", "2", "--vary", "Js=list(4.5,5,5.5)"]
    a = cli("sweep", diagram, "-o", tmp_path / "a", *args)
    b = cli("sweep", diagram, "-o", tmp_path / "b", *args, "--workers", "2", timeout=300)
    assert a.returncode == 0, a.stderr
    assert b.returncode == 0, b.stderr
    for name in ("samples.csv", "bands.mcap"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


@pytest.mark.parametrize("engine", ["interpreted", "numba"])
def test_engine_option_picks_how_batches_run(tmp_path, engine):
    pytest.importorskip("numba")
    proc = cli("sweep", FLAGSHIP, "-o", tmp_path, "--samples", "4", "--alpha", "0.2", "--t-final", "2",
               "--engine", engine)
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "samples.csv") as f:
        assert {r["engine"] for r in csv.DictReader(f)} == {engine}
    assert f"--engine {engine}" in proc.stdout  # the re-run line replays it on the same engine


def test_engine_numba_refusal_is_one_line_and_exit_2(tmp_path):
    pytest.importorskip("numba")
    path = flagship_with_a_python_block(tmp_path)
    proc = cli("sweep", path, "-o", tmp_path / "o", "--samples", "2", "--alpha", "0.1", "--engine", "numba",
               "--allow-user-blocks")
    assert proc.returncode == 2
    assert proc.stderr == "error: --engine numba: blocks without a compiled form: half\n"
    assert not (tmp_path / "o").exists()
