"""Events, termination, inputs at t0 and arrays, on the event test FMUs (tests/fmu/event_fmus.py).

References: the bouncing ball's exact piecewise parabola (RK4 is exact between
bounces, so what remains is the location of the bounces), the stair's closed
form, fmpy.simulate_fmu for the co-simulation stair, and the inputs themselves
for the feedthrough FMU.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import fmpy
import numpy as np
import pytest

from blocks.base import BlockError, RunTerminated
from blocks.fmu import FMU, FMUWarning
from tests.blockharness import prepare, simulate
from tests.fmu.event_fmus import ENUM_ITEMS, build
from tests.fmu_fixtures import REPO, rewrite_fmu

VERSIONS = ("2.0", "3.0")


@pytest.fixture(autouse=True)
def fmu_cache_dir(tmp_path_factory, monkeypatch):
    folder = tmp_path_factory.getbasetemp() / "fmu-cache"
    monkeypatch.setenv("FMU_RUNNER_CACHE", str(folder))
    return folder


@pytest.fixture(scope="session")
def event_fmus(tmp_path_factory):
    dest = tmp_path_factory.mktemp("event-fmus")
    return {(m, v): build(m, v, dest) for m in ("BouncingBall", "Stair", "Feedthrough") for v in VERSIONS}


def run(block: FMU, n: int, inputs=lambda k, t: []):
    prepare(block, {p.name: p.width for p in block.input_ports}, 1)
    try:
        return [y[:, 0, :] for y in simulate(block, inputs, n)]
    finally:
        block.finalize()


def ball_height(t: float, h0=1.0, g=9.81, e=0.7) -> float:
    """The exact bouncing ball: a fall from h0, then parabolas with speed e^k sqrt(2 g h0)."""
    t0 = math.sqrt(2 * h0 / g)
    if t <= t0:
        return h0 - 0.5 * g * t * t
    v = g * t0
    while True:
        v *= e
        if t <= t0 + 2 * v / g:
            s = t - t0
            return v * s - 0.5 * g * s * s
        t0 += 2 * v / g


# -- 1, 2: state events inside the step, FMI 2.0 and 3.0 model exchange ------------------

@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("Ts, substeps", [(0.01, 1), (0.1, 1), (0.05, 3)])
def test_bouncing_ball_lies_on_the_exact_parabola(event_fmus, version, Ts, substeps):
    block = FMU("ball", {"path": str(event_fmus["BouncingBall", version]), "interface": "model_exchange",
                         "substeps": substeps}, Ts)
    n = round(2.0 / Ts) + 1  # 5 bounces (the 6th at 2.05 s)
    h, v = run(block, n)
    exact = np.array([ball_height(k * Ts) for k in range(n)])
    assert np.abs(h[:, 0] - exact).max() < 1e-9
    assert v[0, 0] == 0.0


@pytest.mark.parametrize("version", VERSIONS)
def test_bouncing_ball_matches_fmpy_cvode(event_fmus, version):
    path = str(event_fmus["BouncingBall", version])
    ref = fmpy.simulate_fmu(path, fmi_type="ModelExchange", stop_time=2.0, output_interval=0.01,
                            relative_tolerance=1e-10, output=["h"])
    block = FMU("ball", {"path": path, "interface": "model_exchange"}, 0.01)
    h, _ = run(block, 201)
    grid = np.arange(201) * 0.01
    cvode = np.interp(grid, ref["time"], ref["h"])
    assert np.abs(h[:, 0] - cvode).max() < 1e-5


# -- time events inside the step and termination -------------------------------------------

def stair_exact(t: float, period=0.25) -> tuple[float, int]:
    """x(t) = integral of n, n(t) = floor(t / period)."""
    n = math.floor(t / period + 1e-9)
    return period * n * (n - 1) / 2 + n * (t - n * period), n


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("interface", ["model_exchange", "cosimulation"])
def test_stair_time_events_and_termination_inside_a_step(event_fmus, version, interface):
    """Ts = 0.1: the events at 0.25, 0.5, ... fall inside steps; the 5th (1.25 s) terminates."""
    block = FMU("stair", {"path": str(event_fmus["Stair", version]), "interface": interface}, 0.1)
    prepare(block, {}, 1)
    rows = []
    with pytest.raises(RunTerminated, match=r"^terminated by FMU 'Stair_fmi[23]\.fmu' \(block 'stair'\) "
                                            r"at t = 1\.25 s$"):
        for k in range(30):
            rows.append([float(y[0, 0]) for y in block.output(k * 0.1, [])])
            block.update(k * 0.1, [])
    block.finalize()
    assert len(rows) == 13  # t = 0 .. 1.2, the last row before the request
    for k, (x, n) in enumerate(rows):
        x_ref, n_ref = stair_exact(k * 0.1)
        assert n == n_ref
        assert x == pytest.approx(x_ref, abs=1e-12)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("interface", ["model_exchange", "cosimulation"])
def test_stair_termination_at_a_sample_logs_that_sample(event_fmus, version, interface):
    """Ts = 0.05: the request comes at 1.25 s = step 25, whose row is still logged."""
    block = FMU("stair", {"path": str(event_fmus["Stair", version]), "interface": interface}, 0.05)
    prepare(block, {}, 1)
    rows = []
    with pytest.raises(RunTerminated, match=r"at t = 1\.25 s$"):
        for k in range(40):
            rows.append([float(y[0, 0]) for y in block.output(k * 0.05, [])])
            block.update(k * 0.05, [])
    block.finalize()
    assert len(rows) == 26
    assert rows[-1][1] == 5 and rows[-1][0] == pytest.approx(stair_exact(1.25)[0], abs=1e-12)


@pytest.mark.parametrize("version", VERSIONS)
def test_stair_cosimulation_matches_fmpy(event_fmus, version):
    path = str(event_fmus["Stair", version])
    ref = fmpy.simulate_fmu(path, fmi_type="CoSimulation", stop_time=1.0, output_interval=0.05)
    x, n = run(FMU("stair", {"path": path, "interface": "cosimulation"}, 0.05), 21)
    np.testing.assert_allclose(x[:, 0], ref["x"], atol=1e-12)
    np.testing.assert_array_equal(n[:, 0], ref["n"])


def test_run_ends_normally_when_the_fmu_terminates(event_fmus, tmp_path):
    diagram = {"name": "stair", "Ts": 0.1, "t_final": 3.0,
               "blocks": {"stair": {"type": "FMU", "params": {"path": str(event_fmus["Stair", "2.0"]),
                                                              "interface": "model_exchange"}}},
               "connections": []}
    path = tmp_path / "stair.json"
    path.write_text(json.dumps(diagram))
    out = tmp_path / "stair.mcap"
    done = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(path), "-o", str(out), "--quiet"],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert done.returncode == 0, done.stderr
    import runner

    log = runner.read_log(out)
    assert log.status == "terminated"
    assert log.metadata["run_status"]["message"] == "terminated by FMU 'Stair_fmi2.fmu' (block 'stair') at t = 1.25 s"
    np.testing.assert_allclose(log.t, np.arange(13) * 0.1)
    np.testing.assert_array_equal(log["stair.n"], [stair_exact(k * 0.1)[1] for k in range(13)])


# -- 5: inputs at t0; every type; 6: nested array start values -------------------------------

FMI3_INPUTS = {"u_float64": 0.3, "u_float32": 0.1, "u_int8": -7.4, "u_uint8": 60, "u_int16": -300,
               "u_uint16": 20000, "u_int32": -70000, "u_uint32": 1e9, "u_int64": -2.0 ** 40, "u_uint64": 2.0 ** 41,
               "u_boolean": 3.0, "u_enumeration": 2.6, "u_array": [1.5, -2, 3, 4, 5, 6.25]}
FMI2_INPUTS = {k: FMI3_INPUTS[k] for k in ("u_float64", "u_int32", "u_boolean", "u_enumeration")}


def expected_output(name: str, value):
    """What the FMU gives back for an input signal: its type's rounding and conversion."""
    if name == "u_float32":
        return float(np.float32(value))
    if name == "u_boolean":
        return 1.0 if value != 0 else 0.0
    if name in ("u_float64", "u_array"):
        return value
    return float(np.rint(value))


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("interface", ["model_exchange", "cosimulation"])
def test_first_outputs_reflect_the_inputs_at_t0(event_fmus, version, interface):
    given = FMI3_INPUTS if version == "3.0" else FMI2_INPUTS
    block = FMU("ft", {"path": str(event_fmus["Feedthrough", version]), "interface": interface}, 0.1)
    names = [p.name for p in block.input_ports]
    assert sorted(names) == sorted(given)

    def signal(k, t):  # u(t) = u0 * (1 + k): every row different
        return [np.asarray(given[name], float) * (1 + k) for name in names]

    outs = run(block, 3, signal)
    by_port = dict(zip([p.name for p in block.output_ports], outs))
    for name in names:
        y = by_port["y_" + name[2:]]
        first = expected_output(name, np.asarray(given[name], float))
        np.testing.assert_array_equal(y[0], np.atleast_1d(first))
        if interface == "cosimulation":  # later rows: the outputs of the step from the previous sample
            np.testing.assert_array_equal(y[2], np.atleast_1d(expected_output(name, np.asarray(given[name]) * 2.0)))
        else:
            np.testing.assert_array_equal(y[2], np.atleast_1d(expected_output(name, np.asarray(given[name]) * 3.0)))


@pytest.mark.parametrize("interface", ["model_exchange", "cosimulation"])
def test_nested_array_start_values(event_fmus, interface):
    path = str(event_fmus["Feedthrough", "3.0"])
    start = [[0.5, 1.5, 2.5], [3.5, 4.5, 5.5]]
    block = FMU("ft", {"path": path, "interface": interface, "inputs": ["u_float64"],
                       "start_values": {"u_array": start, "u_enumeration": ENUM_ITEMS[2][0]}}, 0.1)
    outs = dict(zip([p.name for p in block.output_ports], run(block, 2, lambda k, t: [0.0])))
    np.testing.assert_array_equal(outs["y_array"][0], np.ravel(start))
    assert outs["y_enumeration"][0, 0] == ENUM_ITEMS[2][1]
    flat = FMU("ft", {"path": path, "interface": interface, "inputs": ["u_float64"],
                      "start_values": {"u_array": np.ravel(start).tolist()}}, 0.1)
    outs = dict(zip([p.name for p in flat.output_ports], run(flat, 1, lambda k, t: [0.0])))
    np.testing.assert_array_equal(outs["y_array"][0], np.ravel(start))


@pytest.mark.parametrize("value, message", [
    ([[1, 2], [3, 4], [5, 6]], r"start value for 'u_array' must have shape 2x3 \(or 6 values flat\), got shape 3x2"),
    ([[1, 2, 3], [4, 5]], r"start value for 'u_array' must have shape 2x3 \(or 6 values flat\), got shape ragged"),
    ([1, 2, 3], r"start value for 'u_array' must have 6 element\(s\), got 3"),
])
def test_bad_array_start_values(event_fmus, value, message):
    with pytest.raises(BlockError, match=f"^{message}$"):
        FMU("ft", {"path": str(event_fmus["Feedthrough", "3.0"]), "start_values": {"u_array": value}}, 0.1)


# -- 4: a fixed internal step that does not divide Ts ------------------------------------------

def with_fixed_step(src, dest, variable: str):
    return rewrite_fmu(src, dest, edit_xml=lambda x: x.replace(
        'canHandleVariableCommunicationStepSize="true"',
        f'canHandleVariableCommunicationStepSize="{variable}" fixedInternalStepSize="0.003"'))


def test_fixed_internal_step_not_dividing_Ts_warns_and_runs(event_fmus, tmp_path):
    path = with_fixed_step(event_fmus["Stair", "3.0"], tmp_path / "Stair_fixed.fmu", "true")
    with pytest.warns(FMUWarning, match=r"^block 'stair': FMU 'Stair_fixed\.fmu' integrates with a fixed internal "
                                        r"step 0\.003 s, which does not divide the communication step Ts/substeps "
                                        r"= 0\.01/1 = 0\.01 s: each doStep"):
        block = FMU("stair", {"path": str(path), "interface": "cosimulation"}, 0.01)
    x, n = run(block, 31)
    assert n[30, 0] == 1 and x[30, 0] == pytest.approx(stair_exact(0.3)[0], abs=1e-12)


def test_fixed_internal_step_is_refused_where_the_fmu_cannot_vary_its_step(event_fmus, tmp_path):
    path = with_fixed_step(event_fmus["Stair", "3.0"], tmp_path / "Stair_fixed.fmu", "false")
    with pytest.raises(BlockError, match=r"^FMU 'Stair_fixed\.fmu' integrates with a fixed internal step 0\.003 s, "
                                         r"which does not divide .* Ts values that work with substeps=1: "
                                         r"0\.006, 0\.009, 0\.012 s \(any multiple of 0\.003 s\)$"):
        FMU("stair", {"path": str(path), "interface": "cosimulation"}, 0.01)


# -- 7: archives ----------------------------------------------------------------------------

def symlink_entry(name: str, target: str):
    import zipfile

    info = zipfile.ZipInfo(name)
    info.external_attr = (0o120777 << 16)
    return info, target


def test_symlink_entries_are_refused(event_fmus, tmp_path):
    import zipfile

    src = event_fmus["Stair", "2.0"]
    for name in ("resources/link", "binaries/linux64"):
        dest = tmp_path / "Linked.fmu"
        rewrite_fmu(src, dest)
        with zipfile.ZipFile(dest, "a") as zf:
            info, target = symlink_entry(name, "/etc")
            zf.writestr(info, target)
        with pytest.raises(BlockError, match=f"^FMU 'Linked.fmu' has an unsafe entry '{name}' that is a "
                                             "symbolic link; refusing to extract it$"):
            FMU("stair", {"path": str(dest)}, 0.1)


def test_extraction_is_capped(event_fmus, tmp_path, monkeypatch):
    dest = rewrite_fmu(event_fmus["Stair", "2.0"], tmp_path / "Big.fmu", extra={"resources/zeros": bytes(1 << 20)})
    monkeypatch.setenv("FMU_RUNNER_MAX_EXTRACT", str(1 << 19))
    with pytest.raises(BlockError, match=r"^FMU 'Big.fmu' inflates to \d+ bytes, more than the 524288-byte cap "
                                         r"\(set FMU_RUNNER_MAX_EXTRACT to raise it\)$"):
        FMU("stair", {"path": str(dest)}, 0.1)


@pytest.mark.parametrize("kind", ["device", "fifo"])
def test_a_path_that_is_not_a_regular_file_is_refused_before_reading(tmp_path, kind):
    import os

    path = "/dev/zero" if kind == "device" else str(tmp_path / "pipe.fmu")
    if kind == "fifo":
        os.mkfifo(path)  # opening it for reading would block forever
    with pytest.raises(BlockError, match=f"^FMU '{path}' is not a regular file \\(a device, FIFO or socket\\)$"):
        FMU("plant", {"path": path}, 0.1)


def test_fmu_info_on_scheduled_execution_only(event_fmus, tmp_path):
    from runner.fmu.info import fmu_info_text

    def scheduled(xml: str) -> str:
        xml = xml.replace('<ModelExchange modelIdentifier="Stair"/>', "")
        start = xml.index("<CoSimulation")
        end = xml.index("/>", start) + 2
        return xml[:start] + '<ScheduledExecution modelIdentifier="Stair"/>' + xml[end:]

    path = rewrite_fmu(event_fmus["Stair", "3.0"], tmp_path / "Scheduled.fmu", edit_xml=scheduled)
    text = fmu_info_text(path)
    assert "runs here     no: it has scheduled execution only, which the FMU block does not run" in text
    with pytest.raises(BlockError, match=r"^FMU 'Scheduled.fmu' offers neither co-simulation nor model exchange "
                                         r"\(it has scheduled execution only, which the FMU block does not run\)$"):
        FMU("stair", {"path": str(path)}, 0.1)
