"""Recording the plants' equations as code (runner.engine.symbolic) against evaluating them on numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blocks.base import NotCompiled
from blocks.plants.arm import Arm
from blocks.plants.ballbeam import BallBeam
from blocks.plants.base import ARRAYS
from blocks.plants.mass import MassSpringDamper
from blocks.plants.pendulum import Pendulum
from blocks.plants.satellite import Satellite
from blocks.plants.vtol import VTOL
from runner.engine.symbolic import Recorder, Symbol, namespace

# VTOL twice: its rotor saturation and wind input are branches on parameters
PLANTS = [(Arm, {}), (Pendulum, {}), (Satellite, {}), (MassSpringDamper, {}), (BallBeam, {}), (VTOL, {}),
          (VTOL, {"wind": True, "saturate": False})]


def record(fn, n_x, n_u, constants):
    """Lines and result texts of ``fn(xp, t, x, u, v)`` run on symbols."""
    count = iter(range(10**6))
    rec = Recorder(lambda: f"t{next(count)}", repr)
    x = tuple(Symbol(rec, f"x{i}") for i in range(n_x))
    u = tuple(Symbol(rec, f"u{i}") for i in range(n_u))
    v = {name: Symbol(rec, f"v_{name}") for name in constants}
    result = fn(namespace(rec), Symbol(rec, "time"), x, u, v)
    return rec.lines, [rec.text(d) for d in result]


@pytest.mark.parametrize("cls, params", PLANTS, ids=lambda c: getattr(c, "__name__", ""))
def test_recorded_equations_compute_what_the_numpy_equations_compute(cls, params):
    blk = cls("p", params, 0.01)
    n_x, n_u = len(blk.states), len(blk.input_ports)
    lines, results = record(blk.equations, n_x, n_u, blk.constants)
    rng = np.random.default_rng(7)
    for _ in range(20):
        x, u = rng.uniform(-2, 2, n_x), rng.uniform(-1, 12, n_u)
        values = {name: float(blk.p[name]) * rng.uniform(0.8, 1.2) for name in blk.constants}
        scope = {"math": math, "time": 0.3, **{f"x{i}": float(a) for i, a in enumerate(x)},
                 **{f"u{i}": float(a) for i, a in enumerate(u)}, **{f"v_{k}": a for k, a in values.items()}}
        exec("\n".join(lines), scope)  # the recorded lines hold only names and literals made above
        got = [eval(text, scope) for text in results]
        want = blk.equations(ARRAYS, 0.3, tuple(np.array([a]) for a in x), tuple(np.array([a]) for a in u),
                             {k: np.array([a]) for k, a in values.items()})
        want = [float(np.asarray(w).reshape(-1)[0]) for w in want]
        # math.sin and numpy.sin may differ in the last bit
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)
    assert not any("**" in line for line in lines)  # the plants only square


def test_operations_are_recorded_in_python_evaluation_order():
    lines, (out,) = record(lambda xp, t, x, u, v: (2 * x[0] * x[1] / 3 - x[0] ** 2 + x[1] ** 3,), 2, 0, ())
    # squares as numpy computes them (a product), other powers through pow() with a float exponent
    assert lines == ["t0 = 2 * x0", "t1 = t0 * x1", "t2 = t1 / 3", "t3 = x0 * x0", "t4 = t2 - t3",
                     "t5 = x1 ** 3.0", "t6 = t4 + t5"]
    assert out == "t6"


def test_a_recorded_square_equals_numpys_bit_for_bit():
    lines, (out,) = record(lambda xp, t, x, u, v: (x[0] ** 2,), 1, 0, ())
    values = np.random.default_rng(0).uniform(-3, 3, 20000)
    recorded = []
    for a in values:
        scope = {"x0": float(a)}
        exec("\n".join(lines), scope)
        recorded.append(scope[out])
    np.testing.assert_array_equal(recorded, values ** 2)


def test_clip_records_the_float_form():
    lines, (out,) = record(lambda xp, t, x, u, v: (xp.clip(x[0], 0.0, 10.0),), 1, 0, ())
    assert lines == ["t0 = min(max(x0, 0.0), 10.0)"] and out == "t0"


@pytest.mark.parametrize("fn, message", [
    (lambda xp, t, x, u, v: (x[0] if x[0] > 0 else -x[0],), "branch on or convert a signal value"),
    (lambda xp, t, x, u, v: (float(x[0]),), "branch on or convert a signal value"),
    (lambda xp, t, x, u, v: (x[0] * np.float32(2),), "equations use a float32 value"),
    (lambda xp, t, x, u, v: (x[0] * True,), "equations use a boolean as a number"),
])
def test_what_cannot_be_recorded_says_so(fn, message):
    with pytest.raises(NotCompiled, match=message):
        record(fn, 1, 0, ())
