"""`runner linearize` and `runner margins` as a user runs them: outputs, files, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import control as ct
import numpy as np
import pytest

from tests.analysis import loops
from runner.diagram.load import load

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"
MASS = ROOT / "diagrams" / "mass_pid.json"
MASS_AT_REST = ["--set", "alpha=0", "--set-block", "ref.amplitude=0"]


def cli(*args):
    return subprocess.run([sys.executable, "-m", "runner.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_margins_json_matches_python_control(tmp_path):
    out = cli("margins", FLAGSHIP, "--at", "tau.out", "--json", "--plot", tmp_path / "bode.png")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    L = loops.satellite_loopshape_tau(load(FLAGSHIP))
    omega = np.geomspace(1e-4, np.pi / loops.TS, 20001)[:-1]
    gm, pm, _, w_pc, w_gc, _ = ct.stability_margins(ct.frd(L, omega), returnall=True)
    assert got["phase_margin_deg"] == pytest.approx(pm[0], rel=1e-3)
    assert got["gain_crossover_rad_s"] == pytest.approx(list(w_gc), rel=1e-3)
    assert got["phase_crossover_rad_s"][:len(w_pc)] == pytest.approx(list(w_pc), rel=1e-3)
    assert got["gain_margin_db"] == pytest.approx(min(20 * np.log10(gm), key=abs), rel=1e-3)
    assert (tmp_path / "bode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_margins_text():
    out = cli("margins", MASS, "--at", "pid.u", *MASS_AT_REST)
    assert out.returncode == 0, out.stderr
    gm, pm, *_ = ct.stability_margins(ct.frd(loops.mass_pid(load(MASS, overrides={"alpha": 0})),
                                             np.geomspace(1e-4, np.pi / loops.TS, 20001)[:-1]))
    lines = out.stdout.splitlines()
    assert lines[1].startswith(f"gain margin:  {20 * np.log10(gm):.4g} dB at ")
    assert lines[2].startswith(f"phase margin: {pm:.4g} deg at ")


def test_linearize_json_and_file(tmp_path):
    out = cli("linearize", MASS, "--input", "mass.F", "--output", "mass.z", "--json", *MASS_AT_REST)
    assert out.returncode == 0, out.stderr
    model = json.loads(out.stdout)
    assert (model["inputs"], model["outputs"], model["Ts"]) == (["mass.F"], ["mass.z"], 0.01)
    sys_ = ct.ss(model["A"], model["B"], model["C"], model["D"], model["Ts"])
    diagram = load(MASS, overrides={"alpha": 0}, block_overrides={("ref", "amplitude"): 0.0})
    expected = ct.feedback(loops.mass_plant(), loops.mass_controller(diagram))
    z = np.exp(1j * np.array([0.1, 1.0, 10.0]) * 0.01)
    np.testing.assert_allclose(np.ravel(sys_(z)), np.ravel(expected(z)), rtol=1e-6)
    written = cli("linearize", MASS, "--input", "mass.F", "--output", "mass.z", "-o", tmp_path / "m.json",
                  *MASS_AT_REST)
    assert written.returncode == 0, written.stderr
    assert json.loads((tmp_path / "m.json").read_text()) == model


@pytest.mark.parametrize("args, message", [
    (["linearize", MASS, "--input", "mass.G", "--output", "mass.z"],
     f"error: {MASS}: --input mass.G: block 'mass' (MassSpringDamper) has no port 'G' "
     f"(inputs: F; outputs: z, state)"),
    (["linearize", MASS, "--input", "pidd.u", "--output", "mass.z"],
     f"error: {MASS}: --input pidd.u: the diagram has no block 'pidd' (blocks: ref, pid, mass)"),
    (["linearize", MASS, "--input", "mass.F", "--output", "mass.z", "--at", "61"],
     f"error: {MASS}: --at 61 s is outside the run, [0, 60] s"),
    (["margins", MASS, "--at", "mass"], f"error: {MASS}: --at mass: expected BLOCK.PORT"),
    (["margins", FLAGSHIP, "--at", "satellite.state"],
     f"error: {FLAGSHIP}: --at satellite.state: the signal has width 4; margins need a scalar signal"),
    (["margins", MASS, "--at", "pid.u", "--plot", "bode.gif"],
     "error: output 'bode.gif': unsupported file type '.gif' (use .png, .pdf, .svg, .jpg, .jpeg)"),
])
def test_bad_input_is_one_line_exit_2(args, message):
    out = cli(*args)
    assert out.returncode == 2
    assert out.stderr.splitlines() == [message]
