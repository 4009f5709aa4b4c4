"""StateFeedback against the book's chapter 11-12 listings and python-control designs; the VTOL
Mixer; the design feedforwards computed by Function blocks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blocks.base import BlockError
from blocks.dynamics import DirtyDerivative
from blocks.feedback import Mixer, StateFeedback
from blocks.function import Function
from tests.arm_model import ARM, TS, arm_model, arm_zoh
from tests.blockharness import prepare, simulate

SIGN = {"back_calculation_book": 1.0, "back_calculation": -1.0, "none": 0.0}


def second_order(wn, zeta):
    return [1, 2 * zeta * wn, wn**2]


class BookStateFeedback:
    """The book's chapter-11/12 state feedback with integrator, one input, in floats.

    In the listings' order: ``error = r - y``; the trapezoid (only while the
    gating signal is below ``threshold``); ``error_d1 = error``;
    ``u_unsat = u_e + ff - K (x - x_e) + kr (r - r_e) - ki integrator - dhat``;
    ``u = sat(u_unsat)``; ``if ki ~= 0: integrator += sign Ts/ki (u - u_unsat)``
    with ``sign = +1`` the listing's line, ``-1`` the corrected back-calculation,
    0 none.
    """

    def __init__(self, K, kr=0.0, ki=0.0, x_e=None, u_e=0.0, r_e=0.0, lower=-math.inf, upper=math.inf,
                 sign=1.0, threshold=math.inf, gate_index=None, Ts=TS):
        self.K, self.kr, self.ki = list(K), kr, ki
        self.x_e = [0.0] * len(self.K) if x_e is None else list(x_e)
        self.u_e, self.r_e, self.lower, self.upper = u_e, r_e, lower, upper
        self.sign, self.threshold, self.gate_index, self.Ts = sign, threshold, gate_index, Ts
        self.integrator = 0.0
        self.error_d1 = 0.0

    def __call__(self, r, x, y=0.0, ff=0.0, dhat=0.0):
        error = r - y
        i = self.gate_index
        gate = error if i is None else x[i] - self.x_e[i]
        if abs(gate) < self.threshold:
            self.integrator = self.integrator + (self.Ts / 2) * (error + self.error_d1)
        self.error_d1 = error
        u_unsat = (self.u_e + ff - sum(k * (xi - xe) for k, xi, xe in zip(self.K, x, self.x_e))
                   + self.kr * (r - self.r_e) - self.ki * self.integrator - dhat)
        u = min(max(u_unsat, self.lower), self.upper)
        if self.ki != 0:
            self.integrator = self.integrator + self.sign * self.Ts / self.ki * (u - u_unsat)
        return u


def random_signals(rng, n_steps, batch, n, m_r=1):
    """Reference steps, an output lagging it, a wandering state, a feedforward and a dhat."""
    edges = np.sort(rng.integers(1, n_steps, size=4))
    levels = rng.uniform(-1.5, 1.5, size=(5, batch, m_r))
    r = np.empty((n_steps, batch, m_r))
    for i, (a, b) in enumerate(zip(np.r_[0, edges], np.r_[edges, n_steps])):
        r[a:b] = levels[i]
    lag = math.exp(-TS / 0.4)
    y = np.empty_like(r)
    y[0] = rng.uniform(-0.3, 0.3, (batch, m_r))
    for k in range(1, n_steps):
        y[k] = lag * y[k - 1] + (1 - lag) * r[k - 1]
    x = np.cumsum(rng.normal(0, 0.05, (n_steps, batch, n)), axis=0)
    ff = 0.2 * np.sin(0.03 * np.arange(n_steps))[:, None, None] + rng.normal(0, 0.1, (1, batch, 1))
    dhat = rng.normal(0, 0.2, (n_steps, batch, 1))
    return {"r": r, "x": x, "y": y, "ff": ff, "dhat": dhat}


def inputs_of(block, sigs):
    names = [p.name for p in block.input_ports]
    return lambda k, t: [np.broadcast_to(sigs[name][k], sigs[name].shape[1:]) for name in names]


CASES = [
    pytest.param({"K": [[0.8, 0.3, -0.2]], "kr": 0.9}, id="kr"),
    pytest.param({"K": [[0.8, 0.3, -0.2]], "kr": 0.9, "x_e": [0.1, -0.2, 0.0], "u_e": 0.3, "r_e": 0.25,
                  "limit": 0.8}, id="equilibrium-limit"),
    pytest.param({"K": [[0.8, 0.3, -0.2]], "integrator": True, "ki": -2.0, "limit": 1.0,
                  "anti_windup": "back_calculation_book"}, id="integrator-book"),
    pytest.param({"K": [[0.8, 0.3, -0.2]], "integrator": True, "ki": -2.0, "lower": -0.4, "upper": 1.2},
                 id="integrator-corrected"),
    pytest.param({"K": [[0.8, 0.3, -0.2]], "integrator": True, "ki": -2.0, "limit": 1.0, "anti_windup": "none"},
                 id="integrator-none"),
    pytest.param({"K": [[0.8, 0.3, -0.2]], "integrator": True, "ki": -2.0, "kr": 0.5, "limit": 1.0,
                  "threshold": 0.5}, id="error-threshold"),
    pytest.param({"K": [[0.8, 0.3, -0.2]], "integrator": True, "ki": -2.0, "limit": 1.0, "threshold": 0.3,
                  "threshold_on": 1, "x_e": [0.0, 0.2, 0.0], "anti_windup": "back_calculation_book"},
                 id="state-threshold"),
    pytest.param({"K": [[0.8, 0.3, -0.2]], "integrator": True, "ki": 1.5, "limit": 1.0, "feedforward": True,
                  "disturbance_input": True, "u_e": 0.1}, id="ff-dhat"),
]


@pytest.mark.parametrize("params", CASES)
def test_matches_the_book_listing(params):
    rng = np.random.default_rng(7)
    n_steps, batch = 600, 3
    sigs = random_signals(rng, n_steps, batch, 3)
    block = prepare(StateFeedback("sf", params, TS), {}, batch)
    (u,) = simulate(block, inputs_of(block, sigs), n_steps, batch=batch)
    limit = params.get("limit", math.inf)
    x_e = params.get("x_e")
    for row in range(batch):
        book = BookStateFeedback(
            params["K"][0], kr=params.get("kr", 0.0), ki=params.get("ki", 0.0), x_e=x_e,
            u_e=params.get("u_e", 0.0), r_e=params.get("r_e", 0.0),
            lower=params.get("lower", -limit), upper=params.get("upper", limit),
            sign=SIGN[params.get("anti_windup", "back_calculation")],
            threshold=params.get("threshold", math.inf), gate_index=params.get("threshold_on"))
        expected = [book(float(sigs["r"][k, row, 0]), sigs["x"][k, row].tolist(),
                         float(sigs["y"][k, row, 0]) if params.get("integrator") else 0.0,
                         ff=float(sigs["ff"][k, row, 0]) if params.get("feedforward") else 0.0,
                         dhat=float(sigs["dhat"][k, row, 0]) if params.get("disturbance_input") else 0.0)
                    for k in range(n_steps)]
        np.testing.assert_allclose(u[:, row, 0], expected, rtol=0, atol=1e-12)
    if math.isfinite(limit):
        assert np.any(np.abs(u) == limit), "the case must exercise the saturation"


def test_threshold_gates_the_integration():
    """With a threshold that is never met the integral stays 0: u is the proportional part."""
    params = {"K": [[1.0]], "integrator": True, "ki": -3.0, "threshold": 1e-9}
    block = prepare(StateFeedback("sf", params, TS), {}, 1)
    (u,) = simulate(block, lambda k, t: [1.0, 0.5, 0.0], 20)
    np.testing.assert_array_equal(u[:, 0, 0], -0.5)


@pytest.mark.parametrize("anti_windup", ["back_calculation", "back_calculation_book", "none"])
def test_back_calculation_bounds_or_winds_up_the_integral_term(anti_windup):
    """Held at the limit with a constant error: the integral term ``q = -ki I`` in closed form.

    Per sample the trapezoid adds ``-ki Ts e`` to q and the rule
    ``I += s Ts/ki (u - u_unsat)`` adds ``s Ts (q - u)``: the corrected rule
    (s = -1) settles at ``q = limit - ki e (1 - Ts)``, none (s = 0) grows
    linearly, the listing's line (s = +1) grows like ``(1 + Ts)^k``. After
    ``n`` samples a probe sample with ``e = 0`` and ``ff = 0.05 - q`` must
    give ``u = 0.05 + (-ki) Ts/2 e`` (the trapezoid's last half step).
    """
    ki, e, limit, n = -2.0, 1.0, 0.1, 800
    s, q, e_d1 = SIGN[anti_windup], 0.0, 0.0
    for _ in range(n):
        q += -ki * TS / 2 * (e + e_d1)
        e_d1 = e
        q += s * TS * (q - min(max(q, -limit), limit))
    if anti_windup == "back_calculation":
        assert q == pytest.approx(limit - ki * e * (1 - TS), rel=1e-3)
    elif anti_windup == "none":
        assert q == pytest.approx(-ki * e * TS * (n - 0.5), rel=1e-12)
    else:
        assert q > (1 + TS) ** n
    block = prepare(StateFeedback("sf", {"K": [[0.0]], "integrator": True, "ki": ki, "limit": limit,
                                         "feedforward": True, "anti_windup": anti_windup}, TS), {}, 1)
    (u,) = simulate(block, lambda k, t: [e, 0.0, 0.0, 0.0] if k < n else [0.0, 0.0, 0.0, 0.05 - q], n + 1)
    assert np.all(u[5:n, 0, 0] == limit)
    assert u[n, 0, 0] == pytest.approx(0.05 - ki * TS / 2 * e, abs=1e-9 * max(1.0, abs(q)))


# -- closed loops with designs from python-control ----------------------------------------------


def test_reference_gain_gives_unit_dc_gain():
    """Chapter 11: kr = -1/(C (A - B K)^-1 B). With a ZOH plant the steady state is exact."""
    import control

    A, B, C = arm_model()
    K = control.place(A, B, np.roots(second_order(2.2 / 0.4, 0.707)))
    kr = -1 / (C @ np.linalg.inv(A - B @ K) @ B)
    Ad, Bd = arm_zoh()
    r = np.array([[0.3], [-0.7]])
    block = prepare(StateFeedback("sf", {"K": K, "kr": kr}, TS), {}, 2)
    x = np.zeros((2, 2))
    for k in range(1000):
        (u,) = block.output(k * TS, [r, x])
        x = x @ Ad.T + u @ Bd.T
    np.testing.assert_allclose(x @ C.T, r, atol=1e-9)
    # the discrete closed loop has the poles exp(p Ts) of the continuous design
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(Ad - Bd @ K)),
                               np.sort_complex(np.exp(np.linalg.eigvals(A - B @ K) * TS)), atol=2e-3)


class ArmIntegralControl:
    """The book's chapter-12 ``arm_ctrl`` in floats: dirty derivative of theta, the trapezoid on
    ``theta_r - theta``, ``tau = sat(tau_e(theta) - K x - ki integrator)`` and the anti-windup line."""

    def __init__(self, K, ki, tau_max, sign, sigma=0.05, Ts=TS):
        self.K, self.ki, self.tau_max, self.sign, self.Ts = K[0].tolist(), ki, tau_max, sign, Ts
        self.beta = (2 * sigma - Ts) / (2 * sigma + Ts)
        self.thetadot = self.theta_d1 = self.integrator = self.error_d1 = 0.0

    def __call__(self, theta_r, theta):
        self.thetadot = self.beta * self.thetadot + (1 - self.beta) * ((theta - self.theta_d1) / self.Ts)
        self.theta_d1 = theta
        error = theta_r - theta
        self.integrator = self.integrator + (self.Ts / 2) * (error + self.error_d1)
        self.error_d1 = error
        x = [theta - 0.0, self.thetadot]
        tau_e = ARM["m"] * ARM["g"] * (ARM["l"] / 2) * math.cos(theta)
        tau_unsat = tau_e - sum(k * xi for k, xi in zip(self.K, x)) - self.ki * self.integrator
        tau = max(min(tau_unsat, self.tau_max), -self.tau_max)
        if self.ki != 0:
            self.integrator = self.integrator + self.sign * self.Ts / self.ki * (tau - tau_unsat)
        return tau


def arm_f(x, tau):
    m, l, g, b = (ARM[k] for k in ("m", "l", "g", "b"))
    theta, thetadot = x[:, 0], x[:, 1]
    return np.stack([thetadot, 3 / (m * l**2) * (tau[:, 0] - b * thetadot - m * g * l / 2 * np.cos(theta))],
                    axis=1)


def rk4_step(f, x, u, Ts, n=2):
    h = Ts / n
    for _ in range(n):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("anti_windup", ["back_calculation_book", "back_calculation"])
def test_arm_chapter12_controller_matches_the_book_listing(anti_windup):
    """Blocks: DirtyDerivative for thetadot, Function for tau_e(theta), StateFeedback with ff."""
    import control

    A, B, C = arm_model()
    A1 = np.block([[A, np.zeros((2, 1))], [-C, np.zeros((1, 1))]])
    B1 = np.vstack([B, [[0.0]]])
    K1 = control.place(A1, B1, np.roots(np.convolve(second_order(2.2 / 0.4, 0.707), [1, 5.0])))
    K, ki = K1[:, :2], float(K1[0, 2])
    # the book prints K1 = (1.0370, 0.1817, -2.2687) for these poles
    np.testing.assert_allclose(K1[0], [1.0370, 0.1817, -2.2687], atol=1e-3)
    # a limit just above the gravity torque at theta = 0 (0.735 N m), so that the 50 deg step saturates
    n_steps, batch, d, tau_max = 400, 2, 0.05, 0.75
    theta_r = np.zeros((n_steps, batch, 1))
    theta_r[10:] = np.deg2rad([[50.0], [-20.0]])
    deriv = prepare(DirtyDerivative("dd", {"sigma": 0.05}, TS), {"in": 1}, batch)
    ff = prepare(Function("ff", {"expr": "m*g*l/2*cos(u)", "params": {k: ARM[k] for k in ("m", "g", "l")}}, TS),
                 {"in": 1}, batch)
    ctrl = prepare(StateFeedback("ctrl", {"K": K, "ki": ki, "integrator": True, "feedforward": True,
                                          "limit": tau_max, "anti_windup": anti_windup}, TS), {}, batch)
    books = [ArmIntegralControl(K, ki, tau_max, SIGN[anti_windup]) for _ in range(batch)]
    x = np.zeros((2 * batch, 2))
    taus, book_taus = [], []
    for k in range(n_steps):
        t = k * TS
        theta = x[:batch, :1]
        (thetadot,) = deriv.output(t, [theta])
        (tau_e,) = ff.output(t, [theta])
        ctrl_in = [theta_r[k], np.hstack([theta, thetadot]), theta, tau_e]
        (tau,) = ctrl.output(t, ctrl_in)
        deriv.update(t, [theta])
        ctrl.update(t, ctrl_in)
        book_tau = [b(float(theta_r[k, row, 0]), float(x[batch + row, 0])) for row, b in enumerate(books)]
        taus.append(tau[:, 0].copy())
        book_taus.append(book_tau)
        x = rk4_step(arm_f, x, np.vstack([tau, np.reshape(book_tau, (-1, 1))]) + d, TS)
    taus = np.array(taus)
    assert np.sum(taus[:, 0] == tau_max) > 10
    np.testing.assert_allclose(taus, book_taus, rtol=0, atol=1e-10)


def test_diagonal_integral_gain_is_two_book_loops():
    """m = 2 with diagonal ki: the pseudo-inverse back-calculation is two SISO listings."""
    rng = np.random.default_rng(11)
    n_steps, batch = 500, 2
    K = np.array([[0.8, 0.3, -0.2, 0.1], [-0.4, 0.5, 0.2, 0.9]])
    ki = np.diag([-2.0, 1.5])
    params = {"K": K, "ki": ki, "integrator": True, "lower": [-1.0, -0.5], "upper": [1.0, 2.0],
              "x_e": [0.1, 0.0, -0.1, 0.0], "u_e": [0.2, -0.1]}
    sigs = random_signals(rng, n_steps, batch, 4, m_r=2)
    block = prepare(StateFeedback("sf", params, TS), {}, batch)
    (u,) = simulate(block, inputs_of(block, sigs), n_steps, batch=batch)
    for row in range(batch):
        for j in range(2):
            book = BookStateFeedback(K[j], ki=ki[j, j], x_e=params["x_e"], u_e=params["u_e"][j],
                                     lower=params["lower"][j], upper=params["upper"][j], sign=-1.0)
            expected = [book(float(sigs["r"][k, row, j]), sigs["x"][k, row].tolist(), float(sigs["y"][k, row, j]))
                        for k in range(n_steps)]
            np.testing.assert_allclose(u[:, row, j], expected, rtol=0, atol=1e-12)
    assert np.any(u[:, :, 0] == 1.0) and np.any(u[:, :, 1] == -0.5)


def test_batch_rows_equal_separate_runs():
    rng = np.random.default_rng(5)
    params = {"K": [[0.8, 0.3, -0.2]], "integrator": True, "ki": -2.0, "kr": 0.4, "limit": 1.0,
              "threshold": 0.6, "disturbance_input": True}
    n_steps, batch = 300, 4
    sigs = random_signals(rng, n_steps, batch, 3)
    block = prepare(StateFeedback("sf", params, TS), {}, batch)
    (together,) = simulate(block, inputs_of(block, sigs), n_steps, batch=batch)
    for row in range(batch):
        single = prepare(StateFeedback("sf", params, TS), {}, 1)
        one = {name: s[:, row:row + 1] if s.shape[1] == batch else s for name, s in sigs.items()}
        (alone,) = simulate(single, inputs_of(single, one), n_steps)
        np.testing.assert_allclose(together[:, row], alone[:, 0], rtol=1e-13, atol=1e-15)


# -- ports ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("params, inputs, m", [
    ({"K": [[1.0, 2.0]]}, [("r", 1), ("x", 2)], 1),
    ({"K": [[1.0, 2.0], [3.0, 4.0]], "kr": 2.0}, [("r", 2), ("x", 2)], 2),
    ({"K": [[1.0, 2.0, 3.0]], "kr": [[1.0, -1.0]]}, [("r", 2), ("x", 3)], 1),
    ({"K": [[1.0, 2.0]], "integrator": True, "ki": -1.0, "feedforward": True},
     [("r", 1), ("x", 2), ("y", 1), ("ff", 1)], 1),
    ({"K": np.ones((2, 6)), "integrator": True, "ki": np.ones((2, 1)), "disturbance_input": True},
     [("r", 1), ("x", 6), ("y", 1), ("dhat", 2)], 2),
])
def test_ports(params, inputs, m):
    block = StateFeedback("sf", params, TS)
    assert [(p.name, p.width) for p in block.input_ports] == inputs
    assert [(p.name, p.width) for p in block.output_ports] == [("u", m)]
    assert block.feedthrough == {(name, "u") for name, _ in inputs}


def test_scalar_gain_is_a_multiple_of_the_identity():
    block = prepare(StateFeedback("sf", {"K": np.eye(2), "kr": 3.0}, TS), {}, 1)
    (u,) = block.output(0.0, [np.array([[1.0, 2.0]]), np.zeros((1, 2))])
    np.testing.assert_allclose(u, [[3.0, 6.0]])


# -- errors -----------------------------------------------------------------------------------


K2 = [[1.0, 2.0]]


@pytest.mark.parametrize("params, param, message", [
    ({"K": [[]]}, "K", "parameter 'K' must not be empty"),
    ({"K": [[1.0, float("inf")]]}, "K", "parameter 'K' must be finite"),
    ({"K": K2, "kr": [[1.0], [2.0]]}, "kr", r"parameter 'kr' must have 1 rows \(K has 1 rows\), got 2"),
    ({"K": K2, "integrator": True}, "ki", "parameter 'ki' is required when 'integrator' is true"),
    ({"K": K2, "ki": 1.0}, "ki", "parameter 'ki' is only used when 'integrator' is true"),
    ({"K": K2, "threshold": 0.1}, "threshold", "parameter 'threshold' is only used when 'integrator' is true"),
    ({"K": K2, "integrator": True, "ki": [[1.0, 2.0]], "kr": [[1.0, 2.0, 3.0]]}, "kr",
     r"parameter 'kr' must have 2 columns \(ki is 1x2\), got 3"),
    ({"K": K2, "integrator": True, "ki": [[1.0, 2.0]], "kr": 0.5}, "kr",
     r"parameter 'kr' must be a 1x2 matrix \(a nonzero scalar means kr times the 1x1 identity\), got a scalar"),
    ({"K": K2, "x_e": [1.0, 2.0, 3.0]}, "x_e", r"parameter 'x_e' must have 2 elements \(K has 2 columns\), got 3"),
    ({"K": K2, "u_e": [1.0, 2.0]}, "u_e", r"parameter 'u_e' must have 1 elements \(K has 1 rows\), got 2"),
    ({"K": K2, "kr": [[1.0, 1.0]], "r_e": [1.0, 2.0, 3.0]}, "r_e",
     r"parameter 'r_e' must have 2 elements \(the reference width is 2\), got 3"),
    ({"K": K2, "limit": 1.0, "upper": 2.0}, "upper", "parameter 'upper' cannot be combined with 'limit'"),
    ({"K": K2, "limit": -1.0}, "limit", "parameter 'limit' must be nonnegative"),
    ({"K": K2, "lower": 1.0, "upper": 0.0}, "lower", "parameter 'lower' must not exceed 'upper'"),
    ({"K": K2, "limit": [1.0, 2.0]}, "limit", r"parameter 'limit' must have 1 elements \(K has 1 rows\), got 2"),
    ({"K": K2, "integrator": True, "ki": 1.0, "threshold": 0.0}, "threshold",
     "parameter 'threshold' must be positive"),
    ({"K": K2, "integrator": True, "ki": 1.0, "threshold_on": 1}, "threshold_on",
     "parameter 'threshold_on' needs 'threshold'"),
    ({"K": K2, "integrator": True, "ki": 1.0, "threshold": 0.1, "threshold_on": 2}, "threshold_on",
     r"parameter 'threshold_on' must hold state indices 0 to 1, got \[2.0\]"),
    ({"K": K2, "anti_windup": "clamp"}, "anti_windup",
     "parameter 'anti_windup' must be one of 'back_calculation', 'back_calculation_book', 'none', got 'clamp'"),
])
def test_parameter_errors(params, param, message):
    with pytest.raises(BlockError, match=f"^{message}$") as info:
        StateFeedback("sf", params, TS)
    assert info.value.param == param


@pytest.mark.parametrize("widths, port, message", [
    ({"r": 1, "x": 3, "y": 1}, "x", "input 'x' has width 3, but K has 2 columns"),
    ({"r": 2, "x": 2, "y": 1}, "r", r"input 'r' has width 2, but the reference width is 1 \(columns of ki\)"),
    ({"r": 1, "x": 2, "y": 2}, "y", r"input 'y' has width 2, but the reference width is 1 \(columns of ki\)"),
    ({"r": 1, "x": 2, "y": 1, "ff": 2}, "ff", "input 'ff' has width 2, but K has 1 rows"),
])
def test_width_errors_name_the_port(widths, port, message):
    block = StateFeedback("sf", {"K": K2, "integrator": True, "ki": 1.0, "feedforward": True}, TS)
    with pytest.raises(BlockError, match=f"^{message}$") as info:
        block.infer_widths(widths)
    assert info.value.port == port


# -- Mixer ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("F, tau, fr, fl", [
    (15.0, 0.0, 7.5, 7.5),              # hover of the book's VTOL, (mc + 2 mr) g ~ 14.7 N
    (10.0, 0.6, 6.0, 4.0),
    (10.0, -0.6, 4.0, 6.0),
    (4.0, 1.5, 4.5, 0.0),              # fl would be -0.5: a rotor only pushes
    (30.0, 0.3, 10.0, 10.0),           # both at f_max
    (-2.0, 0.0, 0.0, 0.0),
])
def test_mixer_table(F, tau, fr, fl):
    block = prepare(Mixer("mix", {"d": 0.3, "f_max": 10.0}, TS), {}, 1)
    out = block.output(0.0, [np.array([[F]]), np.array([[tau]])])
    np.testing.assert_allclose([out[0][0, 0], out[1][0, 0]], [fr, fl], atol=1e-12)


def test_mixer_inverts_the_vtol_inputs_when_unsaturated():
    rng = np.random.default_rng(2)
    batch, d = 50, 0.3
    F = rng.uniform(0, 25, (batch, 1))
    tau = rng.uniform(-3, 3, (batch, 1))
    block = prepare(Mixer("mix", {"d": d, "f_max": 10.0}, TS), {}, batch)
    fr, fl = block.output(0.0, [F, tau])
    inside = ((F + tau / d) / 2 <= 10) & ((F - tau / d) / 2 <= 10) & ((F + tau / d) >= 0) & ((F - tau / d) >= 0)
    assert 10 < inside.sum() < batch
    np.testing.assert_allclose((fr + fl)[inside], F[inside])
    np.testing.assert_allclose((d * (fr - fl))[inside], tau[inside])
    assert np.all((fr >= 0) & (fr <= 10) & (fl >= 0) & (fl <= 10))


@pytest.mark.parametrize("params, param, message", [
    ({"d": 0.0}, "d", "parameter 'd' must be positive, got 0"),
    ({"f_max": -1.0}, "f_max", "parameter 'f_max' must be positive, got -1"),
])
def test_mixer_errors(params, param, message):
    with pytest.raises(BlockError, match=f"^{message}$") as info:
        Mixer("mix", params, TS)
    assert info.value.param == param


def test_mixer_ports():
    block = Mixer("mix", {}, TS)
    assert [(p.name, p.width) for p in block.input_ports] == [("F", 1), ("tau", 1)]
    assert [(p.name, p.width) for p in block.output_ports] == [("fr", 1), ("fl", 1)]
    with pytest.raises(BlockError, match="^input 'tau' has width 2, but the mixer is scalar$"):
        block.infer_widths({"F": 1, "tau": 2})


# -- the designs' feedforwards are Function blocks ---------------------------------------------


@pytest.mark.parametrize("expr, params, width, reference", [
    ("m*g*l/2*cos(u)", {"m": 0.5, "g": 9.8, "l": 0.3}, 1,
     lambda u: 0.5 * 9.8 * 0.3 / 2 * np.cos(u[:, :1])),                        # arm gravity torque
    ("m1*g*u[:, 0]/l + m2*g/2", {"m1": 0.35, "m2": 2.0, "g": 9.8, "l": 0.5}, 4,
     lambda u: 0.35 * 9.8 * u[:, :1] / 0.5 + 2.0 * 9.8 / 2),                 # ball-beam force from z
    ("(mc + 2*mr)*g + 0*u", {"mc": 1.0, "mr": 0.25, "g": 9.81}, 1,
     lambda u: np.full_like(u, (1.0 + 2 * 0.25) * 9.81)),                      # VTOL hover thrust
])
def test_feedforwards_are_function_blocks(expr, params, width, reference):
    rng = np.random.default_rng(0)
    batch = 5
    u = rng.uniform(-1, 1, (batch, width))
    spec = {"expr": expr, "params": params}
    if width != 1:
        spec["width"] = 1
    block = prepare(Function("ff", spec, TS), {"in": width}, batch)
    (y,) = block.output(0.0, [u])
    np.testing.assert_allclose(np.broadcast_to(y, (batch, 1)), reference(u), rtol=1e-14)
