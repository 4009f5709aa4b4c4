"""The compiled forms (``emit``) of the controller, observer, function and signal blocks.

Each configuration runs in a small diagram on both engines: the compiled
step must run the block without falling back to its numpy methods, and its
trajectory must equal the interpreted engine's (numpy) to 1e-12; the same
diagram runs as a batch on the interpreted engine, every row equal to the
single run.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from runner.engine.compile import compile_step
from runner.diagram.load import load
from runner.engine.plan import compile_plan
from runner.simulation import simulate

TOL = 1e-12

#: Sources the configurations draw their inputs from (widths 1 and 2).
SOURCES = {
    "s1": {"type": "Sine", "params": {"amplitude": 1.5, "omega": 3.0, "phase": 0.2}},
    "s2": {"type": "Sine", "params": {"amplitude": 0.8, "omega": 7.0, "offset": 0.1}},
    "sq": {"type": "SquareWave", "params": {"amplitude": 2.0, "period": 1.3, "offset": 0.5}},
    "ramp": {"type": "Ramp", "params": {"slope": 0.7, "offset": -0.6}},
    "v2": {"type": "Sine", "params": {"amplitude": [1.0, 0.6], "omega": [2.0, 5.0], "phase": [0.0, 1.0]}},
    "w2": {"type": "Sine", "params": {"amplitude": [0.4, 1.2], "omega": [4.0, 1.5], "offset": [0.2, -0.1]}},
}


def write(tmp_path, blocks: dict, connections: list, Ts: float = 0.01, t_final: float = 2.0):
    path = tmp_path / "d.json"
    path.write_text(json.dumps({"name": "emit", "Ts": Ts, "t_final": t_final, "seed": 1,
                                "blocks": {**SOURCES, **blocks}, "connections": connections}))
    return path


def ports(d, ids):
    return [(b, p.name) for b in ids for p in d.blocks[b].output_ports]


def check(path, ids, fallback=()):
    """Run ``path`` on both engines; the blocks ``ids`` must compile (except ``fallback``) and agree."""
    assert compile_step(compile_plan(load(path))).fallback == list(fallback)
    d1, d2 = load(path), load(path)
    record = ports(d1, ids)
    a = simulate(d1, record=record, engine="interpreted")
    b = simulate(d2, record=record, engine="compiled")
    assert a.status == b.status == "ok", (a.error, b.error)
    assert b.engine == "compiled" and b.fallback == list(fallback)
    for port in record:
        np.testing.assert_allclose(b.signals[port], a.signals[port], rtol=TOL, atol=TOL, err_msg=str(port))
        assert np.all(np.isfinite(a.signals[port]))
    batch = simulate(load(path), record=record, batch=3, engine="interpreted")
    for port in record:
        for row in range(3):
            np.testing.assert_allclose(batch.signals[port][:, row], a.signals[port][:, 0], rtol=TOL, atol=TOL)
    return a


# -- PID ------------------------------------------------------------------------------

LIMITS = {"unlimited": {}, "limit": {"limit": 1.2}, "bounds": {"lower": -0.4, "upper": 0.9}}
PID_CASES = list(itertools.product(("measurement", "error"),
                                   ("none", "derivative_threshold", "back_calculation", "both"),
                                   (False, True), LIMITS))


@pytest.mark.parametrize("derivative_on, anti_windup, feedforward, limits", PID_CASES,
                         ids=["-".join(map(str, c)) for c in PID_CASES])
def test_pid(tmp_path, derivative_on, anti_windup, feedforward, limits):
    params = {"kp": 2.0, "ki": 1.5, "kd": 0.3, "sigma": 0.05, "derivative_on": derivative_on,
              "anti_windup": anti_windup, "feedforward": feedforward, "y0": 0.25, **LIMITS[limits]}
    if anti_windup in ("derivative_threshold", "both"):
        params["threshold"] = 2.0
    connections = [["sq.out", "pid.r"], ["s1.out", "pid.y"]]
    if feedforward:
        connections.append(["s2.out", "pid.ff"])
    a = check(write(tmp_path, {"pid": {"type": "PID", "params": params}}, connections), ["pid"])
    u = a.signals[("pid", "u")][:, 0, 0]
    lower, upper = {"unlimited": (-np.inf, np.inf), "limit": (-1.2, 1.2), "bounds": (-0.4, 0.9)}[limits]
    assert lower <= u.min() and u.max() <= upper
    if limits != "unlimited":
        assert u.min() == lower or u.max() == upper  # the saturation acts


@pytest.mark.parametrize("anti_windup", ["back_calculation", "both"])
def test_pid_with_a_scheduled_integral(tmp_path, anti_windup):
    params = {"kp": 2.0, "ki": 1.5, "kd": 0.3, "limit": 1.0, "anti_windup": anti_windup,
              "feedforward": True, "integral_scale": True, **({"threshold": 2.0} if anti_windup == "both" else {})}
    check(write(tmp_path, {"pid": {"type": "PID", "params": params}},
                [["sq.out", "pid.r"], ["s1.out", "pid.y"], ["ramp.out", "pid.ff"], ["s2.out", "pid.scale"]]),
          ["pid"])


def test_pid_vector_with_broadcast_reference_and_a_slower_rate(tmp_path):
    params = {"kp": [2.0, 1.0], "ki": [0.0, 3.0], "kd": [0.2, 0.5], "limit": [1.0, 2.0], "y0": [0.1, -0.2],
              "anti_windup": "both", "threshold": [1.0, 3.0]}
    check(write(tmp_path, {"pid": {"type": "PID", "params": params, "sample_time": 0.03}},
                [["s1.out", "pid.r"], ["v2.out", "pid.y"]]), ["pid"])


# -- StateFeedback ---------------------------------------------------------------------

SF_CASES = {
    "regulator": {"K": [[1.0, 0.4]], "kr": 1.3, "limit": 1.0},
    "equilibrium": {"K": [[1.0, 0.4]], "kr": 1.3, "x_e": [0.1, -0.2], "u_e": 0.3, "r_e": 0.05,
                    "lower": -0.5, "upper": 1.5},
    "two_inputs": {"K": [[1.0, 0.4], [-0.3, 0.8]], "kr": [[1.0, 0.2], [0.0, 0.5]], "limit": [1.0, 0.6]},
    "integrator": {"K": [[1.0, 0.4]], "integrator": True, "ki": -0.8, "limit": 0.7},
    "integrator_book": {"K": [[1.0, 0.4]], "integrator": True, "ki": -0.8, "limit": 0.7,
                        "anti_windup": "back_calculation_book"},
    "integrator_none": {"K": [[1.0, 0.4]], "integrator": True, "ki": -0.8, "limit": 0.7, "anti_windup": "none"},
    "gated_by_error": {"K": [[1.0, 0.4]], "integrator": True, "ki": -0.8, "limit": 0.7, "threshold": 0.5},
    "gated_by_state": {"K": [[1.0, 0.4]], "integrator": True, "ki": -0.8, "limit": 0.7, "threshold": 0.3,
                       "threshold_on": 1, "x_e": [0.0, 0.1]},
    "ff_and_dhat": {"K": [[1.0, 0.4]], "integrator": True, "ki": -0.8, "limit": 0.7, "feedforward": True,
                    "disturbance_input": True, "u_e": 0.2},
    "two_integrators": {"K": [[1.0, 0.4], [-0.3, 0.8]], "integrator": True, "ki": [[-0.8, 0.1], [0.2, -0.5]],
                        "kr": [[0.3, 0.0], [0.0, 0.2]], "lower": [-0.5, -1.0], "upper": [0.5, 1.0],
                        "threshold": [0.5, 1.0]},
}


@pytest.mark.parametrize("case", SF_CASES)
def test_state_feedback(tmp_path, case):
    params = SF_CASES[case]
    wide = np.asarray(params["K"]).shape[0] == 2
    r = "w2.out" if wide else "s2.out"
    connections = [[r, "sf.r"], ["v2.out", "sf.x"]]
    if params.get("integrator"):
        connections.append(["sq.out" if not wide else "v2.out", "sf.y"])
    if params.get("feedforward"):
        connections.append(["s1.out", "sf.ff"])
    if params.get("disturbance_input"):
        connections.append(["ramp.out", "sf.dhat"])
    check(write(tmp_path, {"sf": {"type": "StateFeedback", "params": params}}, connections), ["sf"])


# -- observers ---------------------------------------------------------------------------

MODEL = {"A": [[0.0, 1.0], [-2.0, -0.5]], "B": [[0.0], [1.5]], "C": [[1.0, 0.0]], "L": [[3.0], [4.0]]}
OBSERVER_CASES = list(itertools.product(("Observer", "DisturbanceObserver"), ("euler", "rk4"), (1, 10),
                                        ("rest", "equilibrium")))


@pytest.mark.parametrize("kind, method, substeps, start", OBSERVER_CASES,
                         ids=["-".join(map(str, c)) for c in OBSERVER_CASES])
def test_observers(tmp_path, kind, method, substeps, start):
    params = {**MODEL, "method": method, "substeps": substeps}
    if start == "equilibrium":
        params.update({"x_e": [0.2, 0.0], "u_e": 0.4, "x0": [0.1, 0.3], "u0": 0.4})
    if kind == "DisturbanceObserver":
        params.update({"Ld": [[2.5]], "d0": 0.1})
    check(write(tmp_path, {"obs": {"type": kind, "params": params}},
                [["s1.out", "obs.u"], ["s2.out", "obs.y"]]), ["obs"])


# -- Function ------------------------------------------------------------------------------

FUNCTION_CASES = {
    "gravity": ({"expr": "m*g*l/2*cos(u)", "params": {"m": 0.5, "g": 9.81, "l": 0.3}}, ["s1"]),
    "sum": ({"expr": "u1 + u2", "n_inputs": 2}, ["s1", "s2"]),
    "scaled_difference": ({"expr": "d*(u1 - u2)", "n_inputs": 2, "params": {"d": 0.3}}, ["s1", "sq"]),
    "affine": ({"expr": "m1*g*u/l + m2*g/2", "params": {"m1": 0.35, "m2": 2, "g": 9.81, "l": 0.5}}, ["s1"]),
    "powers": ({"expr": "u**2 + t**2 - u**3 + (u*u + 1)**0.5 + (u + 3)**-1 + u**1 + u**0"}, ["s1"]),
    "division": ({"expr": "1/(u + 2) - u/3 + t/(1 + t)"}, ["s1"]),
    "signs": ({"expr": "sqrt(abs(u)) * sign(u) - abs(u - 0.5)"}, ["s1"]),
    "where": ({"expr": "where(u > 0, u, -2*u) + where(u, 1.0, 2.0)"}, ["s1"]),
    "conditional": ({"expr": "u if t > 1 else -u"}, ["s1"]),
    "chained": ({"expr": "1.0 if -0.5 < u <= 0.5 else 0.0"}, ["s1"]),
    "boolean_result": ({"expr": "(u > 0) and (t < 1.5) or not (u > -1)"}, ["s1"]),
    "extremes": ({"expr": "max(u, 0.2) + clip(u, -0.5, 0.5) + max(u, t, -1)"}, ["s1"]),
    "min_of_two": ({"expr": "min(u1, u2, 0.5) + max(u1, t)", "n_inputs": 2}, ["s1", "s2"]),
    "exponentials": ({"expr": "exp(-u) / (1 + exp(-u)) + log(abs(u) + 1) + log10(abs(u) + 2)"}, ["s1"]),
    "hyperbolic": ({"expr": "tanh(u) + sinh(u) - cosh(u)"}, ["s1"]),
    "inverse_trig": ({"expr": "asin(u1/2) + acos(u2/2) + atan(u1) + atan2(u1, u2) + hypot(u1, u2)",
                      "n_inputs": 2}, ["s1", "s2"]),
    "trig": ({"expr": "tan(u/2) + sin(3*t) + cos(u)**2"}, ["s1"]),
    "rounding": ({"expr": "floor(3*u) + ceil(u) + deg2rad(u) + rad2deg(u)"}, ["s1"]),
    "vector_constant": ({"expr": "k*u + c", "params": {"k": [2.0, -1.0], "c": 0.5}}, ["v2"]),
    "vector_input_and_scalar": ({"expr": "u1*u2 - u1", "n_inputs": 2}, ["v2", "s1"]),
    "time_only": ({"expr": "sin(w*t) + e", "n_inputs": 0, "width": 2, "params": {"w": 2.0}}, []),
    "broadcast_to_width": ({"expr": "2*u", "width": 3}, ["s1"]),
    "pi_constant": ({"expr": "pi*u - inf*0 * 0 if False else pi*u"}, ["s1"]),
}


@pytest.mark.parametrize("case", FUNCTION_CASES)
def test_function(tmp_path, case):
    params, inputs = FUNCTION_CASES[case]
    n = params.get("n_inputs", 1)
    names = ["in"] if n == 1 else [f"in{i + 1}" for i in range(n)]
    connections = [[f"{src}.out", f"f.{port}"] for src, port in zip(inputs, names)]
    check(write(tmp_path, {"f": {"type": "Function", "params": params}}, connections), ["f"])


@pytest.mark.parametrize("expr", ["sum(u**2, axis=1)", "u % 0.3", "u // 0.3", "u[:, 0]*2", "u**1.5",
                                  "u**t", "2**u", "(u > 0) * u", "round(u)"])
def test_function_without_float_form_runs_its_numpy_code(tmp_path, expr):
    path = write(tmp_path, {"pos": {"type": "Ramp", "params": {"slope": 0.7, "offset": 0.1}},
                            "f": {"type": "Function", "params": {"expr": expr, "width": 1}}},
                 [["pos.out", "f.in"]])
    a = check(path, ["f"], fallback=["f"])
    x = 0.1 + 0.7 * np.arange(201) * 0.01
    t = np.arange(201) * 0.01
    expected = {"sum(u**2, axis=1)": x**2, "u % 0.3": np.mod(x, 0.3), "u // 0.3": np.floor_divide(x, 0.3),
                "u[:, 0]*2": 2 * x, "u**1.5": x**1.5, "u**t": x**t, "2**u": 2**x, "(u > 0) * u": np.where(x > 0, x, 0.0),
                "round(u)": np.round(x)}[expr]
    np.testing.assert_allclose(a.signals[("f", "out")][:, 0, 0], expected, rtol=1e-12, atol=1e-12)


def test_function_of_inputs_with_another_width_falls_back(tmp_path):
    # width-2 input, width-3 output: numpy cannot broadcast either, both engines fail alike
    path = write(tmp_path, {"f": {"type": "Function", "params": {"expr": "2*u", "width": 3}}},
                 [["v2.out", "f.in"]])
    assert compile_step(compile_plan(load(path))).fallback == ["f"]
    a = simulate(load(path), record=[("f", "out")], engine="interpreted")
    b = simulate(load(path), record=[("f", "out")], engine="compiled")
    assert a.status == b.status == "error" and str(a.error) == str(b.error)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("expr", ["sqrt(u)", "log(u)", "1/(u + 0.6)", "acos(u - 1)"])
def test_function_domain_errors_end_the_run_as_numpy_does(tmp_path, expr):
    """numpy gives NaN or inf where float math raises: the run stops at the same step, same message."""
    path = write(tmp_path, {"f": {"type": "Function", "params": {"expr": expr}}}, [["ramp.out", "f.in"]])
    assert compile_step(compile_plan(load(path))).fallback == []
    a = simulate(load(path), record=[("f", "out")], engine="interpreted")
    b = simulate(load(path), record=[("f", "out")], engine="compiled")
    assert a.status == b.status == "error"
    assert "non-finite value in 'f.out'" in str(a.error)
    assert str(a.error) == str(b.error) and a.steps == b.steps == 1


def test_function_values_against_closed_forms(tmp_path):
    path = write(tmp_path, {"f": {"type": "Function", "params": {
        "expr": "m*g*l/2*cos(u1) + where(u2 > 0, u2**2, -u2)", "n_inputs": 2,
        "params": {"m": 0.5, "g": 9.81, "l": 0.3}}}}, [["s1.out", "f.in1"], ["s2.out", "f.in2"]])
    a = check(path, ["f"])
    t = np.arange(201) * 0.01
    u1 = 1.5 * np.sin(3.0 * t + 0.2)
    u2 = 0.1 + 0.8 * np.sin(7.0 * t)
    expected = 0.5 * 9.81 * 0.3 / 2 * np.cos(u1) + np.where(u2 > 0, u2**2, -u2)
    np.testing.assert_allclose(a.signals[("f", "out")][:, 0, 0], expected, rtol=1e-13, atol=1e-13)


# -- Mux, Demux, Product, Mixer, Disturbance -----------------------------------------------

@pytest.mark.parametrize("params, inputs", [({"widths": [1, 2]}, ["s1", "v2"]), ({"n": 3}, ["v2", "s2", "w2"]),
                                            ({"n": 1}, ["v2"])])
def test_mux(tmp_path, params, inputs):
    connections = [[f"{src}.out", f"m.in{i + 1}"] for i, src in enumerate(inputs)]
    a = check(write(tmp_path, {"m": {"type": "Mux", "params": params}}, connections), ["m"])
    assert a.signals[("m", "out")].shape[2] == sum(2 if s in ("v2", "w2") else 1 for s in inputs)


@pytest.mark.parametrize("params", [{"widths": [2, 1]}, {"widths": [1, 2]}, {"n": 3}])
def test_demux(tmp_path, params):
    blocks = {"m": {"type": "Mux", "params": {"widths": [2, 1]}}, "d": {"type": "Demux", "params": params}}
    path = write(tmp_path, blocks, [["v2.out", "m.in1"], ["s1.out", "m.in2"], ["m.out", "d.in"]])
    a = check(path, ["m", "d"])
    parts = np.concatenate([a.signals[p] for p in ports(load(path), ["d"])], axis=2)
    np.testing.assert_array_equal(parts, a.signals[("m", "out")])


@pytest.mark.parametrize("ops, inputs", [("**", ["s1", "s2"]), ("*/", ["s1", "sq"]), ("/", ["sq"]),
                                         ("/*/", ["sq", "v2", "sq"]), ("*", ["v2"])])
def test_product(tmp_path, ops, inputs):
    connections = [[f"{src}.out", f"p.in{i + 1}"] for i, src in enumerate(inputs)]
    check(write(tmp_path, {"p": {"type": "Product", "params": {"ops": ops}}}, connections), ["p"])


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("ops, source", [("/", "ramp0"), ("*/", "ramp0")])
def test_product_division_by_zero_gives_numpys_inf_and_nan(tmp_path, ops, source):
    blocks = {"ramp0": {"type": "Ramp", "params": {"slope": 1.0}}, "zero": {"type": "Constant", "params": {"value": 0.0}},
              "p": {"type": "Product", "params": {"ops": ops}}}
    connections = [["ramp0.out", "p.in1"]] + ([["zero.out", "p.in2"]] if len(ops) == 2 else [])
    path = write(tmp_path, blocks, connections)
    a = simulate(load(path), record=[("p", "out")], engine="interpreted")
    b = simulate(load(path), record=[("p", "out")], engine="compiled")
    assert b.fallback == []
    assert a.status == b.status == "error" and str(a.error) == str(b.error)
    expected = np.inf if ops == "/" else np.nan  # 1/0 and 0/0 at the first sample
    np.testing.assert_array_equal(b.signals[("p", "out")][0, 0], [expected])
    np.testing.assert_array_equal(a.signals[("p", "out")], b.signals[("p", "out")])


def test_mixer(tmp_path):
    blocks = {"F": {"type": "Sine", "params": {"amplitude": 12.0, "omega": 2.0, "offset": 8.0}},
              "mix": {"type": "Mixer", "params": {"d": 0.3, "f_max": 10.0}}}
    a = check(write(tmp_path, blocks, [["F.out", "mix.F"], ["s1.out", "mix.tau"]]), ["mix"])
    fr = a.signals[("mix", "fr")][:, 0, 0]
    assert fr.min() == 0.0 and fr.max() == 10.0


@pytest.mark.parametrize("params, source", [
    ({"shape": "constant", "amplitude": 0.7}, "s1"),
    ({"shape": "step", "amplitude": -0.4, "t_start": 0.5}, "s1"),
    ({"shape": "step", "amplitude": [0.3, 0.9], "t_start": 0.25}, "v2"),
    ({"shape": "sine", "amplitude": 0.6, "omega": 5.0, "t_start": 0.3}, "s2"),
    ({"shape": "sine", "amplitude": [0.6, -1.0], "omega": 5.0, "t_start": 0.3}, "v2"),
    ({"shape": "constant", "amplitude": [0.6, -1.0]}, "v2"),
])
def test_disturbance(tmp_path, params, source):
    check(write(tmp_path, {"d": {"type": "Disturbance", "params": params}}, [[f"{source}.out", "d.in"]]), ["d"])


def test_a_closed_loop_of_emitted_blocks(tmp_path):
    """Observer-based state feedback with integrator around a mass-spring model (a StateSpace plant)."""
    A, B, C = [[0.0, 1.0], [-0.6, -0.1]], [[0.0], [0.2]], [[1.0, 0.0]]
    blocks = {
        "plant": {"type": "StateSpace", "params": {"A": A, "B": B, "C": C, "method": "zoh"}},
        "dist": {"type": "Disturbance", "params": {"shape": "step", "amplitude": 0.25, "t_start": 1.0}},
        "obs": {"type": "DisturbanceObserver", "params": {"A": A, "B": B, "C": C, "L": [[6.0], [12.0]],
                                                          "Ld": [[20.0]]}},
        "ctrl": {"type": "StateFeedback", "params": {"K": [[3.0, 4.0]], "integrator": True, "ki": -2.0,
                                                     "limit": 2.0, "disturbance_input": True}},
    }
    connections = [["sq.out", "ctrl.r"], ["obs.xhat", "ctrl.x"], ["plant.out", "ctrl.y"],
                   ["obs.dhat", "ctrl.dhat"], ["ctrl.u", "dist.in"], ["dist.out", "plant.in"],
                   ["ctrl.u", "obs.u"], ["plant.out", "obs.y"]]
    check(write(tmp_path, blocks, connections, t_final=5.0), ["plant", "obs", "ctrl", "dist"])
