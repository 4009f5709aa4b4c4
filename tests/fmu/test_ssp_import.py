"""``runner ssp import``: SSPs of the project's own FMUs, imported, run, and compared with fmpy's SSP simulation.

The SSPs are written here: ``SystemStructure.ssd`` by hand from the SSP 1.0 schema, the
FMUs built from ``fmus/src`` (:func:`runner.fmu.build.build_fmus`, FMI 2.0 co-simulation,
what fmpy's SSP simulation runs). The diagram comes from ``runner ssp import`` and runs
through ``runner run`` (both as subprocesses); its MCAP log, read back, is compared with
:func:`fmpy.ssp.simulation.simulate_ssp` of the same file, given the SSP's parameter
bindings as its parameter set (it does not apply them itself).

fmpy's loop records each row after the step, so its row j is the diagram's sample j + 1.
It also starts every connector at 0.0 rather than at the initial outputs, so in the
SSPs here the coupled outputs start at 0 (a displaced mass starts at rest and the
coupling goes through its velocity, ``zdot``, or through the other mass, at rest in 0).
"""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import runner
from runner.fmu.build import build_fmus

SSD_NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
          'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
          'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"')
MSD_CONNECTORS = {"F": "input", "z": "output", "zdot": "output"}


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("ssp_fmus")
    return {p.stem.split("_fmi")[0]: p for p in build_fmus(out, ["MassSpringDamper", "Satellite"], ["2.0"])}


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "runner.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def component(name: str, source: str, connectors: dict[str, str], values: dict[str, float]) -> str:
    conns = "".join(f'<ssd:Connector name="{c}" kind="{k}"><ssc:Real/></ssd:Connector>' for c, k in connectors.items())
    binding = ""
    if values:
        params = "".join(f'<ssv:Parameter name="{n}"><ssv:Real value="{v!r}"/></ssv:Parameter>' for n, v in values.items())
        binding = (f'<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
                   f'<ssv:ParameterSet version="1.0" name="{name}_values"><ssv:Parameters>{params}</ssv:Parameters>'
                   f'</ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>')
    return (f'<ssd:Component name="{name}" type="application/x-fmu-sharedlibrary" source="{source}">'
            f'<ssd:Connectors>{conns}</ssd:Connectors>{binding}</ssd:Component>')


def write_ssp(path: Path, fmus: dict[str, Path], components: list[str], connections: list[tuple],
              stop_time: float | None = 3.0, name: str = "coupled") -> Path:
    """An SSP holding ``components`` (SSD fragments) and the FMUs under resources/."""
    conns = "".join(f'<ssd:Connection startElement="{a}" startConnector="{b}" endElement="{c}" endConnector="{d}"/>'
                    for a, b, c, d in connections)
    experiment = f'<ssd:DefaultExperiment startTime="0.0" stopTime="{stop_time}"/>' if stop_time is not None else ""
    ssd = (f'<?xml version="1.0" encoding="UTF-8"?><ssd:SystemStructureDescription {SSD_NS} version="1.0" '
           f'name="{name}"><ssd:System name="{name}_system"><ssd:Elements>{"".join(components)}</ssd:Elements>'
           f'{f"<ssd:Connections>{conns}</ssd:Connections>" if conns else ""}</ssd:System>{experiment}'
           '</ssd:SystemStructureDescription>')
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        for model, fmu in fmus.items():
            zf.write(fmu, f"resources/{fmu.name}")
    return path


def fmpy_reference(ssp: Path, bindings: dict[str, dict[str, float]], step: float, stop: float):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    values = ParameterSet(name="bindings")
    for comp, params in bindings.items():
        for n, v in params.items():
            values.parameters.append(Parameter(name=f"{comp}.{n}", type="Real", value=v))
    return simulate_ssp(str(ssp), stop_time=stop, step_size=step, parameter_set=values)


def import_and_run(ssp: Path, folder: Path, *extra):
    diagram = folder / "imported.json"
    proc = cli("ssp", "import", ssp, "-o", diagram, *extra)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"{diagram}: run it with `runner run {diagram}`"
    proc = cli("run", diagram, "-o", folder / "run.mcap", "--quiet")
    assert proc.returncode == 0, proc.stderr
    return json.loads(diagram.read_text()), runner.read_log(folder / "run.mcap")


def test_a_coupled_pair_runs_as_fmpy_simulates_the_ssp(fmus, tmp_path):
    """Two masses, each pushed by the other: a's velocity drives b, b's position pulls a back."""
    bindings = {"a": {"z0": 0.4, "k": 2.0}, "b": {"m": 2.5, "b": 0.8}}
    ssp = write_ssp(tmp_path / "pair.ssp", {"MassSpringDamper": fmus["MassSpringDamper"]},
                    [component(c, "resources/MassSpringDamper_fmi2.fmu", MSD_CONNECTORS, bindings[c]) for c in "ab"],
                    [("a", "zdot", "b", "F"), ("b", "z", "a", "F")])
    doc, log = import_and_run(ssp, tmp_path / "out")
    # the diagram, against the SSD written above
    assert doc["Ts"] == 0.01 and doc["t_final"] == 3.0  # the FMU's default step, the SSP's stop time
    assert {b: spec["params"]["start_values"] for b, spec in doc["blocks"].items()} == bindings
    assert doc["connections"] == [["a.zdot", "b.F"], ["b.z", "a.F"]]
    assert (tmp_path / "out" / "resources" / "MassSpringDamper_fmi2.fmu").read_bytes() == \
        fmus["MassSpringDamper"].read_bytes()
    ref = fmpy_reference(ssp, bindings, 0.01, 3.0)
    n = min(len(ref), len(log.t) - 1)
    assert n >= 299
    for path in ("a.z", "a.zdot", "b.z", "b.zdot"):
        np.testing.assert_allclose(log[path][1:n + 1], ref[path][:n], rtol=1e-12, atol=1e-14, err_msg=path)
    assert np.ptp(log["b.z"]) > 0.01  # the coupling moved b


def test_three_components_with_an_open_input_and_overridden_step(fmus, tmp_path):
    """A chain a -> b -> satellite, each driven by the velocity before it; a's input has no connector and stays open."""
    bindings = {"a": {"z0": 0.2}, "b": {}, "sat": {"Js": 4.0}}
    ssp = write_ssp(tmp_path / "chain.ssp", fmus,
                    [component("a", "resources/MassSpringDamper_fmi2.fmu", {"zdot": "output"}, bindings["a"]),
                     component("b", "resources/MassSpringDamper_fmi2.fmu", MSD_CONNECTORS, {}),
                     component("sat", "resources/Satellite_fmi2.fmu", {"tau": "input", "phi": "output"},
                               bindings["sat"])],
                    [("a", "zdot", "b", "F"), ("b", "zdot", "sat", "tau")], stop_time=None)
    doc, log = import_and_run(ssp, tmp_path / "out", "--ts", "0.02", "--t-final", "2")
    assert doc["Ts"] == 0.02 and doc["t_final"] == 2.0
    assert doc["blocks"]["a"]["params"]["inputs"] == []
    assert doc["blocks"]["sat"]["params"]["inputs"] == ["tau"]
    ref = fmpy_reference(ssp, bindings, 0.02, 2.0)
    n = min(len(ref), len(log.t) - 1)
    assert n >= 99
    # a's open input keeps its start value in both (fmpy sets only connectors)
    for path in ("a.zdot", "b.z", "b.zdot", "sat.phi"):
        np.testing.assert_allclose(log[path][1:n + 1], ref[path][:n], rtol=1e-12, atol=1e-14, err_msg=path)
    assert np.ptp(log["sat.phi"]) > 0


@pytest.mark.parametrize("case, message", [
    ("missing", "{ssp}: no such file"),
    ("not_zip", "{ssp}: not an SSP (not a zip archive)"),
    ("no_ssd", "{ssp}: not an SSP (no SystemStructure.ssd in the archive)"),
    ("no_stop", "{ssp}: no default experiment stop time; give --t-final"),
    ("system_connector", "{ssp}: system 'bad_system': connection .u -> a.F is to the system's own connector; "
                         "connect the components directly"),
    ("invalid", "{ssp}: SystemStructure.ssd: ERROR (line 1, column 0): Element "
                "'{{http://ssp-standard.org/SSP1/SystemStructureDescription}}Bogus': This element is not expected."),
    ("absent_fmu", "{ssp}: system 'bad_system': component 'a': 'resources/None.fmu' is not in the archive"),
])
def test_what_cannot_be_imported_is_one_line_and_exit_2(fmus, tmp_path, case, message):
    ssp = tmp_path / "bad.ssp"
    msd = {"MassSpringDamper": fmus["MassSpringDamper"]}
    a = component("a", "resources/MassSpringDamper_fmi2.fmu", MSD_CONNECTORS, {})
    if case == "not_zip":
        ssp.write_text("not a zip")
    elif case == "no_ssd":
        with zipfile.ZipFile(ssp, "w") as zf:
            zf.writestr("other.txt", "")
    elif case == "no_stop":
        write_ssp(ssp, msd, [a], [], stop_time=None, name="bad")
    elif case == "system_connector":
        write_ssp(ssp, msd, [a], [], name="bad")
        with zipfile.ZipFile(ssp) as zf:
            text = zf.read("SystemStructure.ssd").decode()
        text = text.replace("<ssd:Elements>", '<ssd:Connectors><ssd:Connector name="u" kind="input"><ssc:Real/>'
                                              '</ssd:Connector></ssd:Connectors><ssd:Elements>')
        text = text.replace("</ssd:Elements>", '</ssd:Elements><ssd:Connections><ssd:Connection startConnector="u" '
                                               'endElement="a" endConnector="F"/></ssd:Connections>')
        with zipfile.ZipFile(ssp, "w") as zf:
            zf.writestr("SystemStructure.ssd", text)
            zf.write(fmus["MassSpringDamper"], "resources/MassSpringDamper_fmi2.fmu")
    elif case == "invalid":
        write_ssp(ssp, msd, ["<ssd:Bogus/>"], [], name="bad")
    elif case == "absent_fmu":
        write_ssp(ssp, msd, [component("a", "resources/None.fmu", MSD_CONNECTORS, {})], [], name="bad")
    proc = cli("ssp", "import", ssp, "-o", tmp_path / "d.json")
    assert proc.returncode == 2
    expected = "error: " + message.format(ssp=ssp)
    assert proc.stderr.startswith(expected) and proc.stderr.count("\n") == 1, proc.stderr
    assert not (tmp_path / "d.json").exists()
