"""The six PD/PID design-study diagrams (the book's chapters 8-10).

Two kinds of checks:

- the gains the diagrams compute from their ``parameters`` against an
  independent python-control computation: the design model's closed-loop
  poles with the diagram's PD gains are the designed ``wn``/``zeta`` poles,
  the integrator keeps the design model stable, and the arm has the book's
  printed gains;
- runs of ``runner run`` (a subprocess) read back with :func:`runner.read_log`:
  rise time and overshoot measured from the log against the design and
  against python-control's step response of the linearized plant in closed
  loop with the same controller, effort within the limit, and zero
  steady-state error with the book's parameter uncertainty (alpha = 0.2).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import runner
from runner.diagram.parameters import resolve_parameters

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"
STUDIES = ("arm", "pendulum", "satellite", "mass", "ballbeam", "vtol")
SLOW = {"satellite", "ballbeam", "vtol"}


def doc(study: str) -> dict:
    return json.loads((DIAGRAMS / f"{study}_pid.json").read_text())


def params(study: str) -> dict:
    return resolve_parameters(doc(study)["parameters"])


def block_params(study: str, block: str) -> dict:
    return doc(study)["blocks"][block]["params"]


def overshoot_for(zeta: float) -> float:
    """Percent overshoot of s^2 + 2 zeta wn s + wn^2 without zeros."""
    return 100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)) if zeta < 1 else 0.0


def second_order_poles(wn: float, zeta: float) -> np.ndarray:
    return np.sort_complex(np.roots([1, 2 * zeta * wn, wn**2]))


def closed_loop_poles(P, kp, kd, ki=0.0):
    """Poles of P under PD/PID ``kp + ki/s + kd s`` (whether the derivative acts on e or y does not move them)."""
    import control as ct

    s = ct.tf("s")
    C = kp + kd * s + (ki / s if ki else 0)
    return np.sort_complex(ct.poles(ct.feedback(P * C, 1)))


# -- gains ------------------------------------------------------------------------------


def test_arm_gains_are_the_books_printed_ones():
    p = params("arm")
    assert p["tr"] == 0.8 and p["zeta"] == 0.707
    assert p["kp"] == pytest.approx(0.1134, abs=5e-5)
    assert p["kd"] == pytest.approx(0.0483, abs=5e-5)


def design_models(study: str, p: dict) -> dict:
    """Loop name -> (design-model plant, kp, kd, ki, designed wn, designed zeta).

    Plants written from the physical constants as in the book's chapter 5
    (the inner loops replaced by their DC gain for the outer designs, except
    the satellite's, whose outer design model keeps the inner closed loop).
    """
    import control as ct

    s = ct.tf("s")
    if study == "arm":
        m, l, b = p["m"], p["l"], p["b"]
        P = (3 / (m * l**2)) / (s**2 + 3 * b / (m * l**2) * s)
        return _named([("theta", P, p["kp"], p["kd"], p["ki"], 2.2 / p["tr"], p["zeta"])])
    if study == "pendulum":
        m1, m2, l, g = p["m1"], p["m2"], p["l"], p["g"]
        P_in = (-2 / (m2 * l)) / (s**2 - 2 * (m1 + m2) * g / (m2 * l))
        k_dc = ct.dcgain(ct.feedback(P_in * p["kp_th"], 1 + p["kd_th"] / p["kp_th"] * s))
        P_out = g * k_dc / s**2
        return _named([("theta", P_in, p["kp_th"], p["kd_th"], 0.0, 2.2 / p["tr_th"], p["zeta_th"]),
                       ("z", P_out, p["kp_z"], p["kd_z"], p["ki_z"], 2.2 / p["tr_z"], p["zeta_z"])])
    if study == "satellite":
        Js, Jp, k, b = p["Js"], p["Jp"], p["k"], p["b"]
        P_in = 1 / ((Js + Jp) * s**2)
        # the inner PD loop closed on its design model (derivative on theta), DC gain kdc_th
        T_in = p["kdc_th"] * p["kp_th"] / ((Js + Jp) * s**2 + p["kd_th"] * s + p["kp_th"])
        P_out = T_in * (b / Jp * s + k / Jp) / (s**2 + b / Jp * s + k / Jp)
        return _named([("theta", P_in, p["kp_th"], p["kd_th"], 0.0, 2.2 / p["tr_th"], p["zeta_th"]),
                       ("phi", P_out, p["kp_phi"], p["kd_phi"], p["ki_phi"], 2.2 / p["tr_phi"], p["zeta_phi"])])
    if study == "mass":
        m, k, b = p["m"], p["k"], p["b"]
        P = (1 / m) / (s**2 + b / m * s + k / m)
        # full PID placement with the integrator pole at -wn, wn from HW D.8(b):
        # kP = m (wn^2 + 2 zeta wn^2) - k = F_max / e_max so that a 1 m step just saturates
        e_max = 1.0
        wn = np.sqrt((k + p["F_max"] / e_max) / (m * (1 + 2 * p["zeta"])))
        return _named([("z", P, p["kp"], p["kd"], p["ki"], wn, p["zeta"])])
    if study == "ballbeam":
        m1, m2, l, g = p["m1"], p["m2"], p["l"], p["g"]
        ze = l / 2
        P_in = (l / (m2 * l**2 / 3 + m1 * ze**2)) / s**2
        P_out = -g / s**2
        # inner loop: full PID placement (the integrator takes the uncertain equilibrium force)
        return _named([("theta", P_in, p["kp_th"], p["kd_th"], p["ki_th"], 2.2 / p["tr_th"], p["zeta_th"]),
                       ("z", P_out, p["kp_z"], p["kd_z"], p["ki_z"], 2.2 / p["tr_z"], p["zeta_z"])])
    if study == "vtol":
        M = p["mc"] + 2 * p["mr"]
        J = p["Jc"] + 2 * p["mr"] * p["d"] ** 2
        P_h = 1 / (M * s**2)
        P_th = 1 / (J * s**2)
        P_z = -p["g"] / (s**2 + p["mu"] / M * s)
        return _named([("h", P_h, p["kp_h"], p["kd_h"], p["ki_h"], 2.2 / p["tr_h"], p["zeta_h"]),
                       ("theta", P_th, p["kp_th"], p["kd_th"], 0.0, 2.2 / p["tr_th"], p["zeta_th"]),
                       ("z", P_z, p["kp_z"], p["kd_z"], p["ki_z"], 2.2 / (10 * p["tr_th"]), p["zeta_z"])])
    raise ValueError(study)


def _named(loops):
    return {name: rest for name, *rest in loops}


LOOPS = [("arm", "theta"), ("pendulum", "theta"), ("pendulum", "z"), ("satellite", "theta"),
         ("satellite", "phi"), ("mass", "z"), ("ballbeam", "theta"), ("ballbeam", "z"),
         ("vtol", "h"), ("vtol", "theta"), ("vtol", "z")]
LOOP_IDS = [f"{study}-{loop}" for study, loop in LOOPS]


def test_loop_table_covers_every_design():
    assert sorted(LOOPS) == sorted((s, name) for s in STUDIES for name in design_models(s, params(s)))


# loops whose PID places the whole characteristic polynomial (s^2 + 2 zeta wn s + wn^2)(s + p_i)
# (the book's ch. 10 alternative), with the integrator pole p_i = wn
FULL_PID = {("mass", "z"), ("ballbeam", "theta")}
PD_LOOPS = [sl for sl in LOOPS if sl not in FULL_PID]


@pytest.mark.parametrize("study, loop", PD_LOOPS, ids=[f"{s}-{n}" for s, n in PD_LOOPS])
def test_pd_gains_place_the_designed_poles(study, loop):
    """The designed pair is the slowest closed-loop pair; further poles (an inner closed loop) well to its left."""
    P, kp, kd, ki, wn, zeta = design_models(study, params(study))[loop]
    poles = closed_loop_poles(P, kp, kd)
    poles = poles[np.argsort(-poles.real, kind="stable")]
    designed = second_order_poles(wn, zeta)
    np.testing.assert_allclose(np.sort_complex(poles[:2]), designed, rtol=1e-9, atol=1e-12)
    assert np.all(poles[2:].real < 5 * designed.real.max())


@pytest.mark.parametrize("study, loop", sorted(FULL_PID), ids=[f"{s}-{n}" for s, n in sorted(FULL_PID)])
def test_pid_gains_place_the_designed_poles(study, loop):
    P, kp, kd, ki, wn, zeta = design_models(study, params(study))[loop]
    designed = np.sort_complex(np.append(second_order_poles(wn, zeta), -wn))
    np.testing.assert_allclose(closed_loop_poles(P, kp, kd, ki), designed, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("study, loop", LOOPS, ids=LOOP_IDS)
def test_integrator_keeps_the_design_model_stable(study, loop):
    P, kp, kd, ki, wn, zeta = design_models(study, params(study))[loop]
    poles = closed_loop_poles(P, kp, kd, ki)
    # an integrator of the wrong sign would put its pole in the right half plane
    assert np.all(poles.real < 0)
    assert len(poles) == len(P.poles()) + (1 if ki else 0)


def test_inner_loop_dc_gains():
    import control as ct

    p = params("pendulum")
    m1, m2, l, g = p["m1"], p["m2"], p["l"], p["g"]
    s = ct.tf("s")
    P_in = (-2 / (m2 * l)) / (s**2 - 2 * (m1 + m2) * g / (m2 * l))
    T_in = P_in * p["kp_th"] / (1 + P_in * (p["kp_th"] + p["kd_th"] * s))
    assert p["kdc_th"] == pytest.approx(ct.dcgain(T_in), rel=1e-12)
    for study in ("satellite", "ballbeam", "vtol"):
        assert params(study)["kdc_th"] == 1.0  # a double-integrator plant under PD


def test_pendulum_gains_use_the_stated_rod_length():
    """The book's printed kP_theta = -17.09, kD_theta = -1.5554 are for l = 0.5 m; l is 1 m."""
    p = params("pendulum")
    assert p["l"] == 1.0
    assert p["kp_th"] == pytest.approx(-(p["m1"] + p["m2"]) * p["g"] - p["m2"] * p["l"] * (2.2 / p["tr_th"]) ** 2 / 2)
    assert p["kp_th"] != pytest.approx(-17.09, abs=0.01)


def test_satellite_step_does_not_saturate_at_the_start():
    """HW C.8(g): tr_phi tuned so the 30 deg step's first torque kP_th (1 + kP_phi) phi_r stays below 5 N m."""
    p = params("satellite")
    first_torque = p["kp_th"] * (1 + p["kp_phi"]) * p["phi_step"]
    assert 0 < first_torque < p["tau_max"]


def test_mass_is_tuned_to_just_saturate_on_a_1_m_step():
    p = params("mass")
    assert p["kp"] * 2 * p["z_amplitude"] == pytest.approx(p["F_max"])


def test_vtol_mixing_inverts_total_force_and_torque():
    p = params("vtol")
    K = np.asarray(resolve_parameters({"d": p["d"], "K": block_params("vtol", "mixing")["K"]})["K"])
    F, tau = 14.0, 0.3
    fr, fl = K @ [F, tau]
    assert fr + fl == pytest.approx(F)
    assert p["d"] * (fr - fl) == pytest.approx(tau)


# -- runs -------------------------------------------------------------------------------


def runner_command() -> list[str]:
    """The console script installed beside this Python (the one a user runs), as a subprocess."""
    exe = Path(sys.executable).with_name("runner")
    assert exe.is_file(), f"no `runner` console script beside {sys.executable}: install the project (pip install -e .)"
    return [str(exe)]


def run(study: str, out: Path, *sets: str):
    cmd = runner_command() + ["run", str(DIAGRAMS / f"{study}_pid.json"), "-o", str(out), "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    log = runner.read_log(out)
    assert log.status == "ok"
    return log


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Each diagram run once nominal (alpha = 0) and once as shipped, on first use."""
    cache = {}

    def get(study: str, nominal: bool):
        key = (study, nominal or params(study)["alpha"] == 0)
        if key not in cache:
            out = tmp_path_factory.mktemp(study) / ("nominal.mcap" if nominal else "default.mcap")
            cache[key] = run(study, out, "alpha=0") if nominal else run(study, out)
        return cache[key]

    return get


def steps(t, ref, y):
    """Segments of a piecewise-constant reference: (slice, start value, target)."""
    edges = np.flatnonzero(np.abs(np.diff(ref)) > 1e-9) + 1
    bounds = np.concatenate([[0], edges, [len(t)]])
    return [(slice(a, b), float(y[a]), float(ref[a])) for a, b in zip(bounds[:-1], bounds[1:])]


def rise_and_overshoot(t, y, start, target):
    """10-90 % rise time and percent overshoot of y going from start to target."""
    z = (y - start) / (target - start)
    i10 = np.flatnonzero(z >= 0.1)[0]
    i90 = np.flatnonzero(z >= 0.9)[0]
    return t[i90] - t[i10], max(100 * (z.max() - 1), 0.0)


def signal(log, name):
    v = log[name]
    return v if v.ndim == 1 else v[:, 0]


def controller_tf(kp, ki, kd, sigma, with_integrator):
    """(C_r, C_y): u = C_r r - C_y y for the PID with derivative on y."""
    import control as ct

    s = ct.tf("s")
    Ci = ki / s if (ki and with_integrator) else 0 * s
    D = kd * s / (sigma * s + 1)
    return kp + Ci, kp + Ci + D


def linear_step_response(study: str, p: dict, t: np.ndarray, output: str):
    """Unit-step response of the linearized plant in closed loop with the diagram's controllers.

    The dirty derivatives are included. Integrators that only run while the
    measured rate is below a threshold stay still during a step, so they are
    left out for those loops; back-calculation-only integrators are kept.
    """
    import control as ct

    def integrating(block):
        return block_params(study, block).get("anti_windup", "back_calculation") == "back_calculation"

    def ss_block(A, B, C, inputs, outputs, name):
        return ct.ss(A, B, C, np.zeros((len(outputs), len(inputs))), inputs=inputs, outputs=outputs, name=name)

    def pid_block(name, r, y, u, kp, ki, kd, with_integrator, ff=False):
        Cr, Cy = controller_tf(kp, ki, kd, p["sigma"], with_integrator)
        if ff:
            Cr = Cr + 1
        return [ct.tf2ss(Cr, inputs=[r], outputs=[f"{name}_r"], name=f"{name}_Cr"),
                ct.tf2ss(Cy, inputs=[y], outputs=[f"{name}_y"], name=f"{name}_Cy"),
                ct.summing_junction(inputs=[f"{name}_r", f"-{name}_y"], output=u, name=name)]

    g = p.get("g", 9.8)
    if study == "arm":
        m, l, b = p["m"], p["l"], p["b"]
        plant = ss_block([[0, 1], [0, -3 * b / (m * l**2)]], [[0], [3 / (m * l**2)]], [[1, 0]],
                         ["u"], ["theta"], "plant")
        blocks = [plant, pid_block("pid", "r", "theta", "u", p["kp"], p["ki"], p["kd"], integrating("pid"))]
        inp = "r"
    elif study == "mass":
        m, k, b = p["m"], p["k"], p["b"]
        plant = ss_block([[0, 1], [-k / m, -b / m]], [[0], [1 / m]], [[1, 0]], ["u"], ["z"], "plant")
        blocks = [plant, pid_block("pid", "r", "z", "u", p["kp"], p["ki"], p["kd"], integrating("pid"))]
        inp = "r"
    elif study == "pendulum":
        m1, m2, l, b = p["m1"], p["m2"], p["l"], p["b"]
        A = [[0, 0, 1, 0], [0, 0, 0, 1], [0, -m1 * g / m2, -b / m2, 0],
             [0, 2 * (m1 + m2) * g / (m2 * l), 2 * b / (m2 * l), 0]]
        plant = ss_block(A, [[0], [0], [1 / m2], [-2 / (m2 * l)]], [[1, 0, 0, 0], [0, 1, 0, 0]],
                         ["F"], ["z", "theta"], "plant")
        blocks = [plant,
                  pid_block("pid_z", "r", "z", "theta_r", p["kp_z"], p["ki_z"], p["kd_z"], integrating("pid_z")),
                  pid_block("pid_th", "theta_r", "theta", "F", p["kp_th"], 0.0, p["kd_th"], False)]
        inp = "r"
    elif study == "satellite":
        Js, Jp, k, b = p["Js"], p["Jp"], p["k"], p["b"]
        A = [[0, 0, 1, 0], [0, 0, 0, 1], [-k / Js, k / Js, -b / Js, b / Js], [k / Jp, -k / Jp, b / Jp, -b / Jp]]
        plant = ss_block(A, [[0], [0], [1 / Js], [0]], [[1, 0, 0, 0], [0, 1, 0, 0]],
                         ["tau"], ["theta", "phi"], "plant")
        blocks = [plant,
                  pid_block("pid_phi", "r", "phi", "theta_r", p["kp_phi"], p["ki_phi"], p["kd_phi"],
                            integrating("pid_phi"), ff=True),
                  pid_block("pid_th", "theta_r", "theta", "tau", p["kp_th"], 0.0, p["kd_th"], False)]
        inp = "r"
    elif study == "ballbeam":
        m1, m2, l = p["m1"], p["m2"], p["l"]
        J = m2 * l**2 / 3 + m1 * (l / 2) ** 2
        # the measured-z feedforward cancels m1 g z exactly at nominal parameters
        A = [[0, 0, 1, 0], [0, 0, 0, 1], [0, -g, 0, 0], [0, 0, 0, 0]]
        plant = ss_block(A, [[0], [0], [0], [l / J]], [[1, 0, 0, 0], [0, 1, 0, 0]],
                         ["F"], ["z", "theta"], "plant")
        blocks = [plant,
                  pid_block("pid_z", "r", "z", "theta_r", p["kp_z"], p["ki_z"], p["kd_z"], integrating("pid_z")),
                  pid_block("pid_th", "theta_r", "theta", "F", p["kp_th"], p["ki_th"], p["kd_th"],
                            integrating("pid_th"))]
        inp = "r"
    elif study == "vtol" and output == "h":
        M = p["mc"] + 2 * p["mr"]
        plant = ss_block([[0, 1], [0, 0]], [[0], [1 / M]], [[1, 0]], ["F"], ["h"], "plant")
        blocks = [plant, pid_block("pid_h", "r", "h", "F", p["kp_h"], p["ki_h"], p["kd_h"], integrating("pid_h"))]
        inp = "r"
    elif study == "vtol":
        M = p["mc"] + 2 * p["mr"]
        J = p["Jc"] + 2 * p["mr"] * p["d"] ** 2
        A = [[0, 0, 1, 0], [0, 0, 0, 1], [0, -g, -p["mu"] / M, 0], [0, 0, 0, 0]]
        plant = ss_block(A, [[0], [0], [0], [1 / J]], [[1, 0, 0, 0], [0, 1, 0, 0]],
                         ["tau"], ["z", "theta"], "plant")
        blocks = [plant,
                  pid_block("pid_z", "r", "z", "theta_r", p["kp_z"], p["ki_z"], p["kd_z"], integrating("pid_z")),
                  pid_block("pid_th", "theta_r", "theta", "tau", p["kp_th"], 0.0, p["kd_th"], False)]
        inp = "r"
    else:
        raise ValueError(study)
    flat = [b for item in blocks for b in (item if isinstance(item, list) else [item])]
    loop = ct.interconnect(flat, inplist=[inp], outlist=[output])
    return ct.step_response(loop, t).outputs.reshape(-1)


# (study, response output, log reference, log output, segments to measure, designed tr)
RESPONSES = {
    "arm": ("theta", "ref.out", "arm.theta", [1], 0.8),
    # segment 0 (z_r = 0 until t_wave = 20 s) is the 10 deg balance test; then steps from rest
    "pendulum": ("z", "ref.out", "pendulum.z", [1, 2], 5.0),
    # "poles": the 10-90 % rise of the designed pair wn^2/(s^2 + 2 zeta wn s + wn^2)
    # (design_models): 2.2/wn is the rise only near zeta = 0.7; at 0.9 it is 2.88/wn (13.1 s at tr_phi = 10 s)
    "satellite": ("phi", "ref.out", "satellite.phi", [1], "poles"),
    # None: tr = 2.2/wn of the loop's full PID placement (design_models)
    "mass": ("z", "ref.out", "mass.z", [1, 2], None),
    # the 10-90 % rise of wn^2/(s^2 + 2 zeta wn s + wn^2), wn = 2.2/3 rad/s, zeta = 0.9 (3.91 s)
    "ballbeam": ("z", "ref.out", "ballbeam.z", [1, 2], 3.9),
    "vtol-h": ("h", "h_ref.out", "vtol.h", [0], 8.0),
    "vtol-z": ("z", "z_ref.out", "vtol.z", [1, 2, 3], 8.0),
}
DESIGN_ZETA = {"arm": 0.707, "pendulum": 0.707, "satellite": 0.9, "mass": 0.7, "ballbeam": 0.9,
               "vtol-h": 0.707, "vtol-z": 0.707}


def marks(key, reason=None):
    study = key.split("-")[0]
    m = [pytest.mark.slow] if study in SLOW else []
    if reason:
        m.append(pytest.mark.xfail(strict=True, reason=reason))
    return pytest.param(key, marks=m, id=key)


def measured(logs, key):
    study = key.split("-")[0]
    out, ref_name, y_name, segs, tr = RESPONSES[key]
    log = logs(study, True)
    t, ref, y = log.t, signal(log, ref_name), signal(log, y_name)
    result = []
    for i in segs:
        sl, start, target = steps(t, ref, y)[i]
        result.append(rise_and_overshoot(t[sl] - t[sl][0], y[sl], start, target))
    return result


ROUGH_TR: dict[str, str] = {}


def designed_rise(key):
    """RESPONSES' designed rise time of ``key``, with None and "poles" computed from design_models."""
    import control as ct

    out, tr = RESPONSES[key][0], RESPONSES[key][4]
    if not isinstance(tr, str) and tr is not None:
        return tr
    study = key.split("-")[0]
    wn, zeta = design_models(study, params(study))[out][4:6]
    if tr is None:
        return 2.2 / wn
    t = np.linspace(0, 20 / (zeta * wn), 20001)
    y = ct.step_response(ct.tf([wn**2], [1, 2 * zeta * wn, wn**2]), t).outputs.reshape(-1)
    return rise_and_overshoot(t, y, 0.0, 1.0)[0]


@pytest.mark.parametrize("key", [marks(k, ROUGH_TR.get(k.split("-")[0])) for k in RESPONSES])
def test_rise_time_within_20_percent_of_the_design(logs, key):
    tr = designed_rise(key)
    for rise, _ in measured(logs, key):
        assert rise == pytest.approx(tr, rel=0.2)


@pytest.mark.parametrize("key", [marks(k) for k in RESPONSES])
def test_overshoot_consistent_with_the_damping(logs, key):
    expected = overshoot_for(DESIGN_ZETA[key])
    for _, overshoot in measured(logs, key):
        assert abs(overshoot - expected) < 6.0


@pytest.mark.parametrize("key", [marks(k) for k in RESPONSES])
def test_run_matches_the_linearized_closed_loop(logs, key):
    """The nonlinear run's rise time and overshoot agree with python-control's linear model."""
    study = key.split("-")[0]
    out = RESPONSES[key][0]
    t = np.arange(0, 60, 0.01)
    y = linear_step_response(study, params(study), t, out)
    rise_lin, over_lin = rise_and_overshoot(t, y, 0.0, float(y[-1]))
    for rise, overshoot in measured(logs, key):
        assert rise == pytest.approx(float(rise_lin), rel=0.1)
        # a threshold-gated integrator still runs while the rate is small at
        # the start and the end of a step, which the linear PD model leaves out
        assert abs(overshoot - float(over_lin)) < 6.0


# (study, effort signal, lower, upper, saturation allowed until t [s])
EFFORTS = {
    "arm": ("pid.u", -1.0, 1.0, None),
    # HW B.8(e): the 10 deg start saturates |F| <= 5 N for the first samples only
    # (about 0.15 s with the stiff tr_theta = 0.25 s inner loop, under alpha = 0.2 too)
    "pendulum": ("pid_th.u", -5.0, 5.0, 0.2),
    "satellite": ("pid_th.u", -5.0, 5.0, None),
    "mass": ("pid.u", -2.0, 2.0, None),
    "ballbeam": ("pid_th.u", -15.0, 15.0, None),
    # the rotor demands before the 0..10 N saturation
    "vtol": ("mixing.out", 0.0, 10.0, None),
}


@pytest.mark.parametrize("study", [pytest.param(s, marks=[pytest.mark.slow] if s in SLOW else []) for s in STUDIES])
@pytest.mark.parametrize("nominal", [True, False], ids=["nominal", "alpha"])
def test_effort_within_its_limit(logs, study, nominal):
    name, lower, upper, until = EFFORTS[study]
    log = logs(study, nominal)
    u = log[name].reshape(len(log.t), -1)
    inside = np.all((u > lower) & (u < upper), axis=1)
    late = log.t > (until if until is not None else -1.0)
    assert np.all(inside[late])


# (reference, output) of each response with a step to settle
FINAL = {
    "arm": [("ref.out", "arm.theta")],
    "pendulum": [("ref.out", "pendulum.z")],
    "satellite": [("ref.out", "satellite.phi")],
    "mass": [("ref.out", "mass.z")],
    "ballbeam": [("ref.out", "ballbeam.z")],
    "vtol": [("h_ref.out", "vtol.h"), ("z_ref.out", "vtol.z")],
}


@pytest.mark.parametrize("study", [pytest.param(s, marks=[pytest.mark.slow] if s in SLOW else []) for s in STUDIES])
def test_zero_steady_state_error_with_uncertain_parameters(logs, study):
    """As shipped (alpha = 0.2): every step settles onto its reference."""
    log = logs(study, False)
    for ref_name, y_name in FINAL[study]:
        t, ref, y = log.t, signal(log, ref_name), signal(log, y_name)
        for sl, start, target in steps(t, ref, y):
            if start == target or t[sl][-1] - t[sl][0] < 1.0:
                continue  # the arm's still reference before its step; a wave's edge at t_final
            assert abs(target - y[sl][-1]) < 0.02 * abs(target - start)
        assert np.all(np.isfinite(y))


def test_every_study_ships_with_the_books_uncertainty():
    for study in STUDIES:
        assert params(study)["alpha"] == 0.2


# -- robustness ---------------------------------------------------------------------------

ROBUST_BATCH = 20
# tracking tolerance: at the end of every settled step |y - r| < 2 % of the step size
ROBUST_TOLERANCE = 0.02
ROBUST_XFAIL = {
}
ROBUST_SLOW = SLOW | {"pendulum"}


def ballbeam_feasible(v: dict, p: dict) -> np.ndarray:
    """Rows whose equilibrium force m1 g z/l + m2 g/2 at the highest reference is within F_max."""
    z_top = p["ze"] + p["z_amplitude"]
    return v["m1"] * v["g"] * z_top / v["l"] + v["m2"] * v["g"] / 2 < p["F_max"]


# study -> rows that can physically hold every reference (the others need only stay finite)
FEASIBLE = {"ballbeam": ballbeam_feasible}


@pytest.mark.parametrize("study", [
    pytest.param(s, marks=([pytest.mark.slow] if s in ROBUST_SLOW else [])
                 + ([pytest.mark.xfail(strict=True, reason=ROBUST_XFAIL[s])] if s in ROBUST_XFAIL else []))
    for s in STUDIES])
def test_twenty_uncertain_draws_stay_stable_and_track(study):
    """20 independent alpha = 0.2 draws (batch rows) in one run: finite, effort within its limit, every step settles."""
    from runner.diagram.load import load
    from runner.simulation import simulate

    diagram = load(DIAGRAMS / f"{study}_pid.json", overrides={"alpha": 0.2})
    effort, lower, upper, until = EFFORTS[study]
    ports = sorted({tuple(n.split(".")) for pair in FINAL[study] for n in pair} | {tuple(effort.split("."))})
    result = simulate(diagram, record=ports, batch=ROBUST_BATCH)
    assert result.status == "ok", result.error
    rows = np.ones(ROBUST_BATCH, dtype=bool)
    if study in FEASIBLE:
        plant = diagram.blocks[study]
        rows = FEASIBLE[study](plant.values, params(study))
        assert rows.sum() >= ROBUST_BATCH - 1  # seed 0: one draw needs 15.06 N at z = 0.4 m
    t = result.t
    u = result.signals[tuple(effort.split("."))].reshape(len(t), ROBUST_BATCH, -1)
    late = t > (until if until is not None else -1.0)
    assert np.all((u[late] >= lower) & (u[late] <= upper))
    for ref_name, y_name in FINAL[study]:
        ref = result.signals[tuple(ref_name.split("."))][:, 0, 0]
        y = result.signals[tuple(y_name.split("."))][:, :, 0]
        assert np.all(np.isfinite(y))
        for sl, start, target in steps(t, ref, y[:, 0]):
            start = float(ref[sl][0] if sl.start == 0 else ref[sl.start - 1])
            if start == target or t[sl][-1] - t[sl][0] < 1.0:
                continue
            assert np.all(np.abs(target - y[sl][-1, rows]) < ROBUST_TOLERANCE * abs(target - start))
