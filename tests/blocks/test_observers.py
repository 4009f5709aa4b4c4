"""Observer and DisturbanceObserver against transcriptions of the book's chapter 13-14
controllers, matrix exponentials and closed loops designed with python-control."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blocks.base import BlockError
from blocks.feedback import StateFeedback
from blocks.function import Function
from blocks.math import Gain, Sum
from blocks.observers import DisturbanceObserver, Observer
from tests.arm_model import ARM, TS, arm_model, arm_zoh
from tests.blockharness import prepare, simulate

PEND = {"m1": 0.25, "m2": 1.0, "l": 1.0, "g": 9.8, "b": 0.05}


# -- models and designs (python-control, from the stated constants) ---------------------------


def pendulum_model():
    m1, m2, l, g, b = (PEND[k] for k in ("m1", "m2", "l", "g", "b"))
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1],
                  [0, -m1 * g / m2, -b / m2, 0],
                  [0, 2 * (m1 + m2) * g / (m2 * l), 2 * b / (m2 * l), 0]], dtype=float)
    B = np.array([[0.0], [0.0], [1 / m2], [-2 / (m2 * l)]])
    C = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    return A, B, C


def second_order(wn, zeta):
    return [1, 2 * zeta * wn, wn**2]


def integrator_design(A, B, Cr, char_poly, integrator_pole):
    """The book's chapter-12 design: ``K1 = place(A1, B1, poles)``, ``K = K1[:n]``, ``ki = K1[n]``."""
    import control

    n = A.shape[0]
    A1 = np.block([[A, np.zeros((n, 1))], [-Cr, np.zeros((1, 1))]])
    B1 = np.vstack([B, [[0.0]]])
    K1 = control.place(A1, B1, np.roots(np.convolve(char_poly, np.poly([integrator_pole]))))
    return K1[:, :n], float(K1[0, n])


def observer_gain(A, C, char_poly):
    import control

    return control.place(A.T, C.T, np.roots(char_poly)).T


def disturbance_observer_gains(A, B, C, char_poly, dist_pole):
    """The book's chapter-14 design: ``L2 = place(A2', C2', poles)'``, ``L = L2[:n]``, ``Ld = L2[n:]``."""
    import control

    n, m = B.shape
    A2 = np.block([[A, B], [np.zeros((m, n + m))]])
    C2 = np.hstack([C, np.zeros((C.shape[0], m))])
    L2 = control.place(A2.T, C2.T, np.roots(np.convolve(char_poly, np.poly([dist_pole])))).T
    return L2[:n], L2[n:]


# -- plain-float transcriptions of the book's listings ----------------------------------------


def matvec(M, v):
    return [sum(a * b for a, b in zip(row, v)) for row in M]


def sat(u, limit):
    if u > limit:
        return limit
    if u < -limit:
        return -limit
    return u


class ArmObserverControl:
    """The book's chapter-13 ``arm_ctrl`` (observer-based control with integrator), in floats.

    Line by line: N Euler substeps of the observer with the delayed ``tau``
    and ``tau_e`` at the previous estimate, the integrator on ``theta_r -
    thetahat``, ``tau_unsat = tau_e - K xhat - ki integrator`` with ``tau_e``
    at the new estimate, saturation and the listing's anti-windup line
    (``sign = +1``; ``sign = -1`` is the corrected back-calculation).
    """

    def __init__(self, K, ki, L, Ts, tau_max, sign=1.0, N=10):
        A, B, C = arm_model()
        self.A, self.B, self.C = A.tolist(), B[:, 0].tolist(), C[0].tolist()
        self.K, self.ki, self.L = K[0].tolist(), ki, L[:, 0].tolist()
        self.Ts, self.tau_max, self.sign, self.N = Ts, tau_max, sign, N
        self.xhat = [0.0, 0.0]
        self.tau = 0.0
        self.integrator = 0.0
        self.error_d1 = 0.0

    def tau_e(self, theta):
        return ARM["m"] * ARM["g"] * (ARM["l"] / 2) * math.cos(theta)

    def __call__(self, theta_r, theta_m):
        tau_e = self.tau_e(self.xhat[0])
        for _ in range(self.N):
            Ax = matvec(self.A, self.xhat)
            innovation = theta_m - sum(c * x for c, x in zip(self.C, self.xhat))
            self.xhat = [x + self.Ts / self.N * (ax + b * (self.tau - tau_e) + l * innovation)
                         for x, ax, b, l in zip(self.xhat, Ax, self.B, self.L)]
        thetahat = self.xhat[0]
        error = theta_r - thetahat
        self.integrator = self.integrator + (self.Ts / 2) * (error + self.error_d1)
        self.error_d1 = error
        tau_e = self.tau_e(thetahat)
        tau_unsat = tau_e - sum(k * x for k, x in zip(self.K, self.xhat)) - self.ki * self.integrator
        self.tau = sat(tau_unsat, self.tau_max)
        if self.ki != 0:
            self.integrator = self.integrator + self.sign * self.Ts / self.ki * (self.tau - tau_unsat)
        return self.tau, list(self.xhat)


class PendulumDisturbanceObserverControl:
    """The book's chapter-14 ``pendulum_ctrl`` (disturbance observer and integrator), in floats.

    N substeps of ``xhat += Ts/N (A xhat + B (F + dhat) + L (y - C xhat))``
    then ``dhat += Ts/N Ld (y - C xhat)`` with the new ``xhat``; integrator on
    ``z_r - zhat``; ``F_unsat = -K xhat - ki integrator - dhat``; saturation;
    anti-windup line with ``sign`` as in :class:`ArmObserverControl`.
    """

    def __init__(self, K, ki, L, Ld, Ts, F_max, sign=1.0, N=10):
        A, B, C = pendulum_model()
        self.A, self.B, self.C = A.tolist(), B[:, 0].tolist(), C.tolist()
        self.K, self.ki, self.L, self.Ld = K[0].tolist(), ki, L.tolist(), Ld[0].tolist()
        self.Ts, self.F_max, self.sign, self.N = Ts, F_max, sign, N
        self.xhat = [0.0] * 4
        self.dhat = 0.0
        self.F = 0.0
        self.integrator = 0.0
        self.error_d1 = 0.0

    def __call__(self, z_r, z_m, theta_m):
        h = self.Ts / self.N
        for _ in range(self.N):
            innovation = [y - c for y, c in zip((z_m, theta_m), matvec(self.C, self.xhat))]
            Ax = matvec(self.A, self.xhat)
            Li = matvec(self.L, innovation)
            self.xhat = [x + h * (ax + b * (self.F + self.dhat) + li)
                         for x, ax, b, li in zip(self.xhat, Ax, self.B, Li)]
            innovation = [y - c for y, c in zip((z_m, theta_m), matvec(self.C, self.xhat))]
            self.dhat = self.dhat + h * sum(ld * e for ld, e in zip(self.Ld, innovation))
        zhat = self.xhat[0]
        error = z_r - zhat
        self.integrator = self.integrator + (self.Ts / 2) * (error + self.error_d1)
        self.error_d1 = error
        F_unsat = -sum(k * x for k, x in zip(self.K, self.xhat)) - self.ki * self.integrator - self.dhat
        self.F = sat(F_unsat, self.F_max)
        if self.ki != 0:
            self.integrator = self.integrator + self.sign * self.Ts / self.ki * (self.F - F_unsat)
        return self.F, list(self.xhat), self.dhat


# -- plants: the nonlinear equations of design-studies.md, RK4 over each Ts -------------------


def rk4_step(f, x, u, Ts, n=2):
    h = Ts / n
    for _ in range(n):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def arm_f(x, tau):
    """Arm, rows of ``x = [theta, thetadot]``, ``tau`` (batch, 1) including any disturbance."""
    m, l, g, b = (ARM[k] for k in ("m", "l", "g", "b"))
    theta, thetadot = x[:, 0], x[:, 1]
    thetaddot = 3 / (m * l**2) * (tau[:, 0] - b * thetadot - m * g * l / 2 * np.cos(theta))
    return np.stack([thetadot, thetaddot], axis=1)


def pendulum_f(x, F):
    m1, m2, l, g, b = (PEND[k] for k in ("m1", "m2", "l", "g", "b"))
    th, zd, thd = x[:, 1], x[:, 2], x[:, 3]
    a11, a12 = m1 + m2, m1 * l / 2 * np.cos(th)
    a22 = m1 * l**2 / 4
    r1 = m1 * l / 2 * thd**2 * np.sin(th) + F[:, 0] - b * zd
    r2 = m1 * g * l / 2 * np.sin(th)
    det = a11 * a22 - a12 * a12
    zdd = (a22 * r1 - a12 * r2) / det
    thdd = (a11 * r2 - a12 * r1) / det
    return np.stack([zd, thd, zdd, thdd], axis=1)


def nan(batch, width):
    """The engine's buffer for a signal not computed yet in this step: must not be read."""
    return np.full((batch, width), np.nan)


# -- the arm's chapter-13 observer-based controller ---------------------------------------------


def arm_ch13_design():
    A, B, C = arm_model()
    K, ki = integrator_design(A, B, C, second_order(5.5, 0.707), -1.0)
    L = observer_gain(A, C, second_order(10.0, 0.707))
    return K, ki, L


def run_arm(K, ki, L, theta_r, d, anti_windup, tau_max=1.0, book_sign=None):
    """The chapter-13 controller as blocks, stepped in the engine's order, on a batch of arms.

    Observer (u = tau - tau_e(xhat), kept for the next sample), Function for
    ``tau_e = m g l/2 cos(thetahat)``, Gain ``C`` for thetahat,
    StateFeedback with the ``ff`` input, Sum for ``tau - tau_e``. With
    ``book_sign``, the book's listing runs beside it, one controller per row,
    on plants of its own (rows ``batch ..`` of the plant state).
    """
    A, B, C = arm_model()
    batch = theta_r.shape[1]
    tau_e0 = ARM["m"] * ARM["g"] * ARM["l"] / 2
    # The book's delayed torque starts at 0, so the first observer input is 0 - tau_e(0).
    obs = prepare(Observer("obs", {"A": A, "B": B, "C": C, "L": L, "u0": -tau_e0}, TS), {}, batch)
    ff = prepare(Function("ff", {"expr": "m*g*l/2*cos(u[:, 0])", "width": 1,
                                 "params": {k: ARM[k] for k in ("m", "g", "l")}}, TS), {"in": 2}, batch)
    yhat = prepare(Gain("yhat", {"K": C}, TS), {"in": 2}, batch)
    ctrl = prepare(StateFeedback("ctrl", {"K": K, "ki": ki, "integrator": True, "feedforward": True,
                                          "limit": tau_max, "anti_windup": anti_windup}, TS), {}, batch)
    tilde = prepare(Sum("tilde", {"signs": "+-"}, TS), {"in1": 1, "in2": 1}, batch)
    books = [] if book_sign is None else [ArmObserverControl(K, ki, L, TS, tau_max, book_sign)
                                          for _ in range(batch)]
    x = np.zeros((batch + len(books), 2))
    out = {"tau": [], "xhat": [], "x": [], "book_tau": [], "book_xhat": []}
    for k in range(theta_r.shape[0]):
        t = k * TS
        y = x[:batch, :1]
        (xhat,) = obs.output(t, [nan(batch, 1), y])
        (tau_e,) = ff.output(t, [xhat])
        (thetahat,) = yhat.output(t, [xhat])
        tau_e = np.broadcast_to(tau_e, (batch, 1))
        ctrl_in = [theta_r[k], xhat, thetahat, tau_e]
        (tau,) = ctrl.output(t, ctrl_in)
        (u_tilde,) = tilde.output(t, [tau, tau_e])
        obs.update(t, [u_tilde, y])
        ctrl.update(t, ctrl_in)
        book = [book(float(theta_r[k, row, 0]), float(x[batch + row, 0])) for row, book in enumerate(books)]
        out["book_tau"].append([b[0] for b in book])
        out["book_xhat"].append([b[1] for b in book])
        out["tau"].append(tau.copy())
        out["xhat"].append(xhat.copy())
        out["x"].append(x[:batch].copy())
        x = rk4_step(arm_f, x, np.vstack([tau, np.reshape(out["book_tau"][-1], (-1, 1))]) + d, TS)
    return {name: np.array(v) for name, v in out.items()}


def arm_references(n_steps, batch):
    """Steps of 50, 20 and -30 deg, one per row, halved and reversed at 2.5 s."""
    amplitude = np.deg2rad([50.0, 20.0, -30.0])[:batch]
    r = np.zeros((n_steps, batch, 1))
    r[10:] = amplitude[:, None]
    r[250:] *= -0.5
    return r


@pytest.mark.parametrize("anti_windup, sign", [("back_calculation_book", 1.0), ("back_calculation", -1.0)])
def test_arm_chapter13_controller_matches_the_book_listing(anti_windup, sign):
    K, ki, L = arm_ch13_design()
    # a limit just above the gravity torque at theta = 0 (0.735 N m), so that every row saturates
    n_steps, batch, d, tau_max = 400, 3, 0.01, 0.75
    run = run_arm(K, ki, L, arm_references(n_steps, batch), d, anti_windup, tau_max, book_sign=sign)
    assert np.all(np.sum(np.abs(run["tau"][:, :, 0]) == tau_max, axis=0) > 10)
    np.testing.assert_allclose(run["tau"][:, :, 0], run["book_tau"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(run["xhat"], run["book_xhat"], rtol=0, atol=1e-10)


def test_arm_observer_error_decays_and_disturbance_leaves_a_steady_error():
    """Book HW A.13 (e): with the input disturbance 0.01 the observer error stays nonzero, and
    since the integrator drives the estimate to the reference, so does the tracking error."""
    K, ki, L = arm_ch13_design()
    references = arm_references(2000, 1)
    r = references[-1, 0, 0]
    for d in (0.0, 0.01):
        run = run_arm(K, ki, L, references, d, "back_calculation")
        x, xhat = run["x"][-1, 0], run["xhat"][-1, 0]
        assert xhat[0] == pytest.approx(r, abs=1e-5)
        if d == 0:
            assert np.abs(x - xhat).max() < 1e-4
        else:
            assert abs(x[0] - xhat[0]) > 5e-4
        assert x[0] - r == pytest.approx(x[0] - xhat[0], abs=1e-5)


# -- the pendulum's chapter-14 disturbance-observer controller ----------------------------------


def pendulum_ch14_design():
    A, B, C = pendulum_model()
    wn_th, wn_z, zeta = 2.2 / 0.5, 2.2 / 1.5, 0.707
    char_poly = np.convolve(second_order(wn_z, zeta), second_order(wn_th, zeta))
    K, ki = integrator_design(A, B, C[:1], char_poly, -1.0)
    obs_poly = np.convolve(second_order(10 * wn_z, zeta), second_order(10 * wn_th, zeta))
    L, Ld = disturbance_observer_gains(A, B, C, obs_poly, -1.0)
    return K, ki, L, Ld


@pytest.mark.parametrize("anti_windup, sign", [("back_calculation_book", 1.0), ("back_calculation", -1.0)])
def test_pendulum_chapter14_controller_matches_the_book_listing(anti_windup, sign):
    A, B, C = pendulum_model()
    K, ki, L, Ld = pendulum_ch14_design()
    n_steps, batch = 1500, 2
    d = np.array([[0.05], [-0.1]])
    z_r = np.zeros((n_steps, batch, 1))
    z_r[50:] = np.array([[1.0], [-0.5]])
    obs = prepare(DisturbanceObserver("obs", {"A": A, "B": B, "C": C, "L": L, "Ld": Ld}, TS), {}, batch)
    ctrl = prepare(StateFeedback("ctrl", {"K": K, "ki": ki, "integrator": True, "disturbance_input": True,
                                          "limit": 5.0, "anti_windup": anti_windup}, TS), {}, batch)
    books = [PendulumDisturbanceObserverControl(K, ki, L, Ld, TS, F_max=5.0, sign=sign) for _ in range(batch)]
    # rows 0, 1 are driven by the blocks, rows 2, 3 by the book's controllers
    x = np.zeros((2 * batch, 4))
    x[:, 1] = np.deg2rad([10.0, -5.0, 10.0, -5.0])
    out = {"F": [], "xhat": [], "dhat": [], "book": []}
    for k in range(n_steps):
        t = k * TS
        y = x[:batch, :2]
        xhat, dhat = obs.output(t, [nan(batch, 1), y])
        ctrl_in = [z_r[k], xhat, xhat[:, :1], dhat]
        (F,) = ctrl.output(t, ctrl_in)
        obs.update(t, [F, y])
        ctrl.update(t, ctrl_in)
        book = [b(float(z_r[k, row, 0]), float(x[batch + row, 0]), float(x[batch + row, 1]))
                for row, b in enumerate(books)]
        for name, value in (("F", F), ("xhat", xhat), ("dhat", dhat)):
            out[name].append(value.copy())
        out["book"].append([[b[0], *b[1], b[2]] for b in book])
        F_book = np.array([[b[0]] for b in book])
        x = rk4_step(pendulum_f, x, np.vstack([F, F_book]) + np.vstack([d, d]), TS)
    out = {name: np.array(v) for name, v in out.items()}
    assert np.all(np.any(np.abs(out["F"]) == 5.0, axis=0)), "every row must saturate |F| <= 5"
    np.testing.assert_allclose(out["F"][:, :, 0], out["book"][:, :, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(out["xhat"], out["book"][:, :, 1:5], rtol=0, atol=1e-9)
    np.testing.assert_allclose(out["dhat"][:, :, 0], out["book"][:, :, 5], rtol=0, atol=1e-9)
    # at rest the linearization is exact: the estimate converges to the input disturbance
    np.testing.assert_allclose(out["dhat"][-1], d, atol=2e-3)


# -- linear closed loops on the exact (zero-order-hold) discretization of the arm ----------------


def test_observer_based_integral_control_follows_the_continuous_design():
    """Digital implementation (ZOH plant, Euler observer, trapezoid) vs the continuous closed loop."""
    from scipy.linalg import expm

    A, B, C = arm_model()
    K, ki, L = arm_ch13_design()
    Ad, Bd = arm_zoh()
    n_steps, batch = 1500, 2
    r = np.array([[0.2], [-0.1]])
    obs = prepare(Observer("obs", {"A": A, "B": B, "C": C, "L": L}, TS), {}, batch)
    ctrl = prepare(StateFeedback("ctrl", {"K": K, "ki": ki, "integrator": True}, TS), {}, batch)
    x = np.zeros((batch, 2))
    ys, errors = [], []
    for k in range(n_steps):
        y = x @ C.T
        (xhat,) = obs.output(k * TS, [nan(batch, 1), y])
        (u,) = ctrl.output(k * TS, [r, xhat, xhat @ C.T])
        obs.update(k * TS, [u, y])
        ctrl.update(k * TS, [r, xhat, xhat @ C.T])
        ys.append(y)
        errors.append(np.abs(x - xhat).max())
        x = x @ Ad.T + u @ Bd.T
    ys = np.array(ys)[:, :, 0]
    # continuous closed loop [x, xhat, xI]: u = -K xhat - ki xI, xI' = r - C xhat
    Acl = np.block([[A, -B @ K, -B * ki],
                    [L @ C, A - B @ K - L @ C, -B * ki],
                    [np.zeros((1, 2)), -C, np.zeros((1, 1))]])
    aug = np.zeros((6, 6))
    aug[:5, :5] = Acl
    aug[4, 5] = 1.0
    step = expm(aug * TS)
    z = np.r_[np.zeros(5), 1.0]
    y_cont = np.empty(n_steps)
    for k in range(n_steps):
        y_cont[k] = z[0]
        z = step @ z
    for row in range(batch):
        np.testing.assert_allclose(ys[:, row], y_cont * r[row, 0], atol=0.005 * abs(r[row, 0]))
    assert errors[-1] < 1e-5 * max(errors)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_disturbance_observer_estimates_a_constant_input_disturbance(method):
    """Book fig. 14.5: no integrator, kr and the disturbance observer give zero steady error."""
    import control

    A, B, C = arm_model()
    Ad, Bd = arm_zoh()
    K = control.place(A, B, np.roots(second_order(2.2 / 0.2, 0.707)))
    kr = -1 / (C @ np.linalg.inv(A - B @ K) @ B)
    L, Ld = disturbance_observer_gains(A, B, C, second_order(10.0, 0.707), -5.5)
    d = np.array([[-0.3], [0.0], [0.2]])
    r = np.array([[0.5], [0.5], [-0.2]])
    batch, n_steps = 3, 1000
    common = {"A": A, "B": B, "C": C, "L": L, "method": method}
    dob = prepare(DisturbanceObserver("dob", {**common, "Ld": Ld}, TS), {}, batch)
    plain = prepare(Observer("obs", common, TS), {}, batch)
    ctrl = prepare(StateFeedback("ctrl", {"K": K, "kr": kr, "disturbance_input": True}, TS), {}, batch)
    x = np.zeros((batch, 2))
    for k in range(n_steps):
        y = x @ C.T
        xhat, dhat = dob.output(k * TS, [nan(batch, 1), y])
        (xhat_plain,) = plain.output(k * TS, [nan(batch, 1), y])
        (u,) = ctrl.output(k * TS, [r, xhat, dhat])
        dob.update(k * TS, [u, y])
        plain.update(k * TS, [u, y])
        x = x @ Ad.T + (u + d) @ Bd.T
    np.testing.assert_allclose(dhat, d, atol=1e-7)
    np.testing.assert_allclose(xhat, x, atol=1e-7)
    np.testing.assert_allclose(x @ C.T, r, atol=1e-7)
    # The plain observer, fed the same plant input, keeps an estimation error where d != 0.
    plain_error = np.abs(xhat_plain - x).max(axis=1)
    assert np.all((plain_error > 1e-3) == (d[:, 0] != 0))


# -- the discretization: free and forced responses --------------------------------------------


def observer_params(**extra):
    A, B, C = arm_model()
    return {"A": A, "B": B, "C": C, "L": observer_gain(A, C, second_order(10.0, 0.707)), **extra}


@pytest.mark.parametrize("substeps", [1, 10, 25])
def test_euler_free_response_is_the_power_of_the_euler_matrix(substeps):
    p = observer_params(x0=[0.3, -1.0], substeps=substeps)
    F = p["A"] - p["L"] @ p["C"]
    block = prepare(Observer("obs", p, TS), {}, 1)
    (xhat,) = simulate(block, lambda k, t: [0.0, 0.0], 50)
    step = np.linalg.matrix_power(np.eye(2) + TS / substeps * F, substeps)
    expected = [np.linalg.matrix_power(step, k + 1) @ p["x0"] for k in range(50)]
    np.testing.assert_allclose(xhat[:, 0], expected, rtol=1e-12, atol=1e-14)


def test_rk4_forced_response_matches_the_matrix_exponential():
    """Constant u, y and an equilibrium offset: x~hat' = F x~hat + B u~ + L y~, solved exactly."""
    from scipy.linalg import expm

    x_e, u_e = np.array([0.4, 0.0]), np.array([0.2])
    p = observer_params(x_e=x_e, u_e=u_e, x0=[1.0, 2.0], u0=0.7, method="rk4")
    A, B, C, L = (p[k] for k in "ABCL")
    block = prepare(Observer("obs", p, TS), {}, 1)
    u, y = 0.7, 0.9
    (xhat,) = simulate(block, lambda k, t: [u, y], 60)
    aug = np.zeros((3, 3))
    aug[:2, :2] = A - L @ C
    aug[:2, 2] = (B @ [u - u_e[0]] + L @ (np.array([y]) - C @ x_e))
    z0 = np.r_[np.array(p["x0"]) - x_e, 1.0]
    expected = [x_e + (expm(aug * (k + 1) * TS) @ z0)[:2] for k in range(60)]
    np.testing.assert_allclose(xhat[:, 0], expected, rtol=1e-10, atol=1e-12)


def test_disturbance_observer_rk4_free_response_matches_the_augmented_exponential():
    from scipy.linalg import expm

    A, B, C = arm_model()
    L, Ld = disturbance_observer_gains(A, B, C, second_order(10.0, 0.707), -5.5)
    block = prepare(DisturbanceObserver("dob", {"A": A, "B": B, "C": C, "L": L, "Ld": Ld, "x0": [0.5, 0],
                                                "d0": 0.3, "method": "rk4"}, TS), {}, 1)
    xhat, dhat = simulate(block, lambda k, t: [0.0, 0.0], 80)
    A2 = np.block([[A, B], [np.zeros((1, 3))]])
    C2 = np.hstack([C, np.zeros((1, 1))])
    F2 = A2 - np.vstack([L, Ld]) @ C2
    expected = np.array([expm(F2 * (k + 1) * TS) @ [0.5, 0.0, 0.3] for k in range(80)])
    np.testing.assert_allclose(xhat[:, 0], expected[:, :2], rtol=0, atol=1e-8)
    np.testing.assert_allclose(dhat[:, 0], expected[:, 2:], rtol=0, atol=1e-8)


@pytest.mark.parametrize("cls, extra", [(Observer, {}), (DisturbanceObserver, {"Ld": [[2.0, -1.0]]})])
@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_batch_rows_equal_separate_runs(cls, extra, method):
    A, B, C = pendulum_model()
    L = observer_gain(A, C, np.convolve(second_order(15, 0.7), second_order(40, 0.7)))
    params = {"A": A, "B": B, "C": C, "L": L, "method": method, "x0": [0.1, 0, 0, 0], **extra}
    rng = np.random.default_rng(3)
    n_steps, batch = 40, 4
    u = rng.normal(size=(n_steps, batch, 1))
    y = rng.normal(size=(n_steps, batch, 2))
    block = prepare(cls("o", params, TS), {}, batch)
    together = simulate(block, lambda k, t: [u[k], y[k]], n_steps, batch=batch)
    for row in range(batch):
        single = prepare(cls("o", params, TS), {}, 1)
        alone = simulate(single, lambda k, t: [u[k, row:row + 1], y[k, row:row + 1]], n_steps)
        for a, b in zip(together, alone):
            # equal to rounding: a batch and a single row take different BLAS kernels
            np.testing.assert_allclose(a[:, row], b[:, 0], rtol=1e-12, atol=1e-14)


# -- ports, feedthrough, order -----------------------------------------------------------------


def test_ports_and_feedthrough():
    A, B, C = pendulum_model()
    L = np.ones((4, 2))
    obs = Observer("o", {"A": A, "B": B, "C": C, "L": L}, TS)
    assert [(p.name, p.width) for p in obs.input_ports] == [("u", 1), ("y", 2)]
    assert [(p.name, p.width) for p in obs.output_ports] == [("xhat", 4)]
    assert obs.feedthrough == {("y", "xhat")}
    dob = DisturbanceObserver("d", {"A": A, "B": B, "C": C, "L": L, "Ld": [[1.0, 1.0]]}, TS)
    assert [(p.name, p.width) for p in dob.output_ports] == [("xhat", 4), ("dhat", 1)]
    assert dob.feedthrough == {("y", "xhat"), ("y", "dhat")}


def test_output_uses_the_previous_input_and_the_current_measurement():
    """xhat[0] from u0 and y[0]; xhat[1] from u[0] and y[1] (the book's delayed input)."""
    p = observer_params(u0=0.5, substeps=1)
    A, B, C, L = (p[k] for k in "ABCL")
    block = prepare(Observer("obs", p, TS), {}, 1)
    (x0,) = block.output(0.0, [nan(1, 1), np.array([[0.1]])])
    np.testing.assert_allclose(x0[0], TS * (B[:, 0] * 0.5 + L[:, 0] * 0.1))
    block.update(0.0, [np.array([[-2.0]]), np.array([[0.1]])])
    (x1,) = block.output(TS, [nan(1, 1), np.array([[0.3]])])
    expected = x0[0] + TS * (A @ x0[0] + B[:, 0] * -2.0 + L[:, 0] * (0.3 - C[0] @ x0[0]))
    np.testing.assert_allclose(x1[0], expected)


def test_loop_through_the_observer_input_is_not_algebraic(tmp_path):
    """Engine: plant -> observer -> state feedback -> plant and -> observer.u loads and runs."""
    import json

    from runner.diagram.load import load
    from runner.simulation import simulate as run

    A, B, C = arm_model()
    K, ki, L = arm_ch13_design()
    doc = {
        "name": "arm_observer", "Ts": TS, "t_final": 8.0,
        "blocks": {
            "ref": {"type": "Step", "params": {"amplitude": 0.3, "t_step": 0.1}},
            "plant": {"type": "StateSpace", "params": {"A": A.tolist(), "B": B.tolist(), "C": np.eye(2).tolist(),
                                                       "method": "zoh"}},
            "sensor": {"type": "Gain", "params": {"K": C.tolist()}},
            "obs": {"type": "Observer", "params": {"A": A.tolist(), "B": B.tolist(), "C": C.tolist(),
                                                   "L": L.tolist()}},
            "yhat": {"type": "Gain", "params": {"K": C.tolist()}},
            "ctrl": {"type": "StateFeedback", "params": {"K": K.tolist(), "ki": ki, "integrator": True}},
        },
        "connections": [
            ["ref.out", "ctrl.r"], ["plant.out", "sensor.in"], ["sensor.out", "obs.y"],
            ["obs.xhat", "yhat.in"], ["obs.xhat", "ctrl.x"], ["yhat.out", "ctrl.y"],
            {"from": "ctrl.u", "to": ["plant.in", "obs.u"]},
        ],
    }
    path = tmp_path / "d.json"
    path.write_text(json.dumps(doc))
    diagram = load(path)
    result = run(diagram, record=[("plant", "out"), ("obs", "xhat")])
    assert result.status == "ok"
    x, xhat = result.signals[("plant", "out")][:, 0], result.signals[("obs", "xhat")][:, 0]
    assert abs(x[-1, 0] - 0.3) < 1e-3
    assert np.abs(x[-1] - xhat[-1]).max() < 1e-3


# -- parameter errors ----------------------------------------------------------------------------


A2 = [[0.0, 1.0], [0.0, -0.7]]
GOOD = {"A": A2, "B": [[0.0], [66.7]], "C": [[1.0, 0.0]], "L": [[13.5], [91.0]]}


@pytest.mark.parametrize("cls, change, param, message", [
    (Observer, {"A": [[0.0, 1.0]]}, "A", "parameter 'A' must be a nonempty square matrix, got 1x2"),
    (Observer, {"B": [0.0, 66.7]}, "B",
     r"parameter 'B' must have 2 rows \(A is 2x2\), got 1 \(write a column as \[\[b1\], \[b2\], ...\]\)"),
    (Observer, {"C": [[1.0, 0.0, 0.0]]}, "C", r"parameter 'C' must have 2 columns \(A is 2x2\), got 3"),
    (Observer, {"L": [13.5, 91.0]}, "L",
     r"parameter 'L' must be 2x1 \(rows of A x rows of C\), got 1x2 \(write a column as \[\[l1\], \[l2\], ...\]\)"),
    (Observer, {"L": [[1.0, 2.0], [3.0, 4.0]]}, "L", r"parameter 'L' must be 2x1 \(rows of A x rows of C\), got 2x2"),
    (Observer, {"A": [[0.0, float("nan")], [0.0, 1.0]]}, "A", "parameter 'A' must be finite"),
    (Observer, {"x_e": [0.0, 0.0, 0.0]}, "x_e", r"parameter 'x_e' must have 2 elements \(A is 2x2\), got 3"),
    (Observer, {"u_e": [0.0, 1.0]}, "u_e", r"parameter 'u_e' must have 1 elements \(B has 1 columns\), got 2"),
    (Observer, {"x0": [1.0, 2.0, 3.0]}, "x0", r"parameter 'x0' must have 2 elements \(A is 2x2\), got 3"),
    (Observer, {"u0": [1.0, 2.0]}, "u0", r"parameter 'u0' must have 1 elements \(B has 1 columns\), got 2"),
    (Observer, {"substeps": 0}, "substeps", "parameter 'substeps' must be at least 1, got 0"),
    (Observer, {"method": "tustin"}, "method", "parameter 'method' must be one of 'euler', 'rk4', got 'tustin'"),
    (DisturbanceObserver, {}, "Ld", "missing parameter 'Ld'"),
    (DisturbanceObserver, {"Ld": [[1.0, 2.0]]}, "Ld",
     r"parameter 'Ld' must be 1x1 \(columns of B x rows of C\), got 1x2"),
    (DisturbanceObserver, {"Ld": 1.0, "d0": [1.0, 2.0]}, "d0",
     r"parameter 'd0' must have 1 elements \(B has 1 columns\), got 2"),
])
def test_parameter_errors(cls, change, param, message):
    with pytest.raises(BlockError, match=f"^{message}$") as info:
        cls("o", {**GOOD, **change}, TS)
    assert info.value.param == param


@pytest.mark.parametrize("cls, extra", [(Observer, {}), (DisturbanceObserver, {"Ld": 1.0})])
@pytest.mark.parametrize("widths, port, message", [
    ({"u": 2, "y": 1}, "u", "input 'u' has width 2, but B has 1 columns"),
    ({"u": 1, "y": 2}, "y", "input 'y' has width 2, but C has 1 rows"),
])
def test_width_errors_name_the_port(cls, extra, widths, port, message):
    block = cls("o", {**GOOD, **extra}, TS)
    with pytest.raises(BlockError, match=f"^{message}$") as info:
        block.infer_widths(widths)
    assert info.value.port == port
