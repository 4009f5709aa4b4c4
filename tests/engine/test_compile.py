"""The compiled step against the interpreted engine, an independently written step loop."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from runner.engine.compile import compile_step
from runner.diagram.load import load
from runner.engine.plan import compile_plan
from runner.simulation import simulate

ROOT = Path(__file__).resolve().parents[2]
NATIVE_DIAGRAMS = sorted(p for p in (ROOT / "diagrams").glob("*.json") if "fmu" not in p.name)


def all_ports(d):
    return [(b, p.name) for b, blk in d.blocks.items() for p in blk.output_ports]


def run_both(path, t_final=None, engine="compiled", **kw):
    d1 = load(path, t_final=t_final, **kw)
    d2 = load(path, t_final=t_final, **kw)
    a = simulate(d1, record=all_ports(d1), engine="interpreted")
    b = simulate(d2, record=all_ports(d2), engine=engine)
    return d1, a, b


@pytest.mark.parametrize("path", NATIVE_DIAGRAMS, ids=lambda p: p.stem)
def test_every_diagram_compiles_to_the_same_trajectory(path):
    d, a, b = run_both(path, t_final=min(json.loads(path.read_text())["t_final"], 20.0))
    assert a.engine == "interpreted" and b.engine == "compiled"
    assert a.status == b.status
    assert a.steps == b.steps
    for port, sig in a.signals.items():
        scale = max(1.0, float(np.nanmax(np.abs(sig))) if np.isfinite(sig).any() else 1.0)
        np.testing.assert_allclose(b.signals[port], sig, rtol=0, atol=1e-12 * scale, err_msg=f"{port}")


def write(tmp_path, doc):
    path = tmp_path / "d.json"
    path.write_text(json.dumps({"name": "c", "Ts": 0.1, "t_final": 2.0, **doc}))
    return path


@pytest.mark.parametrize("engine", ["compiled", "numba"])
def test_multirate_noise_and_vector_signals(tmp_path, engine):
    if engine == "numba":
        pytest.importorskip("numba")
    path = write(tmp_path, {
        "seed": 4,
        "blocks": {
            "n": {"type": "Noise", "params": {"std": [1.0, 2.0]}},
            "g": {"type": "Gain", "params": {"K": [[1.0, 2.0], [3.0, -1.0]]}, "sample_time": 0.3},
            "i": {"type": "Integrator", "params": {"method": "forward_euler", "lower": -1, "upper": 1}},
            "d": {"type": "UnitDelay", "sample_time": 0.2},
            "tf": {"type": "TransferFunction", "params": {"num": [1, 2], "den": [1, 3, 2]}},
            "ss": {"type": "StateSpace", "params": {"A": [[0, 1], [-2, -3]], "B": [[0, 0], [1, 0.5]],
                                                   "C": [[1, 0]], "D": [[0.5, 0]], "method": "zoh"}},
        },
        "connections": [["n.out", "g.in"], ["g.out", "i.in"], ["i.out", "d.in"], ["d.out", "tf.in"],
                        ["n.out", "ss.in"]],
    })
    d, a, b = run_both(path, engine=engine)
    assert b.engine == engine
    for port, sig in a.signals.items():
        np.testing.assert_allclose(b.signals[port], sig, rtol=0, atol=1e-12, err_msg=str(port))
    # held between hits: the 0.3 s gain changes at k = 0, 3, 6, ... only
    g = a.signals[("g", "out")][:, 0, 0]
    assert np.all(g[1:3] == g[0]) and g[3] != g[2]


SQUARE_BLOCK = (
    "from blocks.base import FunctionBlock\n"
    "class Square(FunctionBlock):\n"
    "    def setup(self):\n"
    "        self.declare_input('in')\n"
    "        self.declare_output('out')\n"
    "    def output(self, t, u):\n"
    "        return (u[0] ** 2,)\n")


def test_block_without_compiled_form_runs_its_numpy_code_inside_the_compiled_step(tmp_path):
    (tmp_path / "square_blocks.py").write_text(SQUARE_BLOCK)
    path = write(tmp_path, {
        "blocks": {"r": {"type": "Ramp"}, "f": {"type": "square_blocks:Square"}},
        "connections": [["r.out", "f.in"]],
    })
    interpreted = simulate(load(path, allow_user_blocks=True), record=[("f", "out")], engine="interpreted")
    auto = simulate(load(path, allow_user_blocks=True), record=[("f", "out")])
    assert auto.engine == "compiled" and auto.fallback == ["f"]
    np.testing.assert_array_equal(auto.signals[("f", "out")], interpreted.signals[("f", "out")])
    plan = compile_plan(load(path, allow_user_blocks=True))
    assert compile_step(plan).fallback == ["f"]
    np.testing.assert_allclose(auto.signals[("f", "out")][:, 0, 0], (np.arange(21) * 0.1) ** 2, atol=1e-15)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("engine", ["compiled", "numba"])
def test_non_finite_stops_compiled_run_with_same_error(tmp_path, engine):
    if engine == "numba":
        pytest.importorskip("numba")
    # A diverging loop: x' = 50 x through a gain, overflowing float range.
    path = write(tmp_path, {
        "t_final": 2000.0,
        "blocks": {"one": {"type": "Constant", "params": {"value": 1.0}},
                   "s": {"type": "Sum", "params": {"signs": "++"}},
                   "d": {"type": "UnitDelay"},
                   "g": {"type": "Gain", "params": {"K": 10.0}}},
        "connections": [["one.out", "s.in1"], ["g.out", "s.in2"], ["s.out", "d.in"], ["d.out", "g.in"]],
    })
    a = simulate(load(path), record=[("s", "out")], engine="interpreted")
    b = simulate(load(path), record=[("s", "out")], engine=engine)
    assert a.status == b.status == "error" and b.engine == engine
    assert str(a.error) == str(b.error)
    assert "non-finite value in" in str(b.error)
    assert a.steps == b.steps
    np.testing.assert_array_equal(a.signals[("s", "out")], b.signals[("s", "out")])


def test_generated_source_holds_no_diagram_text(tmp_path):
    path = write(tmp_path, {
        "blocks": {"secret_block_name": {"type": "Gain", "params": {"K": 2}},
                   "src": {"type": "Step"}},
        "connections": [["src.out", "secret_block_name.in"]],
    })
    step = compile_step(compile_plan(load(path)))
    assert "secret_block_name" not in step.source
    assert "import" not in step.source


def test_compiled_engine_refuses_a_batch(tmp_path):
    path = write(tmp_path, {"blocks": {"src": {"type": "Step"}}, "connections": []})
    with pytest.raises(ValueError, match=r"the compiled step runs one sample \(batch 1\)"):
        simulate(load(path), batch=2, engine="compiled")
    assert simulate(load(path), batch=2).engine == "interpreted"


def test_a_failing_block_is_named_like_the_interpreted_engine(tmp_path):
    (tmp_path / "boom_blocks.py").write_text(
        "from blocks.base import FunctionBlock, StepError\n"
        "class Boom(FunctionBlock):\n"
        "    def setup(self):\n"
        "        self.declare_input('in')\n"
        "        self.declare_output('out')\n"
        "    def output(self, t, u):\n"
        "        if t >= 0.5:\n"
        "            raise StepError('solver gave up')\n"
        "        return (u[0],)\n")
    path = write(tmp_path, {
        "blocks": {"t": {"type": "Ramp"}, "b": {"type": "boom_blocks:Boom"}},
        "connections": [["t.out", "b.in"]],
    })
    compiled = simulate(load(path, allow_user_blocks=True), record=[("b", "out")], engine="compiled")
    interpreted = simulate(load(path, allow_user_blocks=True), record=[("b", "out")], engine="interpreted")
    assert compiled.status == interpreted.status == "error"
    assert str(compiled.error) == "block 'b' (boom_blocks:Boom) failed at t = 0.5 s (step 5): solver gave up"
    assert str(interpreted.error) == str(compiled.error)
    assert compiled.steps == interpreted.steps == 5


@pytest.mark.parametrize("engine", ["compiled", "numba"])
def test_large_finite_signals_whose_sum_overflows_are_not_non_finite(tmp_path, engine):
    if engine == "numba":
        pytest.importorskip("numba")
    path = write(tmp_path, {
        "blocks": {"big": {"type": "Constant", "params": {"value": 1.5e308}},
                   "g": {"type": "Gain", "params": {"K": 1.0}}},
        "connections": [["big.out", "g.in"]],
    })
    result = simulate(load(path), record=[("g", "out")], engine=engine)
    assert result.status == "ok" and result.engine == engine
    assert np.all(result.signals[("g", "out")] == 1.5e308)
