"""The design-study catalog for study D, the mass spring damper (HW D.11-D.18).

Every diagram ``diagrams/mass_<design>.json`` is checked against numbers
computed here, independently of the code under test:

1. gains: ``control.place`` on the design model written from the constants of
   design-studies.md (A = [[0, 1], [-k/m, -b/m]], B = [0; 1/m], C = [1, 0])
   equals what the diagram's parameter expressions computed, and the placed
   eigenvalues are the designed poles. The book prints no D solutions; the
   tuning is HW D.8's pair (zeta = 0.7, wn = sqrt((k + F_max/1 m)/m) = 1 rad/s,
   tr = 2.2 s, at which a PD just saturates on a 1 m step; then K = (kP, kD) =
   (2, 6.5) as HW D.11(c) says), the integrator pole -3 (HW D.12(c)), the
   observer pair at 5 wn and the disturbance-estimate pole -3;
2. behaviour, from one nominal run (alpha = 0) per diagram: rise time within
   20 % of tr, overshoot as the all-pole design model predicts, |F| <= 2 N,
   zero steady-state error with the integrator or the disturbance observer,
   the observation error decaying to zero, and the plain observer's steady
   observation error under the 0.25 N disturbance equal to
   ``-(A - L C)^-1 B d``;
3. robustness: one batch of 20 plants with alpha = 0.2 per diagram;
4. loopshaping: margins and the HW D.18 bands from python-control.

The reference is a +-0.4 m square wave (0.8 m steps): with the 0.25 N
disturbance and k drawn up to 3.6 N/m, the steady force k z_r - d needs at most
1.69 N < F_max; at +-0.5 m the worst draws would need 2.05 N.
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
OBSERVER_DESIGNS = ("observer", "dist_observer")

# design-studies.md, section D, written out again on purpose.
M, K_SPRING, B_DAMP = 5.0, 3.0, 0.5
F_MAX = 2.0
TS = 0.01
SIGMA = 0.05
Z_AMPLITUDE = 0.4
D_IN = 0.25
BATCH = 20

WN = math.sqrt((K_SPRING + F_MAX / 1.0) / M)  # HW D.8(b): kP = F_max / (1 m)
ZETA = 0.7
TR = 2.2 / WN
P_I = -3.0
WN_OBS, ZETA_OBS = 5 * WN, 0.707
DIST_POLE = -3.0
PID = (2.0, 1.5, 6.5)  # HW D.10 (mass_pid.json): kp = m wn^2 - k, ki, kd = 2 zeta wn m - b


def path(design: str) -> Path:
    return DIAGRAMS / f"mass_{design}.json"


def doc(design: str) -> dict:
    return json.loads(path(design).read_text(encoding="utf-8"))


def params(design: str) -> dict:
    return resolve_parameters(doc(design)["parameters"])


def model():
    A = np.array([[0.0, 1.0], [-K_SPRING / M, -B_DAMP / M]])
    B = np.array([[0.0], [1 / M]])
    C = np.array([[1.0, 0.0]])
    return A, B, C


def controller_gains():
    """[K, ki] = place(A1, B1, (pair, p_I)) on the integrator-augmented model (book eq. 12.1)."""
    import control as ct

    A, B, C = model()
    A_aug = np.block([[A, np.zeros((2, 1))], [-C, np.zeros((1, 1))]])
    B_aug = np.vstack([B, [[0.0]]])
    poles = np.concatenate([pair(WN, ZETA), [P_I]])
    K1 = np.asarray(ct.place(A_aug, B_aug, poles))
    return K1[:, :2], K1[0, 2], A_aug, B_aug, poles


def observer_gain():
    import control as ct

    A, _, C = model()
    poles = pair(WN_OBS, ZETA_OBS)
    return np.asarray(ct.place(A.T, C.T, poles)).T, poles


def dist_observer_gains():
    import control as ct

    A, B, C = model()
    A2 = np.block([[A, B], [np.zeros((1, 3))]])
    C2 = np.hstack([C, [[0.0]]])
    poles = np.concatenate([pair(WN_OBS, ZETA_OBS), [DIST_POLE]])
    L2 = np.asarray(ct.place(A2.T, C2.T, poles)).T
    return L2[:2], L2[2:], A2, C2, poles


def designed_response() -> tuple[float, float]:
    """10-90 % rise time and overshoot of the all-pole closed loop z/z_r (the reference enters through the
    integrator only)."""
    import control as ct

    T = ct.tf([WN**2 * -P_I], np.polymul([1, 2 * ZETA * WN, WN**2], [1, -P_I]))
    t = np.linspace(0, 30, 300_001)
    y = np.asarray(ct.step_response(T, t).outputs).reshape(-1)
    return t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)], 100 * max(y.max() - 1, 0.0)


def plant():
    import control as ct

    s = ct.tf("s")
    return (1 / M) / (s**2 + B_DAMP / M * s + K_SPRING / M)


def lead(w, M_):
    import control as ct

    s = ct.tf("s")
    return M_ * (s + w / math.sqrt(M_)) / (s + w * math.sqrt(M_))


def lag(z, M_):
    import control as ct

    s = ct.tf("s")
    return (s + z) / (s + z / M_)


def lpf(p):
    import control as ct

    s = ct.tf("s")
    return p / (s + p)


def pid_tf():
    import control as ct

    s = ct.tf("s")
    kp, ki, kd = PID
    return kp + ki / s + kd * s / (SIGMA * s + 1)


# -- runs: one nominal and one robust batch per diagram, on first use -----------------------------


@pytest.fixture(scope="module")
def runs():
    get = run_cache(path)
    return lambda design, robust=False: get(design, BATCH if robust else 1, alpha=0.2 if robust else 0.0)


def step_segments(run) -> list[tuple[int, int]]:
    """Index ranges [a, b) where the reference is constant and nonzero, longer than 1 s (the last sample,
    which opens the next half period, is left out)."""
    ref = sig(run, "ref.out")
    edges = np.flatnonzero(np.abs(np.diff(ref)) > 1e-9) + 1
    bounds = np.concatenate([[0], edges, [len(ref)]])
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b - a > 100 and ref[a] != 0]


def rise_and_overshoot(t, y, y0, y1):
    z = (y - y0) / (y1 - y0)
    return t[np.argmax(z >= 0.9)] - t[np.argmax(z >= 0.1)], 100 * max(z.max() - 1, 0.0)


# -- the catalog entries exist, load, log what they must and declare their responses ------------


@pytest.mark.parametrize("design", ("pid",) + DESIGNS)
def test_diagram_loads(design):
    diagram = load(path(design))
    assert diagram.name == f"mass_{design}"
    assert diagram.Ts == TS
    assert ("mass", "state") in diagram.log and ("mass", "z") in diagram.log
    assert "alpha" in doc(design)["parameters"]


@pytest.mark.parametrize("design", DESIGNS)
def test_responses_declared(design):
    (resp,) = doc(design)["responses"]
    assert resp["output"] == "mass.z"
    assert resp["limit"] == F_MAX
    diagram = load(path(design))
    assert tuple(diagram.responses[0].reference) in diagram.log
    assert tuple(diagram.responses[0].effort) in diagram.log
    if design == "loopshape":
        assert "tr" not in resp  # no rise time is designed
    else:
        assert resp["tr"] == pytest.approx(TR, abs=1e-12)
        assert params(design)["tr"] == pytest.approx(TR, rel=1e-12)


@pytest.mark.parametrize("design, ports", [
    ("observer", [("obs", "xhat")]),
    ("dist_observer", [("obs", "xhat"), ("obs", "dhat")]),
])
def test_estimates_are_logged(design, ports):
    log = load(path(design)).log
    for port in ports:
        assert port in log


@pytest.mark.parametrize("design, alpha, noise", [
    ("statefeedback", 0.2, None), ("observer", 0.0, None), ("dist_observer", 0.2, 0.001),
    ("loopshape", 0.2, 0.001),
])
def test_scenario_constants(design, alpha, noise):
    """The book's constants and scenario: plant, limit, disturbance, uncertainty, noise (D.12-D.14)."""
    p = params(design)
    assert (p["m"], p["k"], p["b"], p["F_max"]) == (M, K_SPRING, B_DAMP, F_MAX)
    assert (p["alpha"], p["d_in"], p["z_amplitude"]) == (alpha, D_IN, Z_AMPLITUDE)
    blocks = load(path(design)).blocks
    for name, value in (("m", M), ("k", K_SPRING), ("b", B_DAMP), ("alpha", alpha)):
        assert blocks["mass"].p[name] == value
    assert np.asarray(blocks["dist"].p["amplitude"]).item() == D_IN
    if noise is None:
        assert "noise" not in blocks
    else:
        assert np.asarray(blocks["noise"].p["std"]).item() == noise


def test_steady_force_is_feasible_for_every_draw():
    """The square wave's levels need |k z_r - d| <= F_max for k up to (1 + alpha) k."""
    worst = (1 + 0.2) * K_SPRING * Z_AMPLITUDE + D_IN
    assert worst < F_MAX
    assert (1 + 0.2) * K_SPRING * 0.5 + D_IN > F_MAX  # why not the +-0.5 m of mass_pid


# -- 1. gains -------------------------------------------------------------------------------------


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_state_feedback_gains(design):
    K, ki, A_aug, B_aug, poles = controller_gains()
    ctrl = load(path(design)).blocks["ctrl"]
    np.testing.assert_allclose(ctrl.p["K"], K, rtol=1e-9)
    assert np.asarray(ctrl.p["ki"]).item() == pytest.approx(ki, rel=1e-9)
    K1 = np.hstack([ctrl.p["K"], np.atleast_2d(ctrl.p["ki"])])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A_aug - B_aug @ K1)), np.sort_complex(poles),
                               atol=1e-9)
    assert params(design)["controllable"]


def test_without_integrator_K_is_the_pd_gains():
    """HW D.11(c): placing the D.8 pair on (A, B) alone gives K = (kP, kD) of the PD design."""
    import control as ct

    A, B, _ = model()
    K = np.asarray(ct.place(A, B, pair(WN, ZETA)))
    kp, _, kd = PID
    np.testing.assert_allclose(K, [[kp, kd]], rtol=1e-9)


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


def test_loopshape_controller():
    """C = C_PID (the D.10 PID, derivative on the error) * lag(1, 20) * lead(3, 2) * lpf(10); F = lpf(0.4)."""
    import control as ct

    p = params("loopshape")
    assert (p["kp"], p["ki"], p["kd"]) == pytest.approx(PID, rel=1e-12)
    same_tf(p["P"], plant())
    same_tf(p["C_pid"], pid_tf())
    C = pid_tf() * lag(1.0, 20) * lead(3.0, 2) * lpf(10.0)
    same_tf(p["C"], C)
    blocks = load(path("loopshape")).blocks
    same_tf(ct.tf(blocks["C"].p["num"], blocks["C"].p["den"]), C)
    assert blocks["F_pre"].p["p"] == p["p_F"] == 0.4


# -- 2. behaviour of the nominal runs -------------------------------------------------------------


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_rise_time_and_overshoot(runs, design):
    """Every step of the square wave: rise within 20 % of tr = 2.2 s, overshoot within 2 points of the
    all-pole design model's (4.3 %) and below the zeta = 0.7 pair's 4.6 %. The segment with the mass_observer
    disturbance step is measured up to the disturbance."""
    run = runs(design)
    tr_model, os_model = designed_response()
    assert abs(tr_model - TR) < 0.05 * TR  # the integrator pole at 3 wn leaves the rise time at tr
    t_dist = params(design).get("t_dist")
    z = sig(run, "mass.z")
    segments = step_segments(run)
    assert len(segments) == 2
    for a, b in segments:
        if t_dist is not None:
            b = min(b, at(run, t_dist))
        t = run.t[a:b] - run.t[a]
        rise, overshoot = rise_and_overshoot(t, z[a:b], z[a - 1] if a else 0.0, sig(run, "ref.out")[a])
        assert abs(rise - TR) <= 0.2 * TR
        assert abs(overshoot - os_model) <= 2.0
        assert overshoot < 100 * math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))


@pytest.mark.parametrize("design", DESIGNS)
def test_force_within_limit(runs, design):
    """Nominal runs stay inside the limit without saturating (the unsaturated force, for the loopshape)."""
    run = runs(design)
    force = sig(run, "C.out") if design == "loopshape" else sig(run, "ctrl.u")
    assert np.abs(force).max() < F_MAX


@pytest.mark.parametrize("design, tol", [
    ("statefeedback", 1e-5),  # exact model, no noise
    ("dist_observer", 1e-3),  # noise std 0.001 m, mean over the last second of each half period
    ("loopshape", 1e-3),  # idem
])
def test_zero_steady_state_error(runs, design, tol):
    run = runs(design)
    err = sig(run, "ref.out") - sig(run, "mass.z")
    for a, b in step_segments(run):
        assert abs(err[b - 100:b].mean()) < tol


def estimation_error(run) -> np.ndarray:
    return run.signals[("mass", "state")][:, 0] - run.signals[("obs", "xhat")][:, 0]


def test_observer_error_decays_to_zero(runs):
    """mass_observer: the estimate starts 5 cm off and the error decays to zero at rest.

    While the mass moves the error is not zero: the book's observer integrates
    over the last sample period with the newest measurement y[k] held, so the
    estimate is ahead of the mass by about half a sample, |e_z| <= Ts/2 |zdot|.
    """
    run = runs("observer")
    e = estimation_error(run)
    assert e[0, 0] == pytest.approx(-params("observer")["zhat0"], abs=0.01)
    t_dist = params("observer")["t_dist"]
    for t0, t1 in ((4.0, 5.0), (33.0, 35.0), (t_dist - 2, t_dist)):  # at rest: before the steps, the disturbance
        assert np.abs(e[at(run, t0):at(run, t1)]).max() < 1e-4
    moving = slice(at(run, 2.0), at(run, t_dist))
    zdot = run.signals[("mass", "state")][moving, 0, 1]
    assert np.abs(e[moving, 0]).max() <= 1.2 * TS / 2 * np.abs(zdot).max()


def test_observer_disturbance_leaves_a_steady_error(runs):
    """HW D.13(e): with the 0.25 N input disturbance the observation error settles at -(A - L C)^-1 B d and
    z keeps the same steady error (the integrator zeroes z_r - zhat)."""
    A, B, C = model()
    L, _ = observer_gain()
    e_ss = -np.linalg.solve(A - L @ C, B[:, 0] * D_IN)
    assert e_ss[0] > 1e-3  # 2 mm: a quarter of the 1 % band, visible in the plot
    run = runs("observer")
    _, end = step_segments(run)[-1]  # the segment with the disturbance, up to its last sample
    k = end - 1
    assert run.t[k] > params("observer")["t_dist"] + 10
    np.testing.assert_allclose(estimation_error(run)[k], e_ss, rtol=1e-3)
    assert sig(run, "mass.z")[k] - sig(run, "ref.out")[k] == pytest.approx(e_ss[0], rel=1e-3)
    assert abs(sig(run, "obs.xhat")[k] - sig(run, "ref.out")[k]) < 1e-5


def test_dist_observer_zero_steady_error(runs):
    """HW D.14: dhat converges to the disturbance; the observation error is zero at the end of each step."""
    run = runs("dist_observer")
    e = estimation_error(run)
    assert np.abs(e[:at(run, 1.0), 1]).max() > 5e-3  # the disturbance from t = 0 gives an error to decay
    for a, b in step_segments(run):
        assert sig(run, "obs.dhat")[b - 100:b].mean() == pytest.approx(D_IN, abs=5e-3)
        assert np.abs(e[b - 100:b].mean(axis=0)).max() < 1e-3


# -- 3. robustness: 20 plants drawn with alpha = 0.2 ---------------------------------------------


@pytest.mark.parametrize("design", DESIGNS)
def test_robust_runs_are_stable(runs, design):
    """Every draw stays bounded and comes to rest at the end of each step (mean zdot over 1 s < 1 mm/s)."""
    run = runs(design, robust=True)
    state = run.signals[("mass", "state")]
    assert np.all(np.isfinite(state))
    assert np.abs(state[:, :, 0]).max() < 2 * Z_AMPLITUDE
    for a, b in step_segments(run):
        assert np.abs(state[b - 100:b, :, 1].mean(axis=0)).max() < 1e-3


def test_robust_draws_differ(runs):
    run = runs("statefeedback", robust=True)
    z = run.signals[("mass", "z")][at(run, 2.0), :, 0]
    assert np.unique(np.round(z, 9)).size == BATCH


@pytest.mark.parametrize("design", DESIGNS)
def test_robust_tracking(runs, design):
    """Every draw ends every step within 1 % of the 0.8 m step (mean over the last second). The plain
    observer has no disturbance estimate, so the model error leaves a steady observation error; it stays
    inside the band (at most about 4 mm)."""
    run = runs(design, robust=True)
    err = run.signals[("ref", "out")][:, :, 0] - run.signals[("mass", "z")][:, :, 0]
    for a, b in step_segments(run):
        assert np.abs(err[b - 100:b].mean(axis=0)).max() < 0.01 * 2 * Z_AMPLITUDE


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_robust_force_within_limit(runs, design):
    force = runs(design, robust=True).signals[("ctrl", "u")][:, :, 0]
    assert np.abs(force).max() < F_MAX


def test_robust_loopshape_just_saturates(runs):
    """Some draws touch the limit on the step against the disturbance, for at most 0.2 s."""
    run = runs("loopshape", robust=True)
    unsat = run.signals[("C", "out")][:, :, 0]
    assert np.all(np.abs(run.signals[("F", "out")]) <= F_MAX)
    assert (np.abs(unsat) > F_MAX).sum(axis=0).max() <= 20


# -- 4. loopshaping: margins and the HW D.18 bands ------------------------------------------------


def loop():
    return plant(), to_control(params("loopshape")["C"])


def test_loopshape_margins():
    """PM close to 60 deg (59.9 deg at 2.0 rad/s), GM 22 dB, closed loop stable."""
    import control as ct

    P, C = loop()
    gm, pm, wg, wc = ct.margin(P * C)
    assert pm == pytest.approx(60, abs=2)
    assert 20 * math.log10(gm) > 15
    assert 1.5 < wc < 2.5
    assert abs(abs(ct.evalfr(P * C, 1j * wc)) - 1) < 1e-6
    assert np.all(ct.feedback(P * C, 1).poles().real < 0)
    _, pm_pid, _, wc_pid = ct.margin(P * pid_tf())
    assert pm_pid > 75 and wc_pid == pytest.approx(1.6, abs=0.05)  # the PID's loop the design starts from


def test_loopshape_discrete_margins_agree():
    """The Tustin controller at Ts with the ZOH plant keeps the phase margin within 3 deg."""
    import control as ct

    P, C = loop()
    _, pm, _, _ = ct.margin(P * C)
    _, pm_d, *_ = ct.stability_margins(ct.sample_system(P, TS, "zoh") * ct.sample_system(C, TS, "tustin"),
                                       method="frd")
    assert abs(pm_d - pm) < 3


def test_loopshape_tracking_band():
    """Reference signals below 0.1 rad/s are tracked within 0.03: |S(jw)| = 1/|1 + PC| <= 0.03."""
    P, C = loop()
    w = np.logspace(-5, -1, 400)
    S = 1 / np.abs(1 + P(1j * w) * C(1j * w))
    assert S.max() <= 0.03
    S_pid = 1 / np.abs(1 + P(1j * w) * pid_tf()(1j * w))
    assert S_pid.max() > 0.03  # the PID alone does not meet it; the lag is needed


def test_loopshape_noise_band():
    """Noise above 500 rad/s reaches z attenuated by 0.001 or more: |T(jw)| <= 0.001."""
    P, C = loop()
    w = np.logspace(math.log10(500), 6, 400)
    L = P(1j * w) * C(1j * w)
    assert np.abs(L / (1 + L)).max() <= 0.001


def test_loopshape_rejects_constant_input_disturbances():
    """C has one pole at s = 0: the DC gain from an input disturbance to z is zero."""
    import control as ct

    P, C = loop()
    assert np.count_nonzero(np.isclose(ct.poles(C), 0, atol=1e-12)) == 1
    assert abs(ct.evalfr(P / (1 + P * C), 1e-8j)) < 1e-6


def test_prefilter_removes_the_peaking():
    """T = PC/(1 + PC) peaks at 1.3; with the prefilter |F T| <= 1 at every frequency, as for any pole up
    to 0.5 rad/s (0.7 peaks again)."""
    import control as ct

    P, C = loop()
    T = ct.feedback(P * C, 1)
    w = np.logspace(-3, 3, 4000)
    assert np.abs(T(1j * w)).max() > 1.25
    F = to_control(resolve_parameters({"p_F": params("loopshape")["p_F"], "F": "lpf(p_F)"})["F"])
    for G, bound in ((F, 1 + 1e-9), (lpf(0.5), 1 + 1e-6)):
        assert np.abs(G(1j * w) * T(1j * w)).max() <= bound
    assert np.abs(lpf(0.7)(1j * w) * T(1j * w)).max() > 1.01
