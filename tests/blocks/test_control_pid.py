"""The PID block against a transcription of the book's chapter-10 listing."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from blocks.base import BlockError
from blocks.control import PID
from tests.blockharness import prepare, simulate

TS = 0.01


class PIDControl:
    """The book's chapter-10 PID listing (``PID_th`` / ``pidloop``), one scalar loop.

    A line-by-line Python transcription with floats: persistent variables
    start at 0, the dirty derivative is updated first, the integrator
    integrates only while the derivative is below ``vbar``, the delayed
    variables are stored, the unsaturated and saturated efforts are formed and
    the integrator is corrected by ``Ts/ki (u - u_unsat)`` when ``ki != 0``.
    ``ff`` is the equilibrium effort added before the saturation, ``scale`` the
    factor on the integral term (the block's ``integral_scale``; 1 in the book).
    """

    def __init__(self, kp, ki, kd, lower, upper, Ts, sigma, on_error, vbar, back_calculation):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.lower, self.upper = lower, upper
        self.Ts, self.on_error, self.vbar = Ts, on_error, vbar
        self.back_calculation = back_calculation
        self.beta = (2 * sigma - Ts) / (2 * sigma + Ts)
        self.integrator = 0.0
        self.differentiator = 0.0
        self.error_d1 = 0.0
        self.y_d1 = 0.0

    def sat(self, u):
        if u > self.upper:
            return self.upper
        if u < self.lower:
            return self.lower
        return u

    def __call__(self, y_r, y, ff=0.0, scale=1.0):
        Ts, beta = self.Ts, self.beta
        error = y_r - y
        if self.on_error:
            self.differentiator = beta * self.differentiator + (1 - beta) * ((error - self.error_d1) / Ts)
        else:
            self.differentiator = beta * self.differentiator + (1 - beta) * ((y - self.y_d1) / Ts)
        if abs(self.differentiator) < self.vbar:
            self.integrator = self.integrator + (Ts / 2) * (error + self.error_d1)
        self.error_d1 = error
        self.y_d1 = y
        if self.on_error:
            u_unsat = self.kp * error + self.ki * scale * self.integrator + self.kd * self.differentiator
        else:
            u_unsat = self.kp * error + self.ki * scale * self.integrator - self.kd * self.differentiator
        u_unsat = ff + u_unsat
        u = self.sat(u_unsat)
        if self.back_calculation and self.ki != 0:
            self.integrator = self.integrator + Ts / self.ki * (u - u_unsat)
        return u


def signals(rng, n_steps, batch, width, ff=False, scale=False):
    """Reference steps, a lagging noisy measurement with a nonzero start, a feedforward, an integral scale."""
    edges = np.sort(rng.integers(1, n_steps, size=(4,)))
    levels = rng.uniform(-2, 2, size=(5, batch, width))
    r = np.empty((n_steps, batch, width))
    for i, (a, b) in enumerate(zip(np.r_[0, edges], np.r_[edges, n_steps])):
        r[a:b] = levels[i]
    # a measurement that follows r with a lag, starts away from 0 and wanders
    lag = np.exp(-TS / 0.3)
    y = np.empty_like(r)
    y[0] = rng.uniform(-0.5, 0.5, (batch, width))
    for k in range(1, n_steps):
        y[k] = lag * y[k - 1] + (1 - lag) * r[k - 1] + rng.normal(0, 0.02, (batch, width))
    sigs = [r, y]
    if ff:
        sigs.append(0.3 * np.sin(0.05 * np.arange(n_steps))[:, None, None] + rng.normal(0, 0.1, (1, batch, width)))
    if scale:
        sigs.append(np.cos(0.01 * np.arange(n_steps))[:, None, None] * rng.uniform(0.5, 1.5, (1, batch, width)))
    return sigs


def run_block(params, sigs, Ts=TS):
    n_steps, batch, width = sigs[0].shape
    block = PID("pid", params, Ts)
    widths = {"r": width, "y": width, "ff": width, "scale": width}
    prepare(block, widths, batch)
    (u,) = simulate(block, lambda k, t: [s[k] for s in sigs], n_steps, batch=batch)
    return u


def run_book(params, sigs, row, col, Ts=TS):
    def elem(name, default):
        value = params.get(name, default)
        return float(np.broadcast_to(np.asarray(value, float), (sigs[0].shape[2],))[col])

    limit = params.get("limit")
    if limit is not None:
        lower, upper = -elem("limit", 0.0), elem("limit", 0.0)
    else:
        lower, upper = elem("lower", -math.inf), elem("upper", math.inf)
    mode = params.get("anti_windup", "back_calculation")
    vbar = elem("threshold", math.inf) if mode in ("derivative_threshold", "both") else math.inf
    book = PIDControl(elem("kp", 0.0), elem("ki", 0.0), elem("kd", 0.0), lower, upper, Ts,
                      params.get("sigma", 0.05), params.get("derivative_on", "measurement") == "error",
                      vbar, mode in ("back_calculation", "both"))
    ff = params.get("feedforward", False)
    r, y = sigs[0][:, row, col], sigs[1][:, row, col]
    f = sigs[2][:, row, col] if ff else np.zeros_like(r)
    c = sigs[-1][:, row, col] if params.get("integral_scale") else np.ones_like(r)
    return np.array([book(float(r[k]), float(y[k]), float(f[k]), float(c[k])) for k in range(len(r))])


SATURATIONS = [
    pytest.param({}, id="no-limit"),
    pytest.param({"limit": 1.5}, id="limit"),
    pytest.param({"lower": -0.8, "upper": 2.0}, id="lower-upper"),
]
ANTI_WINDUP = [
    pytest.param({"anti_windup": "none"}, id="none"),
    pytest.param({"anti_windup": "derivative_threshold", "threshold": 0.4}, id="threshold"),
    pytest.param({"anti_windup": "back_calculation"}, id="back-calc"),
    pytest.param({"anti_windup": "both", "threshold": 0.4}, id="both"),
]


@pytest.mark.parametrize("saturation", SATURATIONS)
@pytest.mark.parametrize("anti_windup", ANTI_WINDUP)
@pytest.mark.parametrize("derivative_on", ["measurement", "error"])
@pytest.mark.parametrize("feedforward", [False, True])
@pytest.mark.parametrize("integral_scale", [False, True])
def test_matches_book_listing(saturation, anti_windup, derivative_on, feedforward, integral_scale):
    rng = np.random.default_rng(zlib.crc32(repr((saturation, anti_windup, derivative_on, feedforward)).encode()))
    params = {"kp": 1.3, "ki": 2.1, "kd": 0.2, "derivative_on": derivative_on,
              "feedforward": feedforward, "integral_scale": integral_scale, **saturation, **anti_windup}
    sigs = signals(rng, 600, 1, 1, ff=feedforward, scale=integral_scale)
    u = run_block(params, sigs)
    expected = run_book(params, sigs, 0, 0)
    np.testing.assert_array_equal(u[:, 0, 0], expected)


def test_saturation_and_threshold_are_exercised():
    """The random sequences of the table above really saturate and stop the integrator."""
    rng = np.random.default_rng(1)
    sigs = signals(rng, 600, 1, 1)
    params = {"kp": 1.3, "ki": 2.1, "kd": 0.2, "limit": 1.5}
    u = run_block(params, sigs)[:, 0, 0]
    assert np.mean(np.abs(u) == 1.5) > 0.02
    assert np.mean(np.abs(u) < 1.5) > 0.3
    y = sigs[1][:, 0, 0]
    beta = (2 * 0.05 - TS) / (2 * 0.05 + TS)
    ydot, d = [], 0.0
    for k in range(len(y)):
        d = beta * d + (1 - beta) * (y[k] - (y[k - 1] if k else 0.0)) / TS
        ydot.append(d)
    frozen = np.mean(np.abs(ydot) >= 0.4)
    assert 0.1 < frozen < 0.9


def test_zero_ki_skips_back_calculation():
    rng = np.random.default_rng(2)
    sigs = signals(rng, 300, 1, 1)
    params = {"kp": 2.0, "ki": 0.0, "kd": 0.1, "limit": 0.5}
    expected = run_book(params, sigs, 0, 0)
    np.testing.assert_array_equal(run_block(params, sigs)[:, 0, 0], expected)
    assert np.any(np.abs(expected) == 0.5)


@pytest.mark.parametrize("anti_windup", ANTI_WINDUP)
@pytest.mark.parametrize("derivative_on", ["measurement", "error"])
def test_batch_rows_equal_separate_runs(anti_windup, derivative_on):
    rng = np.random.default_rng(3)
    params = {"kp": 0.9, "ki": 1.7, "kd": 0.15, "limit": 1.2, "derivative_on": derivative_on,
              "feedforward": True, **anti_windup}
    sigs = signals(rng, 400, 5, 1, ff=True)
    batched = run_block(params, sigs)
    for row in range(5):
        single = run_block(params, [s[:, row : row + 1] for s in sigs])
        np.testing.assert_array_equal(batched[:, row], single[:, 0])
        np.testing.assert_array_equal(batched[:, row, 0], run_book(params, sigs, row, 0))


def test_vector_width_is_elementwise_with_per_element_gains():
    rng = np.random.default_rng(4)
    params = {"kp": [1.0, 2.0, 0.5], "ki": [0.0, 1.5, 3.0], "kd": [0.1, 0.0, 0.3],
              "lower": [-1.0, -2.0, -0.5], "upper": [1.0, 0.7, 0.5],
              "anti_windup": "both", "threshold": [0.5, 1.0, 0.3]}
    sigs = signals(rng, 400, 2, 3)
    u = run_block(params, sigs)
    for row in range(2):
        for col in range(3):
            np.testing.assert_array_equal(u[:, row, col], run_book(params, sigs, row, col))


def test_scalar_reference_broadcasts_over_vector_measurement():
    rng = np.random.default_rng(5)
    sigs = signals(rng, 200, 2, 3)
    r1 = sigs[0][:, :, :1]
    block = PID("pid", {"kp": 1.0, "ki": 0.5, "kd": 0.2}, TS)
    prepare(block, {"r": 1, "y": 3}, 2)
    (u,) = simulate(block, lambda k, t: [r1[k], sigs[1][k]], 200, batch=2)
    wide = run_block({"kp": 1.0, "ki": 0.5, "kd": 0.2}, [np.broadcast_to(r1, sigs[1].shape), sigs[1]])
    np.testing.assert_array_equal(u, wide)


def test_dirty_derivative_is_tustin_of_s_over_sigma_s_plus_1():
    """kd alone on the measurement: u = -kd * Tustin(s/(sigma s + 1)) applied to y."""
    from scipy import signal

    sigma = 0.05
    b, a, _ = signal.cont2discrete(([1.0, 0.0], [sigma, 1.0]), TS, method="bilinear")
    t = TS * np.arange(500)
    y = np.sin(2 * t) + 0.3 * t
    u = run_block({"kp": 0.0, "kd": 2.5, "sigma": sigma}, [np.zeros((500, 1, 1)), y[:, None, None]])
    expected = -2.5 * signal.lfilter(np.ravel(b), a, y)
    np.testing.assert_allclose(u[:, 0, 0], expected, rtol=1e-10, atol=1e-10)
    # after the transient the filter tracks the true derivative up to its lag
    np.testing.assert_allclose(u[300:, 0, 0], -2.5 * (2 * np.cos(2 * t[300:]) + 0.3), atol=0.6)


def test_trapezoidal_integral_of_a_constant_error():
    """ki alone, constant error e: I[k] = Ts/2 e + k Ts e (e[-1] = 0 as in the book)."""
    e = 0.7
    n = 200
    u = run_block({"kp": 0.0, "ki": 3.0}, [np.full((n, 1, 1), e), np.zeros((n, 1, 1))])
    k = np.arange(n)
    np.testing.assert_allclose(u[:, 0, 0], 3.0 * (TS / 2 * e + k * TS * e), rtol=1e-12)


@pytest.mark.parametrize("y0, kick", [(0.0, True), (0.3, False)])
def test_initial_measurement_y0(y0, kick):
    """kd alone on a constant y = 0.3: the book's y[-1] = 0 gives a decaying kick, y0 = y[0] none."""
    n, kd, sigma = 50, 2.0, 0.05
    u = run_block({"kp": 0.0, "kd": kd, "y0": y0}, [np.zeros((n, 1, 1)), np.full((n, 1, 1), 0.3)])
    beta = (2 * sigma - TS) / (2 * sigma + TS)
    expected = -kd * (1 - beta) / TS * (0.3 - y0) * beta ** np.arange(n)
    np.testing.assert_allclose(u[:, 0, 0], expected, rtol=1e-12, atol=1e-15)
    assert np.any(u != 0) == kick


def test_back_calculation_holds_effort_at_the_limit():
    """Held in saturation by a constant error, the integrator settles where back-calculation balances it."""
    n = 100
    kp, ki, limit = 1.0, 5.0, 1.5
    u = run_block({"kp": kp, "ki": ki, "limit": limit}, [np.full((n, 1, 1), 3.0), np.zeros((n, 1, 1))])
    np.testing.assert_array_equal(u[:, 0, 0], limit)
    block = PID("pid", {"kp": kp, "ki": ki, "limit": limit}, TS)
    prepare(block, {"r": 1, "y": 1})
    simulate(block, lambda k, t: [3.0, 0.0], 3000)
    # the book's Ts/ki correction balances the trapezoid step Ts e when
    # u_unsat - limit = ki e with u_unsat = kp e + ki (I + Ts e), I the stored value
    np.testing.assert_allclose(block._integrator[0, 0], (limit + (ki - kp) * 3.0) / ki - TS * 3.0, rtol=1e-9)


def test_feedforward_port_is_declared_only_when_asked():
    assert [p.name for p in PID("pid", {"kp": 1.0}, TS).input_ports] == ["r", "y"]
    assert [p.name for p in PID("pid", {"kp": 1.0, "feedforward": True}, TS).input_ports] == ["r", "y", "ff"]
    assert [p.name for p in PID("pid", {"kp": 1.0}, TS).output_ports] == ["u"]
    assert PID("pid", {"kp": 1.0, "feedforward": True}, TS).feedthrough == {
        ("r", "u"), ("y", "u"), ("ff", "u")}


@pytest.mark.parametrize("params, message", [
    ({"kp": 1.0, "sigma": 0.0}, r"parameter 'sigma' must be positive, got 0"),
    ({"kp": 1.0, "limit": 1.0, "upper": 2.0}, r"parameter 'upper' cannot be combined with 'limit'"),
    ({"kp": 1.0, "limit": -1.0}, r"parameter 'limit' must be nonnegative"),
    ({"kp": 1.0, "anti_windup": "both"}, r"parameter 'threshold' is required when anti_windup is 'both'"),
    ({"kp": 1.0, "anti_windup": "derivative_threshold", "threshold": 0.0},
     r"parameter 'threshold' must be positive"),
    ({"kp": 1.0, "threshold": 0.1},
     r"parameter 'threshold' is only used when anti_windup is 'derivative_threshold' or 'both', "
     r"got 'back_calculation'"),
    ({"kp": 1.0, "derivative_on": "y"},
     r"parameter 'derivative_on' must be one of 'measurement', 'error', got 'y'"),
    ({}, r"missing parameter 'kp'"),
])
def test_bad_parameters(params, message):
    with pytest.raises(BlockError, match=f"^{message}$"):
        PID("pid", params, TS)


@pytest.mark.parametrize("params, message", [
    ({"kp": [1.0, 2.0]}, r"parameter 'kp' has 2 elements but the signal width is 3"),
    ({"kp": 1.0, "y0": [0.0, 1.0]}, r"parameter 'y0' has 2 elements but the signal width is 3"),
    ({"kp": 1.0, "lower": [0.0, 1.0, 2.0], "upper": 0.5}, r"parameter 'lower' must not exceed 'upper'"),
])
def test_bad_parameters_for_the_width(params, message):
    block = PID("pid", params, TS)
    with pytest.raises(BlockError, match=f"^{message}$"):
        prepare(block, {"r": 3, "y": 3})
