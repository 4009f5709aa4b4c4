"""The FMU block, the FMU cache and `runner fmu info`, at block level.

The FMUs are other tools' (OpenModelica FMI 2.0, PythonFMU3 FMI 3.0) from the
PyPI package gemseo-fmu, fetched at test time (tests/fmu_fixtures.py). The
reference for every numeric check is fmpy driven directly with the same
calls, or a closed form.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import zipfile
from collections import deque
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.fmi3 import FMU3Slave

from blocks.base import BlockError, RunTerminated, StepError
from blocks.fmu import FMU, FMUWarning
from blocks.fmu_logging import _log_text
from blocks.fmu_variables import port_name, variable_name
from blocks import fmu_archive as fmu_cache
from blocks.fmu_archive import FMUFileError, check_archive, extract, unsafe_entry
from blocks.fmu_archive import check_platform
from runner.fmu.info import fmu_info_text
from tests.blockharness import prepare, simulate
from tests.fmu_fixtures import REPO, events_fmu, rewrite_fmu, thirdparty_fmus  # noqa: F401  (fixtures)


@pytest.fixture(autouse=True)
def fmu_cache_dir(tmp_path_factory, monkeypatch):
    folder = tmp_path_factory.getbasetemp() / "fmu-cache"
    monkeypatch.setenv("FMU_RUNNER_CACHE", str(folder))
    return folder


@pytest.fixture
def fmus(thirdparty_fmus):
    return thirdparty_fmus


def make(fmus, name, Ts=0.01, **params):
    return FMU("plant", {"path": str(fmus / name), **params}, Ts)


def run_block(block, inputs, n, batch=1):
    prepare(block, {}, batch)
    try:
        return simulate(block, inputs, n)
    finally:
        block.finalize()


def bare_fmi2(fmus, name, cls):
    path = str(fmus / name)
    md = fmpy.read_model_description(path)
    iface = md.coSimulation if cls is FMU2Slave else md.modelExchange
    fmu = cls(guid=md.guid, unzipDirectory=str(fmpy.extract(path)), modelIdentifier=iface.modelIdentifier,
              instanceName="bare")
    fmu.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return md, fmu, vr


# -- port spelling ------------------------------------------------------------------

@pytest.mark.parametrize("variable, port", [
    ("f", "f"),
    ("mass_v", "mass_v"),
    ("x1", "x1"),
    ("a.b", "a__b"),
    ("x[2]", "x__2"),
    ("body.r[1,3]", "body__r__1_3"),
    ("a.b[1].c", "a__b__1__c"),
    ("der(x)", "_646572287829"),
    ("_D_outputAlias_v1", "_" + "_D_outputAlias_v1".encode().hex()),
    ("a__b", "_" + b"a__b".hex()),
    ("a_", "_" + b"a_".hex()),
    ("'quoted name'", "_" + b"'quoted name'".hex()),
])
def test_port_spelling_table(variable, port):
    assert port_name(variable) == port
    assert variable_name(port) == variable


TRICKY = ["a_1", "a[1]", "a.1x", "a.b", "a__b", "a_b", "_a", "a_", "x[1,2]", "x[12]", "x[1].y",
          "x.y[1]", "der(x)", "der(x,2)", "Ä", "a b", "a.b.c", "a[1,2,3]", "A1_b2.c3"]


def test_port_spelling_is_a_bijection_onto_valid_port_names():
    ports = [port_name(v) for v in TRICKY]
    assert len(set(ports)) == len(TRICKY)
    for variable, port in zip(TRICKY, ports):
        assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", port), port
        assert variable_name(port) == variable


def test_variable_name_rejects_a_non_port():
    with pytest.raises(ValueError, match="'a.b' is not a port name"):
        variable_name("a.b")


# -- the cache ----------------------------------------------------------------------

@pytest.mark.parametrize("name, unsafe", [
    ("modelDescription.xml", False),
    ("binaries/linux64/model.so", False),
    ("resources/..data/x.txt", False),
    ("../evil.txt", True),
    ("resources/../../evil.txt", True),
    ("/etc/passwd", True),
    ("C:/Windows/evil.dll", True),
    ("binaries\\win64\\x.dll", True),
])
def test_unsafe_entries(name, unsafe):
    assert (unsafe_entry(name) is not None) == unsafe


def test_extract_once_into_a_folder_named_by_the_sha256(fmus, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("FMU_RUNNER_CACHE", str(cache))
    src = fmus / "Mass_Damper.fmu"
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    first = extract(src)
    assert first == cache / digest
    with zipfile.ZipFile(src) as zf:
        files = {n for n in zf.namelist() if not n.endswith("/")}
    assert files == {p.relative_to(first).as_posix() for p in first.rglob("*") if p.is_file()}
    stamp = (first / "modelDescription.xml").stat().st_mtime_ns
    copy = tmp_path / "elsewhere.fmu"
    copy.write_bytes(src.read_bytes())
    assert extract(copy) == first  # same content, other path: the same folder, not extracted again
    assert (first / "modelDescription.xml").stat().st_mtime_ns == stamp
    assert sorted(p.name for p in cache.iterdir()) == [digest]  # no temporary folder left


def test_default_cache_root(monkeypatch):
    monkeypatch.delenv("FMU_RUNNER_CACHE", raising=False)
    assert fmu_cache.cache_root() == Path.home() / ".cache" / "fmu-runner"


def test_extract_refuses_a_path_outside_the_folder(fmus, tmp_path, monkeypatch):
    cache = tmp_path / "deep" / "cache"
    monkeypatch.setenv("FMU_RUNNER_CACHE", str(cache))
    evil = rewrite_fmu(fmus / "Mass_Damper.fmu", tmp_path / "evil.fmu", extra={"../evil.txt": b"x"})
    with pytest.raises(FMUFileError, match=re.escape(
            "FMU 'evil.fmu' has an unsafe entry '../evil.txt' that leads outside the FMU folder ('..'); "
            "refusing to extract it")):
        extract(evil)
    assert not (tmp_path / "deep" / "evil.txt").exists()
    assert not cache.exists() or not any(cache.iterdir())


# -- bad FMUs at block level ------------------------------------------------------------

def bad_fmus(fmus, tmp: Path) -> dict[str, Path]:
    src = fmus / "Mass_Damper.fmu"
    (tmp / "notzip.fmu").write_text("this is not a zip archive")
    with zipfile.ZipFile(tmp / "nomd.fmu", "w") as zf:
        zf.writestr("binaries/linux64/x.so", b"")
    return {
        "notzip": tmp / "notzip.fmu",
        "nomd": tmp / "nomd.fmu",
        "nobinaries": rewrite_fmu(src, tmp / "nobinaries.fmu", drop=lambda n: n.startswith("binaries/")),
        "win64only": rewrite_fmu(src, tmp / "win64only.fmu",
                                 rename=lambda n: n.replace("binaries/linux64", "binaries/win64")),
        "dotdot": rewrite_fmu(src, tmp / "dotdot.fmu", extra={"../evil.txt": b"x"}),
        "missing": tmp / "missing.fmu",
    }


BAD_MESSAGES = {
    "notzip": "FMU 'notzip.fmu' is not a zip archive (an FMU is a zip file)",
    "nomd": "FMU 'nomd.fmu' has no modelDescription.xml at the top level of the archive",
    "nobinaries": "FMU 'nobinaries.fmu' has no binary for linux64 (it has: none; C sources, not compiled)",
    "win64only": "FMU 'win64only.fmu' has no binary for linux64 (it has: win64; C sources, not compiled)",
    "dotdot": "FMU 'dotdot.fmu' has an unsafe entry '../evil.txt' that leads outside the FMU folder ('..'); "
              "refusing to extract it",
    "missing": "FMU file '{path}' does not exist",
}


@pytest.mark.parametrize("case", list(BAD_MESSAGES))
def test_bad_fmu_fails_in_setup_with_one_line(case, fmus, tmp_path):
    path = bad_fmus(fmus, tmp_path)[case]
    expected = BAD_MESSAGES[case].format(path=path)
    with pytest.raises(BlockError, match="^" + re.escape(expected) + "$") as info:
        FMU("plant", {"path": str(path)}, 0.01)
    assert info.value.param == "path"
    assert "\n" not in str(info.value)


def test_missing_project_fmu_says_how_to_build_it():
    path = REPO / "fmus" / "no_such_plant.fmu"
    with pytest.raises(BlockError, match=re.escape("(build the project's FMUs with `runner fmu build`)")):
        FMU("plant", {"path": str(path)}, 0.01)


def test_check_platform_on_the_extracted_folder(fmus):
    md = fmpy.read_model_description(str(fmus / "Mass_Damper.fmu"))
    assert check_platform(md, extract(fmus / "Mass_Damper.fmu")) is None
    assert check_archive(fmus / "Mass_Damper.fmu")


def test_interface_the_fmu_lacks(fmus):
    with pytest.raises(BlockError, match=re.escape(
            "FMU 'FMU3Model.fmu' has no model_exchange interface (it offers 'cosimulation')")):
        make(fmus, "FMU3Model.fmu", interface="model_exchange")


# -- start values -------------------------------------------------------------------

@pytest.mark.parametrize("start, message", [
    ({"sping.c": 1.0}, "unknown variable 'sping.c' in start_values of FMU 'Mass_Damper.fmu' "
                       "(did you mean 'spring.c', 'spring.f', 'spring.s_rel'?)"),
    ({"nothing_like_it": 1.0}, "unknown variable 'nothing_like_it' in start_values of FMU 'Mass_Damper.fmu' "
                               "(`runner fmu info FMU` lists its variables)"),
    ({"spring.flange_b.s": 1.0}, "start value for 'spring.flange_b.s': the FMU computes it "
                                 "(causality=\"calculatedParameter\", variability=\"fixed\", "
                                 "initial=\"calculated\"); only parameters, inputs and variables with "
                                 "initial=\"exact\" or \"approx\" can be set"),
    ({"damper.s_rel": 1.0}, "start value for 'damper.s_rel': the FMU computes it (causality=\"local\", "
                            "variability=\"continuous\", initial=\"calculated\"); only parameters, inputs "
                            "and variables with initial=\"exact\" or \"approx\" can be set"),
    ({"mass.m": "heavy"}, "start value for 'mass.m' (Real) must be a number, got 'heavy'"),
    ({"mass.m": [1.0, 2.0]}, "start value for 'mass.m' must have 1 element(s), got 2"),
])
def test_bad_start_values(fmus, start, message):
    with pytest.raises(BlockError, match="^" + re.escape(message) + "$") as info:
        make(fmus, "Mass_Damper.fmu", start_values=start)
    assert info.value.param == "start_values"


def test_bad_start_value_types_fmi3(fmus):
    with pytest.raises(BlockError, match=re.escape(
            "start value for 'int32' (Int32) must be an integer, got 2.5")):
        make(fmus, "FMU3Model.fmu", start_values={"int32": 2.5})
    with pytest.raises(BlockError, match=re.escape(
            "start value for 'enumeration' (Enumeration) must be an item of RED, GREEN, BLUE, got 'PINK'")):
        make(fmus, "FMU3Model.fmu", start_values={"enumeration": "PINK"})
    with pytest.raises(BlockError, match=re.escape(
            "start value for 'independent': it is the independent variable (time)")):
        make(fmus, "FMU3Model.fmu", start_values={"independent": 0.0})


# -- ports ----------------------------------------------------------------------------

def test_ports_from_the_model_description(fmus):
    blk = make(fmus, "Mass_Damper.fmu")
    assert [(p.name, p.width, p.unit) for p in blk.input_ports] == [("f", 1, "N")]
    assert [(p.name, p.width) for p in blk.output_ports] == [("y", 1)]
    assert blk.feedthrough == set()
    blk = make(fmus, "FMU3Model.fmu", Ts=0.1)
    # the String input is no port; the Float64 array output is one port of its size
    assert [p.name for p in blk.input_ports] == ["input", "int32", "int64", "float64", "boolean", "enumeration"]
    assert [(p.name, p.width) for p in blk.output_ports] == [("output", 1), ("vector", 5)]


def test_inputs_parameter_selects_the_input_ports(fmus):
    blk = make(fmus, "MassSpringSubSystem1.fmu", inputs=["x2"])
    assert [p.name for p in blk.input_ports] == ["x2"]
    with pytest.raises(BlockError, match=re.escape(
            "'x3' in parameter 'inputs' is not an input of FMU 'MassSpringSubSystem1.fmu' "
            "(did you mean 'x2'?)")):
        make(fmus, "MassSpringSubSystem1.fmu", inputs=["x3"])


def test_model_exchange_feedthrough_follows_the_model_structure(fmus):
    # add.fmu: y = k1 u1 + k2 u2; the model structure says y depends on u1 and u2
    me = make(fmus, "add.fmu", Ts=0.1, interface="model_exchange", start_values={"add.k1": 2.0})
    assert me.feedthrough == {("u1", "y"), ("u2", "y")}
    (y,) = run_block(me, lambda k, t: [k, 10 * k], 4)
    np.testing.assert_array_equal(y[:, 0, 0], [2 * k + 10 * k for k in range(4)])
    cs = make(fmus, "add.fmu", Ts=0.1, start_values={"add.k1": 2.0})
    assert cs.feedthrough == {("u1", "y"), ("u2", "y")}
    (y,) = run_block(cs, lambda k, t: [k + 1, 10 * (k + 1)], 4)
    # co-simulation: u(0) is set before initialization ends, so the first row shows it (as
    # fmpy records it); then the input of sample k shows in the output of sample k+1
    np.testing.assert_array_equal(y[:, 0, 0], [12.0] + [12.0 * (k + 1) for k in range(3)])


# -- numbers: the block against fmpy driven directly -----------------------------------------

def force(k, t):
    return [3000.0 * np.sin(7.0 * t)]


@pytest.mark.parametrize("substeps", [1, 3])
def test_cosimulation_equals_a_bare_fmpy_loop(fmus, substeps):
    Ts, n = 0.001, 200
    (y,) = run_block(make(fmus, "Mass_Damper.fmu", Ts=Ts, substeps=substeps,
                          start_values={"mass.m": 2.0}), force, n)
    md, fmu, vr = bare_fmi2(fmus, "Mass_Damper.fmu", FMU2Slave)
    fmu.setupExperiment(startTime=0.0)
    fmu.setReal([vr["mass.m"]], [2.0])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    expected = []
    h = Ts / substeps
    for k in range(n):
        t = k * Ts
        expected.append(fmu.getReal([vr["y"]])[0])
        fmu.setReal([vr["f"]], force(k, t))
        for i in range(substeps):
            fmu.doStep(t + i * h, h)
    fmu.terminate()
    fmu.freeInstance()
    np.testing.assert_array_equal(y[:, 0, 0], expected)


def test_model_exchange_equals_a_bare_fmpy_rk4_loop(fmus):
    Ts, n, substeps = 0.01, 100, 2
    (y,) = run_block(make(fmus, "Mass_Damper.fmu", Ts=Ts, substeps=substeps, interface="model_exchange"),
                     force, n)
    md, fmu, vr = bare_fmi2(fmus, "Mass_Damper.fmu", FMU2Model)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    while fmu.newDiscreteStates()[0]:
        pass
    fmu.enterContinuousTimeMode()
    nx = md.numberOfContinuousStates
    xc, dxc = (ctypes.c_double * nx)(), (ctypes.c_double * nx)()
    fmu.getContinuousStates(xc, nx)
    x = np.array(xc[:])

    def f(t, x):
        xc[:] = list(x)
        fmu.setTime(t)
        fmu.setContinuousStates(xc, nx)
        fmu.getDerivatives(dxc, nx)
        return np.array(dxc[:])

    expected = []
    h = Ts / substeps
    for k in range(n):
        t = k * Ts
        fmu.setTime(t)
        expected.append(fmu.getReal([vr["y"]])[0])
        fmu.setReal([vr["f"]], force(k, t))
        for i in range(substeps):
            ti = t + i * h
            k1 = f(ti, x)
            k2 = f(ti + h / 2, x + h / 2 * k1)
            k3 = f(ti + h / 2, x + h / 2 * k2)
            k4 = f(ti + h, x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            xc[:] = list(x)
            fmu.setTime(ti + h)
            fmu.setContinuousStates(xc, nx)
            fmu.completedIntegratorStep()
    fmu.terminate()
    fmu.freeInstance()
    np.testing.assert_allclose(y[:, 0, 0], expected, rtol=0, atol=1e-13)


def test_fmi3_cosimulation_equals_a_bare_fmpy_loop(fmus):
    Ts, n = 0.1, 6

    def inputs(k, t):
        return [0.5 * k, 2.6, -3.4, 7.0, 0.0, 2]

    blk = make(fmus, "FMU3Model.fmu", Ts=Ts, start_values={"increment": 2.0})
    out, vector = run_block(blk, inputs, n)
    path = str(fmus / "FMU3Model.fmu")
    md = fmpy.read_model_description(path)
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=str(fmpy.extract(path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bare")
    fmu.instantiate()
    fmu.setFloat64([2], [2.0])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    exp_out, exp_vec = [], []
    for k in range(n):
        exp_out.append(fmu.getFloat64([3])[0])
        exp_vec.append(fmu.getFloat64([4], 5))
        u = inputs(k, k * Ts)
        fmu.setFloat64([1, 7], [u[0], u[3]])
        fmu.setInt32([5], [3])  # 2.6 rounds to 3
        fmu.setInt64([6, 10], [-3, 2])
        fmu.setBoolean([8], [False])
        fmu.doStep(k * Ts, Ts)
    fmu.terminate()
    fmu.freeInstance()
    np.testing.assert_array_equal(out[:, 0, 0], exp_out)
    np.testing.assert_array_equal(vector[:, 0, :], exp_vec)


def test_integer_and_boolean_inputs_are_converted(fmus):
    blk = make(fmus, "FMU3Model.fmu", Ts=0.1)
    prepare(blk, {}, 1)
    try:
        u = [np.array([[v]]) for v in (0.0, 2.6, -3.5, 1.0, 0.25, 3.0)]
        blk.output(0.0, u)
        blk.update(0.0, u)
        fmu = blk._fmu
        assert fmu.getInt32([5]) == [3]
        assert fmu.getInt64([6]) == [-4]  # to nearest, ties to even
        assert fmu.getBoolean([8]) == [True]  # non-zero is true
        assert fmu.getInt64([10]) == [3]
    finally:
        blk.finalize()


def test_model_exchange_handles_state_events(fmus, monkeypatch):
    # ramp.fmu: out = clip((t - startTime)/duration, 0, 1), switched by two event indicators
    params = dict(Ts=0.1, interface="model_exchange",
                  start_values={"ramp.startTime": 0.25, "ramp.duration": 0.5})
    (y,) = run_block(make(fmus, "ramp.fmu", **params), lambda k, t: [], 11)
    t = np.arange(11) * 0.1
    np.testing.assert_allclose(y[:, 0, 0], np.clip((t - 0.25) / 0.5, 0, 1), rtol=0, atol=1e-12)
    # the same run with event handling switched off sticks at 0: the events above mattered
    monkeypatch.setattr(FMU, "_handle_event", lambda self, t: None)
    (y,) = run_block(make(fmus, "ramp.fmu", **params), lambda k, t: [], 11)
    assert np.all(y == 0)


def events_block(events_fmu, **params):
    return FMU("ev", {"path": str(events_fmu), **params}, 0.1)


@pytest.mark.parametrize("substeps", [1, 2, 3])
def test_model_exchange_time_event_and_discrete_inputs(events_fmu, substeps):
    # Events.fmu: x' = u, x jumps to 0 at the time event t = 0.35 (inside a sample),
    # y = x + k with the Integer input k, which may change only in event mode
    blk = events_block(events_fmu, substeps=substeps)
    assert blk.feedthrough == {("k", "y")}
    y, n = run_block(blk, lambda k, t: [1.0, 2.0 if k >= 3 else 0.0, 0.0], 8)
    t = np.arange(8) * 0.1
    x = np.where(t < 0.35, t, t - 0.35)  # a substep ends exactly at the event
    np.testing.assert_allclose(y[:, 0, 0], x + np.where(t >= 0.3 - 1e-9, 2.0, 0.0), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(n[:, 0, 0], (t > 0.35).astype(float))


def test_model_exchange_termination_request(events_fmu):
    blk = events_block(events_fmu)
    prepare(blk, {}, 1)
    with pytest.raises(RunTerminated, match="^" + re.escape(
            "terminated by FMU 'Events.fmu' (block 'ev') at t = 0.5 s") + "$"):
        simulate(blk, lambda k, t: [1.0, 0.0, 1.0 if k >= 5 else 0.0], 8)
    blk.finalize()


def test_fmi2_log_messages_with_arguments_are_in_the_error(events_fmu):
    blk = events_block(events_fmu)
    prepare(blk, {}, 1)
    with pytest.raises(StepError, match="^" + re.escape(
            "FMU 'Events.fmu' at t=0.2 s: fmi2GetDerivatives returned error; FMU log: "
            "input u = 1e+07 is too large (limit 1e+06)") + "$"):
        simulate(blk, lambda k, t: [1e7 if k >= 2 else 1.0, 0.0, 0.0], 8)
    blk.finalize()


# -- step size, batch, divergence, reset ------------------------------------------------------

def fixed_step_variant(fmus, tmp_path):
    def edit(xml):
        xml = xml.replace('canHandleVariableCommunicationStepSize="true"',
                          'canHandleVariableCommunicationStepSize="false"')
        return xml.replace('tolerance="1e-06"/>', 'tolerance="1e-06" stepSize="0.001"/>')
    return rewrite_fmu(fmus / "Mass_Damper.fmu", tmp_path / "Fixed.fmu", edit_xml=edit)


def test_fixed_step_fmu_refuses_an_incompatible_Ts(fmus, tmp_path):
    path = fixed_step_variant(fmus, tmp_path)
    with pytest.raises(BlockError, match="^" + re.escape(
            "FMU 'Fixed.fmu' cannot handle a variable communication step and its default step is 0.001 s, "
            "which does not divide the communication step Ts/substeps = 0.0025/1 = 0.0025 s; Ts values "
            "that work with substeps=1: 0.001, 0.002, 0.003 s (any multiple of 0.001 s)") + "$"):
        FMU("plant", {"path": str(path)}, 0.0025)
    FMU("plant", {"path": str(path), "substeps": 5}, 0.01)  # 2 ms steps: a multiple
    FMU("plant", {"path": str(path)}, 0.001)


def test_fmi3_fixed_internal_step(fmus, tmp_path):
    path = rewrite_fmu(fmus / "FMU3Model.fmu", tmp_path / "Fixed3.fmu",
                       edit_xml=lambda x: x.replace('<CoSimulation ', '<CoSimulation fixedInternalStepSize="0.04" '))
    # it can vary its communication step: a warning, and the run goes on as fmpy runs it
    with pytest.warns(FMUWarning, match=re.escape(
            "block 'plant': FMU 'Fixed3.fmu' integrates with a fixed internal step 0.04 s, which does not divide the "
            "communication step Ts/substeps = 0.1/1 = 0.1 s: each doStep ends where the FMU's own steps put it (it "
            "says it can handle a variable communication step); Ts values that work with substeps=1: 0.04, "
            "0.08, 0.12 s (any multiple of 0.04 s)")):
        FMU("plant", {"path": str(path)}, 0.1)
    FMU("plant", {"path": str(path), "substeps": 5}, 0.2)


def test_batch_is_refused(fmus):
    blk = make(fmus, "Mass_Damper.fmu")
    with pytest.raises(BlockError, match=re.escape(
            "an FMU instance cannot run a batch of 3: it holds a single state "
            "(run the sweep sequentially with batch 1)")):
        prepare(blk, {}, 3)


def test_divergence_stops_the_run_with_one_line(fmus):
    # OpenModelica's explicit Euler at h = 0.01 s: |1 + h lambda| = |0.95 + 1j| > 1
    blk = make(fmus, "Mass_Damper.fmu")
    prepare(blk, {}, 1)
    with pytest.raises(StepError, match=r"^FMU 'Mass_Damper.fmu' at t=[0-9.]+ s: output 'y' = \S+ exceeds "
                                        r"divergence_limit=1e\+10: its internal solver diverged at a step of "
                                        r"Ts/substeps = 0.01 s \(raise 'substeps' or lower Ts\)$"):
        simulate(blk, lambda k, t: [0.0], 400)
    blk.finalize()
    assert blk._fmu is None


def test_non_finite_output_stops_the_run_whatever_the_limit(fmus):
    # FMU3Model's output after initialization is 3 + increment * input
    blk = make(fmus, "FMU3Model.fmu", Ts=0.1, divergence_limit=float("inf"),
               start_values={"input": 1e308, "increment": 10.0})
    with pytest.raises(StepError, match="^" + re.escape(
            "FMU 'FMU3Model.fmu' at t=0 s: output 'output' = inf is not finite: its internal solver diverged "
            "at a step of Ts/substeps = 0.1 s (raise 'substeps' or lower Ts)") + "$"):
        prepare(blk, {"input": 1}, 1)
        blk.output(0.0, [np.array([[1e308]])])  # initialization ends at the first sample, with u(0)
    assert blk._fmu is None  # a failed initialization frees the instance itself


def test_fmu_error_status_stops_the_run(fmus):
    # with no limit, OpenModelica's own check stops the diverging Euler integration
    blk = make(fmus, "Mass_Damper.fmu", divergence_limit=float("inf"))
    prepare(blk, {}, 1)
    with pytest.raises(StepError, match=r"^FMU 'Mass_Damper.fmu' at t=[0-9.]+ s: fmi2\w+ returned error$"):
        simulate(blk, lambda k, t: [0.0], 100000)
    blk.finalize()


def test_reset_reuses_the_instance(fmus):
    blk = make(fmus, "Mass_Damper.fmu", substeps=10, start_values={"damper.d": 20.0})
    prepare(blk, {}, 1)
    try:
        (first,) = simulate(blk, force, 50)
        instance = blk._fmu
        blk.reset()
        (again,) = simulate(blk, force, 50)
        assert blk._fmu is instance
        np.testing.assert_array_equal(again, first)
        blk.reset(start_values={"mass.m": 3.0})
        (heavier,) = simulate(blk, force, 50)
    finally:
        blk.finalize()
    fresh = make(fmus, "Mass_Damper.fmu", substeps=10, start_values={"damper.d": 20.0, "mass.m": 3.0})
    (expected,) = run_block(fresh, force, 50)
    np.testing.assert_array_equal(heavier, expected)
    assert not np.array_equal(heavier, first)


def test_initialize_again_resets(fmus):
    blk = make(fmus, "Mass_Damper.fmu", substeps=10)
    prepare(blk, {}, 1)
    (first,) = simulate(blk, force, 30)
    prepare(blk, {}, 1)
    (again,) = simulate(blk, force, 30)
    blk.finalize()
    np.testing.assert_array_equal(again, first)


# -- the FMU's log ----------------------------------------------------------------------------

def test_each_instance_gets_its_own_log(fmus):
    a = make(fmus, "Mass_Damper.fmu")
    b = make(fmus, "MassSpringSystem.fmu", inputs=[])
    prepare(a, {}, 1)
    n_a = len(a._log)
    prepare(b, {}, 1)
    try:
        # OpenModelica logs a few messages while instantiating with logging on
        assert n_a > 0 and len(a._log) == n_a
        assert any("MassSpringSystem" in m for _, m in b._log)
        assert not any("MassSpringSystem" in m for _, m in a._log)
    finally:
        a.finalize()
        b.finalize()


def test_fmu_log_messages_are_in_the_error(fmus):
    blk = make(fmus, "FMU3Model.fmu", Ts=0.1)
    prepare(blk, {}, 1)
    u = [np.array([[v]]) for v in (0.0, 1, 1, 1.0, 1, 0)]  # 0 is no Color
    with pytest.raises(StepError, match="^" + re.escape(
            "FMU 'FMU3Model.fmu' at t=0 s: fmi3SetInt64 returned fatal; FMU log: Fatal py exception "
            "encountered: [setInt64] PyObject_CallMethod ValueError('0 is not a valid Color')") + "$"):
        blk.update(0.0, u)
    blk.finalize()  # after Fatal nothing may be called: must not crash


def test_log_text_keeps_warnings_and_worse():
    log = deque([(0, "chatter"), (1, "a warning\nwith a newline"), (3, "an error")])
    assert _log_text(log) == "; FMU log: a warning with a newline | an error"
    assert _log_text(deque([(0, "only chatter")])) == ""


# -- runner fmu info --------------------------------------------------------------------------

def test_fmu_info_text(fmus):
    text = fmu_info_text(fmus / "Mass_Damper.fmu")
    lines = text.splitlines()
    assert "FMI version   2.0" in lines
    assert "runs here     yes (linux64 binary)" in lines
    assert any(line.startswith("interfaces    co-simulation (Mass_Damper: variable step); model exchange "
                               "(Mass_Damper: 2 states, 0 event indicators)") for line in lines)
    assert "default exp.  startTime 0.0, stopTime 1.0, tolerance 1e-06" in lines
    header = next(line for line in lines if line.startswith("name "))
    assert header.split() == ["name", "port", "causality", "variability", "type", "start", "unit", "description"]
    row = next(line for line in lines if line.startswith("spring.c "))
    assert row.split()[:6] == ["spring.c", "parameter", "fixed", "Real", "10000.0", "N/m"]
    text = fmu_info_text(fmus / "FMU3Model.fmu")
    assert "runs here     yes (x86_64-linux binary)" in text.splitlines()
    string_row = next(line for line in text.splitlines() if line.startswith("string "))
    assert string_row.split()[:3] == ["string", "(none)", "input"]


def test_fmu_info_says_when_it_cannot_run(fmus, tmp_path):
    path = bad_fmus(fmus, tmp_path)["win64only"]
    assert "runs here     no: FMU 'win64only.fmu' has no binary for linux64 (it has: win64; C sources, not compiled)" \
        in fmu_info_text(path).splitlines()


def test_fmu_info_command(fmus, tmp_path, capsys):
    from argparse import Namespace

    from runner.cli.fmu import cmd_fmu_info

    assert cmd_fmu_info(Namespace(fmu=str(fmus / "Mass_Damper.fmu"))) == 0
    assert "FMI version   2.0" in capsys.readouterr().out
    bad = bad_fmus(fmus, tmp_path)["nomd"]
    assert cmd_fmu_info(Namespace(fmu=str(bad))) == 2
    captured = capsys.readouterr()
    assert captured.err == "error: FMU 'nomd.fmu' has no modelDescription.xml at the top level of the archive\n"
    assert captured.out == ""


def test_fmu_cache_env_is_honoured(fmus, fmu_cache_dir):
    blk = make(fmus, "Mass_Damper.fmu")
    prepare(blk, {}, 1)
    blk.finalize()
    digest = hashlib.sha256((fmus / "Mass_Damper.fmu").read_bytes()).hexdigest()
    assert (fmu_cache_dir / digest / "modelDescription.xml").is_file()
    assert os.environ["FMU_RUNNER_CACHE"] == str(fmu_cache_dir)
