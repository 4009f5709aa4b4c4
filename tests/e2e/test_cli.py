"""`runner` as a user runs it: a subprocess per command, exit codes, output files."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import runner
from runner.cli.run import ProgressBar
from tests.e2e.python_block import flagship_with_a_python_block
from tests.waiting import step_marker, wait_for_file

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"


def cli(*args, cwd=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "runner.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


def assert_valid_mcap(path: Path) -> int:
    """Every message readable with CRC checks; returns the message count."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None
        return sum(1 for _ in reader.iter_messages())


def small_loop(tmp_path, t_final=5.0, extra_blocks=None, extra_conn=None, name="loop"):
    doc = {
        "name": name, "Ts": 0.01, "t_final": t_final, "seed": 1,
        "parameters": {"kp": 4.0},
        "blocks": {
            "r": {"type": "Step", "params": {"amplitude": 1.0}},
            "e": {"type": "Sum", "params": {"signs": "+-"}},
            "k": {"type": "Gain", "params": {"K": "kp"}},
            "plant": {"type": "MassSpringDamper"},
            **(extra_blocks or {}),
        },
        "connections": [["r.out", "e.in1"], ["plant.z", "e.in2"], ["e.out", "k.in"], ["k.out", "plant.F"],
                        *(extra_conn or [])],
        "responses": [{"name": "z", "reference": "r.out", "output": "plant.z", "effort": "k.out"}],
    }
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(doc))
    return path


def test_run_writes_log_and_summary(tmp_path):
    path = small_loop(tmp_path)
    out = tmp_path / "out.mcap"
    res = cli("run", path, "-o", out)
    assert res.returncode == 0, res.stderr
    assert "loop: 501 steps of 0.01 s to t = 5 s" in res.stdout
    assert "response" in res.stdout and "\nz " in res.stdout
    assert assert_valid_mcap(out) == 501 * 4
    log = runner.read_log(out)
    assert log.status == "ok"
    np.testing.assert_allclose(log.t, np.arange(501) * 0.01, rtol=0, atol=1e-12)
    # Gain output is kp * error, logged exactly.
    np.testing.assert_allclose(log["k.out"], 4.0 * (log["r.out"] - log["plant.z"]), rtol=0, atol=1e-15)


def test_default_output_path_is_runs_name(tmp_path):
    path = small_loop(tmp_path, t_final=0.1)
    res = cli("run", path, "--quiet", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout == ""
    assert (tmp_path / "runs" / "loop.mcap").is_file()


def test_set_overrides_parameter_and_t_final(tmp_path):
    path = small_loop(tmp_path)
    out = tmp_path / "o.mcap"
    res = cli("run", path, "-o", out, "--set", "kp=10", "--t-final", "1", "--quiet")
    assert res.returncode == 0, res.stderr
    log = runner.read_log(out)
    assert len(log.t) == 101
    np.testing.assert_allclose(log["k.out"], 10.0 * (log["r.out"] - log["plant.z"]), atol=1e-15)


def test_same_diagram_and_seed_give_identical_log(tmp_path):
    path = small_loop(tmp_path, extra_blocks={"n": {"type": "Noise", "params": {"std": 0.1}}})
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    assert cli("run", path, "-o", a, "--quiet").returncode == 0
    assert cli("run", path, "-o", b, "--quiet").returncode == 0
    assert a.read_bytes() == b.read_bytes()
    c = tmp_path / "c.mcap"
    assert cli("run", path, "-o", c, "--quiet", "--seed", "2").returncode == 0
    assert not np.array_equal(runner.read_log(a)["n.out"], runner.read_log(c)["n.out"])


def test_simulation_error_exit_1_log_valid_up_to_failure(tmp_path):
    # 1/(t - 0.5) goes infinite at step 50.
    path = small_loop(tmp_path, extra_blocks={
        "t": {"type": "Ramp", "params": {"slope": 1.0, "offset": -0.5}},
        "inv": {"type": "Function", "params": {"expr": "1/u"}}},
        extra_conn=[["t.out", "inv.in"]])
    out = tmp_path / "bad.mcap"
    res = cli("run", path, "-o", out)
    assert res.returncode == 1
    assert "error: non-finite value in 'inv.out' (Function) at t = 0.5 s (step 50)" in res.stderr
    assert "Traceback" not in res.stderr
    log = runner.read_log(out)
    assert log.status == "error"
    assert len(log.t) == 51
    assert assert_valid_mcap(out) == 51 * 6
    assert np.isinf(log["inv.out"][50])  # non-finite values stay readable
    assert np.all(np.isfinite(log["inv.out"][:50]))


@pytest.mark.slow
def test_sigint_leaves_finalized_log(tmp_path):
    marker, mark = step_marker(tmp_path, 1.0)
    path = small_loop(tmp_path, t_final=5000.0, extra_blocks={"mark": marker}, extra_conn=[["r.out", "mark.in"]])
    out = tmp_path / "int.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "runner.cli", "run", str(path), "--allow-user-blocks", "-o",
                             str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:  # interrupted once 100 steps are taken (the log on disk may trail them)
        wait_for_file(mark, proc)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    log = runner.read_log(out)
    assert log.status == "interrupted"
    n = len(log.t)
    assert 100 <= n < 500001
    assert assert_valid_mcap(out) == n * 4
    np.testing.assert_allclose(log.t, np.arange(n) * 0.01, rtol=0, atol=1e-9)


def test_validate_blocks_info(tmp_path):
    res = cli("validate", FLAGSHIP)
    assert res.returncode == 0, res.stderr
    assert "valid (14 blocks" in res.stdout
    res = cli("blocks")
    assert res.returncode == 0
    for name in ("Gain", "TransferFunction", "Satellite", "PID", "Noise", "SquareWave"):
        assert f"## {name} " in res.stdout
    res = cli("blocks", "Gian")
    assert res.returncode == 2
    assert res.stderr.strip() == "error: unknown block type 'Gian' (did you mean 'Gain'?)"
    path = small_loop(tmp_path, t_final=0.5)
    out = tmp_path / "i.mcap"
    assert cli("run", path, "-o", out, "--quiet").returncode == 0
    res = cli("info", out)
    assert res.returncode == 0
    assert "/plant" in res.stdout and "51" in res.stdout
    res = cli("info", tmp_path / "missing.mcap")
    assert res.returncode == 2
    assert "no such file" in res.stderr
    res = cli("info", path)
    assert res.returncode == 2
    assert "not a readable MCAP log" in res.stderr


def test_output_is_directory_exit_2_nothing_written(tmp_path):
    path = small_loop(tmp_path)
    res = cli("run", path, "-o", tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip() == f"error: output '{tmp_path}' is a directory"


def test_progress_bar_draws_and_clears():
    stream = io.StringIO()
    bar = ProgressBar(1000, 0.01, stream=stream, delay=0.0)
    bar(500)
    bar(1000)
    bar.close()
    text = stream.getvalue()
    assert "50.0 %" in text and "100.0 %" in text and "t = 5 s" in text
    assert text.endswith("\r")


@pytest.mark.slow
def test_flagship_readme_command(tmp_path):
    """The README's first command, minus the install."""
    res = cli("run", FLAGSHIP, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "phi " in res.stdout
    log = runner.read_log(tmp_path / "runs" / "satellite_loopshape.mcap")
    assert log.t[-1] == pytest.approx(200.0)
    assert np.max(np.abs(log["tau.out"])) <= 5.0
    assert os.path.getsize(tmp_path / "runs" / "satellite_loopshape.mcap") > 0


def test_compile_flag_runs_numba_where_it_can_else_the_python_step(tmp_path):
    pytest.importorskip("numba")
    proc = cli("run", FLAGSHIP, "--compile", "--no-log", "--t-final", "5")
    assert proc.returncode == 0, proc.stderr
    assert "numba engine" in proc.stdout.splitlines()[0]
    path = flagship_with_a_python_block(tmp_path)
    proc = cli("run", path, "--compile", "--no-log", "--t-final", "5", "--allow-user-blocks", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "compiled engine; without a compiled form, run as numpy: half" in proc.stdout.splitlines()[0]


def test_info_into_a_closed_pipe_ends_quietly(tmp_path):
    """`runner info LOG | head`: the reader leaving early is not a bad log (exit 0, nothing on stderr)."""
    out = tmp_path / "p.mcap"
    assert cli("run", small_loop(tmp_path, t_final=0.5), "-o", out, "--quiet").returncode == 0
    proc = subprocess.Popen([sys.executable, "-m", "runner.cli", "info", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # before the command prints: its first write meets a closed pipe
    stderr = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0 and stderr == ""


@pytest.mark.parametrize("engine, loaded", [("compiled", False), ("interpreted", False), ("numba", True)])
def test_the_step_loop_and_the_whole_run_are_timed_apart(tmp_path, engine, loaded):
    """The us/step is the step loop's own (no log writing, no machine-code loading); the
    whole run's seconds and numba's loading come beside it."""
    path = small_loop(tmp_path, t_final=20.0)
    res = cli("run", path, "-o", tmp_path / "t.mcap", "--engine", engine)
    assert res.returncode == 0, res.stderr
    first = res.stdout.splitlines()[0]
    match = re.fullmatch(r"loop: 2001 steps of 0\.01 s to t = 20 s in ([\d.]+) s \(the step loop ([\d.]+) s, "
                         r"([\d.]+) us/step(; machine code loaded in ([\d.]+) s)?; (\w+) engine\)", first)
    assert match, first
    whole, loop, us = (float(match.group(i)) for i in (1, 2, 3))
    assert loop <= whole
    assert us == pytest.approx(loop / 2001 * 1e6, abs=0.05 + 0.0051 / 2001 * 1e6)  # both rounded as printed
    assert (match.group(4) is not None) == loaded and match.group(6) == engine
