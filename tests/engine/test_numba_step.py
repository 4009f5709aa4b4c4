"""The numba backend of the compiled step against the python backend and the interpreted engine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import runner
from runner.diagram.load import load
from runner.engine.plan import compile_plan
from runner.simulation import simulate
from runner.engine.loops import step_loop
from runner.errors import InputError
from runner.engine.numba_step import compile_numba
from tests.engine.test_compile import SQUARE_BLOCK

pytest.importorskip("numba")

ROOT = Path(__file__).resolve().parents[2]
NATIVE_DIAGRAMS = sorted(p for p in (ROOT / "diagrams").glob("*.json") if "fmu" not in p.name)
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"


def all_ports(d):
    return [(b, p.name) for b, blk in d.blocks.items() for p in blk.output_ports]


@pytest.mark.slow
@pytest.mark.parametrize("path", NATIVE_DIAGRAMS, ids=lambda p: p.stem)
def test_every_diagram_runs_on_numba_bit_for_bit_like_the_python_backend(path):
    t_final = min(json.loads(path.read_text())["t_final"], 20.0)
    d1, d2 = load(path, t_final=t_final), load(path, t_final=t_final)
    python = simulate(d1, record=all_ports(d1), engine="compiled")
    numba = simulate(d2, record=all_ports(d2), engine="numba")
    assert (python.engine, numba.engine) == ("compiled", "numba")
    assert python.fallback == numba.fallback == []
    assert (numba.status, numba.steps) == (python.status, python.steps)
    for port, sig in python.signals.items():
        np.testing.assert_array_equal(numba.signals[port], sig, err_msg=str(port))


def test_batch_rows_are_independent_samples(tmp_path):
    """Each row of a numba batch equals that row's plant run alone, and the interpreted batch."""
    B = 6
    uncertain = {("satellite", "alpha"): 0.2}
    plan = compile_plan(load(FLAGSHIP, t_final=30.0, block_overrides=uncertain), B)
    cols = plan.columns([("satellite", "phi"), ("tau", "out")])
    step = compile_numba(plan, cols)
    n = plan.n_steps + 1
    R = np.empty((B, len(cols), n))
    for k0 in range(0, n, 700):  # chunks of another length than the engine's
        step.run_batch(k0, min(k0 + 700, n), R)
    assert np.all(step.BAD == -1)
    drawn = next(b for b in plan.blocks if b.name == "satellite").values
    assert len({float(v) for v in drawn["Js"]}) == B
    for r in (0, 3, 5):
        alone = {("satellite", "alpha"): 0.0, **{("satellite", name): float(values[r]) for name, values in drawn.items()
                                                 if name in ("Js", "Jp", "k", "b")}}
        single = compile_numba(compile_plan(load(FLAGSHIP, t_final=30.0, block_overrides=alone), 1), cols)
        R1 = np.empty((1, len(cols), n))
        single.run_batch(0, n, R1)
        np.testing.assert_array_equal(R1[0], R[r])
    full = simulate(load(FLAGSHIP, t_final=30.0, block_overrides=uncertain), batch=B, engine="interpreted",
                    record=[("satellite", "phi")])
    np.testing.assert_allclose(R[:, 0, :].T, full.signals[("satellite", "phi")][:, :, 0], rtol=0, atol=1e-12)


def test_a_failed_row_stops_alone(tmp_path):
    """In a batch, the row that overflows stops at its step; the others run to the end."""
    path = tmp_path / "d.json"
    path.write_text(json.dumps({
        "name": "c", "Ts": 0.1, "t_final": 100.0,
        "blocks": {"p": {"type": "MassSpringDamper", "params": {"alpha": 0.5, "x0": [1.0, 0.0]}},
                   "k": {"type": "Gain", "params": {"K": 1e5}}},
        "connections": [["p.z", "k.in"], ["k.out", "p.F"]],
    }))
    plan = compile_plan(load(path), 8)
    step = compile_numba(plan)
    n = plan.n_steps + 1
    R = np.full((8, plan.S.shape[1], n), -7.0)
    step.run_batch(0, n, R)
    # the interpreted engine on the same batch, letting NaN ride: each row's first non-finite step
    reference = compile_plan(load(path), 8)
    first = np.full(8, -1)

    def sink(k, t, S):
        new = ~np.isfinite(S).all(axis=1) & (first < 0)
        first[new] = k

    with np.errstate(all="ignore"):
        step_loop(reference, sink, check_finite=False)
    assert np.all(first >= 0) and len(set(first)) > 1  # every row overflows, at different steps
    np.testing.assert_array_equal(step.BAD, first)
    for r in range(8):
        assert np.isfinite(R[r, :, :first[r]]).all() and not np.isfinite(R[r, :, first[r]]).all()
        assert np.all(R[r, :, first[r] + 1:] == -7.0)


def test_a_diagram_with_a_python_only_block_is_refused_with_the_reason(tmp_path):
    (tmp_path / "square_blocks.py").write_text(SQUARE_BLOCK)
    path = tmp_path / "sq.json"
    path.write_text(json.dumps({"name": "sq", "Ts": 0.1, "t_final": 1.0,
                                "blocks": {"r": {"type": "Ramp"}, "f": {"type": "square_blocks:Square"}},
                                "connections": [["r.out", "f.in"]]}))
    with pytest.raises(InputError, match=r"^engine 'numba' cannot run diagram 'sq': blocks without a compiled "
                                         r"form: f$"):
        simulate(load(path, allow_user_blocks=True), engine="numba")
    out = tmp_path / "sq.mcap"
    proc = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(path), "--allow-user-blocks",
                           "--engine", "numba", "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr == ("error: engine 'numba' cannot run diagram 'sq': blocks without a compiled form: f\n")
    assert not out.exists() and not list(tmp_path.glob("*.part"))


@pytest.mark.slow
def test_runner_run_on_numba_writes_the_same_log_and_caches_machine_code(tmp_path):
    env = {**os.environ, "FMU_RUNNER_CACHE": str(tmp_path / "cache")}
    logs = {}
    for engine in ("compiled", "numba", "numba"):
        out = tmp_path / f"{engine}.mcap"
        proc = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(FLAGSHIP), "--engine", engine,
                               "-o", str(out), "--t-final", "40"], capture_output=True, text=True, env=env,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert f"{engine} engine" in proc.stdout
        logs[engine] = runner.read_log(out)
    for name in ("satellite.phi", "satellite.theta", "phi_ref.out", "tau.out"):
        np.testing.assert_array_equal(logs["numba"][name], logs["compiled"][name])
    compiled = tmp_path / "cache" / "compiled"
    assert len(list(compiled.glob("step_*.py"))) == 1
    assert list((compiled / "__pycache__").glob("*.nbi")) and list((compiled / "__pycache__").glob("*.nbc"))


def test_auto_turns_to_numba_for_long_runs(tmp_path):
    from runner.engine.select import NUMBA_AUTO_STEPS

    path = tmp_path / "long.json"
    Ts = 0.001
    path.write_text(json.dumps({
        "name": "long", "Ts": Ts, "t_final": NUMBA_AUTO_STEPS * Ts,
        "blocks": {"r": {"type": "Step", "params": {"t_step": 1.0}}, "p": {"type": "MassSpringDamper"},
                   "k": {"type": "Gain", "params": {"K": 3.0}}},
        "connections": [["r.out", "k.in"], ["k.out", "p.F"]]}))
    long = simulate(load(path), record=[("p", "z")])
    assert long.engine == "numba" and long.status == "ok"
    short = simulate(load(path, t_final=(NUMBA_AUTO_STEPS - 1) * Ts), record=[("p", "z")])
    assert short.engine == "compiled"
    np.testing.assert_array_equal(long.signals[("p", "z")][:-1], short.signals[("p", "z")])


def test_an_unwritable_cache_still_runs(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    env = {**os.environ, "FMU_RUNNER_CACHE": str(blocker / "cache")}  # under a file: cannot be created
    proc = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(FLAGSHIP), "--engine", "numba",
                           "--no-log", "--t-final", "2"], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "numba engine" in proc.stdout


def test_one_compiled_step_serves_every_t_final():
    """The run's length is an argument of the machine code, not part of its source: a new
    --t-final loads the cached step instead of compiling another (seconds per run)."""
    short, long = (compile_numba(compile_plan(load(FLAGSHIP, t_final=t), 1)) for t in (1.0, 1e6))
    assert short.function is long.function
    rows_short, rows_long = [], []
    short.run(0, 101, rows_short)  # all of the short run: it stops at its own last step
    long.run(0, 101, rows_long)
    np.testing.assert_array_equal(np.asarray(rows_short), np.asarray(rows_long))
    assert short.plan.n_steps == 100 and long.plan.n_steps == 100_000_000
