"""diagrams/satellite_loopshape_fmu.json: the flagship with the Satellite FMU as plant.

The FMU integrates the same equations with the same RK4 at the same step as
the native Satellite block, so both runs of ``runner run`` log the same
numbers (the requirement is 1e-9; with contraction-free C they agree to the
last bit). The FMU is built into a temporary copy of the project layout
(``<tmp>/fmus``, ``<tmp>/diagrams``), so the test needs only a C compiler.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runner import read_log
from runner.fmu.build import build_fmus

ROOT = Path(__file__).resolve().parents[2]
NATIVE = ROOT / "diagrams" / "satellite_loopshape.json"
WITH_FMU = ROOT / "diagrams" / "satellite_loopshape_fmu.json"


def test_fmu_diagram_is_the_flagship_with_the_fmu_as_plant():
    native = json.loads(NATIVE.read_text())
    fmu = json.loads(WITH_FMU.read_text())
    plant = fmu["blocks"].pop("satellite")
    native_plant = native["blocks"].pop("satellite")
    for key in ("name", "description"):
        native.pop(key)
        fmu.pop(key)
    assert fmu == native, "regenerate the FMU diagram from the flagship"
    assert native_plant["type"] == "Satellite"
    assert plant == {"type": "FMU", "params": {
        "path": "../fmus/Satellite_fmi2.fmu",
        # the same diagram parameters as the native plant, so `--set Js=...` moves both
        "start_values": native_plant["params"]}}
    assert set(native_plant["params"]) == {"Js", "Jp", "k", "b"}


def test_set_reaches_the_fmu_start_values(tmp_path):
    from runner.diagram.load import load

    build_fmus(tmp_path / "fmus", ["Satellite"], ["2.0"])
    (tmp_path / "diagrams").mkdir()
    diagram = tmp_path / "diagrams" / WITH_FMU.name
    diagram.write_text(WITH_FMU.read_text())
    d = load(diagram, overrides={"Js": 7.5})
    assert d.blocks["satellite"].p["start_values"] == {"Js": 7.5, "Jp": 1.0, "k": 0.15, "b": 0.05}


@pytest.mark.slow
def test_fmu_flagship_log_matches_the_native_flagship(tmp_path):
    build_fmus(tmp_path / "fmus", ["Satellite"], ["2.0"])
    (tmp_path / "diagrams").mkdir()
    diagram = tmp_path / "diagrams" / WITH_FMU.name
    diagram.write_text(WITH_FMU.read_text())
    logs = {"native": tmp_path / "native.mcap", "fmu": tmp_path / "fmu.mcap"}
    runs = {name: subprocess.Popen([sys.executable, "-m", "runner.cli", "run", str(path), "-o", str(logs[name]),
                                    "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for name, path in (("native", NATIVE), ("fmu", diagram))}
    for name, run in runs.items():
        out, err = run.communicate(timeout=300)
        assert run.returncode == 0, f"{name}: {err}"
    native, fmu = read_log(logs["native"]), read_log(logs["fmu"])
    assert native.status == fmu.status == "ok"
    assert len(native.t) == 20001
    np.testing.assert_array_equal(fmu.t, native.t)
    # the FMU has one output per state where the native block has `state`
    assert set(fmu.signals) - set(native.signals) == {"satellite.thetadot", "satellite.phidot"}
    assert set(native.signals) - set(fmu.signals) == {"satellite.state"}
    for name in sorted(set(native.signals) & set(fmu.signals)):
        np.testing.assert_allclose(fmu[name], native[name], rtol=0, atol=1e-9, err_msg=name)
    state = np.column_stack([fmu[f"satellite.{s}"] for s in ("theta", "phi", "thetadot", "phidot")])
    np.testing.assert_allclose(state, native["satellite.state"], rtol=0, atol=1e-9)
    assert np.abs(native["satellite.phi"]).max() > 0.5  # the 30 deg steps really ran
