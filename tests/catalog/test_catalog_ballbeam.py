"""The design-study catalog for study E, the ball on a beam (HW E.11-E.18).

Every diagram ``diagrams/ballbeam_<design>.json`` feeds the equilibrium force
``F_e = m1 g z/l + m2 g/2`` forward from the measured ball position, and is
checked against numbers computed here, independently of the code under test:

1. gains: the model the feedback designs use is rebuilt as the numerical
   Jacobian, at ze = l/2, of the equations of motion of design-studies.md with
   that feedforward in the loop (it cancels the m1 g z coupling, leaving
   A = [[0,0,1,0],[0,0,0,1],[0,-g,0,0],[0,0,0,0]], B = [0;0;0;l/J]);
   ``control.place`` on it, with the diagrams' tuning values, gives the state
   feedback, observer and disturbance-observer gains the diagrams computed;
   the loopshaping compensators are rebuilt with python-control by the book's
   steps (phases from ``evalfr`` here, not from ``margin``);
2. behaviour: rise time within 20 % of tr_z and 10 % of the linear closed
   loop's, overshoot as the linear closed loop's, |F| <= 15 N, zero
   steady-state error with the integrators and the disturbance observer, the
   observation error decaying, the plain observer's steady error under the
   0.5 N disturbance equal to -(A - L C)^-1 B d, and the disturbance estimate
   equal to d plus the feedforward's parameter error of each drawn plant;
3. robustness: 20 plants drawn with alpha = 0.2 per diagram;
4. loopshaping: PM, GM, crossover and the E.18 bands of the diagram's own Cin
   and Cout, and stability of the whole loop on the 4-state model.

alpha = 0.2 admits plants that the 15 N limit cannot hold near the beam's end:
the force to hold the ball at z = 0.4 m is m1 g z/l + m2 g/2 with the drawn
constants, up to 15.9 N at the worst corner and 15.06 N for row 12 of the
diagrams' seed. The book's disturbances (+1 N in E.12, +0.5 N in E.13/E.14,
0.5 N in the E.18 scenario) push the beam up, so every drawn plant stays
within reach (checked below); without them row 12 cannot track 0.4 m.
"""

from __future__ import annotations

import json
import math
import zlib
from pathlib import Path

import numpy as np
import pytest

from runner.diagram.load import load
from runner.diagram.parameters import resolve_parameters
from tests.blockharness import prepare
from tests.blockharness import simulate as drive
from tests.catalog_support import at, cascade_loop, pair, run_cache, same_tf, sig, to_control

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"
DESIGNS = ("statefeedback", "observer", "dist_observer", "loopshape")

# design-studies.md, section E, written out again on purpose.
M1, M2, L_BEAM, G = 0.35, 2.0, 0.5, 9.8
F_MAX = 15.0
ZE = L_BEAM / 2
J = M2 * L_BEAM**2 / 3 + M1 * ZE**2
TS = 0.01
NOISE_STD = 0.001
ALPHA = 0.2
BATCH = 20
D_IN = {"statefeedback": 1.0, "observer": 0.5, "dist_observer": 0.5, "loopshape": 0.5}  # E.12, E.13, E.14; E.18

# The diagrams' tuning values (the design choices, documented in their descriptions).
TR_TH, ZETA_TH, TR_Z, ZETA_Z, P_I = 0.3, 0.707, 2.0, 0.707, -3.0
OBS_FACTOR, P_D = 5.0, -5.0
# The book's square wave 0.25 +- 0.15 m at 0.01 Hz, its first rising edge at 10 s; the ball starts at 0.1 m.
Z_AMP, Z_FREQ, Z_DELAY = 0.15, 0.01, 10.0
Z_LOW, Z_HIGH = ZE - Z_AMP, ZE + Z_AMP
T_UP, T_DOWN, T_END = 10.0, 60.0, 110.0
SEGMENT_ENDS = (T_DOWN - TS, T_END - TS)


def path(design: str) -> Path:
    return DIAGRAMS / f"ballbeam_{design}.json"


def doc(design: str) -> dict:
    return json.loads(path(design).read_text(encoding="utf-8"))


def params(design: str) -> dict:
    return resolve_parameters(doc(design)["parameters"])


# -- the model, from the equations of motion with the feedforward ---------------------------------


def f_e(z, m1=M1, m2=M2, l=L_BEAM):
    """The equilibrium force at ball position z (design-studies.md E)."""
    return m1 * G * z / l + m2 * G / 2


def ballbeam_rhs(x, F, m1=M1, m2=M2, l=L_BEAM):
    z, th, zd, thd = x
    zdd = z * thd**2 - G * math.sin(th)
    thdd = (F * l * math.cos(th) - 2 * m1 * z * zd * thd - m1 * G * z * math.cos(th)
            - m2 * G * l / 2 * math.cos(th)) / (m2 * l**2 / 3 + m1 * z**2)
    return np.array([zd, thd, zdd, thdd])


def jacobian():
    """(A, B) of x~ = x - (ze, 0, 0, 0) under F = f_e(z) + F~: central differences at the equilibrium."""
    h = 1e-6
    xe = np.array([ZE, 0.0, 0.0, 0.0])

    def f(dx, u):
        x = xe + dx
        return ballbeam_rhs(x, f_e(x[0]) + u)

    A = np.column_stack([(f(h * e, 0.0) - f(-h * e, 0.0)) / (2 * h) for e in np.eye(4)])
    B = (f(np.zeros(4), h) - f(np.zeros(4), -h)) / (2 * h)
    return A, B.reshape(4, 1)


def model():
    """The design model in closed form (equal to :func:`jacobian`, checked below): the gains come from
    ``place`` on it, whose multi-output solution depends on exact zeros."""
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, -G, 0, 0], [0, 0, 0, 0]], dtype=float)
    return A, np.array([[0.0], [0.0], [0.0], [L_BEAM / J]])


CM = np.eye(4)[:2]
CR = np.eye(4)[:1]


def augmented():
    A, B = model()
    return np.block([[A, np.zeros((4, 1))], [-CR, np.zeros((1, 1))]]), np.vstack([B, [[0.0]]])


def controller_poles() -> np.ndarray:
    return np.concatenate([pair(2.2 / TR_TH, ZETA_TH), pair(2.2 / TR_Z, ZETA_Z), [P_I]])


def controller_gains():
    import control as ct

    A1, B1 = augmented()
    K1 = np.asarray(ct.place(A1, B1, controller_poles()))
    return K1[:, :4], K1[0, 4]


def observer_poles() -> np.ndarray:
    """The book's ``roots(des_obsv_char_poly)``. The observer has two outputs, so place() has freedom left and,
    for this decoupled model, lands on different gains for pole values a rounding apart (``pair`` gives
    |L| ~ 200, the roots |L| ~ 700, both placing the same poles): the test takes the poles the book's way."""
    wz, wth = OBS_FACTOR * 2.2 / TR_Z, OBS_FACTOR * 2.2 / TR_TH
    return np.concatenate([np.roots([1, 2 * ZETA_Z * wz, wz**2]), np.roots([1, 2 * ZETA_TH * wth, wth**2])])


def observer_gain() -> np.ndarray:
    import control as ct

    A, _ = model()
    return np.asarray(ct.place(A.T, CM.T, observer_poles())).T


def dist_observer_gains():
    import control as ct

    A, B = model()
    A2 = np.block([[A, B], [np.zeros((1, 5))]])
    C2 = np.hstack([CM, np.zeros((2, 1))])
    L2 = np.asarray(ct.place(A2.T, C2.T, np.concatenate([observer_poles(), [P_D]]))).T
    return L2[:4], L2[4:], A2, C2


def rise_and_overshoot(t, y, y0, y1):
    z = (y - y0) / (y1 - y0)
    return t[np.argmax(z >= 0.9)] - t[np.argmax(z >= 0.1)], 100 * max(z.max() - 1, 0.0)


def linear_step():
    """Rise time and overshoot of z/z_r for the designed closed loop (r entering through the integrator)."""
    import control as ct

    A1, B1 = augmented()
    K, ki = controller_gains()
    cl = ct.ss(A1 - B1 @ np.hstack([K, [[ki]]]), np.eye(5)[:, 4:], np.eye(5)[:1], 0)
    t = np.arange(0, 25, 0.001)
    y = np.asarray(ct.step_response(cl, t).outputs).reshape(-1)
    return rise_and_overshoot(t, y, 0.0, float(y[-1]))


def uncertain_draws() -> np.ndarray:
    """(m1, m2, l) per row by the documented rule: SeedSequence([seed, crc32(block id)]), one uniform draw
    per constant, p (1 + alpha (2 U - 1))."""
    rng = np.random.default_rng(np.random.SeedSequence([0, zlib.crc32(b"ballbeam")]))
    return np.array([M1, M2, L_BEAM]) * (1 + ALPHA * (2 * rng.random((BATCH, 3)) - 1))


# -- runs, on first use ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs():
    return run_cache(path)


def robust(runs, design):
    return runs(design, BATCH, alpha=ALPHA)


def estimation_error(run, row: int = 0) -> np.ndarray:
    return run.signals[("ballbeam", "state")][:, row] - run.signals[("obs", "xhat")][:, row]


# -- the catalog entries load, log what they must and declare their responses -------------------


@pytest.mark.parametrize("design", DESIGNS)
def test_diagram_loads_and_logs(design):
    diagram = load(path(design))
    assert diagram.name == f"ballbeam_{design}"
    assert diagram.Ts == TS
    assert diagram.n_steps == round(T_END / TS)
    for port in [("ballbeam", "state"), ("ballbeam", "z"), ("ballbeam", "theta"), ("ref", "out"), ("F_e", "out")]:
        assert port in diagram.log
    if design in ("observer", "dist_observer"):
        assert ("obs", "xhat") in diagram.log and ("err", "out") in diagram.log
    if design == "dist_observer":
        assert ("obs", "dhat") in diagram.log


@pytest.mark.parametrize("design", DESIGNS)
def test_responses_declared(design):
    resp = doc(design)["responses"][0]
    assert (resp["name"], resp["reference"], resp["output"], resp["limit"]) == ("z", "ref", "ballbeam.z", F_MAX)
    diagram = load(path(design))
    assert tuple(diagram.responses[0].effort) in diagram.log
    if design == "loopshape":
        assert "tr" not in resp  # a frequency-domain design: no designed rise time
    else:
        assert resp["tr"] == TR_Z


@pytest.mark.parametrize("design, alpha", [
    ("statefeedback", ALPHA), ("observer", 0.0), ("dist_observer", ALPHA), ("loopshape", 0.0),
])
def test_scenario(design, alpha):
    """The book's constants and scenario (HW E.13 uses exact parameters, E.14 adds noise)."""
    p = params(design)
    assert (p["m1"], p["m2"], p["l"], p["g"], p["F_max"]) == (M1, M2, L_BEAM, G, F_MAX)
    assert p["ze"] == ZE and p["alpha"] == alpha
    blocks = load(path(design)).blocks
    plant = blocks["ballbeam"].p
    for name, value in (("m1", M1), ("m2", M2), ("l", L_BEAM), ("g", G), ("alpha", alpha)):
        assert plant[name] == value
    np.testing.assert_allclose(plant["x0"], [Z_LOW, 0, 0, 0])
    ref = blocks["ref"].p
    assert (ref["amplitude"], ref["offset"], ref["frequency"], ref["delay"]) == (Z_AMP, ZE, Z_FREQ, Z_DELAY)
    assert blocks["d"].p["shape"] == "constant" and blocks["d"].p["amplitude"] == D_IN[design]
    if design == "dist_observer":
        assert blocks["noise"].p["std"] == NOISE_STD and blocks["noise"].out_width["out"] == 2
    else:
        assert "noise" not in blocks


@pytest.mark.parametrize("design", DESIGNS)
def test_feedforward_is_the_equilibrium_force(design):
    ff = prepare(load(path(design)).blocks["F_e"], {"in": 1}, 3)
    z = np.array([[0.1], [0.25], [0.4]])
    out = drive(ff, lambda k, t: [z], 1, batch=3)
    np.testing.assert_allclose(np.asarray(out[0]).reshape(-1), f_e(z.ravel()), rtol=1e-12)


def test_every_drawn_plant_can_hold_the_ball_with_the_disturbance():
    """The force to hold the ball at 0.4 m, less the book's disturbance, is below 15 N for every draw of the
    diagrams' seed; without the disturbance row 12 would need 15.06 N."""
    m1, m2, l = uncertain_draws().T
    needed = f_e(Z_HIGH, m1, m2, l)
    assert needed.max() == pytest.approx(15.06, abs=0.01) and int(np.argmax(needed)) == 12
    for d in set(D_IN.values()):
        assert (needed - d).max() < F_MAX
    assert f_e(Z_HIGH, M1 * 1.2, M2 * 1.2, L_BEAM * 0.8) > F_MAX  # the worst corner of alpha = 0.2


# -- 1. gains -----------------------------------------------------------------------------------


def test_model_is_the_linearization_with_the_feedforward():
    A, B = model()
    A_j, B_j = jacobian()
    np.testing.assert_allclose(A_j, A, atol=1e-6)
    np.testing.assert_allclose(B_j, B, rtol=1e-6, atol=1e-9)
    for design in ("statefeedback", "observer", "dist_observer"):
        p = params(design)
        np.testing.assert_allclose(p["A"], A, rtol=1e-12, atol=0)
        np.testing.assert_allclose(p["B"], B, rtol=1e-12, atol=0)
        np.testing.assert_allclose(p["x_e"], [ZE, 0, 0, 0])


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_state_feedback_gains(design):
    K, ki = controller_gains()
    p = params(design)
    assert (p["tr_th"], p["zeta_th"], p["tr_z"], p["zeta_z"], p["p_I"]) == (TR_TH, ZETA_TH, TR_Z, ZETA_Z, P_I)
    sf = load(path(design)).blocks["sf"].p
    np.testing.assert_allclose(sf["K"], K, rtol=1e-9)
    assert np.asarray(sf["ki"]).item() == pytest.approx(ki, rel=1e-9)
    assert sf["integrator"] and sf["feedforward"] and np.ravel(sf["limit"]).tolist() == [F_MAX]
    np.testing.assert_allclose(sf["x_e"], [ZE, 0, 0, 0])
    A1, B1 = augmented()
    got = np.linalg.eigvals(A1 - B1 @ np.hstack([sf["K"], np.atleast_2d(sf["ki"])]))
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(controller_poles()), atol=1e-8)
    assert p["controllable"]


def test_observer_gain():
    L = observer_gain()
    obs = load(path("observer")).blocks["obs"].p
    A, _ = model()
    np.testing.assert_allclose(obs["L"], L, rtol=1e-9)
    np.testing.assert_allclose(obs["C"], CM)
    np.testing.assert_allclose(obs["x_e"], [ZE, 0, 0, 0])
    np.testing.assert_allclose(obs["x0"], [Z_LOW, 0, 0, 0])
    got = np.linalg.eigvals(A - obs["L"] @ CM)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(observer_poles()), atol=1e-8)
    assert obs["substeps"] == 10 and obs["method"] == "euler"
    assert params("observer")["observable"]


def test_disturbance_observer_gains():
    L, Ld, A2, C2 = dist_observer_gains()
    obs = load(path("dist_observer")).blocks["obs"].p
    np.testing.assert_allclose(obs["L"], L, rtol=1e-9)
    np.testing.assert_allclose(obs["Ld"], Ld, rtol=1e-9)
    got = np.linalg.eigvals(A2 - np.vstack([obs["L"], obs["Ld"]]) @ C2)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(np.concatenate([observer_poles(), [P_D]])),
                               atol=1e-8)
    assert params("dist_observer")["observable2"]


def book_loopshape():
    """HW E.18 by the book's steps, built here with python-control: (Pin, Pout, Cin, Cout, F)."""
    import control as ct

    s = ct.tf("s")

    def lead(w, phi):
        M = (1 + math.sin(phi)) / (1 - math.sin(phi))
        return (s / (w / math.sqrt(M)) + 1) / (s / (w * math.sqrt(M)) + 1)

    def phase(G, w):
        return float(np.angle(ct.evalfr(G, 1j * w)))

    Pin = (L_BEAM / J) / s**2
    Pout = -G / s**2
    # inner: lag (s + 3)/(s + 0.5), then the lead that brings the phase at 25 rad/s to -120 deg
    lag = (s + 3) / (s + 0.5)
    phi_in = math.radians(60) - (math.pi + phase(Pin * lag, 25.0))
    Cin = lag * lead(25.0, phi_in)
    Cin = Cin / abs(ct.evalfr(Pin * Cin, 25j))
    # outer: PI zero at wc/10, the lead for PM 60 at 2 rad/s, a negative gain (Pout is negative)
    P = Pout * ct.feedback(Pin * Cin, 1)
    PI = (s + 0.2) / s
    phi_out = math.radians(60) - (math.pi + phase(-P * PI, 2.0))
    Cout = PI * lead(2.0, phi_out)
    Cout = -Cout / abs(ct.evalfr(P * Cout, 2j))
    return Pin, Pout, Cin, Cout, 0.5 / (s + 0.5)


def test_loopshape_compensators():
    import control as ct

    Pin, Pout, Cin, Cout, F = book_loopshape()
    p = params("loopshape")
    for name, want in (("Pin", Pin), ("Pout", Pout), ("Cin", Cin), ("Cout", Cout), ("Fpre", F)):
        same_tf(p[name], want, rtol=1e-7)
    assert p["k_out"] < 0 < p["k_in"]
    blocks = load(path("loopshape")).blocks
    for name, want in (("Cin", Cin), ("Cout", Cout), ("F", F)):
        same_tf(ct.tf(blocks[name].p["num"], blocks[name].p["den"]), want, rtol=1e-7)


# -- 2. behaviour -------------------------------------------------------------------------------


def nominal(runs, design):
    """The design's behaviour on the first step: nominal parameters, no disturbance, no noise."""
    over = {"alpha": 0.0, "d_in": 0.0}
    if design == "dist_observer":
        over["noise_std"] = 0.0
    return runs(design, t_final=T_DOWN, **over)


def step_up(run, row: int = 0):
    a, b = at(run, T_UP), at(run, T_DOWN)
    z = sig(run, "ballbeam.z", row)
    return run.t[a:b] - T_UP, z[a:b], z[a - 1]


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_rise_time_and_overshoot(runs, design):
    """On the 0.3 m step: rise within 20 % of tr_z and within 10 % of the linear closed loop's, overshoot
    within 1.5 points of the linear closed loop's (about the pair's 4.3 % for zeta = 0.707)."""
    t, z, z0 = step_up(nominal(runs, design))
    rise, overshoot = rise_and_overshoot(t, z, z0, Z_HIGH)
    rise_lin, os_lin = linear_step()
    assert abs(rise - TR_Z) <= 0.2 * TR_Z
    assert rise == pytest.approx(rise_lin, rel=0.1)
    assert abs(overshoot - os_lin) < 1.5


@pytest.mark.parametrize("design", DESIGNS)
def test_force_within_limit(runs, design):
    run = runs(design)
    effort = "F_sat.out" if design == "loopshape" else "sf.u"
    F = sig(run, effort)
    assert np.all(np.abs(F) <= F_MAX)
    assert np.abs(F).max() < 0.98 * F_MAX  # never saturating on the book's square wave


@pytest.mark.parametrize("design, window, tol", [
    ("statefeedback", 1, 1e-4),  # alpha = 0.2 and the 1 N disturbance: the integrator removes them
    ("dist_observer", 200, 1e-3),  # alpha = 0.2, 0.5 N, noise 0.001: the mean over the last 2 s
    ("loopshape", 1, 1e-4),  # Cout's integrator rejects the 0.5 N disturbance
])
def test_zero_steady_state_error(runs, design, window, tol):
    run = runs(design)
    for t_end in SEGMENT_ENDS:
        k = at(run, t_end) + 1
        err = sig(run, "ref.out")[k - window:k] - sig(run, "ballbeam.z")[k - window:k]
        assert abs(err.mean()) < tol


def test_observation_error_decays(runs):
    """From an estimate 0.1 m off (xhat0 overridden) the plain observer's error decays before the first
    step, and again at rest after it."""
    run = runs("observer", t_final=T_DOWN, alpha=0.0, d_in=0.0, xhat0=[Z_LOW + 0.1, 0, 0, 0])
    e = estimation_error(run)
    assert abs(e[0, 0]) > 0.05
    assert np.abs(e[at(run, T_UP - 1.0):at(run, T_UP)]).max() < 1e-4
    assert np.abs(e[at(run, T_DOWN - TS)]).max() < 1e-6


def steady_observation_error(d: float) -> np.ndarray:
    """x - xhat at rest under the input disturbance d: (A - L C) e + B d = 0."""
    A, B = model()
    return -np.linalg.solve(A - observer_gain() @ CM, B[:, 0] * d)


def test_plain_observer_leaves_a_steady_error(runs):
    """HW E.13(e): the 0.5 N disturbance gives a steady observation error and the same error in z, though
    there is an integrator (it drives zhat, not z, to z_r)."""
    run = runs("observer")
    e_ss = steady_observation_error(D_IN["observer"])
    assert abs(e_ss[0]) > 0.01  # about 2 cm
    for t_end in SEGMENT_ENDS:
        k = at(run, t_end)
        np.testing.assert_allclose(estimation_error(run)[k], e_ss, rtol=1e-4, atol=1e-8)
        assert abs(sig(run, "obs.xhat")[k] - sig(run, "ref.out")[k]) < 1e-6
        assert sig(run, "ballbeam.z")[k] - sig(run, "ref.out")[k] == pytest.approx(e_ss[0], rel=1e-4)


def test_dist_observer_estimates_the_disturbance(runs):
    """HW E.14: without noise and uncertainty dhat -> d exactly and the errors vanish."""
    run = runs("dist_observer", alpha=0.0, noise_std=0.0)
    for t_end in SEGMENT_ENDS:
        k = at(run, t_end)
        assert sig(run, "obs.dhat")[k] == pytest.approx(D_IN["dist_observer"], rel=1e-6)
        assert np.abs(estimation_error(run)[k]).max() < 1e-6
        assert abs(sig(run, "ref.out")[k] - sig(run, "ballbeam.z")[k]) < 1e-6


def dhat_expected(z_r: float, d: float) -> np.ndarray:
    """dhat at rest at z_r for each drawn plant: the controller feeds f_e with the nominal constants, the
    plant needs f_e with its own, so F~ = F - f_e_nominal = f_e_drawn - d - f_e_nominal, and dhat = -F~."""
    m1, m2, l = uncertain_draws().T
    return d + f_e(z_r) - f_e(z_r, m1, m2, l)


def test_dist_observer_as_shipped(runs):
    """alpha = 0.2 and noise: dhat settles at the disturbance plus the feedforward's parameter error of the
    drawn plant (row 0: the shipped run), and the observation error at the noise level."""
    run = runs("dist_observer")
    for t_end, z_r in zip(SEGMENT_ENDS, (Z_HIGH, Z_LOW)):
        k = at(run, t_end) + 1
        assert sig(run, "obs.dhat")[k - 200:k].mean() == pytest.approx(dhat_expected(z_r, D_IN["dist_observer"])[0],
                                                                        abs=0.02)
        assert np.abs(estimation_error(run)[k - 200:k, :2].mean(axis=0)).max() < 5e-4


# -- 3. robustness: 20 plants with alpha = 0.2 ----------------------------------------------------


def test_robust_draws_are_the_documented_ones():
    from runner.engine.plan import compile_plan

    diagram = load(path("statefeedback"), overrides={"alpha": ALPHA})
    compile_plan(diagram, BATCH)
    values = diagram.blocks["ballbeam"].values
    draws = uncertain_draws()
    for j, name in enumerate(("m1", "m2", "l")):
        np.testing.assert_allclose(values[name], draws[:, j], rtol=1e-12)
    assert np.unique(draws[:, 1]).size == BATCH


@pytest.mark.slow
@pytest.mark.parametrize("design, window, tol", [
    ("statefeedback", 1, 1e-4),  # the integrator: exact
    ("dist_observer", 200, 2e-3),  # noise: the mean over the last 2 s (zdot's too: within 2 mm/s)
    ("loopshape", 1, 1e-4),  # Cout's integrator
])
def test_robust_stable_and_tracking(runs, design, window, tol):
    """Every draw stays on the beam (0 < z < l), comes to rest and tracks: |z_r - z| at the end of each
    level within the stated tolerance."""
    run = robust(runs, design)
    state = run.signals[("ballbeam", "state")]
    assert np.all(np.isfinite(state))
    assert 0 < state[:, :, 0].min() and state[:, :, 0].max() < L_BEAM
    for t_end in SEGMENT_ENDS:
        k = at(run, t_end) + 1
        err = run.signals[("ref", "out")][k - window:k, :, 0] - state[k - window:k, :, 0]
        assert np.abs(err.mean(axis=0)).max() < tol
        assert np.abs(state[k - window:k, :, 2].mean(axis=0)).max() < (2e-3 if window > 1 else 1e-4)
    effort = ("F_sat", "out") if design == "loopshape" else ("sf", "u")
    assert np.abs(run.signals[effort]).max() <= F_MAX


@pytest.mark.slow
def test_robust_plain_observer_settles_where_its_bias_puts_it(runs):
    """Without the disturbance observer the feedforward's parameter error (up to 2.5 N) is an unestimated
    input disturbance: every draw is stable and zhat tracks z_r, but z settles off by the observer's steady
    error, z = z_r + c F~(z) with c = [(A - L C)^-1 B]_z and F~(z) the force beyond the nominal feedforward;
    up to 12 cm for these draws (the book's motivation for chapter 14; HW E.13 itself uses exact
    parameters)."""
    A, B = model()
    c = np.linalg.solve(A - observer_gain() @ CM, B[:, 0])[0]
    m1, m2, l = uncertain_draws().T
    run = robust(runs, "observer")
    state = run.signals[("ballbeam", "state")]
    assert np.all(np.isfinite(state))
    d = D_IN["observer"]
    for t_end, z_r in zip(SEGMENT_ENDS, (Z_HIGH, Z_LOW)):
        k = at(run, t_end)
        zhat = run.signals[("obs", "xhat")][k, :, 0]
        assert np.abs(zhat - z_r).max() < 1e-4
        # F~(z) = f_e(z; drawn) - d - f_e(z; nominal) is affine in z: solve z = z_r + c F~(z)
        slope = G * (m1 / l - M1 / L_BEAM)
        offset = (m2 - M2) * G / 2 - d
        z_pred = (z_r + c * offset) / (1 - c * slope)
        np.testing.assert_allclose(state[k, :, 0], z_pred, rtol=1e-3)
    assert np.abs(state[at(run, T_DOWN - TS), :, 0] - Z_HIGH).max() > 0.05


@pytest.mark.slow
def test_robust_dist_observer_estimates_each_plants_disturbance(runs):
    run = robust(runs, "dist_observer")
    for t_end, z_r in zip(SEGMENT_ENDS, (Z_HIGH, Z_LOW)):
        k = at(run, t_end) + 1
        dhat = run.signals[("obs", "dhat")][k - 200:k, :, 0].mean(axis=0)
        np.testing.assert_allclose(dhat, dhat_expected(z_r, D_IN["dist_observer"]), atol=0.02)


# -- 4. loopshaping: margins and the HW E.18 bands ---------------------------------------------------


def loops():
    """(L_in, L_out): the test's plant models with the diagram's own Cin and Cout."""
    import control as ct

    Pin, Pout, *_ = book_loopshape()
    p = params("loopshape")
    Cin, Cout = to_control(p["Cin"]), to_control(p["Cout"])
    return Pin * Cin, Pout * ct.feedback(Pin * Cin, 1) * Cout


def test_inner_loop_margins_and_bands():
    """Inner loop: PM 60 deg at 25 rad/s; tracking |L_in| >= 1/0.0032 below 1 rad/s, noise |L_in| <= 0.0032
    above 1000 rad/s. The lag puts the phase below -180 deg at low frequency, so margin() reports a lower gain
    margin (the gain may drop about 16 times before the loop goes unstable)."""
    import control as ct

    L_in, _ = loops()
    gm, pm, wg, wc = ct.margin(L_in)
    assert pm == pytest.approx(60.0, abs=0.5)
    assert wc == pytest.approx(25.0, rel=0.01)
    assert gm < 0.1 and wg < 25
    assert np.abs(L_in(1j * np.logspace(-3, 0, 200))).min() >= 1 / 0.0032
    assert np.abs(L_in(1j * np.logspace(3, 5, 200))).max() <= 0.0032
    for scale in (1.0, 1.5 * gm, 10.0):
        assert np.all(ct.feedback(scale * L_in, 1).poles().real < 0)


def test_outer_loop_margins_and_bands():
    """Outer loop: PM 60 deg at 2 rad/s, GM > 2; tracking |L| >= 1/0.01 below 0.1 rad/s, noise
    |L| <= 0.001 above 100 rad/s; Cout's integrator makes the DC gain from an input disturbance to z zero."""
    import control as ct

    Pin, Pout, *_ = book_loopshape()
    L_in, L_out = loops()
    gm, pm, wg, wc = ct.margin(L_out)
    assert pm == pytest.approx(60.0, abs=0.5)
    assert wc == pytest.approx(2.0, rel=0.01)
    assert gm > 2
    assert np.abs(L_out(1j * np.logspace(-4, -1, 200))).min() >= 100
    assert np.abs(L_out(1j * np.logspace(2, 5, 200))).max() <= 1e-3
    assert np.all(ct.feedback(L_out, 1).poles().real < 0)
    d_to_z = Pout * ct.feedback(Pin, to_control(params("loopshape")["Cin"])) / (1 + L_out)
    assert abs(ct.evalfr(d_to_z, 1e-6j)) < 1e-4


def test_prefilter_removes_the_peaking():
    import control as ct

    _, L_out = loops()
    T = ct.feedback(L_out, 1)
    F = to_control(params("loopshape")["Fpre"])
    w = np.logspace(-3, 3, 2000)
    assert np.abs(T(1j * w)).max() > 1.1
    assert np.abs(F(1j * w) * T(1j * w)).max() <= 1.0 + 1e-9


def full_loop(Ts: float | None = None):
    """z_r -> (z, F~) of the whole loop on the 4-state model (the feedforward in it), without the saturation;
    ZOH plant and Tustin controllers when discrete."""
    A, B = model()
    return cascade_loop(A, B, CM, params("loopshape"), Ts)


@pytest.mark.parametrize("Ts", [None, TS], ids=["continuous", "discrete"])
def test_whole_loop_is_stable_on_the_4_state_model(Ts):
    poles = full_loop(Ts).poles()
    assert (poles.real.max() < 0) if Ts is None else (np.abs(poles).max() < 1)


def test_loopshape_run_follows_the_linear_loop(runs):
    """The run's rise time and overshoot on the 0.3 m step match the linear discrete loop's (the ball starts
    the step a few mm off 0.1 m, still settling from the disturbance's onset)."""
    import control as ct

    run = runs("loopshape")
    t, z, z0 = step_up(run)
    rise, overshoot = rise_and_overshoot(t, z, z0, Z_HIGH)
    resp = ct.step_response(full_loop(TS), np.arange(0, T_DOWN - T_UP, TS))
    z_lin = np.asarray(resp.outputs[0]).reshape(-1)
    rise_lin, os_lin = rise_and_overshoot(resp.time, z_lin, 0.0, 1.0)
    assert rise == pytest.approx(rise_lin, rel=0.05)
    assert overshoot == pytest.approx(os_lin, abs=1.0)
