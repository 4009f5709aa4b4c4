"""Margins of loops opened in the design-study diagrams, against python-control on loops rebuilt
independently (tests/analysis/loops.py: the book's plant equations, the controllers from the
diagram's tuning values, Tustin and ZOH as the engine runs them)."""

from __future__ import annotations

from pathlib import Path

import control as ct
import numpy as np
import pytest

import runner
from runner.analysis.linearize import loop_transfer
from runner.analysis.margins import margins, response
from runner.diagram.load import load
from runner.errors import InputError
from tests.analysis import loops

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"
THETA0 = 0.6
# the arm held at theta0 from t = 0: reference and measurement memory at theta0, gravity balanced
ARM_AT_THETA0 = {("arm", "x0"): [THETA0, 0.0], ("ref", "amplitude"): THETA0, ("ref", "t_step"): 0.0,
                 ("pid", "y0"): THETA0}

CASES = [
    # id, diagram, --set, --set-block, loop opened at, time, independent L
    ("mass_pid", "mass_pid", {"alpha": 0}, {("ref", "amplitude"): 0.0}, "pid.u", 0.0, loops.mass_pid),
    ("mass_pid_plant_input", "mass_pid", {"alpha": 0}, {("ref", "amplitude"): 0.0}, "mass.F", 0.0, loops.mass_pid),
    ("arm_pid_theta0", "arm_pid", {"alpha": 0}, ARM_AT_THETA0, "arm.tau", 0.0, loops.arm_pid_at(THETA0)),
    ("arm_loopshape", "arm_loopshape", {"alpha": 0, "noise_std": 0}, {}, "tau.out", 0.0, loops.arm_loopshape),
    ("satellite_loopshape_tau", "satellite_loopshape", {}, {}, "tau.out", 0.0, loops.satellite_loopshape_tau),
    ("satellite_loopshape_outer", "satellite_loopshape", {}, {}, "theta_r.out", 0.0,
     loops.satellite_loopshape_outer),
]


def reference_margins(L, returnall=False):
    """python-control's margins of ``L`` from its response on a dense grid up to the Nyquist frequency."""
    omega = np.geomspace(1e-4, np.pi / loops.TS, 20001)[:-1]
    return ct.stability_margins(ct.frd(L, omega), returnall=returnall)


def _load(name, overrides, block_overrides):
    return load(DIAGRAMS / f"{name}.json", overrides=overrides, block_overrides=block_overrides)


@pytest.mark.parametrize("name, overrides, block_overrides, at, time, build", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_margins_match_python_control(name, overrides, block_overrides, at, time, build):
    diagram = _load(name, overrides, block_overrides)
    expected = build(diagram)
    gm, pm, _, w_pc, w_gc, _ = reference_margins(expected)
    L = loop_transfer(_load(name, overrides, block_overrides), at, time)
    got = margins(L)
    assert got.gain_margin_db == pytest.approx(20 * np.log10(gm), rel=1e-3)
    assert got.phase_margin_deg == pytest.approx(pm, rel=1e-3)
    assert w_pc == pytest.approx(min(got.phase_crossover_rad_s, key=lambda w: abs(w - w_pc)), rel=1e-3)
    assert w_gc == pytest.approx(min(got.gain_crossover_rad_s, key=lambda w: abs(w - w_gc)), rel=1e-3)
    omega = np.array([0.05, 0.5, 2.0, 20.0, 200.0])
    np.testing.assert_allclose(response(L, omega), response(expected, omega), rtol=1e-5)


def test_every_crossing_is_reported():
    """The satellite's torque loop crosses -180 deg several times (the panel's resonance, the lag); the
    smallest margin in |dB| is the one reported, as python-control's stability_margins chooses."""
    diagram = _load("satellite_loopshape", {}, {})
    gms, _, _, w_pcs, w_gcs, _ = reference_margins(loops.satellite_loopshape_tau(diagram), returnall=True)
    got = margins(loop_transfer(diagram, "tau.out"))
    below_nyquist = [w for w in got.phase_crossover_rad_s if w < np.pi / loops.TS * 0.999]
    np.testing.assert_allclose(below_nyquist, w_pcs, rtol=1e-3)
    np.testing.assert_allclose(got.gain_margins_db[:len(w_pcs)], 20 * np.log10(gms), rtol=1e-3)
    np.testing.assert_allclose(got.gain_crossover_rad_s, w_gcs, rtol=1e-3)
    assert got.gain_margin_db == min(got.gain_margins_db, key=abs)


def test_python_api_margins():
    """runner.margins loads the diagram itself and gives the same numbers as the pieces."""
    args = ("mass_pid", {"alpha": 0}, {("ref", "amplitude"): 0.0})
    got = runner.margins(DIAGRAMS / "mass_pid.json", at="pid.u", set={"alpha": 0},
                         set_block={"ref.amplitude": 0.0})
    gm, pm, *_ = reference_margins(loops.mass_pid(_load(*args)))
    assert got.gain_margin_db == pytest.approx(20 * np.log10(gm), rel=1e-3)
    assert got.phase_margin_deg == pytest.approx(pm, rel=1e-3)


def test_margins_need_a_scalar_signal():
    diagram = _load("satellite_loopshape", {}, {})
    with pytest.raises(InputError, match=r"satellite_loopshape.json: --at satellite.state: the signal has "
                                         r"width 4; margins need a scalar signal$"):
        loop_transfer(diagram, "satellite.state")
