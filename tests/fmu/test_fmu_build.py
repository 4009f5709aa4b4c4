"""The design-study plants built as FMUs (runner/fmu/build.py, fmus/src).

Built once per session into a temporary folder with the C compiler this
machine has. Checked: every FMU passes fmpy's validator and runs in
fmpy.simulate_fmu; driven step by step through fmpy's FMU2Slave/FMU3Slave it
reproduces the native plant block (tests/blockharness.simulate, same held
inputs) within 1e-9, for a batch of two input sequences, with substeps, and
with changed parameters; it agrees with an independent solve_ivp of the
design-studies.md equations; the FMI calls refuse what the standard forbids
with a logged reason; the CLI and the build hint.
"""

from __future__ import annotations

import argparse
import math
import shutil
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from blocks.plants.arm import Arm
from blocks.plants.ballbeam import BallBeam
from blocks.plants.mass import MassSpringDamper
from blocks.plants.pendulum import Pendulum
from blocks.plants.satellite import Satellite
from blocks.plants.vtol import VTOL
from runner.fmu import build as fmu_build
from runner.fmu.build import MODELS, build_fmus, project_fmu_hint
from tests.blockharness import prepare, simulate

TS = 0.01
PLANTS = {cls.__name__: cls for cls in (Arm, Pendulum, Satellite, MassSpringDamper, BallBeam, VTOL)}
VERSIONS = ("2.0", "3.0")
HOVER = 1.5 * 9.81 / 2  # VTOL: each rotor carries half of (mc + 2 mr) g


def _u(name: str, k: int) -> list[float]:
    """Held input of plant ``name`` at step k: smooth, varied, keeping the plant in a sane range."""
    s = math.sin(0.05 * k)
    return {
        "Arm": [0.735 * math.cos(0.2) + 0.2 * s],
        "Pendulum": [0.5 * math.sin(0.03 * k)],
        "Satellite": [math.sin(0.01 * k) + 0.3],
        "MassSpringDamper": [1.0 + math.cos(0.05 * k)],
        "BallBeam": [0.35 * 9.8 * 0.25 / 0.5 + 2.0 * 9.8 / 2 + 0.3 * s],
        "VTOL": [HOVER + 0.05 * s + 0.2, HOVER - 0.05 * s],
    }[name]


#: initial state of each case (the FMU's "<state>0" start values, the block's x0)
X0 = {
    "Arm": [0.2, -0.1],
    "Pendulum": [0.1, math.radians(5.0), 0.0, 0.2],
    "Satellite": [0.1, -0.05, 0.0, 0.02],
    "MassSpringDamper": [0.2, -0.3],
    "BallBeam": [0.25, 0.02, 0.0, 0.0],
    "VTOL": [1.0, 2.0, 0.05, 0.0, 0.1, 0.0],
}


# -- building ---------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def built(tmp_path_factory) -> dict:
    """{(model, version): extracted FMU} for every plant and FMI version, built once."""
    out = tmp_path_factory.mktemp("fmus")
    paths = build_fmus(out)
    assert paths == [out / f"{m}_fmi{v[0]}.fmu" for m in MODELS for v in VERSIONS]
    fmus = {}
    for path in paths:
        model, version = path.stem.split("_fmi")
        folder = tmp_path_factory.mktemp(path.stem)
        fmpy.extract(str(path), str(folder))
        fmus[model, f"{version}.0"] = Built(path, folder)
    return fmus


class Built:
    def __init__(self, path: Path, folder: Path):
        self.path = path
        self.folder = folder
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]


CASES = [(m, v) for m in MODELS for v in VERSIONS]
CASE_IDS = [f"{m}-fmi{v[0]}" for m, v in CASES]


@pytest.mark.parametrize(("model", "version"), CASES, ids=CASE_IDS)
def test_fmu_holds_description_and_this_platforms_binary(built, model, version):
    platform = fmpy.platform if version == "2.0" else fmpy.platform_tuple
    with zipfile.ZipFile(built[model, version].path) as zf:
        names = sorted(zf.namelist())
    assert names == sorted(["modelDescription.xml", f"binaries/{platform}/{model}{fmpy.sharedLibraryExtension}"])
    md = built[model, version].md
    assert md.fmiVersion == version
    assert md.coSimulation.modelIdentifier == model
    assert md.modelExchange is None


@pytest.mark.parametrize(("model", "version"), CASES, ids=CASE_IDS)
def test_fmu_passes_fmpy_validation(built, model, version):
    assert validate_fmu(str(built[model, version].path)) == []


@pytest.mark.parametrize("model", list(MODELS))
def test_variables_mirror_the_native_block(built, model):
    """Same constants (names and defaults), inputs, and the states as outputs, with "<state>0" = x0."""
    cls = PLANTS[model]
    for version in VERSIONS:
        fmu = built[model, version]
        starts = {v.name: v.start for v in fmu.md.modelVariables}
        causality = {v.name: (v.causality, v.variability) for v in fmu.md.modelVariables}
        for name in cls.constants:
            assert causality[name] == ("parameter", "tunable")
            assert float(starts[name]) == cls.parameters[name].default
        state_names = [s for s, _ in cls.states]
        assert fmu.inputs == [name for name, _, _ in cls.inputs]
        assert fmu.outputs == state_names
        assert set(cls.outputs) <= set(fmu.outputs)
        for name, default in zip(state_names, cls.parameters["x0"].default):
            assert causality[f"{name}0"] == ("parameter", "fixed")
            assert float(starts[f"{name}0"]) == default
        assert causality["substeps"] == ("parameter", "fixed") and int(starts["substeps"]) == 1
    if model == "VTOL":
        assert {v.name: v.type for v in built[model, "2.0"].md.modelVariables}["saturate"] == "Boolean"


# -- driving an FMU the way a co-simulation master does ------------------------------------------


class Slave:
    """One instance of a built FMU, driven through fmpy's low-level FMU2Slave/FMU3Slave API.

    ``Slave(fmu)`` is instantiated (FMI 2.0: experiment set up); ``Slave(fmu, start)`` sets the start
    values and initializes, ready to step. The FMU's log messages collect in ``messages``.
    """

    def __init__(self, fmu: Built, start: dict | None = None, guid: str | None = None):
        self.fmu = fmu
        self.fmi3 = fmu.md.fmiVersion == "3.0"
        self.messages: list[str] = []
        kwargs = dict(guid=guid or fmu.md.guid, unzipDirectory=str(fmu.folder),
                      modelIdentifier=fmu.md.coSimulation.modelIdentifier, instanceName="plant")
        if self.fmi3:
            from fmpy.fmi3 import FMU3Slave

            self.slave = FMU3Slave(**kwargs)
            self.slave.instantiate(logMessage=lambda env, status, category, message:
                                   self.messages.append(message.decode()))
        else:
            from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

            # the FMU logs preformatted text, so the raw format argument is the message
            self._logger = fmi2CallbackLoggerTYPE(lambda env, name, status, category, message:
                                                  self.messages.append(message.decode()))
            callbacks = fmi2CallbackFunctions()
            callbacks.logger = self._logger
            callbacks.allocateMemory = defaultCallbacks.allocateMemory
            callbacks.freeMemory = defaultCallbacks.freeMemory
            self._callbacks = callbacks
            self.slave = FMU2Slave(**kwargs)
            self.slave.instantiate(callbacks=callbacks)
            self.slave.setupExperiment(startTime=0.0)
        self._out = [fmu.vr[n] for n in fmu.outputs]
        self._in = [fmu.vr[n] for n in fmu.inputs]
        if start is not None:
            self.initialize(start)

    def initialize(self, start: dict) -> None:
        for name, value in start.items():
            self.set(name, value)
        if self.fmi3:
            self.slave.enterInitializationMode(startTime=0.0)
        else:
            self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def set(self, name: str, value) -> None:
        vr, kind = [self.fmu.vr[name]], self.fmu.types[name]
        if kind in ("Real", "Float64"):
            (self.slave.setFloat64 if self.fmi3 else self.slave.setReal)(vr, [float(value)])
        elif kind in ("Integer", "Int32"):
            (self.slave.setInt32 if self.fmi3 else self.slave.setInteger)(vr, [int(value)])
        else:
            self.slave.setBoolean(vr, [bool(value)])

    def outputs(self) -> np.ndarray:
        return np.array((self.slave.getFloat64 if self.fmi3 else self.slave.getReal)(self._out))

    def run(self, inputs, n_steps: int, Ts: float = TS) -> np.ndarray:
        """Outputs at t_k = k*Ts (before the step), the inputs(k) held over [t_k, t_k + Ts)."""
        setter = self.slave.setFloat64 if self.fmi3 else self.slave.setReal
        ys = np.empty((n_steps, len(self._out)))
        for k in range(n_steps):
            ys[k] = self.outputs()
            setter(self._in, [float(v) for v in inputs(k)])
            self.slave.doStep(k * Ts, Ts)
        return ys

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def run_native(model: str, params: dict, inputs_per_row, n_steps: int, batch: int = 1) -> np.ndarray:
    """The native block's ``state`` output, shape (n_steps, batch, n_states)."""
    block = PLANTS[model]("plant", params, TS)
    prepare(block, {}, batch)

    def inputs(k, t):
        per_row = np.array([inputs_per_row(k, row) for row in range(batch)])  # (batch, n_inputs)
        return [per_row[:, [j]] for j in range(per_row.shape[1])]

    return simulate(block, inputs, n_steps, batch=batch)[-1]


def start_of(model: str, x0) -> dict:
    return {f"{name}0": value for (name, _), value in zip(PLANTS[model].states, x0)}


N_STEPS = 400


@pytest.mark.parametrize(("model", "version"), CASES, ids=CASE_IDS)
def test_fmu_matches_native_block_for_a_batch_of_inputs(built, model, version):
    """Row r of a batch-2 native run against an FMU instance fed row r's inputs (two live instances)."""

    def row_input(k, row):
        return [v * (1.0 + 0.05 * row) for v in _u(model, k)]

    native = run_native(model, {"x0": X0[model]}, row_input, N_STEPS, batch=2)
    slaves = [Slave(built[model, version], start_of(model, X0[model])) for _ in range(2)]
    try:
        fmu = [s.run(lambda k, r=row: row_input(k, r), N_STEPS) for row, s in enumerate(slaves)]
    finally:
        for s in slaves:
            s.close()
    for row in range(2):
        np.testing.assert_allclose(fmu[row], native[:, row, :], rtol=0, atol=1e-9)
    assert np.abs(native[:, 0] - native[:, 1]).max() > 1e-4  # the rows really differ


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", ["Pendulum", "Satellite", "VTOL"])
def test_substeps_match_native_substeps(built, model, version):
    inputs = lambda k: _u(model, k)  # noqa: E731
    native4 = run_native(model, {"x0": X0[model], "substeps": 4}, lambda k, r: inputs(k), 300)[:, 0]
    native1 = run_native(model, {"x0": X0[model]}, lambda k, r: inputs(k), 300)[:, 0]
    slave = Slave(built[model, version], {**start_of(model, X0[model]), "substeps": 4})
    try:
        fmu4 = slave.run(inputs, 300)
    finally:
        slave.close()
    np.testing.assert_allclose(fmu4, native4, rtol=0, atol=1e-9)
    assert np.abs(fmu4 - native1).max() > 1e-12  # four substeps are a different integration


PARAMETER_CASES = [
    ("Satellite", "Js", 10.0),
    ("Satellite", "k", 0.5),
    ("Arm", "m", 0.6),
    ("Pendulum", "l", 0.8),
    ("MassSpringDamper", "b", 2.0),
    ("BallBeam", "m1", 0.5),
    ("VTOL", "d", 0.25),
    ("VTOL", "saturate", True),
]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize(("model", "name", "value"), PARAMETER_CASES)
def test_parameter_start_values_change_the_response_like_the_native_parameter(built, model, name, value, version):
    if model == "VTOL" and name == "saturate":
        inputs = lambda k: [12.0 + math.sin(0.05 * k), -1.0]  # noqa: E731  beyond [0, f_max] on both rotors
    else:
        inputs = lambda k: _u(model, k)  # noqa: E731
    changed = run_native(model, {"x0": X0[model], name: value}, lambda k, r: inputs(k), N_STEPS)[:, 0]
    nominal = run_native(model, {"x0": X0[model]}, lambda k, r: inputs(k), N_STEPS)[:, 0]
    slave = Slave(built[model, version], {**start_of(model, X0[model]), name: value})
    try:
        fmu = slave.run(inputs, N_STEPS)
    finally:
        slave.close()
    np.testing.assert_allclose(fmu, changed, rtol=0, atol=1e-9)
    assert np.abs(fmu - nominal).max() > 1e-3


# -- an independent reference: the design-studies.md equations, integrated by solve_ivp ---------


def design_study_rhs(model: str):
    """x' = f(x, u) written from the book's equations of motion (mass matrices solved numerically)."""
    if model == "Arm":
        m, l, b, g = 0.5, 0.3, 0.01, 9.8

        def f(x, u):
            th, thd = x
            return [thd, (u[0] - b * thd - m * g * l / 2 * np.cos(th)) / (m * l**2 / 3)]
    elif model == "Pendulum":
        m1, m2, l, g, b = 0.25, 1.0, 1.0, 9.8, 0.05

        def f(x, u):
            z, th, zd, thd = x
            M = np.array([[m1 + m2, m1 * l / 2 * np.cos(th)], [m1 * l / 2 * np.cos(th), m1 * l**2 / 4]])
            rhs = [m1 * l / 2 * thd**2 * np.sin(th) + u[0] - b * zd, m1 * g * l / 2 * np.sin(th)]
            return [zd, thd, *np.linalg.solve(M, rhs)]
    elif model == "Satellite":
        Js, Jp, k, b = 5.0, 1.0, 0.15, 0.05

        def f(x, u):
            th, phi, thd, phd = x
            return [thd, phd, (u[0] - b * (thd - phd) - k * (th - phi)) / Js,
                    (-b * (phd - thd) - k * (phi - th)) / Jp]
    elif model == "MassSpringDamper":
        m, k, b = 5.0, 3.0, 0.5

        def f(x, u):
            return [x[1], (u[0] - b * x[1] - k * x[0]) / m]
    elif model == "BallBeam":
        m1, m2, l, g = 0.35, 2.0, 0.5, 9.8

        def f(x, u):
            z, th, zd, thd = x
            zdd = (m1 * z * thd**2 - m1 * g * np.sin(th)) / m1
            thdd = (u[0] * l * np.cos(th) - 2 * m1 * z * zd * thd - m1 * g * z * np.cos(th)
                    - m2 * g * l / 2 * np.cos(th)) / (m2 * l**2 / 3 + m1 * z**2)
            return [zd, thd, zdd, thdd]
    else:
        mc, Jc, mr, d, mu, g = 1.0, 0.0042, 0.25, 0.3, 0.1, 9.81

        def f(x, u):
            z, h, th, zd, hd, thd = x
            fr, fl = u
            return [zd, hd, thd, (-(fr + fl) * np.sin(th) - mu * zd) / (mc + 2 * mr),
                    (-(mc + 2 * mr) * g + (fr + fl) * np.cos(th)) / (mc + 2 * mr), d * (fr - fl) / (Jc + 2 * mr * d**2)]
    return f


@pytest.mark.parametrize("model", list(MODELS))
def test_fmu_integrates_the_design_study_equations(built, model):
    """RK4 at Ts = 0.01 against DOP853 at 1e-12, one held input per step.

    They agree to RK4's truncation error: ~1e-11 on the linear plants, up to ~3e-6 relative where
    the arm spins up and the pendulum falls over; a wrong term in an equation is an O(1) difference.
    """
    from scipy.integrate import solve_ivp

    n = 200
    f = design_study_rhs(model)
    x = np.array(X0[model], float)
    reference = np.empty((n, len(x)))
    for k in range(n):
        reference[k] = x
        u = _u(model, k)
        x = solve_ivp(lambda t, y: f(y, u), (0.0, TS), x, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    slave = Slave(built[model, "2.0"], start_of(model, X0[model]))
    try:
        fmu = slave.run(lambda k: _u(model, k), n)
    finally:
        slave.close()
    np.testing.assert_allclose(fmu, reference, rtol=1e-5, atol=1e-5)


# -- in a tool that is not this project ---------------------------------------------------------


@pytest.mark.parametrize(("model", "version"), CASES, ids=CASE_IDS)
def test_fmu_runs_in_fmpy_simulate(built, model, version):
    """fmpy's own simulation loop, inputs held at their start values, against the native block."""
    u = _u(model, 0)
    start = {**start_of(model, X0[model]), **dict(zip(built[model, version].inputs, u))}
    result = fmpy.simulate_fmu(str(built[model, version].path), stop_time=1.0, output_interval=TS,
                               start_values=start)
    native = run_native(model, {"x0": X0[model]}, lambda k, r: u, len(result))[:, 0]
    np.testing.assert_allclose(result["time"], np.arange(len(result)) * TS, atol=1e-12)
    for j, name in enumerate(built[model, version].outputs):
        np.testing.assert_allclose(result[name], native[:, j], rtol=0, atol=1e-9)


def test_mass_spring_damper_free_response_is_the_matrix_exponential(built):
    from scipy.linalg import expm

    result = fmpy.simulate_fmu(str(built["MassSpringDamper", "3.0"].path), stop_time=5.0, output_interval=TS,
                               start_values={"z0": 0.2, "zdot0": -0.3})
    A = np.array([[0.0, 1.0], [-3.0 / 5.0, -0.5 / 5.0]])
    exact = np.array([expm(A * t) @ [0.2, -0.3] for t in result["time"]])
    np.testing.assert_allclose(np.column_stack([result["z"], result["zdot"]]), exact, rtol=0, atol=1e-9)


# -- FMI behaviour ------------------------------------------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_state_and_reset_replay_exactly(built, version):
    fmu = built["Pendulum", version]
    slave = Slave(fmu, start_of("Pendulum", X0["Pendulum"]))
    s = slave.slave
    try:
        first = slave.run(lambda k: _u("Pendulum", k), 100)
        state = s.getFMUState() if slave.fmi3 else s.getFMUstate()
        serialized = s.serializeFMUState(state) if slave.fmi3 else s.serializeFMUstate(state)
        later = slave.run(lambda k: _u("Pendulum", 100 + k), 50)
        (s.setFMUState if slave.fmi3 else s.setFMUstate)(state)
        again = slave.run(lambda k: _u("Pendulum", 100 + k), 50)
        restored = s.deserializeFMUState(serialized) if slave.fmi3 else s.deSerializeFMUstate(serialized)
        (s.setFMUState if slave.fmi3 else s.setFMUstate)(restored)
        from_bytes = slave.run(lambda k: _u("Pendulum", 100 + k), 50)
        s.reset()
        if not slave.fmi3:
            s.setupExperiment(startTime=0.0)
        slave.initialize(start_of("Pendulum", X0["Pendulum"]))
        replay = slave.run(lambda k: _u("Pendulum", k), 100)
    finally:
        slave.close()
    np.testing.assert_array_equal(again, later)
    np.testing.assert_array_equal(from_bytes, later)
    np.testing.assert_array_equal(replay, first)


REFUSALS = [
    # (what is set, when, value, the FMU's logged reason)
    ("theta", "step", 1.0, "'theta' is an output and cannot be set"),
    ("theta0", "step", 1.0, "'theta0' is a fixed parameter and cannot be set after initialization"),
    ("substeps", "step", 2, "'substeps' is a fixed parameter and cannot be set after initialization"),
    ("Js", "instantiated", -1.0, "parameter 'Js' must be positive, got -1"),
    ("k", "instantiated", -0.5, "parameter 'k' must be nonnegative, got -0.5"),
    ("Jp", "step", math.inf, "parameter 'Jp' must be finite, got inf"),
    ("substeps", "instantiated", 0, "parameter 'substeps' must be positive, got 0"),
]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize(("name", "when", "value", "reason"), REFUSALS)
def test_forbidden_sets_fail_with_a_logged_reason(built, version, name, when, value, reason):
    fmu = built["Satellite", version]
    slave = Slave(fmu, {} if when == "step" else None)
    try:
        with pytest.raises(FMICallException):
            slave.set(name, value)
    finally:
        slave.slave.freeInstance()
    function = {"Real": "fmi2SetReal", "Integer": "fmi2SetInteger", "Float64": "fmi3SetFloat64",
                "Int32": "fmi3SetInt32"}[fmu.types[name]]
    assert slave.messages == [f"{function}: {reason}"]


@pytest.mark.parametrize("version", VERSIONS)
def test_calls_out_of_order_fail_with_a_logged_reason(built, version):
    slave = Slave(built["Arm", version])
    fmi = "fmi3" if version == "3.0" else "fmi2"
    try:
        with pytest.raises(FMICallException):
            slave.outputs()
        with pytest.raises(FMICallException):
            slave.slave.doStep(0.0, TS)
    finally:
        slave.slave.freeInstance()
    getter = "fmi3GetFloat64" if version == "3.0" else "fmi2GetReal"
    assert slave.messages == [f"{getter}: may not be called in the instantiated state",
                              f"{fmi}DoStep: may not be called in the instantiated state"]


@pytest.mark.parametrize("version", VERSIONS)
def test_tunable_parameter_changes_mid_run_like_native(built, version):
    """Js set between steps: the FMU continues with the new value from that step on."""
    slave = Slave(built["Satellite", version], start_of("Satellite", X0["Satellite"]))
    try:
        head = slave.run(lambda k: _u("Satellite", k), 100)
        slave.set("Js", 8.0)
        tail = slave.run(lambda k: _u("Satellite", 100 + k), 100)
    finally:
        slave.close()
    block = prepare(Satellite("plant", {"x0": X0["Satellite"]}, TS), {})
    native = simulate(block, lambda k, t: [[_u("Satellite", k)]], 100)[-1][:, 0]
    block.values["Js"] = np.full(1, 8.0)
    native_tail = simulate(block, lambda k, t: [[_u("Satellite", 100 + k)]], 100)[-1][:, 0]
    np.testing.assert_allclose(head, native, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tail, native_tail, rtol=0, atol=1e-9)


@pytest.mark.parametrize("version", VERSIONS)
def test_non_finite_state_is_an_error_with_the_time(built, version):
    slave = Slave(built["MassSpringDamper", version], {"m": 1e-300, "F": 1e300})  # F/m overflows
    try:
        with pytest.raises(FMICallException):
            slave.slave.doStep(0.0, TS)
    finally:
        slave.slave.terminate()
        slave.slave.freeInstance()
    function = "fmi3DoStep" if version == "3.0" else "fmi2DoStep"
    assert slave.messages == [f"{function}: the state of MassSpringDamper is not finite at t = 0.01"]


@pytest.mark.parametrize("version", VERSIONS)
def test_wrong_guid_is_refused(built, version):
    with pytest.raises(Exception, match="[Ff]ailed to instantiate"):
        Slave(built["Arm", version], guid="{00000000-0000-0000-0000-000000000000}")


@pytest.mark.parametrize("version", VERSIONS)
def test_outputs_start_at_the_initial_state_parameters_and_time_advances(built, version):
    slave = Slave(built["Arm", version], {"theta0": 0.3})
    get = slave.slave.getFloat64 if slave.fmi3 else slave.slave.getReal
    try:
        assert slave.outputs().tolist() == [0.3, 0.0]
        assert get([0]) == [0.0]  # value reference 0 is time
        slave.slave.doStep(0.0, 0.25)
        assert get([0]) == [0.25]
    finally:
        slave.close()


# -- the command line ---------------------------------------------------------------------------


def _cli(argv, capsys) -> tuple[int, str, str]:
    from runner.cli.fmu import add_build_command

    parser = argparse.ArgumentParser(prog="runner fmu")
    add_build_command(parser.add_subparsers())
    args = parser.parse_args(argv)
    code = args.handler(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_cli_builds_the_named_model(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _cli(["build", "--out", "here", "--fmi-version", "3.0", "satellite"], capsys)
    assert (code, err) == (0, "")
    assert out == "built here/Satellite_fmi3.fmu\n"
    assert validate_fmu(str(tmp_path / "here" / "Satellite_fmi3.fmu")) == []
    assert sorted(p.name for p in (tmp_path / "here").iterdir()) == ["Satellite_fmi3.fmu"]


def test_runner_fmu_build_is_wired_into_the_runner_cli(tmp_path, capsys):
    from runner.cli.main import main

    assert main(["fmu", "build", "--out", str(tmp_path), "--fmi-version", "2", "Arm"]) == 0
    assert capsys.readouterr().out == f"built {tmp_path / 'Arm_fmi2.fmu'}\n"


@pytest.mark.parametrize(("argv", "message"), [
    (["build", "Satelite"], "error: unknown model 'Satelite' (did you mean 'Satellite'? the models are "
                            "Arm, Pendulum, Satellite, MassSpringDamper, BallBeam, VTOL)\n"),
    (["build", "--fmi-version", "1.0", "Arm"], "error: unknown FMI version '1.0' (use 2.0 or 3.0)\n"),
])
def test_cli_bad_input_is_one_line_and_exit_2(argv, message, capsys):
    code, out, err = _cli(argv, capsys)
    assert (code, out, err) == (2, "", message)


def test_cli_out_that_is_a_file_is_exit_2(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("")
    code, out, err = _cli(["build", "--out", str(target), "Arm"], capsys)
    assert (code, out, err) == (2, "", f"error: output '{target}' is not a folder\n")


def test_cli_compiler_failure_is_exit_1_with_the_compilers_error(tmp_path, capsys, monkeypatch):
    gcc = shutil.which("gcc") or shutil.which("cc")
    monkeypatch.setenv("CC", f"{gcc} -include /nonexistent/forced.h")
    code, out, err = _cli(["build", "--out", str(tmp_path), "Arm"], capsys)
    assert code == 1 and out == ""
    assert err.splitlines()[0] == "error: compiling describe.c failed (exit code 1):"
    assert "/nonexistent/forced.h: No such file or directory" in err
    assert list(tmp_path.iterdir()) == []


def test_no_compiler_is_a_build_error(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(fmu_build.BuildError, match=r"^compiling describe.c failed: cannot run .*no-such-cc: "):
        build_fmus(tmp_path, ["Arm"], ["2.0"])


def test_relative_out_dir_is_under_the_project_root(tmp_path, monkeypatch):
    monkeypatch.setattr(fmu_build, "PROJECT_ROOT", tmp_path)
    monkeypatch.chdir("/")
    assert build_fmus("built", ["MassSpringDamper"], ["2.0"]) == [tmp_path / "built" / "MassSpringDamper_fmi2.fmu"]


# -- the hint for a project FMU that is not built -------------------------------------------------


def test_project_fmu_hint(tmp_path, monkeypatch):
    project_fmus = tmp_path / "fmus"
    project_fmus.mkdir()
    monkeypatch.setattr(fmu_build, "PROJECT_FMUS", project_fmus)
    (project_fmus / "Arm_fmi2.fmu").write_bytes(b"")
    other = tmp_path / "copy" / "fmus"
    assert project_fmu_hint(project_fmus / "Satellite_fmi2.fmu") == \
        "run `runner fmu build` to build fmus/Satellite_fmi2.fmu"
    assert project_fmu_hint(project_fmus / ".." / "fmus" / "VTOL_fmi3.fmu") == \
        "run `runner fmu build` to build fmus/VTOL_fmi3.fmu"
    assert project_fmu_hint(other / "BallBeam_fmi3.fmu") == \
        f"run `runner fmu build --out {other} BallBeam` to build {other / 'BallBeam_fmi3.fmu'}"
    assert project_fmu_hint(project_fmus / "Arm_fmi2.fmu") is None  # built
    assert project_fmu_hint(project_fmus / "Rocket_fmi2.fmu") is None  # not a plant
    assert project_fmu_hint(project_fmus / "Satellite_fmi4.fmu") is None
    assert project_fmu_hint(tmp_path / "elsewhere" / "Satellite_fmi2.fmu") is None


def test_project_fmu_hint_default_folder_is_the_projects_fmus():
    assert fmu_build.PROJECT_FMUS == Path(__file__).resolve().parents[2] / "fmus"
    assert (fmu_build.PROJECT_FMUS / "src" / "plant.h").is_file()

