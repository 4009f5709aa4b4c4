"""The design-study catalog for study B, the inverted pendulum on a cart (HW B.11-B.18).

Every diagram ``diagrams/pendulum_<design>.json`` is checked against numbers
computed here, independently of the code under test:

1. gains: the linearized model is rebuilt from the equations of motion of
   design-studies.md (a numerical Jacobian of the mass-matrix form written out
   below) and checked against the book's printed B.11 gain; ``control.place``
   on it, with the diagram's tuning values (tr, zeta, poles), gives the state
   feedback, observer and disturbance-observer gains the diagrams computed;
   the loopshaping compensators are rebuilt with python-control, and with the
   book's l = 0.5 m the diagram's expressions give the book's printed gains;
2. behaviour: rise time within 20 % of the designed tr_z and within 10 % of the
   linear closed loop's, overshoot as the linear closed loop's, |F| <= 5 N,
   zero steady-state error with the integrator and with the disturbance
   observer, the observation error decaying to zero, the plain observer's
   steady error under the 0.05 N disturbance equal to -(A - L C)^-1 B d (exact:
   the cart at rest is an equilibrium whatever its position, so the observer's
   linear model holds there), and the disturbance estimate equal to d;
3. robustness: 20 plants drawn with alpha = 0.2 per diagram, all stable and
   tracking within the stated tolerance;
4. loopshaping: PM, GM, crossover and the B.18 bands from python-control on
   the diagram's own Cin and Cout, and stability of the whole loop on the
   4-state model (continuous, and discrete as it runs).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from runner.diagram.load import load
from runner.diagram.parameters import resolve_parameters
from tests.catalog_support import at, cascade_loop, pair, run_cache, same_tf, sig, to_control

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"
DESIGNS = ("statefeedback", "observer", "dist_observer", "loopshape")

# design-studies.md, section B, written out again on purpose.
M1, M2, L_ROD, G, B_CART = 0.25, 1.0, 1.0, 9.8, 0.05
F_MAX = 5.0
THETA_MAX = math.radians(30)
TS = 0.01
D_IN = 0.05  # B.11-B.14 input disturbance, N
NOISE_STD = 0.001
ALPHA = 0.2
BATCH = 20

# The diagrams' tuning values (the design choices, documented in their descriptions).
TR_TH, ZETA_TH, TR_Z, ZETA_Z, P_I = 0.25, 0.707, 3.0, 0.707, -3.0
OBS_FACTOR = 3.0
P_D = -10.0
# The scenario: z_r a square wave between 0 and Z_STEP, its first edge at 10 s, period 50 s.
Z_STEP = {"statefeedback": 1.0, "observer": 1.0, "dist_observer": 1.0, "loopshape": 0.5}
T_UP, T_DOWN, T_END = 10.0, 35.0, 60.0


def path(design: str) -> Path:
    return DIAGRAMS / f"pendulum_{design}.json"


def doc(design: str) -> dict:
    return json.loads(path(design).read_text(encoding="utf-8"))


def params(design: str, **overrides) -> dict:
    return resolve_parameters({**doc(design)["parameters"], **overrides})


# -- the model, from the equations of motion ---------------------------------------------------


def pendulum_rhs(x, F, m1=M1, m2=M2, l=L_ROD, b=B_CART):
    """design-studies.md B: the mass-matrix equations solved for the accelerations."""
    _, th, zd, thd = x
    Mm = np.array([[m1 + m2, m1 * l / 2 * math.cos(th)], [m1 * l / 2 * math.cos(th), m1 * l**2 / 4]])
    rhs = np.array([m1 * l / 2 * thd**2 * math.sin(th) + F - b * zd, m1 * G * l / 2 * math.sin(th)])
    zdd, thdd = np.linalg.solve(Mm, rhs)
    return np.array([zd, thd, zdd, thdd])


def jacobian(m1=M1, m2=M2, l=L_ROD, b=B_CART):
    """(A, B) by central differences of :func:`pendulum_rhs` at the upright equilibrium."""
    h = 1e-6
    A = np.column_stack([(pendulum_rhs(h * e, 0.0, m1, m2, l, b) - pendulum_rhs(-h * e, 0.0, m1, m2, l, b)) / (2 * h)
                         for e in np.eye(4)])
    B = ((pendulum_rhs(np.zeros(4), h, m1, m2, l, b) - pendulum_rhs(np.zeros(4), -h, m1, m2, l, b)) / (2 * h))
    return A, B.reshape(4, 1)


def model():
    """The design model in closed form (equal to :func:`jacobian`, checked below): the gains come from
    ``place`` on it, whose multi-output solution is sensitive to the last digits of A."""
    a = 2 * (M1 + M2) * G / (M2 * L_ROD)
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, -M1 * G / M2, -B_CART / M2, 0], [0, a, 2 * B_CART / (M2 * L_ROD), 0]])
    return A, np.array([[0.0], [0.0], [1 / M2], [-2 / (M2 * L_ROD)]])


CM = np.eye(4)[:2]  # measured z, theta
CR = np.eye(4)[:1]  # the reference output z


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
    """The book's ``roots(des_obsv_char_poly)`` (with two outputs place() has freedom left, so the gain may
    depend on the last digits of the poles; the eigenvalues are checked as well)."""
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


def linear_step():
    """Rise time and overshoot of z/z_r for the designed closed loop (r entering through the integrator)."""
    import control as ct

    A1, B1 = augmented()
    K, ki = controller_gains()
    cl = ct.ss(A1 - B1 @ np.hstack([K, [[ki]]]), np.eye(5)[:, 4:], np.eye(5)[:1], 0)
    t = np.arange(0, 25, 0.001)
    y = np.asarray(ct.step_response(cl, t).outputs).reshape(-1)
    return rise_and_overshoot(t, y, 0.0, float(y[-1]))


def rise_and_overshoot(t, y, y0, y1):
    z = (y - y0) / (y1 - y0)
    return t[np.argmax(z >= 0.9)] - t[np.argmax(z >= 0.1)], 100 * max(z.max() - 1, 0.0)


# -- runs, on first use ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs():
    return run_cache(path)


def robust(runs, design):
    return runs(design, BATCH, alpha=ALPHA)


def estimation_error(run, row: int = 0) -> np.ndarray:
    return run.signals[("pendulum", "state")][:, row] - run.signals[("obs", "xhat")][:, row]


SEGMENT_ENDS = (T_DOWN - TS, T_END - TS)  # the last sample at each level of the square wave


# -- the catalog entries load, log what they must and declare their responses -------------------


@pytest.mark.parametrize("design", DESIGNS)
def test_diagram_loads_and_logs(design):
    diagram = load(path(design))
    assert diagram.name == f"pendulum_{design}"
    assert diagram.Ts == TS
    assert diagram.n_steps == round(T_END / TS)
    for port in [("pendulum", "state"), ("pendulum", "z"), ("pendulum", "theta"), ("ref", "out")]:
        assert port in diagram.log
    if design in ("observer", "dist_observer"):
        assert ("obs", "xhat") in diagram.log and ("err", "out") in diagram.log
    if design == "dist_observer":
        assert ("obs", "dhat") in diagram.log


@pytest.mark.parametrize("design", DESIGNS)
def test_responses_declared(design):
    resp = doc(design)["responses"][0]
    assert (resp["name"], resp["reference"], resp["output"], resp["limit"]) == ("z", "ref", "pendulum.z", F_MAX)
    diagram = load(path(design))
    assert tuple(diagram.responses[0].effort) in diagram.log
    if design == "loopshape":
        assert "tr" not in resp  # a frequency-domain design: no designed rise time
    else:
        assert resp["tr"] == TR_Z


@pytest.mark.parametrize("design, alpha, d_in", [
    ("statefeedback", ALPHA, D_IN), ("observer", 0.0, D_IN), ("dist_observer", ALPHA, D_IN), ("loopshape", 0.0, None),
])
def test_scenario(design, alpha, d_in):
    """The book's constants and scenario (HW B.13 uses exact parameters; B.18 adds no disturbance)."""
    p = params(design)
    assert (p["m1"], p["m2"], p["l"], p["g"], p["b"], p["F_max"]) == (M1, M2, L_ROD, G, B_CART, F_MAX)
    assert p["alpha"] == alpha
    blocks = load(path(design)).blocks
    plant = blocks["pendulum"]
    for name, value in (("m1", M1), ("m2", M2), ("l", L_ROD), ("g", G), ("b", B_CART), ("alpha", alpha)):
        assert plant.p[name] == value
    np.testing.assert_array_equal(plant.p["x0"], np.zeros(4))
    ref = blocks["ref"].p
    assert (ref["amplitude"], ref["offset"], ref["delay"]) == (Z_STEP[design] / 2, Z_STEP[design] / 2, T_UP)
    assert ref["frequency"] == 1 / (2 * (T_DOWN - T_UP))
    if d_in is None:
        assert "d" not in blocks
    else:
        assert blocks["d"].p["shape"] == "constant" and blocks["d"].p["amplitude"] == d_in
    if design == "dist_observer":
        assert blocks["noise"].p["std"] == NOISE_STD and blocks["noise"].out_width["out"] == 2


def test_theta_r_limited_in_the_successive_loops():
    sat = load(path("loopshape")).blocks["theta_r"].p
    assert (sat["lower"], sat["upper"]) == pytest.approx((-THETA_MAX, THETA_MAX))


# -- 1. gains -----------------------------------------------------------------------------------


def test_model_is_the_linearization():
    A, B = model()
    A_j, B_j = jacobian()
    np.testing.assert_allclose(A_j, A, atol=1e-6)
    np.testing.assert_allclose(B_j, B, atol=1e-6)
    for design in ("statefeedback", "observer", "dist_observer"):
        p = params(design)
        np.testing.assert_allclose(p["A"], A, rtol=1e-12, atol=0)
        np.testing.assert_allclose(p["B"], B, rtol=1e-12, atol=0)


def test_model_gives_the_books_printed_b11_gain():
    """HW B.11 prints K = [-0.2041, -17.1144, -0.5208, -2.4494] for its tuned poles
    -1.414 +- 1.414j (wn 2, zeta 0.707) and -0.8 +- 0.6j (wn 1, zeta 0.8): the stated constants agree."""
    import control as ct

    A, B = model()
    K = np.asarray(ct.place(A, B, np.concatenate([pair(2.0, 0.707), pair(1.0, 0.8)])))
    np.testing.assert_allclose(K.ravel(), [-0.2041, -17.1144, -0.5208, -2.4494], atol=1e-4)


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_state_feedback_gains(design):
    K, ki = controller_gains()
    p = params(design)
    assert (p["tr_th"], p["zeta_th"], p["tr_z"], p["zeta_z"], p["p_I"]) == (TR_TH, ZETA_TH, TR_Z, ZETA_Z, P_I)
    sf = load(path(design)).blocks["sf"].p
    np.testing.assert_allclose(sf["K"], K, rtol=1e-9)
    assert np.asarray(sf["ki"]).item() == pytest.approx(ki, rel=1e-9)
    assert sf["integrator"] and np.ravel(sf["limit"]).tolist() == [F_MAX]
    A1, B1 = augmented()
    got = np.linalg.eigvals(A1 - B1 @ np.hstack([sf["K"], np.atleast_2d(sf["ki"])]))
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(controller_poles()), atol=1e-8)
    assert p["controllable"]


def test_observer_gain():
    L = observer_gain()
    obs = load(path("observer")).blocks["obs"].p
    A, B = model()
    np.testing.assert_allclose(obs["L"], L, rtol=1e-9)
    np.testing.assert_allclose(obs["C"], CM)
    got = np.linalg.eigvals(A - obs["L"] @ CM)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(observer_poles()), atol=1e-8)
    assert obs["substeps"] == 10 and obs["method"] == "euler"
    np.testing.assert_array_equal(obs["x0"], [-0.1, 0, 0, 0])  # the book's listing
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


def book_loopshape(l=L_ROD, m_lpf=0.2):
    """HW B.18 built here with python-control: (Pin, Pout, Cin, Cout, F, k_in, k_out)."""
    import control as ct

    s = ct.tf("s")

    def lead(w, phi_deg):
        M = (1 + math.sin(math.radians(phi_deg))) / (1 - math.sin(math.radians(phi_deg)))
        return (s / (w / math.sqrt(M)) + 1) / (s / (w * math.sqrt(M)) + 1)  # the book's tf([1/z 1],[1/p 1])

    Pin = (-2 / (M2 * l)) / (s**2 - 2 * (M1 + M2) * G / (M2 * l))
    Pout = (G - l / 2 * s**2) / s**2
    lead_in = lead(25.0, 60.0)
    k_in = -1 / abs(ct.evalfr(Pin * lead_in, 25j))
    Cin = k_in * lead_in
    P = Pout * ct.feedback(Pin * Cin, 1)
    lead_out = lead(1.1, 70.0)
    k_out = 1 / abs(ct.evalfr(P * lead_out, 1.1j))
    lag = 8 * (s / 0.08 + 1) / (s / 0.01 + 1)  # the book's tf(M*[1/z 1], [1/p 1]), p = 0.01, z = M p
    a = m_lpf * 400 * math.sqrt(1 / (1 - m_lpf**2))
    Cout = k_out * lead_out * lag * a / (s + a)
    return Pin, Pout, Cin, Cout, 2 / (s + 2), k_in, k_out


def test_loopshape_compensators():
    Pin, Pout, Cin, Cout, F, k_in, k_out = book_loopshape()
    p = params("loopshape")
    assert p["k_in"] == pytest.approx(k_in, rel=1e-9)
    assert p["k_out"] == pytest.approx(k_out, rel=1e-9)
    for name, want in (("Pin", Pin), ("Pout", Pout), ("Cin", Cin), ("Cout", Cout), ("Fpre", F)):
        same_tf(p[name], want)
    import control as ct

    blocks = load(path("loopshape")).blocks
    for name, want in (("Cin", Cin), ("Cout", Cout), ("F", F)):
        same_tf(ct.tf(blocks[name].p["num"], blocks[name].p["den"]), want)


def test_loopshape_gives_the_books_numbers_for_its_rod():
    """With the book's l = 0.5 m the diagram's expressions give its printed k_in = -45.1 (gain 45.1 for
    crossover at 25 rad/s) and k_out = 0.0154; the stated l = 1 m gives about twice the inner gain."""
    p = params("loopshape", l=0.5)
    assert p["k_in"] == pytest.approx(-45.1, abs=0.05)
    assert p["k_out"] == pytest.approx(0.0154, abs=5e-5)
    assert params("loopshape")["k_in"] == pytest.approx(book_loopshape()[5], rel=1e-9)
    assert params("loopshape")["k_in"] == pytest.approx(-87.02, abs=0.01)


# -- 2. behaviour -------------------------------------------------------------------------------


def nominal(runs, design):
    """The design's behaviour: nominal parameters, no disturbance (HW B.11), no noise."""
    over = {"alpha": 0.0}
    if design != "loopshape":
        over["d_in"] = 0.0
    if design == "dist_observer":
        over["noise_std"] = 0.0
    return runs(design, **over)


def step_up(run, row: int = 0):
    a, b = at(run, T_UP), at(run, T_DOWN)
    z = sig(run, "pendulum.z", row)
    return run.t[a:b] - T_UP, z[a:b], z[a - 1]


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_rise_time_and_overshoot(runs, design):
    """On the 1 m step: rise within 20 % of tr_z and within 10 % of the linear closed loop's, overshoot
    within 1 point of the linear closed loop's (about the pair's 4.3 % for zeta = 0.707)."""
    t, z, z0 = step_up(nominal(runs, design))
    rise, overshoot = rise_and_overshoot(t, z, z0, Z_STEP[design])
    rise_lin, os_lin = linear_step()
    assert abs(rise - TR_Z) <= 0.2 * TR_Z
    assert rise == pytest.approx(rise_lin, rel=0.1)
    assert abs(overshoot - os_lin) < 1.0
    assert 100 * math.exp(-math.pi * ZETA_Z / math.sqrt(1 - ZETA_Z**2)) == pytest.approx(os_lin, abs=1.0)


@pytest.mark.parametrize("design", DESIGNS)
def test_force_within_limit(runs, design):
    """|F| <= 5 N as shipped; the state-space designs stay far below on the 1 m steps (< 1 N; the observers'
    initial error kicks the first samples harder)."""
    run = runs(design)
    effort = "F_sat.out" if design == "loopshape" else "sf.u"
    F = sig(run, effort)
    assert np.all(np.abs(F) <= F_MAX)
    if design == "loopshape":
        assert np.abs(F).max() > 0.9 * F_MAX  # the 0.5 m steps are sized to come close
        assert np.all(np.abs(sig(run, "theta_r.out")) <= THETA_MAX)
    else:
        assert np.abs(F[at(run, T_UP):]).max() < 1.0


@pytest.mark.parametrize("design, tol", [
    ("statefeedback", 1e-4),  # alpha = 0.2, 0.05 N disturbance: the integrator removes it
    ("dist_observer", 1e-3),  # alpha = 0.2, disturbance, noise 0.001: mean over the last 2 s
    ("loopshape", 0.01 * Z_STEP["loopshape"]),  # no integrator, but Pout's double integrator; the lag's tail
])
def test_zero_steady_state_error(runs, design, tol):
    run = runs(design)
    window = 200 if design == "dist_observer" else 1
    for t_end in SEGMENT_ENDS:
        k = at(run, t_end) + 1
        err = sig(run, "ref.out")[k - window:k] - sig(run, "pendulum.z")[k - window:k]
        assert abs(err.mean()) < tol


@pytest.mark.parametrize("design", ["observer", "dist_observer"])
def test_observation_error_decays(runs, design):
    """From the book's xhat = (-0.1, 0, 0, 0) the error decays before the first step; it returns with the
    motion (the plant is nonlinear, the observer linear) and decays again at rest."""
    run = nominal(runs, design)
    e = estimation_error(run)
    assert abs(e[0, 0]) > 0.05
    assert np.abs(e[at(run, T_UP - 1.0):at(run, T_UP)]).max() < 1e-4
    for t_end in SEGMENT_ENDS:
        assert np.abs(e[at(run, t_end)]).max() < 1e-6


def steady_observation_error(d: float) -> np.ndarray:
    """x - xhat at rest under the input disturbance d: (A - L C) e + B d = 0."""
    A, B = model()
    L = observer_gain()
    return -np.linalg.solve(A - L @ CM, B[:, 0] * d)


def test_plain_observer_leaves_a_steady_error(runs):
    """HW B.13(e): the 0.05 N disturbance gives a steady observation error and the same steady error in z,
    though there is an integrator (it drives zhat, not z, to z_r)."""
    run = runs("observer")
    e_ss = steady_observation_error(D_IN)
    assert abs(e_ss[0]) > 5e-4  # about 0.9 mm, far above the numerical floor
    for t_end in SEGMENT_ENDS:
        k = at(run, t_end)
        np.testing.assert_allclose(estimation_error(run)[k], e_ss, rtol=1e-3, atol=1e-8)
        # the integrator's slow tail leaves zhat a few um from z_r 25 s after the step
        assert abs(sig(run, "obs.xhat")[k] - sig(run, "ref.out")[k]) < 1e-5
        assert sig(run, "pendulum.z")[k] - sig(run, "ref.out")[k] == pytest.approx(e_ss[0], rel=0.01)


def test_dist_observer_estimates_the_disturbance(runs):
    """HW B.14: dhat converges to d, so the observation error and the tracking error vanish; exactly without
    noise and uncertainty, to the noise as shipped."""
    run = runs("dist_observer", alpha=0.0, noise_std=0.0)
    for t_end in SEGMENT_ENDS:
        k = at(run, t_end)
        assert sig(run, "obs.dhat")[k] == pytest.approx(D_IN, rel=1e-4)
        assert np.abs(estimation_error(run)[k]).max() < 1e-6
        assert abs(sig(run, "ref.out")[k] - sig(run, "pendulum.z")[k]) < 1e-5
    shipped = runs("dist_observer")
    for t_end in SEGMENT_ENDS:
        k = at(shipped, t_end) + 1
        assert sig(shipped, "obs.dhat")[k - 200:k].mean() == pytest.approx(D_IN, abs=0.01)
        assert np.abs(estimation_error(shipped)[k - 200:k, :2].mean(axis=0)).max() < 5e-4
    assert abs(steady_observation_error(D_IN)[0]) > 5e-4  # what the plain observer would leave


# -- 3. robustness: 20 plants with alpha = 0.2 ----------------------------------------------------


def uncertain_draws() -> np.ndarray:
    """The plant's (m1, m2, l, b) per row, from the documented rule: SeedSequence([seed, crc32(block id)]),
    one uniform draw per constant, p (1 + alpha (2 U - 1))."""
    import zlib

    rng = np.random.default_rng(np.random.SeedSequence([0, zlib.crc32(b"pendulum")]))
    spread = 2 * rng.random((BATCH, 4)) - 1
    return np.array([M1, M2, L_ROD, B_CART]) * (1 + ALPHA * spread)


def test_robust_draws_are_the_documented_ones():
    """The robustness runs' plants are 20 distinct draws within +-20 % of every constant but g."""
    from runner.engine.plan import compile_plan

    diagram = load(path("statefeedback"), overrides={"alpha": ALPHA})
    compile_plan(diagram, BATCH)
    values = diagram.blocks["pendulum"].values
    draws = uncertain_draws()
    for j, name in enumerate(("m1", "m2", "l", "b")):
        np.testing.assert_allclose(values[name], draws[:, j], rtol=1e-12)
    assert np.unique(draws[:, 1]).size == BATCH
    np.testing.assert_array_equal(values["g"], G)


@pytest.mark.slow
@pytest.mark.parametrize("design, window, tol", [
    ("statefeedback", 1, 1e-4),  # the integrator: exact
    ("observer", 1, 2e-3),  # the plain observer's steady error under 0.05 N, whatever the parameters
    ("dist_observer", 200, 1e-3),  # noise: the mean over the last 2 s
    ("loopshape", 1, 0.01 * Z_STEP["loopshape"]),  # 1 % of the step
])
def test_robust_stable_and_tracking(runs, design, window, tol):
    """Every draw is stable (finite, the pendulum within 30 deg, at rest at each segment end) and tracks:
    |z_r - z| at the end of each level within the stated tolerance."""
    run = robust(runs, design)
    state = run.signals[("pendulum", "state")]
    assert np.all(np.isfinite(state))
    assert np.abs(state[:, :, 1]).max() < THETA_MAX
    for t_end in SEGMENT_ENDS:
        k = at(run, t_end) + 1
        err = run.signals[("ref", "out")][k - window:k, :, 0] - state[k - window:k, :, 0]
        assert np.abs(err.mean(axis=0)).max() < tol
        assert np.abs(state[k - window:k, :, 2].mean(axis=0)).max() < 1e-2
    effort = ("F_sat", "out") if design == "loopshape" else ("sf", "u")
    assert np.abs(run.signals[effort]).max() <= F_MAX


@pytest.mark.slow
def test_robust_dist_observer_estimates_the_disturbance(runs):
    """The cart at rest needs no force whatever m1, m2, l, b are, so dhat -> d in every draw."""
    run = robust(runs, "dist_observer")
    dhat = run.signals[("obs", "dhat")][at(run, T_END - TS) - 200:at(run, T_END - TS) + 1, :, 0]
    np.testing.assert_allclose(dhat.mean(axis=0), D_IN, atol=0.01)


# -- 4. loopshaping: margins and the HW B.18 bands ---------------------------------------------------


def loops():
    """(L_in, L_out): the test's plant models with the diagram's own Cin and Cout."""
    Pin, Pout, *_ = book_loopshape()
    import control as ct

    p = params("loopshape")
    Cin, Cout = to_control(p["Cin"]), to_control(p["Cout"])
    return Pin * Cin, Pout * ct.feedback(Pin * Cin, 1) * Cout


def test_inner_loop_margins_and_noise_band():
    """Inner loop: PM 60 deg at 25 rad/s; |L_in| <= 0.1 above 200 rad/s. Pin has a pole at +4.95 rad/s, so
    the loop needs a gain above 1/|L_in(0)| (margin() reports that lower gain margin at 0 rad/s) and the
    closed loop is checked for stability directly."""
    import control as ct

    L_in, _ = loops()
    gm, pm, wg, wc = ct.margin(L_in)
    assert pm == pytest.approx(60.0, abs=0.5)
    assert wc == pytest.approx(25.0, rel=0.01)
    assert gm == pytest.approx(1 / abs(ct.evalfr(L_in, 0)), rel=1e-6) and gm < 0.2 and wg == pytest.approx(0)
    w = np.logspace(math.log10(200), 5, 300)
    assert np.abs(L_in(1j * w)).max() <= 0.1
    assert np.all(ct.feedback(L_in, 1).poles().real < 0)
    for scale in (1.5 * gm, 10.0):  # stable from just above the lower gain margin up
        assert np.all(ct.feedback(scale * L_in, 1).poles().real < 0)


def test_outer_loop_margins_and_bands():
    """Outer loop: crossover at 1.1 rad/s, PM about 60 deg (the book's 62.8 with l = 0.5), GM > 2,
    tracking |L| >= 1/1e-4 below 0.01 rad/s, noise |L| <= 0.001 above 400 rad/s."""
    import control as ct

    _, L_out = loops()
    gm, pm, wg, wc = ct.margin(L_out)
    assert wc == pytest.approx(1.1, rel=0.01)
    assert 55 <= pm <= 70
    assert gm > 2 and wg > 5
    assert np.abs(L_out(1j * np.logspace(-4, -2, 100))).min() >= 1e4
    assert np.abs(L_out(1j * np.logspace(math.log10(400), 5, 200))).max() <= 1e-3
    assert np.all(ct.feedback(L_out, 1).poles().real < 0)


def full_loop(Ts: float | None = None):
    """z_r -> (z, F) of the whole loop on the 4-state model without the saturations (ZOH plant, Tustin
    controllers when discrete)."""
    A, B = model()
    return cascade_loop(A, B, CM, params("loopshape"), Ts)


@pytest.mark.parametrize("Ts", [None, TS], ids=["continuous", "discrete"])
def test_whole_loop_is_stable_on_the_4_state_model(Ts):
    poles = full_loop(Ts).poles()
    assert (poles.real.max() < 0) if Ts is None else (np.abs(poles).max() < 1)


def test_loopshape_run_follows_the_linear_loop(runs):
    """The run's rise time, overshoot and peak force on the 0.5 m step match the linear discrete loop's
    (the force stays below the limit, so only the plant's nonlinearity differs)."""
    import control as ct

    run = runs("loopshape")
    t, z, z0 = step_up(run)
    rise, overshoot = rise_and_overshoot(t, z, z0, Z_STEP["loopshape"])
    resp = ct.step_response(full_loop(TS), np.arange(0, T_DOWN - T_UP, TS))
    z_lin, F_lin = (np.asarray(resp.outputs[i]).reshape(-1) * Z_STEP["loopshape"] for i in range(2))
    rise_lin, os_lin = rise_and_overshoot(resp.time, z_lin, 0.0, Z_STEP["loopshape"])
    assert rise == pytest.approx(rise_lin, rel=0.05)
    assert overshoot == pytest.approx(os_lin, abs=1.5)
    F = sig(run, "F_sat.out")[at(run, T_UP):at(run, T_DOWN)]
    assert np.abs(F).max() == pytest.approx(np.abs(F_lin).max(), rel=0.05)
