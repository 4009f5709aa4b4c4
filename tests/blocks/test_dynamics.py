"""Tests of blocks.dynamics against independent computations.

References: closed-form sums (numpy, scipy.integrate), the book's recurrences
written out here, python-control's sample_system followed by scipy's dlsim,
and matrix exponentials for exact zero-order-hold samples.
"""

from __future__ import annotations

import re

import control
import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid
from scipy.linalg import expm
from scipy.signal import dlsim

from blocks.base import BlockError
from blocks.dynamics import (DirtyDerivative, Integrator, Prefilter, StateSpace, TransferFunction, UnitDelay,
                             ZeroOrderHold)
from tests.blockharness import prepare, simulate

TS = 0.01
N = 300

#: Names of the same discretization methods in python-control.
CONTROL_METHOD = {"tustin": "tustin", "zoh": "zoh", "backward_diff": "backward_diff", "forward_diff": "euler"}
METHODS = list(CONTROL_METHOD)


def run(block, in_widths, signals, batch=1):
    """Drive ``block``; ``signals`` is a list (per input port) of arrays (N, batch, width)."""
    prepare(block, in_widths, batch)
    n = signals[0].shape[0]
    return simulate(block, lambda k, t: [s[k] for s in signals], n, batch=batch)[0]


def random_signal(seed, shape):
    return np.random.default_rng(seed).normal(size=shape)


def dlsim_tf(num, den, method, u, Ts=TS):
    """Response from rest of control.sample_system(tf) to the 1-D input ``u``."""
    sysd = control.sample_system(control.tf(num, den), Ts, CONTROL_METHOD[method])
    _, y = dlsim((np.ravel(sysd.num[0][0]), np.ravel(sysd.den[0][0]), Ts), u)
    return y[:, 0]


# ---------------------------------------------------------------------------- Integrator

def integral_closed_form(method, u, x0, Ts=TS):
    """Integral along axis 0 with I[-1] = x0 and u[-1] = 0."""
    if method == "trapezoidal":
        return x0 + Ts / 2 * u[0] + cumulative_trapezoid(u, dx=Ts, axis=0, initial=0)
    if method == "backward_euler":
        return x0 + Ts * np.cumsum(u, axis=0)
    return x0 + Ts * (np.cumsum(u, axis=0) - u)


@pytest.mark.parametrize("method", ["trapezoidal", "backward_euler", "forward_euler"])
@pytest.mark.parametrize("width, x0", [(1, 0.0), (1, -0.7), (3, [0.5, -1.0, 2.0])])
def test_integrator_matches_cumulative_sums(method, width, x0):
    u = random_signal(1, (N, 2, width))
    y = run(Integrator("i", {"method": method, "x0": x0}, TS), {"in": width}, [u], batch=2)
    np.testing.assert_allclose(y, integral_closed_form(method, u, np.asarray(x0)), rtol=1e-12, atol=1e-12)


def test_integrator_default_is_the_books_trapezoid():
    e = random_signal(2, N)
    integrator, error_d1, expected = 0.0, 0.0, []
    for err in e:
        integrator = integrator + (TS / 2) * (err + error_d1)
        error_d1 = err
        expected.append(integrator)
    y = run(Integrator("i", {}, TS), {"in": 1}, [e[:, None, None]])
    np.testing.assert_allclose(y[:, 0, 0], expected, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("method", ["trapezoidal", "backward_euler", "forward_euler"])
def test_integrator_limits_clamp_the_state(method):
    # up for 1.5 s at 1/s (reaches the upper limit 1 at 1 s), then down at 2/s
    u = np.where(np.arange(N) < 150, 1.0, -2.0)
    lower, upper = -0.5, 1.0
    y_prev, u_prev, expected = 0.0, 0.0, []
    for uk in u:
        step = {"trapezoidal": (uk + u_prev) / 2, "backward_euler": uk, "forward_euler": u_prev}[method]
        y_prev = min(max(y_prev + TS * step, lower), upper)
        u_prev = uk
        expected.append(y_prev)
    y = run(Integrator("i", {"method": method, "lower": lower, "upper": upper}, TS), {"in": 1},
            [u[:, None, None]])[:, 0, 0]
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-12)
    assert y.max() == upper and y.min() == lower
    # no windup: leaves the upper limit at the first negative input
    assert y[152] < upper


@pytest.mark.parametrize("method", ["trapezoidal", "backward_euler", "forward_euler"])
def test_integrator_reset_restarts_at_rising_edges(method):
    x0 = 0.3
    u = random_signal(3, (N, 2, 1))
    reset = np.zeros((N, 2, 1))
    # row 0: reset high over [100, 150) (one restart at 100) and a pulse at 220;
    # row 1: high at the first sample (a restart that changes nothing) and from 180 on
    reset[100:150, 0] = 1.0
    reset[220, 0] = 0.9
    reset[0, 1] = 1.0
    reset[180:, 1] = 0.6
    y = run(Integrator("i", {"method": method, "x0": x0, "reset": True}, TS), {"in": 1, "reset": 1},
            [u, reset], batch=2)
    for row, starts in ((0, [0, 100, 220, N]), (1, [0, 180, N])):
        for a, b in zip(starts[:-1], starts[1:]):
            np.testing.assert_allclose(y[a:b, row], integral_closed_form(method, u[a:b, row], x0),
                                       rtol=1e-12, atol=1e-12)


def test_integrator_width1_reset_resets_every_channel():
    u = np.ones((20, 1, 3))
    reset = np.zeros((20, 1, 1))
    reset[10] = 1.0
    y = run(Integrator("i", {"method": "backward_euler", "reset": True}, TS), {"in": 3, "reset": 1}, [u, reset])
    np.testing.assert_allclose(y[10, 0], [TS, TS, TS])


@pytest.mark.parametrize("method, reset, pairs", [
    ("trapezoidal", False, {("in", "out")}),
    ("backward_euler", False, {("in", "out")}),
    ("forward_euler", False, set()),
    ("trapezoidal", True, {("in", "out"), ("reset", "out")}),
    ("backward_euler", True, {("in", "out"), ("reset", "out")}),
    ("forward_euler", True, {("reset", "out")}),
])
def test_integrator_feedthrough(method, reset, pairs):
    assert Integrator("i", {"method": method, "reset": reset}, TS).feedthrough == pairs


@pytest.mark.parametrize("params, message", [
    ({"lower": 1.0, "upper": 0.0}, "parameter 'lower' (1.0) must not exceed 'upper' (0.0)"),
    ({"x0": 2.0, "upper": 1.0}, "parameter 'x0' (2.0) must lie within [lower, upper]"),
    ({"x0": [1, 2], "lower": [0, 0, 0]},
     "parameters 'x0', 'lower' and 'upper' must have the same number of elements or one, got 2, 3 and 1"),
    ({"method": "rk4"}, "parameter 'method' must be one of 'trapezoidal', 'forward_euler', 'backward_euler', "
                        "got 'rk4'"),
])
def test_integrator_bad_parameters(params, message):
    with pytest.raises(BlockError, match=re.escape(message)):
        Integrator("i", params, TS)


def test_integrator_x0_width_mismatch():
    with pytest.raises(BlockError, match=re.escape(
            "parameter 'x0' must have 1 or 3 elements (the signal width), got 2")):
        prepare(Integrator("i", {"x0": [1.0, 2.0]}, TS), {"in": 3})


# ---------------------------------------------------------------------------- DirtyDerivative

@pytest.mark.parametrize("sigma, Ts", [(0.05, 0.01), (0.02, 0.01), (0.1, 0.05), (0.005, 0.01)])
def test_dirty_derivative_matches_books_recurrence(sigma, Ts):
    u = random_signal(4, (N, 3, 2)).cumsum(axis=0) * Ts
    u0, y0 = np.array([0.2, -0.1]), np.array([1.0, 0.5])
    beta = (2 * sigma - Ts) / (2 * sigma + Ts)
    expected, ydot, u_d1 = [], np.broadcast_to(y0, (3, 2)), np.broadcast_to(u0, (3, 2))
    for uk in u:
        ydot = beta * ydot + (1 - beta) * ((uk - u_d1) / Ts)
        u_d1 = uk
        expected.append(ydot)
    y = run(DirtyDerivative("d", {"sigma": sigma, "u0": u0, "y0": y0}, Ts), {"in": 2}, [u], batch=3)
    np.testing.assert_allclose(y, expected, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("sigma, Ts", [(0.05, 0.01), (0.02, 0.01), (0.1, 0.05)])
@pytest.mark.parametrize("signal", ["step", "random"])
def test_dirty_derivative_is_tustin_of_s_over_sigma_s_plus_1(sigma, Ts, signal):
    u = np.ones(N) if signal == "step" else random_signal(5, N)
    expected = dlsim_tf([1, 0], [sigma, 1], "tustin", u, Ts)
    y = run(DirtyDerivative("d", {"sigma": sigma}, Ts), {"in": 1}, [u[:, None, None]])[:, 0, 0]
    np.testing.assert_allclose(y, expected, rtol=1e-9, atol=1e-9)


def test_dirty_derivative_of_a_ramp_settles_at_its_slope():
    t = np.arange(N) * TS
    y = run(DirtyDerivative("d", {"u0": -TS * 3.0}, TS), {"in": 1}, [(3.0 * t)[:, None, None]])
    # 3 s/sigma = 60 time constants: the exponential transient is gone
    np.testing.assert_allclose(y[-1, 0, 0], 3.0, rtol=1e-12)


@pytest.mark.parametrize("sigma", [0.0, -0.1])
def test_dirty_derivative_rejects_nonpositive_sigma(sigma):
    with pytest.raises(BlockError, match=re.escape(f"parameter 'sigma' must be positive, got {sigma}")):
        DirtyDerivative("d", {"sigma": sigma}, TS)


# ---------------------------------------------------------------------------- TransferFunction

TF_CASES = [
    ([1], [1, 1]),                 # first-order lag
    ([2, 1], [1, 0.8, 4]),         # lightly damped second order with a zero
    ([1, 2], [1, 3]),              # biproper (D != 0)
    ([1], [1, 0]),                 # integrator
    ([0.5, 1], [0.02, 1]),         # lead
    ([1, 0, 4], [1, 2, 5, 3]),     # third order
    ([3], [2]),                    # static gain
]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("num, den", TF_CASES)
@pytest.mark.parametrize("signal", ["step", "random"])
def test_transfer_function_matches_control_sample_system(num, den, method, signal):
    u = np.ones(N) if signal == "step" else random_signal(6, N)
    y = run(TransferFunction("g", {"num": num, "den": den, "method": method}, TS), {"in": 1},
            [u[:, None, None]])[:, 0, 0]
    np.testing.assert_allclose(y, dlsim_tf(num, den, method, u), rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_transfer_function_channels_are_independent(method):
    num, den = [2, 1], [1, 0.8, 4]
    u = random_signal(7, (N, 2, 3))
    y = run(TransferFunction("g", {"num": num, "den": den, "method": method}, TS), {"in": 3}, [u], batch=2)
    for row in range(2):
        for ch in range(3):
            np.testing.assert_allclose(y[:, row, ch], dlsim_tf(num, den, method, u[:, row, ch]),
                                       rtol=1e-8, atol=1e-9)


def test_transfer_function_zoh_step_response_is_exact_at_samples():
    # G = 4/(s^2 + 2 s + 4): step response 1 - e^{-t}(cos(w t) + sin(w t)/w), w = sqrt(3)
    t = np.arange(N) * TS
    w = np.sqrt(3.0)
    exact = 1 - np.exp(-t) * (np.cos(w * t) + np.sin(w * t) / w)
    y = run(TransferFunction("g", {"num": [4], "den": [1, 2, 4], "method": "zoh"}, TS), {"in": 1},
            [np.ones((N, 1, 1))])
    np.testing.assert_allclose(y[:, 0, 0], exact, rtol=0, atol=1e-12)


@pytest.mark.parametrize("num, den, method, feedthrough", [
    ([1], [1, 1], "tustin", True),
    ([1], [1, 1], "backward_diff", True),
    ([1], [1, 1], "zoh", False),
    ([1], [1, 1], "forward_diff", False),
    ([1, 2], [1, 3], "zoh", True),
    ([1, 2], [1, 3], "forward_diff", True),
    ([0, 0, 1], [1, 2, 1], "zoh", False),
    ([3], [2], "zoh", True),
])
def test_transfer_function_feedthrough(num, den, method, feedthrough):
    block = TransferFunction("g", {"num": num, "den": den, "method": method}, TS)
    assert block.feedthrough == ({("in", "out")} if feedthrough else set())


@pytest.mark.parametrize("num, den, y0", [
    ([1], [1, 1], 2.0),
    ([2, 1], [1, 0.8, 4], [0.5, -1.0]),
    ([1, 2], [1, 3], -3.0),
    ([3], [2], 1.5),
])
@pytest.mark.parametrize("method", METHODS)
def test_transfer_function_initial_output_is_a_steady_state(num, den, y0, method):
    dc_gain = np.polyval(num, 0) / np.polyval(den, 0)
    y0 = np.broadcast_to(np.asarray(y0, float), (2,))
    u = np.broadcast_to(y0 / dc_gain, (50, 3, 2))
    y = run(TransferFunction("g", {"num": num, "den": den, "method": method, "initial_output": y0}, TS),
            {"in": 2}, [u], batch=3)
    np.testing.assert_allclose(y, np.broadcast_to(y0, y.shape), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("params, message, param", [
    ({"num": [1, 0, 0], "den": [1, 1]},
     "parameter 'num' has degree 2 above the degree 1 of 'den': the transfer function must be proper", "num"),
    ({"num": [1, 0], "den": [0, 0, 2]},
     "parameter 'num' has degree 1 above the degree 0 of 'den': the transfer function must be proper", "num"),
    ({"num": [1], "den": [0, 0]}, "parameter 'den' must have a nonzero coefficient", "den"),
    ({"num": [1, float("nan")], "den": [1, 1]}, "parameter 'num' must be finite, got [1.0, nan]", "num"),
    ({"num": [1], "den": [1, 0], "initial_output": 1.0},
     "parameter 'initial_output' needs a finite DC gain, but 'den' has a root at s = 0", "initial_output"),
    ({"num": [1, 0], "den": [1, 1], "initial_output": 1.0},
     "parameter 'initial_output' must be 0: the DC gain is zero", "initial_output"),
    ({"num": [1], "den": [1, 1], "method": "matched"},
     "parameter 'method' must be one of 'tustin', 'zoh', 'backward_diff', 'forward_diff', got 'matched'",
     "method"),
])
def test_transfer_function_bad_parameters(params, message, param):
    with pytest.raises(BlockError, match=f"^{re.escape(message)}$") as info:
        TransferFunction("g", params, TS)
    assert info.value.param == param


def test_transfer_function_leading_zeros_are_ignored():
    u = random_signal(8, N)
    y = run(TransferFunction("g", {"num": [0, 0, 1], "den": [0, 1, 1]}, TS), {"in": 1}, [u[:, None, None]])
    np.testing.assert_allclose(y[:, 0, 0], dlsim_tf([1], [1, 1], "tustin", u), rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------- StateSpace

SS_A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])   # poles -1, -2, -3
SS_B = np.array([[0.0, 1.0], [1.0, 0.0], [0.5, 2.0]])
SS_C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
SS_D_NONZERO = np.array([[0.0, 0.5], [1.0, 0.0]])


def dlsim_ss(A, B, C, D, method, u, Ts=TS):
    sysd = control.sample_system(control.ss(A, B, C, D), Ts, CONTROL_METHOD[method])
    _, y, _ = dlsim((sysd.A, sysd.B, sysd.C, sysd.D, Ts), u)
    return y


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("D", [np.zeros((2, 2)), SS_D_NONZERO])
@pytest.mark.parametrize("signal", ["step", "random"])
def test_state_space_matches_control_sample_system(method, D, signal):
    u = np.ones((N, 2)) if signal == "step" else random_signal(9, (N, 2))
    y = run(StateSpace("s", {"A": SS_A, "B": SS_B, "C": SS_C, "D": D, "method": method}, TS), {},
            [u[:, None, :]])
    np.testing.assert_allclose(y[:, 0], dlsim_ss(SS_A, SS_B, SS_C, D, method, u), rtol=1e-8, atol=1e-10)


def test_state_space_zoh_is_exact_for_held_inputs():
    x0 = np.array([1.0, -0.5, 0.2])
    u_step = np.array([1.0, -2.0])
    t = np.arange(N) * TS
    Ainv = np.linalg.inv(SS_A)
    exact = np.array([SS_C @ (expm(SS_A * tk) @ x0 + Ainv @ (expm(SS_A * tk) - np.eye(3)) @ SS_B @ u_step)
                      for tk in t]) + SS_D_NONZERO @ u_step
    y = run(StateSpace("s", {"A": SS_A, "B": SS_B, "C": SS_C, "D": SS_D_NONZERO, "x0": x0, "method": "zoh"}, TS),
            {}, [np.broadcast_to(u_step, (N, 1, 2))])
    np.testing.assert_allclose(y[:, 0], exact, rtol=0, atol=1e-10)


@pytest.mark.parametrize("method", METHODS)
def test_state_space_x0_is_the_continuous_initial_state(method):
    # response = discretized free response from x0 (y[k] = C Ad^k x0, starting at C x0) + forced response
    x0 = np.array([1.0, -0.5, 0.2])
    u = random_signal(10, (N, 2))
    sysd = control.sample_system(control.ss(SS_A, SS_B, SS_C, SS_D_NONZERO), TS, CONTROL_METHOD[method])
    free, xk = [], x0
    for _ in range(N):
        free.append(SS_C @ xk)
        xk = sysd.A @ xk
    expected = np.array(free) + dlsim_ss(SS_A, SS_B, SS_C, SS_D_NONZERO, method, u)
    y = run(StateSpace("s", {"A": SS_A, "B": SS_B, "C": SS_C, "D": SS_D_NONZERO, "x0": x0, "method": method}, TS),
            {}, [u[:, None, :]])
    np.testing.assert_allclose(y[:, 0], expected, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(y[0, 0], SS_C @ x0 + sysd.D @ u[0], rtol=1e-12)


@pytest.mark.parametrize("D, method, feedthrough", [
    (0.0, "zoh", False),
    (0.0, "forward_diff", False),
    (0.0, "tustin", True),
    (0.0, "backward_diff", True),
    (SS_D_NONZERO, "zoh", True),
    (SS_D_NONZERO, "forward_diff", True),
])
def test_state_space_feedthrough_and_widths(D, method, feedthrough):
    block = StateSpace("s", {"A": SS_A, "B": SS_B, "C": SS_C[:1], "D": np.atleast_2d(D)[:1], "method": method}, TS)
    assert block.feedthrough == ({("in", "out")} if feedthrough else set())
    assert [(p.name, p.width) for p in block.input_ports] == [("in", 2)]
    assert [(p.name, p.width) for p in block.output_ports] == [("out", 1)]


@pytest.mark.parametrize("params, message, param", [
    ({"A": np.ones((2, 3))}, "parameter 'A' must be a nonempty square matrix, got 2x3", "A"),
    ({"B": np.ones((2, 2))}, "parameter 'B' must have 3 rows (A is 3x3), got 2", "B"),
    ({"B": [0, 0, 1]}, "parameter 'B' must have 3 rows (A is 3x3), got 1 (write a column as [[b1], [b2], ...])",
     "B"),
    ({"C": np.ones((2, 2))}, "parameter 'C' must have 3 columns (A is 3x3), got 2", "C"),
    ({"D": np.ones((2, 3))}, "parameter 'D' must be 2x2 (rows of C x columns of B), got 2x3", "D"),
    ({"D": np.ones((1, 2))}, "parameter 'D' must be 2x2 (rows of C x columns of B), got 1x2", "D"),
    ({"x0": [1.0, 2.0]}, "parameter 'x0' must have 3 elements (A is 3x3), got 2", "x0"),
    ({"A": [[np.inf, 0, 0], [0, 1, 0], [0, 0, 1]]}, "parameter 'A' must be finite", "A"),
])
def test_state_space_bad_shapes(params, message, param):
    full = {"A": SS_A, "B": SS_B, "C": SS_C, **params}
    with pytest.raises(BlockError, match=f"^{re.escape(message)}$") as info:
        StateSpace("s", full, TS)
    assert info.value.param == param


# ---------------------------------------------------------------------------- Prefilter

@pytest.mark.parametrize("p, order", [(2.0, 1), (5.0, 2), (1.5, 3)])
@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_prefilter_is_cascade_of_unit_gain_lags(p, order, method):
    u = random_signal(11, N)
    lag = control.tf([p], [1, p])
    g = lag**order
    expected = dlsim_tf(np.ravel(g.num[0][0]), np.ravel(g.den[0][0]), method, u)
    y = run(Prefilter("f", {"p": p, "order": order, "method": method}, TS), {"in": 1}, [u[:, None, None]])
    np.testing.assert_allclose(y[:, 0, 0], expected, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("order", [1, 2, 4])
def test_prefilter_step_settles_at_the_step_and_starts_at_initial_output(order):
    # zoh: strictly proper, so y[0] is the initial state's output; 6 s at p = 5 rad/s settles every section
    y = run(Prefilter("f", {"p": 5.0, "order": order, "method": "zoh", "initial_output": [1.0, -2.0]}, TS),
            {"in": 2}, [np.broadcast_to([3.0, 0.5], (600, 1, 2))])
    np.testing.assert_allclose(y[0, 0], [1.0, -2.0], rtol=1e-12)
    np.testing.assert_allclose(y[-1, 0], [3.0, 0.5], rtol=1e-6)
    assert np.all(np.diff(y[:, 0], axis=0) >= -1e-12)  # both channels rise without overshoot


@pytest.mark.parametrize("params, message", [
    ({"p": 0.0}, "parameter 'p' must be positive, got 0.0"),
    ({"p": -1.0}, "parameter 'p' must be positive, got -1.0"),
    ({"p": 1.0, "order": 0}, "parameter 'order' must be at least 1, got 0"),
    ({"p": 1.0, "num": [1]}, "unknown parameter 'num'"),
])
def test_prefilter_bad_parameters(params, message):
    with pytest.raises(BlockError, match=re.escape(message)):
        Prefilter("f", params, TS)


# ---------------------------------------------------------------------------- UnitDelay, ZeroOrderHold

@pytest.mark.parametrize("width, x0", [(1, 0.0), (2, [1.0, -1.0])])
def test_unit_delay(width, x0):
    u = random_signal(12, (40, 3, width))
    y = run(UnitDelay("z", {"x0": x0}, TS), {"in": width}, [u], batch=3)
    np.testing.assert_array_equal(y[0], np.broadcast_to(x0, (3, width)))
    np.testing.assert_array_equal(y[1:], u[:-1])
    assert UnitDelay("z", {}, TS).feedthrough == set()


def test_zero_order_hold_passes_samples():
    u = random_signal(13, (40, 3, 2))
    block = ZeroOrderHold("h", {}, 0.05)
    np.testing.assert_array_equal(run(block, {"in": 2}, [u], batch=3), u)
    assert block.feedthrough == {("in", "out")}


# ---------------------------------------------------------------------------- all blocks

BLOCKS = [
    ("Integrator trapezoidal", lambda: Integrator("b", {"x0": 0.1, "lower": -1, "upper": 1}, TS), {"in": 2}),
    ("Integrator forward_euler", lambda: Integrator("b", {"method": "forward_euler", "upper": 0.5}, TS),
     {"in": 2}),
    ("Integrator reset", lambda: Integrator("b", {"reset": True}, TS), {"in": 2, "reset": 1}),
    ("DirtyDerivative", lambda: DirtyDerivative("b", {"u0": 0.3}, TS), {"in": 2}),
    ("TransferFunction tustin", lambda: TransferFunction("b", {"num": [2, 1], "den": [1, 0.8, 4]}, TS), {"in": 2}),
    ("TransferFunction zoh", lambda: TransferFunction("b", {"num": [2, 1], "den": [1, 0.8, 4], "method": "zoh",
                                                           "initial_output": 0.5}, TS), {"in": 2}),
    ("StateSpace zoh", lambda: StateSpace("b", {"A": SS_A, "B": SS_B, "C": SS_C, "x0": [1, 0, 0],
                                                "method": "zoh"}, TS), {}),
    ("StateSpace tustin", lambda: StateSpace("b", {"A": SS_A, "B": SS_B, "C": SS_C, "D": SS_D_NONZERO}, TS), {}),
    ("Prefilter", lambda: Prefilter("b", {"p": 3.0, "order": 2}, TS), {"in": 2}),
    ("UnitDelay", lambda: UnitDelay("b", {"x0": [1, 2]}, TS), {"in": 2}),
    ("ZeroOrderHold", lambda: ZeroOrderHold("b", {}, TS), {"in": 2}),
]


def block_inputs(block, widths, batch, n=120):
    """Random inputs per port, different in every batch row; a reset port gets pulses."""
    signals = []
    for i, port in enumerate(block.input_ports):
        w = widths.get(port.name, port.width)
        if port.name == "reset":
            signals.append((random_signal(20 + i, (n, batch, w)) > 1.2).astype(float))
        else:
            signals.append(random_signal(20 + i, (n, batch, w)))
    return signals


@pytest.mark.parametrize("name, make, widths", BLOCKS, ids=[b[0] for b in BLOCKS])
def test_batch_equals_separate_runs(name, make, widths):
    block = make()
    signals = block_inputs(block, widths, 4)
    batched = run(block, widths, signals, batch=4)
    for row in range(4):
        single = run(make(), widths, [s[:, row:row + 1] for s in signals], batch=1)
        np.testing.assert_allclose(batched[:, row:row + 1], single, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name, make, widths", BLOCKS, ids=[b[0] for b in BLOCKS])
def test_feedthrough_declaration_is_truthful(name, make, widths):
    """output() never reads an input without feedthrough; a signal input with it changes the output."""
    block = make()
    signals = block_inputs(block, widths, 2, n=30)
    reference = run(block, widths, signals, batch=2)
    for i, port in enumerate(block.input_ports):
        if any(pair[0] == port.name for pair in block.feedthrough):
            if port.name == "reset":
                continue  # covered by test_integrator_reset_restarts_at_rising_edges
            first = [s[0].copy() for s in signals]
            first[i] = first[i] + 1.0
            perturbed = prepare(make(), widths, 2).output(0.0, first)[0]
            assert np.all(np.broadcast_to(perturbed, reference.shape[1:]) != reference[0])
            continue
        probe = prepare(make(), widths, 2)
        outs = []
        for k in range(30):
            u = [s[k].copy() for s in signals]
            unseen = [v.copy() for v in u]
            unseen[i][:] = np.nan
            outs.append(np.broadcast_to(probe.output(k * TS, unseen)[0], reference.shape[1:]).copy())
            if probe.has_update:
                probe.update(k * TS, u)
        np.testing.assert_array_equal(np.array(outs), reference)
