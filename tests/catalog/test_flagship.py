"""The flagship diagram (design study C.18, satellite loopshaping) does what the book asks.

Every number is computed again here, independently of the code under test:

- the gains, from the physical constants of design-studies.md with the book's
  method (``wn = 2.2/tr``; the C.8 outer-loop coefficient equations, solved with
  ``numpy.linalg.solve``). design-studies.md quotes kD_phi ~ 2.59, but the book's
  method on the stated constants (Jp = 1, k = 0.15, b = 0.05, tr_phi = 10 s,
  zeta_phi = 0.9) gives kD_phi = 2.8996, which is what the test recomputes and
  what the diagram uses (the constants are authoritative, printed gains are not);
- stability on the full 4-state plant, continuous and discrete (python-control,
  state-space interconnection, so no pole-zero cancellation can hide a pole);
- loop margins with ``control.margin``;
- a hand-written simulation of the same loop: Tustin difference equations from
  ``scipy.signal.cont2discrete``, the book's dirty-derivative recurrence, the
  square wave from integer step arithmetic, and the plant integrated by
  ``solve_ivp`` over each sample period with the torque held;
- the behaviour: zero steady-state error, the torque limit, body and panel
  settling together, and the ``runner run`` command line writing the MCAP log.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runner import read_log
from runner.diagram.load import load
from runner.simulation import simulate
from runner.diagram.parameters import resolve_parameters
from runner.diagram.transfer_function import TransferFunction

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"

# design-studies.md, section C, written out again on purpose.
JS, JP, K, B = 5.0, 1.0, 0.15, 0.05
TAU_MAX = 5.0
TS = 0.01
SIGMA = 0.05
TR_TH, ZETA_TH = 1.0, 0.707
TR_PHI, ZETA_PHI = 10 * TR_TH, 0.9
KDC_TH = 1.0  # DC gain of the inner PD loop seen by the outer design (C.8)
PHI_STEP = 30 * math.pi / 180
PERIOD_STEPS = 10_000  # the reference's 100 s period in steps of Ts
T_FINAL_STEPS = 20_000
BATCH = 2

RECORD = [("satellite", "theta"), ("satellite", "phi"), ("satellite", "state"), ("tau", "out"),
          ("tau_unsat", "out"), ("phi_ref", "out")]


def book_kD_theta() -> float:
    """C.8 inner PD: ``(Js+Jp) s^2 + kD s + kP`` matched to ``s^2 + 2 zeta wn s + wn^2``."""
    wn = 2.2 / TR_TH
    return 2 * ZETA_TH * wn * (JS + JP)


def outer_characteristic(kP: float, kD: float) -> np.ndarray:
    """``Jp (den P_out + kDC num P_out (kP + kD s))``: the outer closed loop, times Jp."""
    num_out = np.array([B, K])  # Jp * (b/Jp s + k/Jp)
    den_out = np.array([JP, B, K])  # Jp * (s^2 + b/Jp s + k/Jp)
    return np.polyadd(den_out, KDC_TH * np.polymul(num_out, [kD, kP]))


def outer_residual(kP: float, kD: float) -> np.ndarray:
    """Characteristic polynomial minus ``(Jp + b kD)(s^2 + 2 zeta wn s + wn^2)``: zero at the design."""
    wn = 2.2 / TR_PHI
    leading = JP + B * KDC_TH * kD
    return outer_characteristic(kP, kD) - leading * np.array([1.0, 2 * ZETA_PHI * wn, wn**2])


def book_outer_pd() -> tuple[float, float]:
    """(kP_phi, kD_phi) from the C.8 coefficient equations.

    The residual is affine in (kP, kD) and its s^2 coefficient vanishes
    identically, so its s^1 and s^0 coefficients are two linear equations;
    their matrix and right-hand side are read off the residual itself.
    """
    r0 = outer_residual(0.0, 0.0)
    M = np.column_stack([outer_residual(1.0, 0.0) - r0, outer_residual(0.0, 1.0) - r0])
    assert np.allclose(M[0], 0.0, atol=1e-15)
    kP, kD = np.linalg.solve(M[1:], -r0[1:])
    return float(kP), float(kD)


def book_tfs() -> dict:
    """Cin, Cout and F as the book writes them (design-studies.md C.18)."""
    import control as ct

    s = ct.tf("s")
    return {"Cin": 30 * 10 / (s + 10), "Cout": 0.5 * (s + 0.4) / s * 3 / (s + 3), "F": 0.8 / (s + 0.8)}


def satellite_AB() -> tuple[np.ndarray, np.ndarray]:
    """The linear model of design-studies.md C, state [theta, phi, thetadot, phidot]."""
    A = np.array([
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [-K / JS, K / JS, -B / JS, B / JS],
        [K / JP, -K / JP, B / JP, -B / JP],
    ])
    Bm = np.array([[0.0], [0.0], [1 / JS], [0.0]])
    return A, Bm


def satellite_rhs(t, x, tau):
    theta, phi, thetadot, phidot = x
    coupling = B * (thetadot - phidot) + K * (theta - phi)
    return [thetadot, phidot, (tau - coupling) / JS, coupling / JP]


# -- fixtures: the diagram's parameters, one engine run, one reference run ----------------------


@pytest.fixture(scope="module")
def params() -> dict:
    """The diagram's parameters, transfer functions as python-control's (the checks below use it)."""
    doc = json.loads(FLAGSHIP.read_text(encoding="utf-8"))
    return {name: value.to_control() if isinstance(value, TransferFunction) else value
            for name, value in resolve_parameters(doc["parameters"]).items()}


@pytest.fixture(scope="module")
def diagram():
    return load(FLAGSHIP)


@pytest.fixture(scope="module")
def run(diagram):
    result = simulate(diagram, record=RECORD, batch=BATCH)
    assert result.status == "ok", result.error
    assert result.steps == T_FINAL_STEPS + 1
    return result


def signal(run, port: str, row: int = 0) -> np.ndarray:
    block, name = port.split(".")
    return run.signals[(block, name)][:, row, 0]


class DifferenceEquation:
    """``a0 y[k] + a1 y[k-1] + ... = b0 u[k] + b1 u[k-1] + ...`` from the Tustin transform of ``G(s)``."""

    def __init__(self, G, Ts: float):
        from scipy.signal import cont2discrete

        numd, dend, _ = cont2discrete((G.num[0][0], G.den[0][0]), Ts, method="bilinear")
        numd = np.ravel(numd)
        n = len(dend)
        self.b = np.concatenate([np.zeros(n - len(numd)), numd]) / dend[0]
        self.a = np.asarray(dend) / dend[0]
        self.u = [0.0] * n  # u[k], u[k-1], ...
        self.y = [0.0] * (n - 1)  # y[k-1], y[k-2], ...

    def __call__(self, u: float) -> float:
        self.u = [u] + self.u[:-1]
        y = sum(bi * ui for bi, ui in zip(self.b, self.u)) - sum(ai * yi for ai, yi in zip(self.a[1:], self.y))
        self.y = ([y] + self.y)[: len(self.y)]
        return y


class DirtyDerivative:
    """The book's ``ydot = beta ydot + (1 - beta)/Ts (y - y_d1)``, persistent variables starting at 0."""

    def __init__(self, sigma: float, Ts: float):
        self.beta = (2 * sigma - Ts) / (2 * sigma + Ts)
        self.Ts = Ts
        self.ydot = 0.0
        self.y_d1 = 0.0

    def __call__(self, y: float) -> float:
        self.ydot = self.beta * self.ydot + (1 - self.beta) / self.Ts * (y - self.y_d1)
        self.y_d1 = y
        return self.ydot


@pytest.fixture(scope="module")
def reference():
    """The flagship loop simulated by hand, step by step, as the book's controller code runs it."""
    from scipy.integrate import solve_ivp

    tfs = book_tfs()
    F, Cout, Cin = (DifferenceEquation(tfs[name], TS) for name in ("F", "Cout", "Cin"))
    phidot, thetadot = DirtyDerivative(SIGMA, TS), DirtyDerivative(SIGMA, TS)
    kD_th, (_, kD_phi) = book_kD_theta(), book_outer_pd()
    x = np.zeros(4)
    out = {name: np.empty(T_FINAL_STEPS + 1) for name in ("theta", "phi", "tau", "phi_ref")}
    for k in range(T_FINAL_STEPS + 1):
        theta, phi = x[0], x[1]
        phi_ref = PHI_STEP if (k % PERIOD_STEPS) < PERIOD_STEPS // 2 else 0.0
        theta_r = Cout(F(phi_ref) - phi) - kD_phi * phidot(phi)
        tau = min(max(Cin(theta_r - theta) - kD_th * thetadot(theta), -TAU_MAX), TAU_MAX)
        for name, value in (("theta", theta), ("phi", phi), ("tau", tau), ("phi_ref", phi_ref)):
            out[name][k] = value
        if k < T_FINAL_STEPS:
            sol = solve_ivp(satellite_rhs, (k * TS, (k + 1) * TS), x, args=(tau,), method="DOP853",
                            rtol=1e-10, atol=1e-12)
            x = sol.y[:, -1]
    return out


# -- 1. parameters ------------------------------------------------------------------------------


def test_gains_recomputed_from_the_constants(params):
    kP_phi, kD_phi = book_outer_pd()
    assert params["kD_th"] == pytest.approx(book_kD_theta(), rel=1e-12, abs=1e-12)
    assert params["kD_phi"] == pytest.approx(kD_phi, rel=1e-12, abs=1e-12)
    assert params["PD_phi"][0] == pytest.approx(kP_phi, rel=1e-12, abs=1e-12)
    assert book_kD_theta() == pytest.approx(18.6648, abs=1e-12)
    # The recomputation, not the 2.59 printed in design-studies.md.
    assert kD_phi == pytest.approx(2.8996, abs=1e-4)


def test_outer_pd_places_the_outer_poles():
    kP, kD = book_outer_pd()
    wn = 2.2 / TR_PHI
    desired = np.roots([1.0, 2 * ZETA_PHI * wn, wn**2])
    got = np.roots(outer_characteristic(kP, kD))
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(desired), atol=1e-12)


@pytest.mark.parametrize("name", ["Cin", "Cout", "F"])
def test_compensators_are_the_books(params, name):
    G, want = params[name], book_tfs()[name]
    scale = want.den[0][0][0] / G.den[0][0][0]
    np.testing.assert_allclose(np.asarray(G.num[0][0]) * scale, want.num[0][0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(G.den[0][0]) * scale, want.den[0][0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("block, param, value", [
    ("kD_th", "K", book_kD_theta),
    ("kD_phi", "K", lambda: book_outer_pd()[1]),
    ("thetadot", "sigma", lambda: SIGMA),
    ("phidot", "sigma", lambda: SIGMA),
    ("tau", "upper", lambda: TAU_MAX),
    ("tau", "lower", lambda: -TAU_MAX),
    ("satellite", "Js", lambda: JS),
    ("satellite", "Jp", lambda: JP),
    ("satellite", "k", lambda: K),
    ("satellite", "b", lambda: B),
    ("satellite", "alpha", lambda: 0.0),
])
def test_loaded_blocks_carry_the_gains(diagram, block, param, value):
    got = np.asarray(diagram.blocks[block].p[param], dtype=float).item()
    assert got == pytest.approx(value(), rel=1e-12, abs=1e-12)


def test_timing(diagram):
    assert diagram.Ts == TS
    assert diagram.n_steps == T_FINAL_STEPS


# -- 2. stability on the full 4-state plant -----------------------------------------------------


def closed_loop(params: dict, kD_phi: float, Ts: float | None = None):
    """phi_r -> (theta, phi, tau) of the flagship loop without the saturation, in state space.

    Continuous (``Ts=None``), or discrete: every controller transfer function
    (the dirty derivatives too) by Tustin, the plant by zero-order hold.
    """
    import control as ct

    s = ct.tf("s")
    dirty = s / (SIGMA * s + 1)
    A, Bm = satellite_AB()
    plant = ct.ss(A, Bm, np.eye(4), np.zeros((4, 1)), inputs="tau",
                  outputs=["theta", "phi", "thetadot", "phidot"], name="plant")
    parts = {
        "F": (params["F"], "phi_r", "phi_rf"),
        "Cout": (params["Cout"], "e_phi", "u_out"),
        "Cin": (params["Cin"], "e_th", "u_in"),
        "D_phi": (kD_phi * dirty, "phi", "kD_phidot"),
        "D_th": (params["kD_th"] * dirty, "theta", "kD_thetadot"),
    }
    dt = 0 if Ts is None else Ts
    if Ts is not None:
        plant = ct.sample_system(plant, Ts, "zoh", name="plant")
    systems = [plant]
    for name, (G, inp, outp) in parts.items():
        G = ct.ss(G)
        if Ts is not None:
            G = ct.sample_system(G, Ts, "tustin")
        systems.append(ct.ss(G, inputs=inp, outputs=outp, name=name))
    systems += [
        ct.summing_junction(["phi_rf", "-phi"], "e_phi", dt=dt, name="sum_e_phi"),
        ct.summing_junction(["u_out", "-kD_phidot"], "theta_r", dt=dt, name="sum_theta_r"),
        ct.summing_junction(["theta_r", "-theta"], "e_th", dt=dt, name="sum_e_th"),
        ct.summing_junction(["u_in", "-kD_thetadot"], "tau", dt=dt, name="sum_tau"),
    ]
    return ct.interconnect(systems, inputs="phi_r", outputs=["theta", "phi", "tau"],
                           ignore_outputs=["thetadot", "phidot"])


@pytest.mark.parametrize("Ts", [None, TS], ids=["continuous", "discrete"])
def test_closed_loop_is_stable(params, Ts):
    poles = closed_loop(params, params["kD_phi"], Ts).poles()
    if Ts is None:
        assert poles.real.max() < 0
    else:
        assert np.abs(poles).max() < 1


@pytest.mark.parametrize("Ts", [None, TS], ids=["continuous", "discrete"])
def test_without_outer_rate_damping_the_loop_is_unstable(params, Ts):
    poles = closed_loop(params, 0.0, Ts).poles()
    s_poles = poles if Ts is None else np.log(poles.astype(complex)) / Ts
    unstable = s_poles[s_poles.real > 0]
    assert unstable.size == 2
    np.testing.assert_allclose(np.sort_complex(unstable), [0.06 - 0.46j, 0.06 + 0.46j], atol=0.01)


def test_discrete_closed_loop_reproduces_the_run(params, run):
    """The discrete model analysed above is the loop that runs (its linear response is the run)."""
    import control as ct

    cl = closed_loop(params, params["kD_phi"], TS)
    r = signal(run, "phi_ref.out")
    resp = ct.forced_response(cl, T=run.t, U=r)
    theta, phi, tau = resp.outputs
    np.testing.assert_allclose(phi, signal(run, "satellite.phi"), atol=1e-8)
    np.testing.assert_allclose(theta, signal(run, "satellite.theta"), atol=1e-8)
    np.testing.assert_allclose(tau, signal(run, "tau.out"), atol=1e-6)


# -- 3. margins ---------------------------------------------------------------------------------


def inner_loop(params: dict):
    """``Cin * theta/tau`` of the full plant with ``tau -= kD_th D(s) theta`` closed."""
    import control as ct

    s = ct.tf("s")
    A, Bm = satellite_AB()
    theta_over_tau = ct.ss(A, Bm, [[1.0, 0.0, 0.0, 0.0]], 0.0)
    damped = ct.feedback(theta_over_tau, params["kD_th"] * s / (SIGMA * s + 1))
    return ct.series(damped, params["Cin"])


def outer_loop(params: dict):
    """``Cout * phi/u_out`` of the full plant with the inner loop and the outer rate damping closed."""
    import control as ct

    s = ct.tf("s")
    dirty = s / (SIGMA * s + 1)
    A, Bm = satellite_AB()
    plant = ct.ss(A, Bm, np.eye(4)[:2], np.zeros((2, 1)), inputs="tau", outputs=["theta", "phi"], name="plant")
    systems = [
        plant,
        ct.ss(ct.ss(params["Cin"]), inputs="e_th", outputs="u_in", name="Cin"),
        ct.ss(ct.ss(params["kD_th"] * dirty), inputs="theta", outputs="kD_thetadot", name="D_th"),
        ct.ss(ct.ss(params["kD_phi"] * dirty), inputs="phi", outputs="kD_phidot", name="D_phi"),
        ct.summing_junction(["u_out", "-kD_phidot"], "theta_r", name="sum_theta_r"),
        ct.summing_junction(["theta_r", "-theta"], "e_th", name="sum_e_th"),
        ct.summing_junction(["u_in", "-kD_thetadot"], "tau", name="sum_tau"),
    ]
    inner_closed = ct.interconnect(systems, inputs="u_out", outputs="phi")
    assert inner_closed.poles().real.max() < 0  # margins of an open-loop-stable loop (no Nyquist encirclement count)
    return ct.series(inner_closed, ct.ss(params["Cout"]))


@pytest.mark.parametrize("loop, book_crossover", [
    (inner_loop, 1.3),  # book: PM ~ 70 deg near 1.3 rad/s
    (outer_loop, 0.24),  # book: PM ~ 57 deg near 0.24 rad/s
], ids=["inner", "outer"])
def test_margins(params, loop, book_crossover):
    import control as ct

    L = loop(params)
    gm, pm, _, wc = ct.margin(L)
    assert pm >= 50
    assert gm > 2
    assert book_crossover / 1.5 <= wc <= book_crossover * 1.5
    assert abs(np.abs(ct.evalfr(L, 1j * wc)) - 1) < 1e-6


def test_outer_loop_closes_to_the_full_loop(params):
    """Closing L_out gives the full closed loop's poles (the prefilter's -0.8 aside)."""
    import control as ct

    closed = ct.feedback(outer_loop(params), 1).poles()
    full = closed_loop(params, params["kD_phi"]).poles()
    full = np.delete(full, np.argmin(np.abs(full + 0.8)))
    np.testing.assert_allclose(np.sort_complex(closed), np.sort_complex(full), rtol=1e-6, atol=1e-8)


# -- 4. the run against the hand-written simulation ---------------------------------------------


def test_reference_square_wave(run, reference):
    np.testing.assert_array_equal(signal(run, "phi_ref.out"), reference["phi_ref"])


@pytest.mark.parametrize("row", range(BATCH))
def test_run_matches_hand_simulation(run, reference, row):
    tau = signal(run, "tau.out", row)
    assert np.max(np.abs(tau)) < TAU_MAX
    assert np.max(np.abs(reference["tau"])) < TAU_MAX
    np.testing.assert_array_equal(tau, signal(run, "tau_unsat.out", row))  # never saturated
    np.testing.assert_allclose(signal(run, "satellite.theta", row), reference["theta"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(signal(run, "satellite.phi", row), reference["phi"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(tau, reference["tau"], rtol=0, atol=1e-5)


def test_batch_rows_agree(run):
    for port, values in run.signals.items():
        np.testing.assert_array_equal(values[:, 1], values[:, 0], err_msg=str(port))


# -- 5. behaviour -------------------------------------------------------------------------------

HALF_PERIOD_ENDS = [(j + 1) * PERIOD_STEPS // 2 - 1 for j in range(4)]  # t = 49.99, 99.99, 149.99, 199.99


@pytest.mark.parametrize("k", HALF_PERIOD_ENDS)
def test_zero_steady_state_error(run, k):
    assert run.t[k] == pytest.approx(k * TS)
    err = signal(run, "phi_ref.out")[k] - signal(run, "satellite.phi")[k]
    assert abs(err) < 1e-3 * PHI_STEP


@pytest.mark.parametrize("k", HALF_PERIOD_ENDS)
def test_body_and_panel_settle_together(run, k):
    assert abs(signal(run, "satellite.theta")[k] - signal(run, "satellite.phi")[k]) < 1e-3


def test_torque_within_limit(run):
    state = run.signals[("satellite", "state")][:, 0]
    np.testing.assert_array_equal(state[:, 0], signal(run, "satellite.theta"))
    np.testing.assert_array_equal(state[:, 1], signal(run, "satellite.phi"))
    assert np.all(np.abs(signal(run, "tau.out")) <= TAU_MAX)


@pytest.mark.slow
def test_cli_run_writes_the_log(tmp_path, run):
    out = tmp_path / "flagship.mcap"
    proc = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(FLAGSHIP), "-o", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("response"))
    rows = [line for line in lines[header + 2:] if line.startswith("phi ")]
    assert len(rows) == 4  # one row per half period of the square wave
    assert f"log: {out}" in proc.stdout
    log = read_log(out)
    assert log.status == "ok"
    np.testing.assert_allclose(log.t, run.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(log["satellite.phi"], signal(run, "satellite.phi"), rtol=0, atol=1e-12)
    np.testing.assert_allclose(log["tau.out"], signal(run, "tau.out"), rtol=0, atol=1e-12)
