"""Math blocks against numpy and closed forms, batched."""

from __future__ import annotations

import re

import numpy as np
import pytest

from blocks.base import BlockError
from blocks.math import DeadZone, Demux, Gain, Mux, Product, RateLimiter, Saturation, Sum
from tests.blockharness import prepare, simulate

BATCH = 3


def rand(*shape, seed=1):
    return np.random.default_rng(seed).normal(size=shape)


def once(block, widths, inputs, batch=BATCH):
    """One step with fixed inputs; returns the list of outputs, each (batch, width)."""
    prepare(block, widths, batch)
    return [y[0] for y in simulate(block, lambda k, t: inputs, 1, batch=batch)]


def widths_of(block, widths):
    return prepare(block, widths, 1).out_width


# -- Gain ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "K, n_in",
    [
        (2.5, 1),
        (-3.0, 4),
        ([[0.5]], 3),
        ([1.0, -2.0, 0.5], 3),
        ([[1.0, 2.0, 3.0]], 3),
        ([[1.0, 2.0], [3.0, 4.0], [-1.0, 0.0]], 2),
    ],
)
def test_gain(K, n_in):
    u = rand(BATCH, n_in)
    (y,) = once(Gain("g", {"K": K}, 0.01), {"in": n_in}, [u])
    Ka = np.asarray(K, float)
    if Ka.ndim == 2 and Ka.size > 1:
        expected = np.einsum("ij,bj->bi", Ka, u)
    else:
        expected = u * Ka.reshape(-1)
    np.testing.assert_allclose(y, expected, rtol=1e-14)


@pytest.mark.parametrize(
    "K, n_in, message",
    [
        ([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], 3, "input 'in' has width 3 but K of shape 3x2 needs width 2"),
        ([[1.0, 2.0, 3.0]], 1, "input 'in' has width 1 but K of shape 1x3 needs width 3"),
        ([1.0, 2.0], 3, "input 'in' has width 3 but the elementwise gain K of length 2 needs width 2"),
    ],
)
def test_gain_width_mismatch(K, n_in, message):
    with pytest.raises(BlockError, match=re.escape(message)) as err:
        prepare(Gain("g", {"K": K}, 0.01), {"in": n_in})
    assert err.value.port == "in"


@pytest.mark.parametrize(
    "K, message",
    [
        (np.ones((2, 2, 2)), "parameter 'K' must be a scalar, vector or matrix, got shape (2, 2, 2)"),
        ([], "parameter 'K' must not be empty"),
        ("x", "parameter 'K' must be numeric, got 'x'"),
    ],
)
def test_gain_bad_K(K, message):
    with pytest.raises(BlockError, match=re.escape(message)):
        Gain("g", {"K": K}, 0.01)


def test_gain_matrix_declares_port_widths():
    g = Gain("g", {"K": np.ones((2, 5))}, 0.01)
    assert [(p.name, p.width) for p in g.input_ports + g.output_ports] == [("in", 5), ("out", 2)]
    assert widths_of(g, {}) == {"out": 2}


# -- Sum and Product ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "signs, coefficients",
    [("+-", [1, -1]), ("|+-", [1, -1]), ("+-+", [1, -1, 1]), ("-", [-1]), ("--+|", [-1, -1, 1]), ("++", [1, 1])],
)
def test_sum(signs, coefficients):
    n = len(coefficients)
    us = [rand(BATCH, 2, seed=i) for i in range(n)]
    blk = Sum("s", {"signs": signs}, 0.01)
    assert [p.name for p in blk.input_ports] == [f"in{i + 1}" for i in range(n)]
    (y,) = once(blk, {f"in{i + 1}": 2 for i in range(n)}, us)
    expected = sum(c * u for c, u in zip(coefficients, us))
    np.testing.assert_allclose(y, expected, rtol=1e-14)


def test_sum_broadcasts_width_1():
    u1, u2 = rand(BATCH, 3, seed=1), rand(BATCH, 1, seed=2)
    blk = Sum("s", {"signs": "+-"}, 0.01)
    (y,) = once(blk, {"in1": 3, "in2": 1}, [u1, u2])
    np.testing.assert_allclose(y, u1 - u2, rtol=1e-14)
    assert blk.out_width == {"out": 3}


@pytest.mark.parametrize(
    "widths, expected",
    [
        ({"in1": 3, "in2": None}, 3),
        ({"in1": 1, "in2": None}, None),
        ({"in1": 1, "in2": 1}, 1),
        ({"in1": None, "in2": None}, None),
    ],
)
def test_sum_partial_width_inference(widths, expected):
    assert Sum("s", {"signs": "+-"}, 0.01).infer_widths(widths) == {"out": expected}


@pytest.mark.parametrize("cls, key, ops", [(Sum, "signs", "+-+"), (Product, "ops", "**/")])
def test_elementwise_width_mismatch(cls, key, ops):
    message = "input 'in3' has width 2 but 'in1' has width 3 (inputs need a common width, or width 1)"
    with pytest.raises(BlockError, match=re.escape(message)) as err:
        prepare(cls("b", {key: ops}, 0.01), {"in1": 3, "in2": 1, "in3": 2})
    assert err.value.port == "in3"


@pytest.mark.parametrize(
    "cls, key, value, message",
    [
        (Sum, "signs", "+*", "parameter 'signs' must be a non-empty string of '+' and '-' and '|', got '+*'"),
        (Sum, "signs", "|", "parameter 'signs' must be a non-empty string of '+' and '-' and '|', got '|'"),
        (Sum, "signs", "", "parameter 'signs' must be a non-empty string of '+' and '-' and '|', got ''"),
        (Sum, "signs", 2, "parameter 'signs' must be a string, got 2"),
        (Product, "ops", "*+", "parameter 'ops' must be a non-empty string of '*' and '/', got '*+'"),
        (Product, "ops", "", "parameter 'ops' must be a non-empty string of '*' and '/', got ''"),
    ],
)
def test_bad_signs_and_ops(cls, key, value, message):
    with pytest.raises(BlockError, match=re.escape(message)):
        cls("b", {key: value}, 0.01)


@pytest.mark.parametrize("ops", ["**", "*/", "/*", "**/", "/", "*/*/"])
def test_product(ops):
    n = len(ops)
    us = [rand(BATCH, 2, seed=i) + 3.0 for i in range(n)]
    (y,) = once(Product("p", {"ops": ops}, 0.01), {f"in{i + 1}": 2 for i in range(n)}, us)
    exponents = np.array([1.0 if c == "*" else -1.0 for c in ops])
    expected = np.exp(sum(e * np.log(u) for e, u in zip(exponents, us)))
    np.testing.assert_allclose(y, expected, rtol=1e-12)


def test_product_broadcasts_width_1():
    u1, u2 = rand(BATCH, 1, seed=1), rand(BATCH, 4, seed=2)
    (y,) = once(Product("p", {"ops": "*/"}, 0.01), {"in1": 1, "in2": 4}, [u1, u2])
    np.testing.assert_allclose(y, u1 / u2, rtol=1e-14)


# -- Saturation and DeadZone ----------------------------------------------------------------

BOUNDS = [
    ({"lower": -1.0, "upper": 2.0}, 3),
    ({"lower": [-1.0, 0.0, -0.5], "upper": [1.0, 0.5, 0.0]}, 3),
    ({"lower": 0.0, "upper": [1.0, 2.0]}, 2),
    ({"lower": 0.5, "upper": 0.5}, 1),
]


@pytest.mark.parametrize("params, width", BOUNDS + [({"upper": 0.3}, 2), ({"lower": -0.3}, 2), ({}, 2)])
def test_saturation(params, width):
    u = 2.0 * rand(BATCH, width)
    (y,) = once(Saturation("s", params, 0.01), {"in": width}, [u])
    lo = np.asarray(params.get("lower", -np.inf))
    hi = np.asarray(params.get("upper", np.inf))
    expected = np.minimum(np.maximum(u, lo), hi)
    np.testing.assert_array_equal(y, expected)


@pytest.mark.parametrize("params, width", BOUNDS)
def test_dead_zone_is_input_minus_saturation(params, width):
    u = 2.0 * rand(BATCH, width, seed=3)
    (y,) = once(DeadZone("d", params, 0.01), {"in": width}, [u])
    expected = u - np.minimum(np.maximum(u, np.asarray(params["lower"])), np.asarray(params["upper"]))
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("cls", [Saturation, DeadZone])
def test_bounds_bad(cls):
    with pytest.raises(BlockError, match=re.escape("parameter 'lower' must not exceed 'upper' (element 1: 2.0 > 1.0)")):
        cls("b", {"lower": [0.0, 2.0], "upper": 1.0}, 0.01)
    message = "input 'in' has width 3 but 'lower'/'upper' of length 2 needs width 2"
    with pytest.raises(BlockError, match=re.escape(message)):
        prepare(cls("b", {"lower": [0.0, -1.0], "upper": 1.0}, 0.01), {"in": 3})
    with pytest.raises(BlockError, match=re.escape("parameter 'upper' has length 3 but 'lower' has length 2")):
        cls("b", {"lower": [0.0, -1.0], "upper": [1.0, 1.0, 1.0]}, 0.01)


def test_dead_zone_needs_bounds():
    with pytest.raises(BlockError, match=re.escape("missing parameter 'lower'")):
        DeadZone("d", {"upper": 1.0}, 0.01)


# -- RateLimiter ------------------------------------------------------------------------------


def rate_limit_reference(u, rising, falling, Ts, y0=None):
    """Scalar loop over samples and batch rows, written from the recursion."""
    n, batch, width = u.shape
    y = np.empty_like(u)
    rising = np.broadcast_to(rising, (width,))
    falling = np.broadcast_to(falling, (width,))
    for b in range(batch):
        for j in range(width):
            prev = u[0, b, j] if y0 is None else np.broadcast_to(y0, (width,))[j]
            for k in range(n):
                delta = min(max(u[k, b, j] - prev, falling[j] * Ts), rising[j] * Ts)
                prev = prev + delta
                y[k, b, j] = prev
    return y


@pytest.mark.parametrize(
    "params",
    [
        {"rising": 2.0, "falling": -1.0},
        {"rising": 0.5, "falling": -3.0, "y0": 1.0},
        {"rising": [1.0, 10.0], "falling": [-0.2, -10.0], "y0": [0.0, -1.0]},
        {"rising": 1.0},
        {"falling": -1.0, "y0": 5.0},
    ],
)
def test_rate_limiter_matches_recursion(params):
    Ts, n, width = 0.05, 200, 2
    t = np.arange(n) * Ts
    # A different signal per batch row: steps and a fast sine of different sizes.
    rows = np.stack([np.where(t > 1, 3.0, -1.0), 2 * np.sin(4 * t), np.where(t > 5, -4.0, 0.0)], axis=1)
    u = np.repeat(rows[:, :, None], width, axis=2) * np.array([1.0, 0.5])
    blk = RateLimiter("r", params, Ts)
    prepare(blk, {"in": width}, BATCH)
    (y,) = simulate(blk, lambda k, _t: [u[k]], n, batch=BATCH)
    rising, falling = params.get("rising", np.inf), params.get("falling", -np.inf)
    expected = rate_limit_reference(u, rising, falling, Ts, params.get("y0"))
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("amplitude, rate", [(1.0, 0.4), (-2.0, 0.25), (3.0, 7.0)])
def test_rate_limiter_step_response_is_a_clipped_ramp(amplitude, rate):
    Ts, n = 0.01, 600
    blk = RateLimiter("r", {"rising": rate, "falling": -rate, "y0": 0.0}, Ts)
    prepare(blk, {"in": 1}, 1)
    (y,) = simulate(blk, lambda k, t: [amplitude], n)
    k = np.arange(n) + 1  # y0 is the output before sample 0, so y[k] has moved k+1 times
    expected = np.sign(amplitude) * np.minimum(k * rate * Ts, abs(amplitude))
    np.testing.assert_allclose(y[:, 0, 0], expected, rtol=0, atol=1e-12)


def test_rate_limiter_default_starts_at_first_input_and_has_feedthrough():
    blk = RateLimiter("r", {"rising": 1.0, "falling": -1.0}, 0.1)
    assert blk.feedthrough == {("in", "out")}
    u0 = np.array([[5.0], [-2.0], [0.3]])
    (y,) = once(blk, {"in": 1}, [u0])
    np.testing.assert_array_equal(y, u0)


@pytest.mark.parametrize(
    "params, message",
    [
        ({"rising": -1.0}, "parameter 'rising' must be >= 0"),
        ({"falling": 1.0}, "parameter 'falling' must be <= 0 (a rate of decrease is negative)"),
        ({"rising": [1.0, 2.0], "falling": [-1.0, -1.0, -1.0]},
         "parameter 'falling' has length 3 but 'rising' has length 2"),
    ],
)
def test_rate_limiter_bad_params(params, message):
    with pytest.raises(BlockError, match=re.escape(message)):
        RateLimiter("r", params, 0.1)


# -- Mux and Demux ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "params, in_widths",
    [({"widths": [1, 3, 2]}, [1, 3, 2]), ({"n": 2}, [4, 1]), ({"n": 1}, [3]), ({"widths": [2]}, [2])],
)
def test_mux(params, in_widths):
    us = [rand(BATCH, w, seed=i) for i, w in enumerate(in_widths)]
    blk = Mux("m", params, 0.01)
    (y,) = once(blk, {f"in{i + 1}": w for i, w in enumerate(in_widths)}, us)
    np.testing.assert_array_equal(y, np.hstack(us))
    assert blk.out_width == {"out": sum(in_widths)}


def test_mux_width_inference():
    assert Mux("m", {"n": 2}, 0.01).infer_widths({"in1": 2, "in2": None}) == {"out": None}
    assert Mux("m", {"widths": [2, 1]}, 0.01).infer_widths({"in1": 2, "in2": 1}) == {"out": 3}


@pytest.mark.parametrize(
    "params, width",
    [({"widths": [2, 3]}, 5), ({"n": 3}, 6), ({"n": 2}, 2), ({"widths": [4]}, 4), ({"widths": [1, 1, 2]}, 4)],
)
def test_demux(params, width):
    u = rand(BATCH, width)
    blk = Demux("d", params, 0.01)
    ys = once(blk, {"in": width}, [u])
    sections = params.get("widths", [width // params.get("n", 1)] * params.get("n", 1))
    expected = np.split(u, np.cumsum(sections)[:-1], axis=1)
    assert len(ys) == len(expected) == len(blk.output_ports)
    for y, e in zip(ys, expected):
        np.testing.assert_array_equal(y, e)
    assert [p.name for p in blk.output_ports] == [f"out{i + 1}" for i in range(len(expected))]


@pytest.mark.parametrize(
    "cls, params, widths, message, where",
    [
        (Mux, {}, None, "give exactly one of 'widths' and 'n'", "widths"),
        (Mux, {"widths": [1], "n": 1}, None, "give exactly one of 'widths' and 'n'", "widths"),
        (Mux, {"widths": [1, 0]}, None,
         "parameter 'widths' must be a non-empty list of positive integers, got [1.0, 0.0]", "widths"),
        (Mux, {"widths": [1.5]}, None,
         "parameter 'widths' must be a non-empty list of positive integers, got [1.5]", "widths"),
        (Mux, {"n": 0}, None, "parameter 'n' must be at least 1, got 0", "n"),
        (Mux, {"widths": [2, 3]}, {"in1": 2, "in2": 2}, "input 'in2' has width 2 but 'widths' gives 3", "in2"),
        (Demux, {"n": 0}, None, "parameter 'n' must be at least 1, got 0", "n"),
        (Demux, {"n": 4}, {"in": 6}, "input 'in' has width 6, which does not split into n = 4 equal parts", "in"),
        (Demux, {"widths": [2, 3]}, {"in": 6}, "input 'in' has width 6 but 'widths' [2, 3] needs width 5", "in"),
    ],
)
def test_mux_demux_errors(cls, params, widths, message, where):
    with pytest.raises(BlockError, match=re.escape(message)) as err:
        prepare(cls("b", params, 0.01), widths or {})
    assert where in (err.value.param, err.value.port)
