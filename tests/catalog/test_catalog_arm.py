"""The design-study catalog for study A, the single link robot arm (HW A.11-A.18).

Every diagram ``diagrams/arm_<design>.json`` is checked three ways, each against
numbers computed here, independently of the code under test:

1. gains: ``control.place`` on the design model written from the constants of
   design-studies.md (A = [[0, 1], [0, -3b/(m l^2)]], B = [0; 3/(m l^2)],
   C = [1, 0]) equals what the diagram's parameter expressions computed, the
   placed eigenvalues are the designed poles, and the book's printed gains that
   agree with the constants (A.12's K1, A.18's C_PID) are reproduced;
2. behaviour, from one nominal run (alpha = 0) per diagram: rise time within
   20 % of the designed closed loop's (its all-pole step response computed with
   python-control), overshoot as the design model predicts, torque within
   |tau| <= 1 N m, zero steady-state error with the integrator or the
   disturbance observer, the observation error decaying to zero, and the
   steady observation error of the plain observer under the 0.01 N m
   disturbance equal to the equilibrium solved here with ``brentq``;
3. robustness: one batch of 20 plants with alpha = 0.2 per diagram;
4. loopshaping: margins and the A.18 specification bands from python-control.

With the reference entering through the integrator only (kr = 0, the book's
chapter 12-14 structure), ``theta/theta_r`` is the all-pole
``(s^2 + 2 zeta wn s + wn^2)(s - p_I)``: its rise time, not ``2.2/wn``, is the
designed one (0.56 s for A.12's tr = 0.4 s and p_I = -5; 2.2 s when p_I = -1
dominates, A.13 and A.14). Each diagram declares that value as its ``tr``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from runner.diagram.load import load
from runner.diagram.parameters import resolve_parameters
from tests.catalog_support import (
    assert_dist_observer_block, assert_observer_block, at, pair, run_cache, same_tf, sig, to_control,
)

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"
DESIGNS = ("statefeedback", "observer", "dist_observer", "loopshape")

# design-studies.md, section A, written out again on purpose.
M, L_ARM, G, B_ARM = 0.5, 0.3, 9.8, 0.01
TAU_MAX = 1.0
TS = 0.01
SIGMA = 0.05
THETA_STEP = 50 * math.pi / 180
T_STEP = 1.0
D_IN = 0.01
BATCH = 20
B0 = 3 / (M * L_ARM**2)
A1 = 3 * B_ARM / (M * L_ARM**2)
TAU_E0 = M * G * L_ARM / 2  # gravity torque at theta = 0

# design-studies.md A and the book's listings: (pair wn, zeta, integrator pole)
CONTROLLERS = {
    "statefeedback": (2.2 / 0.4, 0.707, -5.0),
    "observer": (5.5, 0.707, -1.0),
    "dist_observer": (2.2 / 0.2, 0.707, -1.0),
}
OBSERVER = (10.0, 0.707)  # wn_obs, zeta_obs (A.13, A.14)
DIST_POLE = -5.5  # A.14


def path(design: str) -> Path:
    return DIAGRAMS / f"arm_{design}.json"


def doc(design: str) -> dict:
    return json.loads(path(design).read_text(encoding="utf-8"))


def params(design: str) -> dict:
    return resolve_parameters(doc(design)["parameters"])


def model():
    A = np.array([[0.0, 1.0], [0.0, -A1]])
    B = np.array([[0.0], [B0]])
    C = np.array([[1.0, 0.0]])
    return A, B, C


def controller_gains(design: str):
    """[K, ki] = place(A1, B1, (pair, p_I)) on the integrator-augmented model (book eq. 12.1)."""
    import control as ct

    A, B, C = model()
    A_aug = np.block([[A, np.zeros((2, 1))], [-C, np.zeros((1, 1))]])
    B_aug = np.vstack([B, [[0.0]]])
    wn, zeta, p_I = CONTROLLERS[design]
    poles = np.concatenate([pair(wn, zeta), [p_I]])
    K1 = np.asarray(ct.place(A_aug, B_aug, poles))
    return K1[:, :2], K1[0, 2], A_aug, B_aug, poles


def observer_gain():
    import control as ct

    A, _, C = model()
    poles = pair(*OBSERVER)
    return np.asarray(ct.place(A.T, C.T, poles)).T, poles


def dist_observer_gains():
    import control as ct

    A, B, C = model()
    A2 = np.block([[A, B], [np.zeros((1, 3))]])
    C2 = np.hstack([C, [[0.0]]])
    poles = np.concatenate([pair(*OBSERVER), [DIST_POLE]])
    L2 = np.asarray(ct.place(A2.T, C2.T, poles)).T
    return L2[:2], L2[2:], A2, C2, poles


def designed_rise(design: str) -> tuple[float, float]:
    """10-90 % rise time and overshoot of the all-pole closed loop theta/theta_r (kr = 0)."""
    import control as ct

    wn, zeta, p_I = CONTROLLERS[design]
    T = ct.tf([wn**2 * -p_I], np.polymul([1, 2 * zeta * wn, wn**2], [1, -p_I]))
    t = np.linspace(0, 20, 200_001)
    y = np.asarray(ct.step_response(T, t).outputs).reshape(-1)
    return t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)], 100 * max(y.max() - 1, 0.0)


def pid_gains() -> tuple[float, float, float]:
    """HW A.8(b)/A.10 PID: kp so the 50 deg step just saturates, kd from zeta = 0.707, the book's ki = 0.1."""
    kp = (TAU_MAX - TAU_E0) / THETA_STEP
    wn = math.sqrt(kp * B0)
    kd = (2 * 0.707 * wn - A1) / B0
    return kp, 0.1, kd


def book_loopshape():
    """(P, C_PID, C, F) of HW A.18 built here with python-control."""
    import control as ct

    s = ct.tf("s")
    kp, ki, kd = pid_gains()
    P = B0 / (s**2 + A1 * s)
    C_pid = kp + ki / s + kd * s / (SIGMA * s + 1)
    lag = (s + 0.7) / (s + 0.7 / 10)
    lead = 10 * (s + 30 / math.sqrt(10)) / (s + 30 * math.sqrt(10))
    lpf50, lpf150 = 50 / (s + 50), 150 / (s + 150)
    return P, C_pid, C_pid * lag * lead * lpf50 * lpf150, 3 / (s + 3)


# -- runs: one nominal and one robust batch per diagram, on first use -----------------------------


@pytest.fixture(scope="module")
def runs():
    get = run_cache(path)
    return lambda design, robust=False: get(design, BATCH if robust else 1, alpha=0.2 if robust else 0.0)


def rise_and_overshoot(t, y, y0, y1):
    z = (y - y0) / (y1 - y0)
    return t[np.argmax(z >= 0.9)] - t[np.argmax(z >= 0.1)], 100 * max(z.max() - 1, 0.0)


def step_segment(run, end: float | None = None, row: int = 0):
    """t, theta of the 50 deg step from T_STEP to ``end`` (default the end of the run), and its start value."""
    a = at(run, T_STEP)
    b = len(run.t) if end is None else at(run, end)
    return run.t[a:b] - T_STEP, sig(run, "arm.theta", row)[a:b], sig(run, "arm.theta", row)[a - 1]


# -- the catalog entries exist, load, log what they must and declare their responses ------------


@pytest.mark.parametrize("design", ("pid",) + DESIGNS)
def test_diagram_loads(design):
    diagram = load(path(design))
    assert diagram.name == f"arm_{design}"
    assert diagram.Ts == TS
    assert ("arm", "state") in diagram.log and ("arm", "theta") in diagram.log
    assert "alpha" in doc(design)["parameters"]


@pytest.mark.parametrize("design", DESIGNS)
def test_responses_declared(design):
    (resp,) = doc(design)["responses"]
    assert resp["output"] == "arm.theta"
    assert resp["limit"] == TAU_MAX
    diagram = load(path(design))
    assert tuple(diagram.responses[0].reference) in diagram.log
    assert tuple(diagram.responses[0].effort) in diagram.log
    if design in CONTROLLERS:
        assert resp["tr"] == pytest.approx(designed_rise(design)[0], rel=0.02)
    else:
        assert "tr" not in resp  # the loopshaping design has no designed rise time


@pytest.mark.parametrize("design, ports", [
    ("observer", [("obs", "xhat")]),
    ("dist_observer", [("obs", "xhat"), ("obs", "dhat")]),
])
def test_estimates_are_logged(design, ports):
    log = load(path(design)).log
    for port in ports:
        assert port in log


@pytest.mark.parametrize("design, alpha", [
    ("statefeedback", 0.2), ("observer", 0.0), ("dist_observer", 0.2), ("loopshape", 0.2),
])
def test_scenario_constants(design, alpha):
    """The book's constants and scenario: plant, limit, step, uncertainty (A.13 uses exact parameters)."""
    p = params(design)
    assert (p["m"], p["l"], p["g"], p["b"], p["tau_max"]) == (M, L_ARM, G, B_ARM, TAU_MAX)
    assert p["theta_step"] == pytest.approx(THETA_STEP)
    assert p["alpha"] == alpha
    blocks = load(path(design)).blocks
    for name, value in (("m", M), ("l", L_ARM), ("g", G), ("b", B_ARM), ("alpha", alpha)):
        assert blocks["arm"].p[name] == value


# -- 1. gains -------------------------------------------------------------------------------------


@pytest.mark.parametrize("design", list(CONTROLLERS))
def test_state_feedback_gains(design):
    K, ki, A_aug, B_aug, poles = controller_gains(design)
    ctrl = load(path(design)).blocks["ctrl"]
    np.testing.assert_allclose(ctrl.p["K"], K, rtol=1e-9)
    assert np.asarray(ctrl.p["ki"]).item() == pytest.approx(ki, rel=1e-9)
    K1 = np.hstack([ctrl.p["K"], np.atleast_2d(ctrl.p["ki"])])
    got = np.linalg.eigvals(A_aug - B_aug @ K1)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(poles), atol=1e-9)
    assert params(design)["controllable"]


def test_state_feedback_gains_are_the_books_printed_ones():
    """HW A.12 prints K1 = [1.0370, 0.1817, -2.2687] for tr = 0.4, zeta = 0.707, p_I = -5."""
    ctrl = load(path("statefeedback")).blocks["ctrl"]
    np.testing.assert_allclose(np.ravel(ctrl.p["K"]), [1.0370, 0.1817], atol=1e-4)  # 4 printed decimals
    assert np.asarray(ctrl.p["ki"]).item() == pytest.approx(-2.2687, abs=1e-4)


def test_observer_gain():
    L, poles = observer_gain()
    obs = load(path("observer")).blocks["obs"]
    A, B, C = model()
    assert_observer_block(obs, L, poles, A, B, C)
    assert params("observer")["observable"]


def test_disturbance_observer_gains():
    L, Ld, A2, C2, poles = dist_observer_gains()
    obs = load(path("dist_observer")).blocks["obs"]
    assert_dist_observer_block(obs, L, Ld, A2, C2, poles)
    assert params("dist_observer")["observable"]


def test_loopshape_controller_is_the_books_construction():
    import control as ct

    P, C_pid, C, F = book_loopshape()
    p = params("loopshape")
    kp, ki, kd = pid_gains()
    assert (p["kp"], p["ki"], p["kd"]) == pytest.approx((kp, ki, kd), rel=1e-12)
    same_tf(p["P"], P)
    same_tf(p["C_pid"], C_pid)
    same_tf(p["C"], C)
    blocks = load(path("loopshape")).blocks
    same_tf(ct.tf(blocks["C"].p["num"], blocks["C"].p["den"]), C)
    assert blocks["F"].p["p"] == 3.0
    assert params("loopshape")["p_F"] == pytest.approx(-F.poles()[0].real)
    assert blocks["noise"].p["std"] == pytest.approx(0.01)


def test_loopshape_pid_is_close_to_the_books_printed_one():
    """The book prints C_PID = (0.1036 s^2 + 0.3108 s + 0.1)/(0.05 s^2 + s).

    The stated constants give kp = 0.3037 (the 50 deg step just saturating)
    and kd = 0.0854, i.e. 0.1006 s^2 + 0.3087 s + 0.1: within 0.7 % on the
    s^1 coefficient and 3 % on s^2 of the printed numbers.
    """
    C_pid = to_control(params("loopshape")["C_pid"])
    num, den = np.ravel(C_pid.num[0][0]), np.ravel(C_pid.den[0][0])
    num, den = num / den[0] * 0.05, den / den[0] * 0.05
    np.testing.assert_allclose(den, [0.05, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(num, [0.1036, 0.3108, 0.1], rtol=0.03)


# -- 2. behaviour of the nominal runs -------------------------------------------------------------


@pytest.mark.parametrize("design", list(CONTROLLERS))
def test_rise_time_and_overshoot(runs, design):
    """Measured on the 50 deg step (before any disturbance step): rise within 20 % of the design, overshoot as
    the all-pole design model's within 2.5 points (the dirty derivative, the observer and the gravity
    nonlinearity account for the difference), and below the pair's 4.3 % for zeta = 0.707."""
    run = runs(design)
    end = params(design).get("t_dist")
    t, theta, theta0 = step_segment(run, end)
    rise, overshoot = rise_and_overshoot(t, theta, theta0, THETA_STEP)
    tr, os_model = designed_rise(design)
    assert abs(rise - tr) <= 0.2 * tr
    assert abs(overshoot - os_model) <= 2.5
    assert overshoot < 100 * math.exp(-math.pi * 0.707 / math.sqrt(1 - 0.707**2))


@pytest.mark.parametrize("design", DESIGNS)
def test_torque_within_limit(runs, design):
    run = runs(design)
    effort = {"loopshape": "tau.out"}.get(design, "ctrl.u")
    tau = sig(run, effort)
    assert np.all(np.abs(tau) <= TAU_MAX)
    if design != "loopshape":
        assert np.abs(tau).max() < 0.95 * TAU_MAX  # the integrator designs never saturate on the 50 deg step


def test_loopshape_just_saturates(runs):
    """The PID inside C is tuned so the 50 deg step just saturates (HW A.8(b)): at the step, for < 0.1 s."""
    run = runs("loopshape")
    unsat = sig(run, "tau_unsat.out")
    saturated = np.flatnonzero(np.abs(unsat) > TAU_MAX)
    assert 0 < saturated.size <= 10
    assert np.all((run.t[saturated] >= T_STEP) & (run.t[saturated] < T_STEP + 0.2))


@pytest.mark.parametrize("design, tol", [
    ("statefeedback", 1e-6),  # exact model, no noise
    ("dist_observer", 1e-3),  # noise std 0.001 rad, mean over the last second
    ("loopshape", 2e-3),  # noise std 0.01 rad, mean over the last 2 s
])
def test_zero_steady_state_error(runs, design, tol):
    run = runs(design)
    window = 200 if design == "loopshape" else 100
    err = sig(run, "ref.out")[-window:] - sig(run, "arm.theta")[-window:]
    assert abs(err.mean()) < tol
    assert sig(run, "ref.out")[-1] == pytest.approx(THETA_STEP)


def estimation_error(run) -> np.ndarray:
    return run.signals[("arm", "state")][:, 0] - run.signals[("obs", "xhat")][:, 0]


@pytest.mark.parametrize("design", ["observer", "dist_observer"])
def test_observation_error_decays(runs, design):
    """The book's initial observer input tau = 0 (u0 = -tau_e(0)) kicks the estimate; the error decays."""
    run = runs(design)
    e = estimation_error(run)
    assert np.abs(e[:at(run, 0.5), 1]).max() > 0.1  # there is an error to decay
    if design == "observer":  # no noise: decays to zero before the disturbance
        quiet = slice(at(run, params(design)["t_dist"] - 2.0), at(run, params(design)["t_dist"]))
        assert np.abs(e[quiet]).max() < 1e-5
    else:
        assert np.abs(e[-100:].mean(axis=0)).max() < 2e-3


def steady_observer_error(d: float, r: float) -> tuple[float, float]:
    """Equilibrium of arm, plain observer and integrator with a constant input disturbance ``d``.

    The integrator holds thetahat = r, the arm is at rest with
    ``tau + d = (m g l/2) cos(theta)``, and the observer's right-hand side
    ``A xhat + B (tau - tau_e(thetahat)) + L (theta - thetahat)`` vanishes at
    ``xhat = [r, w]``: row 1 gives ``w = -l1 (theta - r)``, row 2 a scalar
    equation in theta, solved with ``brentq``. Returns ``x - xhat``.
    """
    from scipy.optimize import brentq

    L, _ = observer_gain()
    l1, l2 = L[:, 0]

    def residual(theta):
        e = theta - r
        tau = TAU_E0 * math.cos(theta) - d
        return A1 * l1 * e + B0 * (tau - TAU_E0 * math.cos(r)) + l2 * e

    theta = brentq(residual, r - 0.5, r + 0.5, xtol=1e-14)
    return theta - r, l1 * (theta - r)


def test_observer_disturbance_leaves_a_steady_error(runs):
    """HW A.13(e): the 0.01 N m input disturbance gives a steady observation error and the same steady
    error in theta, though there is an integrator (it drives thetahat, not theta, to theta_r)."""
    run = runs("observer")
    assert params("observer")["d_in"] == D_IN
    e_theta, e_thetadot = steady_observer_error(D_IN, THETA_STEP)
    assert e_theta > 5e-3  # about 0.6 deg: visible, and 1.6 times the linearized -(A - LC)^-1 B d
    e = estimation_error(run)
    np.testing.assert_allclose(e[-1], [e_theta, e_thetadot], rtol=2e-3)
    tracking = sig(run, "arm.theta")[-1] - sig(run, "ref.out")[-1]
    assert tracking == pytest.approx(e_theta, rel=2e-3)
    assert abs(sig(run, "obs.xhat")[-1] - THETA_STEP) < 1e-5  # the integrator zeroes r - thetahat


def test_dist_observer_estimates_the_disturbance(runs):
    """HW A.14: dhat converges to the 0.01 N m disturbance, so the steady observation error is zero, an order
    of magnitude below the plain observer's under the same disturbance."""
    run = runs("dist_observer")
    assert params("dist_observer")["d_in"] == D_IN
    dhat = sig(run, "obs.dhat")[-100:].mean()
    assert dhat == pytest.approx(D_IN, abs=1e-3)
    e_theta = abs(estimation_error(run)[-100:, 0].mean())
    assert e_theta < 0.1 * steady_observer_error(D_IN, THETA_STEP)[0]


# -- 3. robustness: 20 plants drawn with alpha = 0.2 ---------------------------------------------


@pytest.mark.parametrize("design", DESIGNS)
def test_robust_runs_are_stable(runs, design):
    """Every draw stays bounded and comes to rest: the mean thetadot over the last 2 s below 0.02 rad/s
    (the mean: with the sensor noise of the loopshaping design the torque, and so thetadot, jitter)."""
    run = runs(design, robust=True)
    state = run.signals[("arm", "state")]
    assert np.all(np.isfinite(state))
    assert np.abs(state[:, :, 0]).max() < 2 * THETA_STEP
    assert np.abs(state[-200:, :, 1].mean(axis=0)).max() < 0.02


def test_robust_draws_differ(runs):
    run = runs("statefeedback", robust=True)
    theta = run.signals[("arm", "theta")][at(run, 2.0), :, 0]
    assert np.unique(np.round(theta, 9)).size == BATCH


@pytest.mark.parametrize("design, window, tol", [
    ("statefeedback", 1, 1e-4),  # no noise: the last sample
    ("dist_observer", 100, 0.01 * THETA_STEP),  # noise 0.001 rad, slow integrator pole: 1 % of the step
    ("loopshape", 200, 0.01 * THETA_STEP),  # noise 0.01 rad: mean over the last 2 s within 1 % of the step
])
def test_robust_tracking(runs, design, window, tol):
    run = runs(design, robust=True)
    err = run.signals[("ref", "out")][-window:, :, 0] - run.signals[("arm", "theta")][-window:, :, 0]
    assert np.abs(err.mean(axis=0)).max() < tol


def test_robust_plain_observer_does_not_track(runs):
    """Without the disturbance observer the model error is an unestimated input disturbance (the gravity
    torque alone is off by up to 44 %): the integrator still zeroes r - thetahat in every draw, but theta
    keeps the steady observation error, far beyond 1 % of the step for some draws; the book's motivation for
    chapter 14 (HW A.13 itself uses exact parameters)."""
    run = runs("observer", robust=True)
    ref = run.signals[("ref", "out")][-1, :, 0]
    thetahat = run.signals[("obs", "xhat")][-1, :, 0]
    theta = run.signals[("arm", "theta")][-1, :, 0]
    assert np.abs(ref - thetahat).max() < 1e-3
    assert np.abs(ref - theta).max() > 0.05 * THETA_STEP


def test_robust_dist_observer_error_vanishes(runs):
    run = runs("dist_observer", robust=True)
    e = run.signals[("arm", "state")][-100:, :, 0] - run.signals[("obs", "xhat")][-100:, :, 0]
    assert np.abs(e.mean(axis=0)).max() < 2e-3


# -- 4. loopshaping: margins and the HW A.18 bands ------------------------------------------------


def loops():
    """(P, C, C_PID): the test's plant model, the diagram's own C, the test's C_PID."""
    P, C_pid, _, _ = book_loopshape()
    return P, to_control(params("loopshape")["C"]), C_pid


def test_loopshape_margins():
    """PM, GM and crossover of the diagram's C on the design model.

    The book reports PM = 64.6 deg at 7.4 rad/s and GM = 18.4 dB at 53.8 rad/s
    with its plant numbers; the stated constants give PM = 71 deg at 8.5 rad/s
    and GM = 17.3 dB at 54 rad/s. The lead sits above the crossover, so the
    crossover (the bandwidth, the effort) stays near the PID loop's.
    """
    import control as ct

    P, C, C_pid = loops()
    gm, pm, wg, wc = ct.margin(P * C)
    _, _, _, wc_pid = ct.margin(P * C_pid)
    assert 60 <= pm <= 75
    assert 20 * math.log10(gm) > 15
    assert 40 < wg < 70
    assert wc_pid <= wc <= 1.3 * wc_pid
    assert abs(abs(ct.evalfr(P * C, 1j * wc)) - 1) < 1e-6
    assert np.all(ct.feedback(P * C, 1).poles().real < 0)


def test_loopshape_discrete_margins_agree():
    """The Tustin controller at Ts with the ZOH plant keeps the phase margin within 5 deg."""
    import control as ct

    P, C, _ = loops()
    _, pm, _, _ = ct.margin(P * C)
    L_d = ct.sample_system(P, TS, "zoh") * ct.sample_system(C, TS, "tustin")
    _, pm_d, *_ = ct.stability_margins(L_d, method="frd")
    assert abs(pm_d - pm) < 5


def test_loopshape_tracking_and_disturbance_band():
    """HW A.18: tracking and input-disturbance rejection 10 times better than the PID's below 0.07 rad/s.

    The lag (s + 0.7)/(s + 0.07) reaches its factor 10 only well below its
    pole: |S/S_PID| <= 0.102 below 0.007 rad/s and <= 0.1 sqrt(2) (the lag's
    3 dB corner) up to 0.07 rad/s.
    """
    P, C, C_pid = loops()
    for wmax, bound in ((0.007, 0.102), (0.07, 0.1 * math.sqrt(2))):
        w = np.logspace(-5, math.log10(wmax), 200)
        ratio = np.abs(1 + P(1j * w) * C_pid(1j * w)) / np.abs(1 + P(1j * w) * C(1j * w))
        assert ratio.max() <= bound
        disturbance = np.abs(P(1j * w) / (1 + P(1j * w) * C(1j * w)))
        disturbance_pid = np.abs(P(1j * w) / (1 + P(1j * w) * C_pid(1j * w)))
        assert (disturbance / disturbance_pid).max() <= bound


def test_loopshape_noise_band():
    """HW A.18: noise above 1000 rad/s attenuated 10 times more than by the PID loop."""
    P, C, C_pid = loops()
    w = np.logspace(3, 6, 200)
    T = np.abs(P(1j * w) * C(1j * w) / (1 + P(1j * w) * C(1j * w)))
    T_pid = np.abs(P(1j * w) * C_pid(1j * w) / (1 + P(1j * w) * C_pid(1j * w)))
    assert (T / T_pid).max() <= 0.1


def test_loopshape_rejects_constant_disturbances():
    """C keeps the PID's integrator: the DC gain from an input disturbance to theta is zero."""
    import control as ct

    P, C, _ = loops()
    assert np.count_nonzero(np.isclose(ct.poles(C), 0, atol=1e-12)) == 1
    assert abs(ct.evalfr(P / (1 + P * C), 1e-8j)) < 1e-6
