"""The Function block: batched evaluation against numpy, widths, errors."""

import re

import numpy as np
import pytest

from blocks.base import BlockError, StepError
from blocks.function import Function
from tests.blockharness import prepare, simulate

BATCH, WIDTH = 3, 2
U = np.array([[0.3, -1.2], [2.0, 0.5], [-0.7, 1.1]])
U2 = np.array([[1.0, 2.0], [-1.0, 0.25], [3.0, -2.0]])
T = 0.75


def exact(message: str) -> str:
    return "^" + re.escape(message) + "$"


def make(params, in_widths, batch=BATCH):
    return prepare(Function("f", params, 0.01), in_widths, batch)


ONE_INPUT = [
    ("u", U),
    ("2*u1 + 1", 2 * U + 1),
    ("sin(u) * exp(-t)", np.sin(U) * np.exp(-T)),
    ("clip(u, -1, 1)", np.clip(U, -1, 1)),
    ("max(u, 0)", np.maximum(U, 0)),
    ("u if u > 0 else 0.1*u", np.where(U > 0, U, 0.1 * U)),
    ("where(abs(u) < 1, 0, u - sign(u))", np.where(np.abs(U) < 1, 0, U - np.sign(U))),
    ("m*g*l*cos(u) + k", 0.5 * 9.81 * 0.3 * np.cos(U) + np.array([1.0, -1.0])),
    ("t", np.full((BATCH, WIDTH), T)),
    ("u @ transpose(K)", U @ np.array([[1.0, 2.0], [3.0, 4.0]]).T),
    ("column_stack([u[:, 1], -u[:, 0]])", np.column_stack([U[:, 1], -U[:, 0]])),
]


@pytest.mark.parametrize("expr, expected", ONE_INPUT)
def test_one_input_batched(expr, expected):
    params = {"m": 0.5, "g": "9.81", "l": 0.3, "k": [1.0, -1.0], "K": [[1, 2], [3, 4]]}
    block = make({"expr": expr, "params": params}, {"in": WIDTH})
    assert [p.name for p in block.input_ports] == ["in"]
    assert block.out_width == {"out": WIDTH}
    (y,) = block.output(T, [U.copy()])
    np.testing.assert_allclose(np.broadcast_to(y, (BATCH, WIDTH)), expected, rtol=1e-12)


TWO_INPUTS = [
    ("u1 * u2", None, U * U2),
    ("atan2(u1, u2)", None, np.arctan2(U, U2)),
    ("hypot(u1, u2) - t", None, np.hypot(U, U2) - T),
    ("u1[:, 0] * u2[:, 1]", 1, (U[:, 0] * U2[:, 1])[:, None]),
    ("sum(u1*u2, axis=1)", 1, np.sum(U * U2, axis=1)[:, None]),
    ("hstack([u1, u2])", 4, np.hstack([U, U2])),
]


@pytest.mark.parametrize("expr, width, expected", TWO_INPUTS)
def test_two_inputs_batched(expr, width, expected):
    params = {"expr": expr, "n_inputs": 2}
    if width is not None:
        params["width"] = width
    block = make(params, {"in1": WIDTH, "in2": WIDTH})
    assert [p.name for p in block.input_ports] == ["in1", "in2"]
    assert block.out_width["out"] == expected.shape[1]
    assert block.feedthrough == {("in1", "out"), ("in2", "out")}
    (y,) = block.output(T, [U.copy(), U2.copy()])
    np.testing.assert_allclose(np.broadcast_to(y, expected.shape), expected, rtol=1e-12)


def test_mixed_input_widths_need_width():
    with pytest.raises(BlockError, match=exact("inputs have different widths (in1: 2, in2: 3)")):
        make({"expr": "u1[:, 0] + u2[:, 2]", "n_inputs": 2}, {"in1": 2, "in2": 3})
    block = make({"expr": "u1[:, 0] + u2[:, 2]", "n_inputs": 2, "width": 1}, {"in1": 2, "in2": 3})
    u2 = np.arange(9.0).reshape(3, 3)
    (y,) = block.output(0.0, [U.copy(), u2])
    np.testing.assert_allclose(y, (U[:, 0] + u2[:, 2])[:, None])


def test_function_of_time_over_steps():
    block = make({"expr": "[sin(w*t), cos(w*t)]", "n_inputs": 0, "width": 2, "params": {"w": 3.0}}, {})
    (y,) = simulate(block, lambda k, t: [], 5, batch=BATCH)
    t = np.arange(5) * 0.01
    expected = np.stack([np.sin(3 * t), np.cos(3 * t)], axis=1)
    np.testing.assert_allclose(y, np.broadcast_to(expected[:, None, :], (5, BATCH, 2)))


@pytest.mark.parametrize(
    "params, param, message",
    [
        ({"expr": "u.real"}, "expr", "attribute access is not allowed: 'u.real' (col 1)"),
        ({"expr": "__import__('os')"}, "expr", "function '__import__' is not allowed"),
        ({"expr": "2*uu"}, "expr", "unknown name 'uu' (did you mean 'u' or 'u1'?)"),
        ({"expr": "u2", "n_inputs": 1}, "expr", "unknown name 'u2' (did you mean 'u' or 'u1'?)"),
        ({"expr": "u1 + u3", "n_inputs": 2}, "expr", "unknown name 'u3' (did you mean 'u1' or 'u2'?)"),
        ({"expr": "u +"}, "expr", "syntax error: unexpected end of expression (col 4)"),
        ({"expr": "u", "params": {"t": 1}}, "params", "params name 't' is reserved for an input or time"),
        ({"expr": "u", "params": {"a b": 1}}, "params", "params name 'a b' is not a valid identifier"),
        ({"expr": "u", "params": {"k": "k0"}}, "params", "params entry 'k': unknown name 'k0'"),
        ({"expr": "u", "params": [1]}, "params",
         "parameter 'params' must be an object {name: value}, got [1]"),
        ({"expr": "t", "n_inputs": 0}, "width", "parameter 'width' is required when 'n_inputs' is 0"),
        ({"expr": "u", "width": 0}, "width", "parameter 'width' must be at least 1, got 0"),
        ({"expr": "u", "n_inputs": -1}, "n_inputs", "parameter 'n_inputs' must be 0 or more, got -1"),
    ],
)
def test_bad_parameters(params, param, message):
    with pytest.raises(BlockError, match=exact(message)) as info:
        Function("f", params, 0.01)
    assert info.value.param == param


def test_result_that_does_not_fit_the_output_stops_the_step():
    block = make({"expr": "u[:, 0]"}, {"in": 2})
    with pytest.raises(StepError, match=exact("expr: the result has shape (3,), which does not fit "
                                              "the output (batch 3, width 2)")):
        block.output(0.0, [U.copy()])


def test_evaluation_failure_stops_the_step():
    block = make({"expr": "u[:, 5]"}, {"in": 2})
    with pytest.raises(StepError, match=r"^expr: cannot evaluate 'u\[:, 5\]' \(col 1\): IndexError: "):
        block.output(0.0, [U.copy()])
