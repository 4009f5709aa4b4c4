"""Sources against closed forms (integer arithmetic on the step index) and scipy."""

from __future__ import annotations

import math
import re
from fractions import Fraction

import numpy as np
import pytest
from scipy.interpolate import interp1d

from blocks.base import BlockError
from blocks.sources import Constant, Ramp, Sine, SquareWave, Step, Table
from tests.blockharness import prepare, simulate


def run(block, n_steps, batch=1):
    prepare(block, {}, batch)
    return simulate(block, lambda k, t: [], n_steps, batch=batch)[0]


def levels(block, n_steps):
    """Output element 0 at t = k*Ts, k = 0..n_steps-1 (the engine's times)."""
    prepare(block, {}, 1)
    return np.array([block.output(k * block.Ts, [])[0][0, 0] for k in range(n_steps)])


@pytest.mark.parametrize("value", [[2.5], [1.0, -2.0, 3.0]])
def test_constant(value):
    y = run(Constant("c", {"value": value}, 0.1), 4, batch=3)
    assert y.shape == (4, 3, len(value))
    np.testing.assert_array_equal(y, np.broadcast_to(value, y.shape))


def test_constant_scalar_value_is_width_1():
    blk = Constant("c", {"value": 4}, 0.1)
    assert [(p.name, p.width) for p in blk.output_ports] == [("out", 1)]


# t_step as a decimal string: the step index is ceil(t_step / Ts) in exact arithmetic.
@pytest.mark.parametrize(
    "Ts, t_step, amplitude, offset",
    [
        ("0.01", "0.35", [2.0], [0.0]),
        ("0.1", "0.3", [1.0], [-1.0]),
        ("0.1", "0.7", [1.0, -3.0], [0.5]),
        ("0.001", "0.0095", [4.0], [1.0, 2.0]),
        ("0.01", "0", [1.5], [0.0]),
    ],
)
def test_step(Ts, t_step, amplitude, offset):
    blk = Step("s", {"amplitude": amplitude, "t_step": float(t_step), "offset": offset}, float(Ts))
    n = 200
    y = run(blk, n, batch=3)
    k_step = math.ceil(Fraction(t_step) / Fraction(Ts))
    k = np.arange(n)[:, None, None]
    expected = np.asarray(offset) + np.asarray(amplitude) * (k >= k_step)
    np.testing.assert_array_equal(y, np.broadcast_to(expected, y.shape))


def test_step_vector_lengths_must_agree():
    with pytest.raises(BlockError, match=re.escape("parameter 'offset' has length 3 but 'amplitude' has length 2")):
        Step("s", {"amplitude": [1, 2], "offset": [0, 0, 0]}, 0.1)


# (Ts, period, duty, delay): period, duty*period and delay are whole numbers of samples,
# so the level at step k is exact in integer arithmetic on k. Several of these fail with
# a plain ``(t/period) % 1 < duty`` because t/period rounds to either side of an edge.
SQUARE_CASES = [
    ("0.01", "100", "1/2", "0"),  # ball on beam reference, 0.01 Hz
    ("0.01", "12.5", "1/2", "0"),  # VTOL reference, 0.08 Hz
    ("0.03", "0.6", "1/2", "0"),
    ("0.001", "0.05", "3/10", "0.007"),
    ("0.1", "0.3", "1/3", "0"),
    ("0.03", "0.09", "2/3", "-0.06"),
    ("0.0003", "0.0021", "3/7", "0.0006"),
]


@pytest.mark.parametrize("Ts, period, duty, delay", SQUARE_CASES)
def test_square_wave_exact_over_1e5_steps(Ts, period, duty, delay):
    n_period = Fraction(period) / Fraction(Ts)
    n_high = Fraction(duty) * n_period
    n_delay = Fraction(delay) / Fraction(Ts)
    assert n_period.denominator == n_high.denominator == n_delay.denominator == 1
    amplitude, offset = 0.15, 0.25
    blk = SquareWave(
        "sq",
        {"amplitude": amplitude, "period": float(Fraction(period)), "offset": offset,
         "duty": float(Fraction(duty)), "delay": float(Fraction(delay))},
        float(Ts),
    )
    n = 100_000
    y = levels(blk, n)
    k = np.arange(n)
    high = (k - int(n_delay)) % int(n_period) < int(n_high)
    expected = np.where(high, offset + amplitude, offset - amplitude)
    np.testing.assert_array_equal(y, expected)


@pytest.mark.parametrize("frequency, period", [(0.08, 12.5), (0.01, 100.0), (1 / 0.6, 0.6)])
def test_square_wave_frequency_equals_period(frequency, period):
    a = levels(SquareWave("a", {"frequency": frequency, "amplitude": 2.5, "offset": 3.0}, 0.01), 20_000)
    b = levels(SquareWave("b", {"period": period, "amplitude": 2.5, "offset": 3.0}, 0.01), 20_000)
    np.testing.assert_array_equal(a, b)


def test_square_wave_starts_high_and_vector_batch():
    blk = SquareWave("sq", {"period": 1.0, "amplitude": [1.0, -2.0], "offset": [0.0, 1.0]}, 0.25)
    y = run(blk, 4, batch=3)
    expected = np.array([[1, -1], [1, -1], [-1, 3], [-1, 3]], float)
    np.testing.assert_array_equal(y, np.broadcast_to(expected[:, None, :], (4, 3, 2)))


@pytest.mark.parametrize(
    "params, message",
    [
        ({"amplitude": 1}, "give exactly one of 'period' and 'frequency'"),
        ({"period": 1, "frequency": 1}, "give exactly one of 'period' and 'frequency'"),
        ({"period": 0}, "parameter 'period' must be positive, got 0.0"),
        ({"frequency": -2}, "parameter 'frequency' must be positive, got -2.0"),
        ({"period": 1, "duty": 1.0}, "parameter 'duty' must be in (0, 1), got 1.0"),
        ({"period": 1, "duty": 0}, "parameter 'duty' must be in (0, 1), got 0.0"),
        ({"period": 1, "phase": 0}, "unknown parameter 'phase'"),
    ],
)
def test_square_wave_bad_params(params, message):
    with pytest.raises(BlockError, match=re.escape(message)):
        SquareWave("sq", params, 0.01)


@pytest.mark.parametrize(
    "params",
    [
        {"amplitude": 2.0, "omega": 3.0, "phase": 0.5, "offset": -1.0},
        {"amplitude": [1.0, 2.0, 0.5], "omega": [1.0, 10.0, 0.1], "phase": 0.0, "offset": [0.0, 1.0, 2.0]},
        {},
    ],
)
def test_sine(params):
    blk = Sine("s", params, 0.01)
    n = 500
    y = run(blk, n, batch=3)
    full = {"amplitude": 1.0, "omega": 1.0, "phase": 0.0, "offset": 0.0, **params}
    a, w, ph, off = (np.asarray(full[k], float) for k in ("amplitude", "omega", "phase", "offset"))
    t = (np.arange(n) * 0.01)[:, None, None]
    expected = off + a * np.sin(w * t + ph)
    np.testing.assert_allclose(y, np.broadcast_to(expected, y.shape), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "slope, t_start, offset",
    [(2.0, 0.0, 0.0), (-0.5, 1.25, 3.0), ([1.0, 2.0], 0.5, [0.0, -1.0])],
)
def test_ramp(slope, t_start, offset):
    blk = Ramp("r", {"slope": slope, "t_start": t_start, "offset": offset}, 0.05)
    n = 100
    y = run(blk, n, batch=2)
    t = (np.arange(n) * 0.05)[:, None, None]
    expected = np.asarray(offset) + np.asarray(slope) * np.maximum(0.0, t - t_start)
    np.testing.assert_allclose(y, np.broadcast_to(expected, y.shape), rtol=0, atol=1e-12)


TABLE_TIME = [0.0, 0.07, 0.29, 0.3, 0.57, 1.0]
TABLE_VALUES = [[0.0, 1.0], [2.0, -1.0], [-1.0, 0.5], [3.0, 3.0], [0.5, 0.0], [1.0, 2.0]]


def scipy_table(time, values, kind, t):
    f = interp1d(time, np.asarray(values, float), kind=kind, axis=0, bounds_error=False,
                 fill_value=(np.asarray(values[0], float), np.asarray(values[-1], float)))
    return f(t)


@pytest.mark.parametrize("interpolation, kind", [("linear", "linear"), ("zoh", "previous")])
@pytest.mark.parametrize("shift", [0.0, -0.2])
def test_table_inline(interpolation, kind, shift):
    time = [t + shift for t in TABLE_TIME]
    blk = Table("tab", {"time": time, "values": TABLE_VALUES, "interpolation": interpolation}, 0.01)
    n = 150
    y = run(blk, n, batch=3)
    # Exact decimal times, so scipy sees breakpoints exactly where the samples fall on them.
    t = np.round(np.arange(n) * 0.01, 9)
    expected = scipy_table(time, TABLE_VALUES, kind, t)
    np.testing.assert_allclose(y, np.broadcast_to(expected[:, None, :], y.shape), rtol=0, atol=1e-12)


def test_table_vector_values_width_1():
    blk = Table("tab", {"time": [0, 1, 2], "values": [0, 10, 5]}, 0.1)
    y = run(blk, 30)
    expected = np.interp(np.arange(30) * 0.1, [0, 1, 2], [0, 10, 5])
    np.testing.assert_allclose(y[:, 0, 0], expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("header", ["", "time,x,y\n", "t, position (m), angle (rad)\n"])
@pytest.mark.parametrize("interpolation, kind", [("linear", "linear"), ("zoh", "previous")])
def test_table_csv(tmp_path, header, interpolation, kind):
    path = tmp_path / "ref.csv"
    body = "".join(f"{t},{a},{b}\n" for t, (a, b) in zip(TABLE_TIME, TABLE_VALUES))
    path.write_text(header + body + "\n")
    blk = Table("tab", {"path": str(path), "interpolation": interpolation}, 0.01)
    assert blk.output_ports[0].width == 2
    n = 120
    y = run(blk, n, batch=2)
    expected = scipy_table(TABLE_TIME, TABLE_VALUES, kind, np.round(np.arange(n) * 0.01, 9))
    np.testing.assert_allclose(y, np.broadcast_to(expected[:, None, :], y.shape), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "params, message",
    [
        ({"time": [0, 1, 1], "values": [1, 2, 3]},
         "table times must be strictly increasing (row 2: 1.0 after 1.0)"),
        ({"time": [0, 1], "values": [1, 2, 3]},
         "parameter 'values' must have one row per time (2), got shape (3,)"),
        ({"time": [0, 1]}, "parameter 'values' is missing (needed with 'time')"),
        ({"values": [0, 1]}, "parameter 'time' is missing (needed with 'values')"),
        ({}, "give either 'time' and 'values' or 'path'"),
        ({"time": [0, 1], "values": [1, 2], "path": "x.csv"}, "give either 'time' and 'values' or 'path'"),
        ({"time": [0, 1], "values": [1, 2], "interpolation": "cubic"},
         "parameter 'interpolation' must be one of 'linear', 'zoh', got 'cubic'"),
    ],
)
def test_table_bad_params(params, message):
    with pytest.raises(BlockError, match=re.escape(message)):
        Table("tab", params, 0.01)


@pytest.mark.parametrize(
    "content, message",
    [
        ("time,x\n", "has no data rows"),
        ("0\n1\n", "needs a time column and at least one value column"),
        ("t,x\n0,1\n1,abc\n", "data row 2: expected 2 numbers, got '1,abc'"),
        ("0,1\n1,2,3\n", "data row 2: expected 2 numbers, got '1,2,3'"),
        ("0,1\n2,2\n1,3\n", "table times must be strictly increasing (row 2: 1.0 after 2.0)"),
    ],
)
def test_table_bad_csv(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(BlockError, match=re.escape(message)) as err:
        Table("tab", {"path": str(path)}, 0.01)
    assert err.value.param == "path"


def test_table_missing_file(tmp_path):
    path = str(tmp_path / "nope.csv")
    with pytest.raises(BlockError, match=re.escape(f"cannot read table file {path!r}: No such file or directory")):
        Table("tab", {"path": path}, 0.01)
