"""The six design-study plants against equations written again from design-studies.md.

The reference is scipy's solve_ivp (DOP853, rtol 1e-10, atol 1e-12) run over each
sample period separately with the input held, as the engine holds it.
"""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest
from scipy import stats
from scipy.integrate import solve_ivp

from blocks.base import BlockError
from blocks.plants.arm import Arm
from blocks.plants.ballbeam import BallBeam
from blocks.plants.mass import MassSpringDamper
from blocks.plants.pendulum import Pendulum
from blocks.plants.satellite import Satellite
from blocks.plants.vtol import VTOL
from tests.blockharness import prepare, simulate

TS = 0.01
# RK4's global error at h = Ts = 0.01 is of order (w h)^4 per radian of phase for
# a motion of frequency w: the arm swings at ~6.6 rad/s and the falling pendulum
# at up to ~10 rad/s, giving errors near 1e-6 of the largest state over the runs
# below; 1e-5 of it leaves a margin and still catches any wrong term (those
# show up at 1e-3 or more). Four substeps must gain RK4's factor 4^4 = 256
# (at least 100; a second-order method would gain 16).
RK4_TOL = 1e-5

# The book's constants (design-studies.md), written out again on purpose.
NOMINAL = {
    "Arm": {"m": 0.5, "l": 0.3, "b": 0.01, "g": 9.8},
    "Pendulum": {"m1": 0.25, "m2": 1.0, "l": 1.0, "b": 0.05, "g": 9.8},
    "Satellite": {"Js": 5.0, "Jp": 1.0, "k": 0.15, "b": 0.05},
    "MassSpringDamper": {"m": 5.0, "k": 3.0, "b": 0.5},
    "BallBeam": {"m1": 0.35, "m2": 2.0, "l": 0.5, "g": 9.8},
    "VTOL": {"mc": 1.0, "Jc": 0.0042, "mr": 0.25, "d": 0.3, "mu": 0.1, "g": 9.81},
}
CLASSES = {c.__name__: c for c in (Arm, Pendulum, Satellite, MassSpringDamper, BallBeam, VTOL)}
PLANTS = list(CLASSES)


# -- the equations of motion, from design-studies.md --------------------------------
def arm_rhs(x, u, p):
    th, thd = x
    (tau,) = u
    thdd = (tau - p["b"] * thd - p["m"] * p["g"] * p["l"] / 2 * np.cos(th)) / (p["m"] * p["l"] ** 2 / 3)
    return [thd, thdd]


def pendulum_rhs(x, u, p):
    z, th, zd, thd = x
    (F,) = u
    m1, m2, l, b, g = p["m1"], p["m2"], p["l"], p["b"], p["g"]
    M = np.array([[m1 + m2, m1 * l / 2 * np.cos(th)], [m1 * l / 2 * np.cos(th), m1 * l**2 / 4]])
    rhs = np.array([m1 * l / 2 * thd**2 * np.sin(th) + F - b * zd, m1 * g * l / 2 * np.sin(th)])
    zdd, thdd = np.linalg.solve(M, rhs)
    return [zd, thd, zdd, thdd]


def satellite_A_B(p):
    Js, Jp, k, b = p["Js"], p["Jp"], p["k"], p["b"]
    A = np.array([
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [-k / Js, k / Js, -b / Js, b / Js],
        [k / Jp, -k / Jp, b / Jp, -b / Jp],
    ])
    B = np.array([[0], [0], [1 / Js], [0]])
    return A, B


def satellite_rhs(x, u, p):
    Js, Jp, k, b = p["Js"], p["Jp"], p["k"], p["b"]
    th, ph, thd, phd = x
    (tau,) = u
    thdd = (tau - b * (thd - phd) - k * (th - ph)) / Js
    phdd = (-b * (phd - thd) - k * (ph - th)) / Jp
    return [thd, phd, thdd, phdd]


def mass_rhs(x, u, p):
    z, zd = x
    (F,) = u
    return [zd, (F - p["b"] * zd - p["k"] * z) / p["m"]]


def ballbeam_rhs(x, u, p):
    z, th, zd, thd = x
    (F,) = u
    m1, m2, l, g = p["m1"], p["m2"], p["l"], p["g"]
    zdd = (m1 * z * thd**2 - m1 * g * np.sin(th)) / m1
    thdd = (F * l * np.cos(th) - 2 * m1 * z * zd * thd - m1 * g * z * np.cos(th) - m2 * g * l / 2 * np.cos(th)) / (
        m2 * l**2 / 3 + m1 * z**2
    )
    return [zd, thd, zdd, thdd]


def vtol_rhs(x, u, p):
    z, h, th, zd, hd, thd = x
    fr, fl = u
    mc, Jc, mr, d, mu, g = p["mc"], p["Jc"], p["mr"], p["d"], p["mu"], p["g"]
    zdd = (-(fr + fl) * np.sin(th) - mu * zd) / (mc + 2 * mr)
    hdd = (-(mc + 2 * mr) * g + (fr + fl) * np.cos(th)) / (mc + 2 * mr)
    thdd = d * (fr - fl) / (Jc + 2 * mr * d**2)
    return [zd, hd, thd, zdd, hdd, thdd]


def ballbeam_feq(z, p=NOMINAL["BallBeam"]):
    return p["m1"] * p["g"] * z / p["l"] + p["m2"] * p["g"] / 2


VTOL_HOVER = (NOMINAL["VTOL"]["mc"] + 2 * NOMINAL["VTOL"]["mr"]) * NOMINAL["VTOL"]["g"] / 2

# name: (rhs, x0, inputs(t) -> list of input values, duration in s)
CASES = {
    "Arm": (arm_rhs, [-0.5, 0.0], lambda t: [0.3 + 0.2 * np.sin(1.3 * t)], 10.0),
    "Pendulum": (pendulum_rhs, [0.1, 0.2, 0.0, 0.0], lambda t: [2.0 * np.sin(1.5 * t)], 4.0),
    "Satellite": (satellite_rhs, [0.1, -0.1, 0.0, 0.05], lambda t: [np.sin(0.5 * t)], 10.0),
    "MassSpringDamper": (mass_rhs, [0.2, -0.1], lambda t: [1.0 + np.sin(t)], 10.0),
    "BallBeam": (ballbeam_rhs, [0.25, 0.0, 0.0, 0.0], lambda t: [ballbeam_feq(0.25) + 0.2 * np.sin(2 * t)], 3.0),
    "VTOL": (
        vtol_rhs,
        [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        lambda t: [VTOL_HOVER + 0.3 * np.sin(2 * t), VTOL_HOVER + 0.3 * np.cos(1.5 * t)],
        10.0,
    ),
}


@functools.cache
def reference(name: str) -> np.ndarray:
    """States at k*Ts, k = 0..n-1, by solve_ivp per sample period with the input held."""
    rhs, x0, inputs, duration = CASES[name]
    n = round(duration / TS)
    p = NOMINAL[name]
    xs = np.empty((n, len(x0)))
    x = np.array(x0, float)
    for k in range(n):
        xs[k] = x
        uk = inputs(k * TS)
        sol = solve_ivp(lambda t, y: rhs(y, uk, p), (k * TS, (k + 1) * TS), x, method="DOP853", rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
    return xs


def run_block(name: str, batch: int = 1, **params) -> np.ndarray:
    """The block's state output over the case's run, shape (n, batch, n_states)."""
    _, x0, inputs, duration = CASES[name]
    block = prepare(CLASSES[name]("plant", {"x0": x0, **params}, TS), {}, batch)
    outs = simulate(block, lambda k, t: inputs(t), round(duration / TS), batch=batch)
    return outs[-1]


def rk4_error(name: str, substeps: int) -> float:
    ref = reference(name)
    got = run_block(name, substeps=substeps)[:, 0, :]
    return float(np.max(np.abs(got - ref)) / max(1.0, np.max(np.abs(ref))))


# -- integration ---------------------------------------------------------------------
@pytest.mark.parametrize("name", PLANTS)
def test_matches_solve_ivp(name):
    assert rk4_error(name, 1) < RK4_TOL


@pytest.mark.parametrize("name", PLANTS)
def test_substeps_reduce_the_error(name):
    assert rk4_error(name, 4) < rk4_error(name, 1) / 100


@pytest.mark.parametrize("name", PLANTS)
def test_named_outputs_are_state_components(name):
    _, x0, inputs, duration = CASES[name]
    block = prepare(CLASSES[name]("plant", {"x0": x0}, TS), {}, 2)
    outs = simulate(block, lambda k, t: inputs(t), 50, batch=2)
    state_names = [s for s, _ in CLASSES[name].states]
    for port, y in zip(block.output_ports[:-1], outs[:-1]):
        np.testing.assert_array_equal(y[:, :, 0], outs[-1][:, :, state_names.index(port.name)])
    np.testing.assert_array_equal(outs[-1][0], np.tile(x0, (2, 1)))


# -- equilibria ----------------------------------------------------------------------
def held_state(block, inputs, n_steps, batch=1):
    return simulate(block, lambda k, t: inputs, n_steps, batch=batch)[-1]


@pytest.mark.parametrize("theta", [-1.0, -0.4, 0.0, 0.4, 1.2])
def test_arm_equilibrium(theta):
    p = NOMINAL["Arm"]
    tau = p["m"] * p["g"] * p["l"] / 2 * np.cos(theta)
    block = prepare(Arm("arm", {"x0": [theta, 0.0]}, TS), {})
    xs = held_state(block, [tau], 200)
    np.testing.assert_allclose(xs[:, 0, :], np.tile([theta, 0.0], (200, 1)), rtol=0, atol=1e-9)


def test_vtol_hover():
    x0 = [1.0, 5.0, 0.0, 0.0, 0.0, 0.0]
    block = prepare(VTOL("vtol", {"x0": x0}, TS), {"fr": 1, "fl": 1}, batch=3)
    xs = held_state(block, [VTOL_HOVER, VTOL_HOVER], 1000, batch=3)
    np.testing.assert_allclose(xs, np.broadcast_to(x0, xs.shape), rtol=0, atol=1e-9)


@pytest.mark.parametrize("z", [NOMINAL["BallBeam"]["l"] / 2, 0.1, 0.4])
def test_ballbeam_equilibrium(z):
    x0 = [z, 0.0, 0.0, 0.0]
    block = prepare(BallBeam("bb", {"x0": x0}, TS), {})
    xs = held_state(block, [ballbeam_feq(z)], 200)
    np.testing.assert_allclose(xs[:, 0, :], np.tile(x0, (200, 1)), rtol=0, atol=1e-9)


def test_vtol_saturate_clips_the_rotor_forces():
    def run(saturate, fr, fl):
        block = prepare(VTOL("vtol", {"saturate": saturate}, TS), {})
        return held_state(block, [fr, fl], 100)

    np.testing.assert_array_equal(run(True, 15.0, -3.0), run(False, 10.0, 0.0))
    np.testing.assert_array_equal(run(True, 4.0, 6.0), run(False, 4.0, 6.0))


def test_satellite_step_matches_control_ss():
    import control

    A, B = satellite_A_B(NOMINAL["Satellite"])
    sys = control.ss(A, B, np.array([[1, 0, 0, 0], [0, 1, 0, 0]]), np.zeros((2, 1)))
    n = 3000
    t = np.arange(n) * TS
    resp = control.step_response(sys, T=t)
    expected = np.asarray(resp.outputs)[:, 0, :].T
    block = prepare(Satellite("sat", {}, TS), {})
    outs = simulate(block, lambda k, t: [1.0], n)
    got = np.stack([outs[0][:, 0, 0], outs[1][:, 0, 0]], axis=1)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-8 * np.max(np.abs(expected)))


# -- parameter uncertainty -----------------------------------------------------------
def drawn(name, batch, alpha, seed=0):
    block = CLASSES[name]("plant", {"alpha": alpha}, TS)
    return prepare(block, {}, batch, seed=seed).values


@pytest.mark.parametrize("name", PLANTS)
def test_alpha_draws_are_uniform_in_the_band(name):
    alpha = 0.2
    values = drawn(name, 1000, alpha)
    assert set(values) == set(NOMINAL[name])
    for param, p in NOMINAL[name].items():
        v = values[param]
        assert v.shape == (1000,)
        if param == "g":
            np.testing.assert_array_equal(v, p)
            continue
        assert np.all(v >= p * (1 - alpha)) and np.all(v <= p * (1 + alpha))
        # Mean of 1000 uniform draws: standard error p*alpha/sqrt(3)/sqrt(1000) = 0.0037 p.
        assert abs(v.mean() - p) < 0.02 * p
        unit = (v / p - (1 - alpha)) / (2 * alpha)
        assert stats.kstest(unit, "uniform").pvalue > 1e-3


@pytest.mark.parametrize("name", PLANTS)
def test_alpha_draws_differ_between_parameters(name):
    values = drawn(name, 1000, 0.2)
    units = [values[q] / p for q, p in NOMINAL[name].items() if q != "g"]
    corr = np.corrcoef(units)
    assert np.all(np.abs(corr[np.triu_indices(len(units), 1)]) < 0.15)


@pytest.mark.parametrize("name", PLANTS)
def test_alpha_zero_is_nominal(name):
    values = drawn(name, 7, 0.0)
    for param, p in NOMINAL[name].items():
        np.testing.assert_array_equal(values[param], np.full(7, p))


@pytest.mark.parametrize("name", PLANTS)
def test_same_seed_same_draws(name):
    a, b, c = drawn(name, 50, 0.2, seed=3), drawn(name, 50, 0.2, seed=3), drawn(name, 50, 0.2, seed=4)
    for param in NOMINAL[name]:
        np.testing.assert_array_equal(a[param], b[param])
        if param != "g":
            assert not np.array_equal(a[param], c[param])


@pytest.mark.parametrize("name", PLANTS)
def test_first_rows_do_not_depend_on_batch_size(name):
    small, large = drawn(name, 10, 0.2, seed=5), drawn(name, 1000, 0.2, seed=5)
    for param in NOMINAL[name]:
        np.testing.assert_array_equal(small[param], large[param][:10])


@pytest.mark.parametrize("name", PLANTS)
def test_batch_rows_are_separate_plants(name):
    _, x0, inputs, _ = CASES[name]
    batch, n = 4, 300
    scale = 1 + 0.1 * np.arange(batch)[:, None]

    def batch_inputs(k, t):
        return [np.asarray(v) * scale for v in inputs(t)]

    block = prepare(CLASSES[name]("plant", {"x0": x0, "alpha": 0.2}, TS), {}, batch, seed=11)
    states = simulate(block, batch_inputs, n, batch=batch)[-1]
    for row in range(batch):
        params = {q: float(block.values[q][row]) for q in NOMINAL[name]}
        single = prepare(CLASSES[name]("plant", {"x0": x0, **params}, TS), {}, 1)
        alone = simulate(single, lambda k, t: [np.asarray(v) * scale[row] for v in inputs(t)], n)[-1]
        np.testing.assert_allclose(states[:, row, :], alone[:, 0, :], rtol=1e-12, atol=1e-12)
    assert not np.allclose(states[:, 0, :], states[:, 1, :])


# -- ports and defaults --------------------------------------------------------------
PORTS = {
    "Arm": (["tau"], ["theta"], 2),
    "Pendulum": (["F"], ["z", "theta"], 4),
    "Satellite": (["tau"], ["theta", "phi"], 4),
    "MassSpringDamper": (["F"], ["z"], 2),
    "BallBeam": (["F"], ["z", "theta"], 4),
    "VTOL": (["fr", "fl"], ["z", "h", "theta"], 6),
}
DEFAULT_X0 = {
    "Arm": [0, 0],
    "Pendulum": [0, np.pi / 18, 0, 0],
    "Satellite": [0, 0, 0, 0],
    "MassSpringDamper": [0, 0],
    "BallBeam": [0, 0, 0, 0],
    "VTOL": [0, 0, 0, 0, 0, 0],
}


@pytest.mark.parametrize("name", PLANTS)
def test_ports(name):
    ins, outs, n = PORTS[name]
    block = CLASSES[name]("plant", {}, TS)
    assert block.type_name() == name
    assert [(p.name, p.width) for p in block.input_ports] == [(i, 1) for i in ins]
    assert [(p.name, p.width) for p in block.output_ports] == [(o, 1) for o in outs] + [("state", n)]
    assert all(p.unit for p in block.input_ports + block.output_ports)
    assert block.feedthrough == set()
    assert block.infer_widths({i: None for i in ins}) == {**{o: 1 for o in outs}, "state": n}


@pytest.mark.parametrize("name", PLANTS)
def test_parameters_have_units_and_descriptions(name):
    declared = CLASSES[name].all_parameters()
    assert {"alpha", "x0", "substeps"} <= set(declared)
    for param in NOMINAL[name]:
        assert declared[param].default == NOMINAL[name][param]
        assert declared[param].unit and declared[param].description


@pytest.mark.parametrize("name", PLANTS)
def test_default_initial_state(name):
    block = prepare(CLASSES[name]("plant", {}, TS), {}, 3)
    out = block.output(0.0, [np.zeros((3, 1))] * len(block.input_ports))
    np.testing.assert_allclose(out[-1], np.tile(DEFAULT_X0[name], (3, 1)), rtol=1e-15, atol=0)


# -- bad parameters ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "params", "param", "message"),
    [
        ("Arm", {"m": -1}, "m", "parameter 'm' must be positive, got -1"),
        ("Arm", {"l": 0}, "l", "parameter 'l' must be positive, got 0"),
        ("Arm", {"x0": [0, 0, 0]}, "x0", "parameter 'x0' must have 2 elements (theta, thetadot), got 3"),
        ("Pendulum", {"b": -0.1}, "b", "parameter 'b' must be nonnegative, got -0.1"),
        ("Pendulum", {"x0": [0, 0]}, "x0", "parameter 'x0' must have 4 elements (z, theta, zdot, thetadot), got 2"),
        ("Satellite", {"alpha": 1}, "alpha", "parameter 'alpha' must satisfy 0 <= alpha < 1, got 1"),
        ("Satellite", {"alpha": -0.2}, "alpha", "parameter 'alpha' must satisfy 0 <= alpha < 1, got -0.2"),
        ("MassSpringDamper", {"k": float("nan")}, "k", "parameter 'k' must be finite, got nan"),
        ("BallBeam", {"x0": [0, float("inf"), 0, 0]}, "x0", "parameter 'x0' must be finite"),
        ("BallBeam", {"g": float("inf")}, "g", "parameter 'g' must be finite, got inf"),
        ("VTOL", {"f_max": 0}, "f_max", "parameter 'f_max' must be positive, got 0"),
        ("VTOL", {"Jc": -0.0042}, "Jc", "parameter 'Jc' must be positive, got -0.0042"),
        (
            "VTOL",
            {"x0": [0, 0, 0]},
            "x0",
            "parameter 'x0' must have 6 elements (z, h, theta, zdot, hdot, thetadot), got 3",
        ),
    ],
)
def test_bad_parameters(name, params, param, message):
    with pytest.raises(BlockError, match=f"^{re.escape(message)}$") as err:
        CLASSES[name]("plant", params, TS)
    assert err.value.param == param


def test_vtol_wind_input_pushes_a_hovering_vtol_sideways():
    """At hover (theta = 0) the lateral motion is M z'' = W - mu z': z' = W/mu (1 - exp(-mu t/M))."""
    from blocks.plants.vtol import VTOL
    from tests.blockharness import prepare, simulate

    blk = prepare(VTOL("v", {"wind": True}, 0.01), {"fr": 1, "fl": 1, "F_wind": 1})
    assert [p.name for p in blk.input_ports] == ["fr", "fl", "F_wind"]
    M, mu, g, W = 1.0 + 2 * 0.25, 0.1, 9.81, 0.1
    hover = M * g / 2
    n = 500
    (z, h, theta, state) = simulate(blk, lambda k, t: [hover, hover, W], n)
    t = np.arange(n) * 0.01
    np.testing.assert_allclose(state[:, 0, 3], W / mu * (1 - np.exp(-mu * t / M)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(h[:, 0, 0], 0.0, atol=1e-12)
    assert "F_wind" not in [p.name for p in VTOL("v", {}, 0.01).input_ports]
