"""The design-study catalog for study C, the satellite with a flexible panel (HW C.12-C.14).

Every diagram ``diagrams/satellite_<design>.json`` is checked against numbers
computed here, independently of the code under test:

1. gains: the integrator-augmented model written from the constants of
   design-studies.md (A from Js, Jp, k, b; B = [0; 0; 1/Js; 0]; Cr = [0, 1, 0, 0])
   and the tuning values stated in the diagrams' descriptions give, with
   Ackermann's formula (``control.acker``, a different algorithm from the
   diagrams' ``place``), the diagrams' [K, ki]; the observer gains place the
   eigenvalues of A - L C (of A2 - L2 C2 for the disturbance observer) at the
   designed poles (``numpy.linalg.eigvals``);
2. the run against a hand-written simulation of the book's controller listing
   (chapters 12-14: dirty derivatives, trapezoidal integrator, the observer's
   10 Euler substeps with the torque of the previous sample, the plant as the
   exact zero-order-hold discretization of the linear model): the diagrams
   compute exactly that loop;
3. behaviour (alpha = 0): rise time within 20 % of tr_phi, overshoot that of
   zeta = 0.707 within 2 points, |tau| < 5 N m (never saturated), zero
   steady-state error at the end of every step (within 2e-3 rad, 0.4 % of the
   30 deg step) with the integrator despite the 1 N m disturbance, the
   estimation error decaying to zero, the plain observer's steady estimation
   error under the disturbance equal to -(A - L C)^-1 B d, and the disturbance
   observer's zero error and dhat = d;
4. robustness: one batch of 20 plants drawn with alpha = 0.2 per diagram, every
   run finite and every step ending within 1 % of the step (5.2e-3 rad).

The flagship ``satellite_loopshape`` has its own tests (test_flagship.py); here
it is only loaded with the rest of the catalog.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from runner.diagram.load import load
from runner.simulation import simulate
from tests.catalog_support import pair

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"

# design-studies.md, section C, written out again on purpose.
JS, JP, K_SPRING, B_DAMP = 5.0, 1.0, 0.15, 0.05
TAU_MAX = 5.0
TS = 0.01
SIGMA = 0.05
PHI_STEP = 30 * math.pi / 180
D_IN = 1.0
NOISE_STD = 0.001
N_EULER = 10

# The tuning of the diagrams (their descriptions): tr_th, tr_phi, zeta, integrator pole.
TR_TH, TR_PHI, ZETA, P_I = 1.5, 4.0, 0.707, -2.0
OBS_FACTOR = {"observer": 10.0, "dist_observer": 5.0}
DIST_POLE = -1.0
PERIOD_STEPS = 5000  # the 50 s period of the phi_r square wave
DELAY_STEPS = {"statefeedback": 0, "observer": 1000, "dist_observer": 1000}
T_DIST_STEP = 5000  # satellite_observer: the disturbance switches on at t = 50 s
X0_OBSERVER = np.array([math.pi / 180, 0.0, 0.0, 0.0])

BATCH = 20
SEG_TOL = 0.01 * PHI_STEP  # robustness: every step ends within 1 % of the step
SS_TOL = 2e-3  # nominal: steady-state error [rad], 0.4 % of the step


def path(design: str) -> Path:
    return DIAGRAMS / f"satellite_{design}.json"


def model():
    A = np.array([
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [-K_SPRING / JS, K_SPRING / JS, -B_DAMP / JS, B_DAMP / JS],
        [K_SPRING / JP, -K_SPRING / JP, B_DAMP / JP, -B_DAMP / JP],
    ])
    B = np.array([[0.0], [0.0], [1 / JS], [0.0]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    Cr = np.array([[0.0, 1.0, 0.0, 0.0]])
    return A, B, C, Cr


def controller_poles() -> np.ndarray:
    return np.concatenate([pair(2.2 / TR_TH, ZETA), pair(2.2 / TR_PHI, ZETA), [P_I]])


def observer_poles(design: str) -> np.ndarray:
    f = OBS_FACTOR[design]
    return np.concatenate([pair(f * 2.2 / TR_TH, ZETA), pair(f * 2.2 / TR_PHI, ZETA)])


def controller_gains():
    """[K, ki] by Ackermann's formula on A1 = [[A, 0], [-Cr, 0]], B1 = [B; 0] (book eq. 12.1)."""
    import control as ct

    A, B, _, Cr = model()
    A1 = np.block([[A, np.zeros((4, 1))], [-Cr, np.zeros((1, 1))]])
    B1 = np.vstack([B, [[0.0]]])
    K1 = np.atleast_2d(np.asarray(ct.acker(A1, B1, controller_poles()), dtype=float))
    return K1[:, :4], float(K1[0, 4]), A1, B1


def overshoot_for(zeta: float) -> float:
    return 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))


def zoh(A, B, Ts):
    """Exact zero-order-hold discretization (expm of the augmented matrix)."""
    from scipy.linalg import expm

    n, m = B.shape
    E = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * Ts)
    return E[:n, :n], E[:n, n:]


def square_wave(k: int, delay: int) -> float:
    return PHI_STEP if (k - delay) % PERIOD_STEPS < PERIOD_STEPS // 2 else 0.0


# -- the diagrams, loaded and run once each -----------------------------------------------------

RECORD = [("satellite", "state"), ("satellite", "phi"), ("phi_ref", "out"), ("ctrl", "u")]
RECORD_OBS = RECORD + [("obs", "xhat")]
RECORD_DO = RECORD_OBS + [("obs", "dhat"), ("noise", "out")]
RECORDS = {"statefeedback": RECORD, "observer": RECORD_OBS, "dist_observer": RECORD_DO}


def run(design: str, batch: int = 1, **overrides):
    diagram = load(path(design), overrides=overrides)
    result = simulate(diagram, record=RECORDS[design], batch=batch)
    assert result.status == "ok", result.error
    return diagram, result


@pytest.fixture(scope="module")
def nominal():
    """Each diagram as shipped but with the exact parameters (alpha = 0)."""
    cache = {}

    def get(design: str):
        if design not in cache:
            cache[design] = run(design, alpha=0.0)
        return cache[design]

    return get


def sig(result, block: str, port: str, row: int = 0) -> np.ndarray:
    v = result.signals[(block, port)][:, row]
    return v[:, 0] if v.shape[1] == 1 else v


def segments(ref: np.ndarray):
    """(start, end) sample indices of the constant pieces of a reference."""
    edges = np.flatnonzero(np.abs(np.diff(ref)) > 1e-12) + 1
    bounds = np.concatenate([[0], edges, [len(ref)]])
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b - a > 1]


def step_segments(ref, y):
    """The segments in which the reference steps the output to a new level."""
    return [(a, b) for a, b in segments(ref) if abs(ref[a] - y[a]) > 0.5 * PHI_STEP]


def rise_and_overshoot(t, y, start, target):
    z = (y - start) / (target - start)
    i10 = np.flatnonzero(z >= 0.1)[0]
    i90 = np.flatnonzero(z >= 0.9)[0]
    return t[i90] - t[i10], max(100 * (z.max() - 1), 0.0)


# -- 0. the catalog loads -----------------------------------------------------------------------


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer", "loopshape"])
def test_diagram_loads(design):
    diagram = load(path(design))
    assert diagram.name == f"satellite_{design}"
    assert diagram.Ts == TS
    assert diagram.blocks["satellite"].p["Js"] == JS


# -- 1. gains -----------------------------------------------------------------------------------


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_controller_gains_recomputed(design):
    K, ki, A1, B1 = controller_gains()
    diagram = load(path(design))
    p = diagram.parameters
    np.testing.assert_allclose(p["K"], K, rtol=1e-8)
    assert p["ki"] == pytest.approx(ki, rel=1e-8)
    ctrl = diagram.blocks["ctrl"].p
    np.testing.assert_allclose(ctrl["K"], K, rtol=1e-8)
    assert float(np.asarray(ctrl["ki"]).item()) == pytest.approx(ki, rel=1e-8)
    assert ctrl["limit"].item() == TAU_MAX
    assert bool(p["controllable"])
    K1 = np.hstack([K, [[ki]]])
    got = np.sort_complex(np.linalg.eigvals(A1 - B1 @ K1))
    np.testing.assert_allclose(got, np.sort_complex(controller_poles()), atol=1e-8)


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_model_is_the_constants(design):
    p = load(path(design)).parameters
    A, B, _, Cr = model()
    np.testing.assert_allclose(p["A"], A, rtol=1e-15)
    np.testing.assert_allclose(p["B"], B, rtol=1e-15)
    np.testing.assert_array_equal(p["Cr"], Cr)


def test_observer_gain_places_the_observer_poles():
    import control as ct

    A, _, C, _ = model()
    diagram = load(path("observer"))
    L = np.asarray(diagram.blocks["obs"].p["L"])
    poles = observer_poles("observer")
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A - L @ C)), np.sort_complex(poles), atol=1e-8)
    np.testing.assert_allclose(L, np.asarray(ct.place(A.T, C.T, poles)).T, rtol=1e-8)
    assert bool(diagram.parameters["observable"])


def test_disturbance_observer_gains_place_the_augmented_poles():
    import control as ct

    A, B, C, _ = model()
    A2 = np.block([[A, B], [np.zeros((1, 5))]])
    C2 = np.hstack([C, np.zeros((2, 1))])
    diagram = load(path("dist_observer"))
    L = np.asarray(diagram.blocks["obs"].p["L"])
    Ld = np.asarray(diagram.blocks["obs"].p["Ld"])
    L2 = np.vstack([L, Ld])
    poles = np.concatenate([observer_poles("dist_observer"), [DIST_POLE]])
    got = np.sort_complex(np.linalg.eigvals(A2 - L2 @ C2))
    np.testing.assert_allclose(got, np.sort_complex(poles), atol=1e-8)
    np.testing.assert_allclose(L2, np.asarray(ct.place(A2.T, C2.T, poles)).T, rtol=1e-8)


# -- 2. the run is the book's loop --------------------------------------------------------------


class BookController:
    """The chapter 12-14 ``satellite_ctrl`` listings, line by line, for one run."""

    def __init__(self, design: str, L=None, Ld=None):
        self.design = design
        self.K, self.ki, _, _ = controller_gains()
        self.A, self.B, self.C, _ = model()
        self.L, self.Ld = L, Ld
        self.beta = (2 * SIGMA - TS) / (2 * SIGMA + TS)
        self.thetadot = self.phidot = self.theta_d1 = self.phi_d1 = 0.0
        self.xhat = np.zeros(4)
        self.dhat = 0.0
        self.tau = 0.0  # persistent: the observer uses the previous torque
        self.integrator = self.error_d1 = 0.0

    def __call__(self, phi_r: float, y: np.ndarray, phi_true: float) -> float:
        if self.design == "statefeedback":
            theta, phi = y
            self.thetadot = self.beta * self.thetadot + (1 - self.beta) / TS * (theta - self.theta_d1)
            self.phidot = self.beta * self.phidot + (1 - self.beta) / TS * (phi - self.phi_d1)
            self.theta_d1, self.phi_d1 = theta, phi
            x = np.array([theta, phi, self.thetadot, self.phidot])
            integrated = phi
        else:
            for _ in range(N_EULER):
                innovation = y - self.C @ self.xhat
                self.xhat = self.xhat + TS / N_EULER * (self.A @ self.xhat + self.B[:, 0] * (self.tau + self.dhat)
                                                        + self.L @ innovation)
                if self.Ld is not None:
                    self.dhat = self.dhat + TS / N_EULER * (self.Ld @ (y - self.C @ self.xhat))[0]
            x = self.xhat
            # satellite_observer integrates the measured phi, the disturbance observer phihat (book)
            integrated = phi_true if self.design == "observer" else self.xhat[1]
        error = phi_r - integrated
        self.integrator += TS / 2 * (error + self.error_d1)
        self.error_d1 = error
        tau_unsat = float(-(self.K @ x)[0] - self.ki * self.integrator - self.dhat)
        assert abs(tau_unsat) < TAU_MAX  # the comparison holds while unsaturated
        self.tau = tau_unsat
        return tau_unsat


def book_run(design: str, n_steps: int, diagram, noise=None) -> dict:
    A, B, _, _ = model()
    Phi, Gamma = zoh(A, B, TS)
    obs = diagram.blocks.get("obs")  # its gains are checked against the poles above
    L = None if obs is None else np.asarray(obs.p["L"])
    Ld = np.asarray(obs.p["Ld"]) if design == "dist_observer" else None
    ctrl = BookController(design, L, Ld)
    x = X0_OBSERVER.copy() if design == "observer" else np.zeros(4)
    out = {"state": np.empty((n_steps + 1, 4)), "tau": np.empty(n_steps + 1), "xhat": np.empty((n_steps + 1, 4))}
    for k in range(n_steps + 1):
        y = x[:2] + (noise[k] if noise is not None else 0.0)
        tau = ctrl(square_wave(k, DELAY_STEPS[design]), y, x[1])
        d = D_IN if (design != "observer" or k >= T_DIST_STEP) else 0.0
        out["state"][k], out["tau"][k], out["xhat"][k] = x, tau, ctrl.xhat
        x = Phi @ x + Gamma[:, 0] * (tau + d)
    return out


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_run_is_the_book_listing(nominal, design):
    diagram, result = nominal(design)
    n = len(result.t) - 1
    noise = sig(result, "noise", "out") if design == "dist_observer" else None
    book = book_run(design, n, diagram, noise)
    ref = np.array([square_wave(k, DELAY_STEPS[design]) for k in range(n + 1)])
    np.testing.assert_array_equal(sig(result, "phi_ref", "out"), ref)
    np.testing.assert_allclose(sig(result, "ctrl", "u"), book["tau"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(sig(result, "satellite", "state"), book["state"], rtol=0, atol=1e-9)
    if design != "statefeedback":
        np.testing.assert_allclose(sig(result, "obs", "xhat"), book["xhat"], rtol=0, atol=1e-9)


# -- 3. behaviour -------------------------------------------------------------------------------


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_rise_time_and_overshoot(nominal, design):
    _, result = nominal(design)
    t, ref, phi = result.t, sig(result, "phi_ref", "out"), sig(result, "satellite", "phi")
    measured = [rise_and_overshoot(t[a:b] - t[a], phi[a:b], phi[a], ref[a]) for a, b in step_segments(ref, phi)]
    assert len(measured) == 4
    for rise, overshoot in measured:
        assert rise == pytest.approx(TR_PHI, rel=0.2)
        assert abs(overshoot - overshoot_for(ZETA)) < 2.0


def test_rise_time_is_the_designed_closed_loop():
    """The all-pole closed loop of the placed poles rises in tr_phi (the integrator pole is fast enough)."""
    import control as ct

    K, ki, A1, B1 = controller_gains()
    K1 = np.hstack([K, [[ki]]])
    closed = ct.ss(A1 - B1 @ K1, [[0], [0], [0], [0], [1]], [[0, 1, 0, 0, 0]], 0)
    info = ct.step_info(closed, T=np.arange(0, 60, 0.001), RiseTimeLimits=(0.1, 0.9))
    assert info["RiseTime"] == pytest.approx(TR_PHI, rel=0.05)
    assert info["Overshoot"] == pytest.approx(overshoot_for(ZETA), abs=0.5)


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_torque_within_its_limit(nominal, design):
    _, result = nominal(design)
    assert np.max(np.abs(sig(result, "ctrl", "u"))) < TAU_MAX


@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_zero_steady_state_error_despite_the_disturbance(nominal, design):
    _, result = nominal(design)
    ref, phi = sig(result, "phi_ref", "out"), sig(result, "satellite", "phi")
    ends = [b - 1 for _, b in step_segments(ref, phi)]
    assert len(ends) == 4
    for k in ends:
        assert abs(ref[k] - phi[k]) < SS_TOL
    theta = sig(result, "satellite", "state")[:, 0]
    last = result.t > result.t[-1] - 5.0  # the mean: the disturbance observer's torque carries noise
    assert abs(np.mean(theta[last] - phi[last])) < SS_TOL  # body and panel aligned, the spring unloaded


def test_observer_error_decays_then_the_disturbance_biases_it(nominal):
    diagram, result = nominal("observer")
    e = sig(result, "satellite", "state") - sig(result, "obs", "xhat")
    assert np.max(np.abs(e[0])) == pytest.approx(X0_OBSERVER[0], rel=0.2)  # starts off by the 1 deg
    assert np.max(np.abs(e[3499])) < 1e-5  # end of the first up-step
    assert np.max(np.abs(e[T_DIST_STEP - 1])) < 1e-4  # 15 s after the down-step, just before the disturbance
    A, B, C, _ = model()
    L = np.asarray(diagram.blocks["obs"].p["L"])
    e_ss = -np.linalg.solve(A - L @ C, B[:, 0] * D_IN)  # e' = (A - L C) e + B d at rest
    assert np.max(np.abs(e_ss)) > 1e-2
    np.testing.assert_allclose(e[-1], e_ss, rtol=1e-3, atol=1e-7)


@pytest.fixture(scope="module")
def noiseless():
    """satellite_dist_observer with the sensor noise off, exact parameters."""
    return run("dist_observer", alpha=0.0, noise_std=0.0)


def test_disturbance_observer_error_decays_to_zero_with_the_disturbance(noiseless):
    _, result = noiseless
    e = sig(result, "satellite", "state") - sig(result, "obs", "xhat")
    dhat = sig(result, "obs", "dhat")
    assert abs(dhat[0]) < 0.1  # starts at 0, the disturbance is 1 N m
    assert np.max(np.abs(e[999])) < 1e-4  # after the 10 s at rest (the disturbance pole is -1)
    for k in (3499, 5999, 8499, len(result.t) - 1):  # ends of the half periods
        assert np.max(np.abs(e[k])) < 1e-5
        assert dhat[k] == pytest.approx(D_IN, abs=1e-4)


def test_disturbance_observer_with_noise(nominal):
    _, result = nominal("dist_observer")
    t = result.t
    e = sig(result, "satellite", "state") - sig(result, "obs", "xhat")
    dhat = sig(result, "obs", "dhat")
    noise = sig(result, "noise", "out")
    assert np.std(noise) == pytest.approx(NOISE_STD, rel=0.05)
    for a in (25.0, 50.0, 75.0, 100.0):  # the settled last 10 s of each half period
        window = (t >= a) & (t < a + 10.0)
        assert np.max(np.abs(e[window].mean(axis=0))) < 5e-4
        assert dhat[window].mean() == pytest.approx(D_IN, abs=0.01)


# -- 4. robustness ------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("design", ["statefeedback", "observer", "dist_observer"])
def test_twenty_uncertain_plants_track(design):
    diagram, result = run(design, batch=BATCH, alpha=0.2)
    Js = diagram.blocks["satellite"].values["Js"]
    assert np.ptp(Js) > 0.2 * JS  # the rows are different plants
    ref = sig(result, "phi_ref", "out")
    phi = result.signals[("satellite", "phi")][:, :, 0]
    assert np.all(np.isfinite(result.signals[("satellite", "state")]))
    for _, b in segments(ref):
        assert np.max(np.abs(ref[b - 1] - phi[b - 1])) < SEG_TOL
