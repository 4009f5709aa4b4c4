"""The flagship loop written by hand without the runtime: plain floats, numba, and an FMU plant.

The design is the one of ``diagrams/satellite_loopshape.json`` (design study
C.18), taken from the loaded diagram so every variant uses the diagram's own
numbers:

- reference: square wave between ``phi_step`` and 0, period ``period``,
  high first (integer step arithmetic: ``ref = phi_step`` when
  ``(k // half) % 2 == 0`` with ``half = period / (2 Ts)`` steps);
- prefilter ``F``, outer controller ``Cout`` and inner controller ``Cin``:
  ``tf2ss`` realizations Tustin-discretized at ``Ts`` (``x[k+1] = A x + B u``,
  ``y = C x + D u``), as the engine's TransferFunction block does;
- dirty derivatives of phi and theta: ``d[k] = beta d[k-1] + (1-beta)/Ts (u[k] - u[k-1])``,
  ``beta = (2 sigma - Ts)/(2 sigma + Ts)``;
- ``theta_r = Cout(F r - phi) - kD_phi phidot``,
  ``tau = sat(Cin(theta_r - theta) - kD_th thetadot, tau_max)``;
- the 4-state satellite, one classical RK4 step per ``Ts`` with ``tau`` held.

:func:`float_loop` is that loop on Python floats (scalar recurrences only);
:func:`numba_loop` compiles the very same function with ``numba.njit``
(taking the coefficients as an array). :func:`fmu_loop` keeps the controller
in numpy, as ``bench/flagship.py``'s hand loop, and steps the Satellite FMU
with fmpy's ``FMU2Slave`` (``setReal``/``doStep``/``getReal`` per step).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"

#: (name, states) of the three discretized filters, in coefficient order
FILTERS = (("F", 1), ("Cout", 2), ("Cin", 1))


def flagship_design(diagram) -> dict:
    """The flagship's numbers as plain Python values, from a loaded diagram.

    Keys: ``Ts``, ``Js``, ``Jp``, ``k``, ``b``, ``tau_max``, ``sigma``,
    ``phi_step``, ``period``, ``kD_phi``, ``kD_th`` (floats) and ``F``,
    ``Cout``, ``Cin`` (``(num, den)`` of the continuous filters, descending
    powers of s, as the diagram's TransferFunction blocks hold them).
    """
    p = diagram.parameters
    design = {name: float(p[name]) for name in
              ("Js", "Jp", "k", "b", "tau_max", "sigma", "phi_step", "period", "kD_phi", "kD_th")}
    design["Ts"] = float(diagram.Ts)
    for name, _ in FILTERS:
        blk = diagram.blocks[name]
        design[name] = (np.asarray(blk.num, dtype=float), np.asarray(blk.den, dtype=float))
    return design


def tustin_ss(num, den, Ts: float):
    """``(A, B, C, D)`` of the Tustin discretization of the ``tf2ss`` realization of num/den."""
    from scipy.signal import cont2discrete, tf2ss

    Ad, Bd, Cd, Dd, _ = cont2discrete(tf2ss(num, den), Ts, method="bilinear")
    return Ad, Bd, Cd, Dd


class FilterBank:
    """Tustin-discretized SISO filters stepped by hand with numpy, as the hand loops do.

    ``out(name, u)`` is ``C x + D u`` for this step, ``update(name, u)`` then
    advances ``x = A x + B u``.
    """

    def __init__(self, filters: dict):
        self.filters = filters
        self.x = {name: np.zeros(f[0].shape[0]) for name, f in filters.items()}

    def out(self, name: str, u: float) -> float:
        Ad, Bd, Cd, Dd = self.filters[name]
        return (Cd @ self.x[name] + Dd[:, 0] * u)[0]

    def update(self, name: str, u: float) -> None:
        Ad, Bd, Cd, Dd = self.filters[name]
        self.x[name] = Ad @ self.x[name] + Bd[:, 0] * u


def coefficients(design: dict) -> tuple[np.ndarray, int]:
    """The flat coefficient array :func:`float_loop` reads, and ``half`` (steps per half period)."""
    Ts = design["Ts"]
    c = []
    for name, n in FILTERS:
        A, B, C, D = tustin_ss(*design[name], Ts)
        if A.shape != (n, n):
            raise ValueError(f"filter {name} has {A.shape[0]} states; the hand loop is written for {n}")
        c += [*A.ravel(), *B.ravel(), *C.ravel(), *D.ravel()]
    sigma = design["sigma"]
    beta = (2 * sigma - Ts) / (2 * sigma + Ts)
    c += [beta, (1 - beta) / Ts, design["kD_phi"], design["kD_th"], design["tau_max"],
          design["Js"], design["Jp"], design["k"], design["b"], Ts, design["phi_step"]]
    half = int(round(design["period"] / 2 / Ts))
    return np.array(c, dtype=float), half


def float_loop(c, half, n_steps, out):
    """The flagship on scalars: fills ``out[0..n_steps]`` with phi at each step.

    ``c`` is :func:`coefficients`' array (a list of floats for plain Python,
    an ndarray under numba); ``out`` a list or ndarray of length n_steps + 1.
    """
    fa, fb, fc, fd = c[0], c[1], c[2], c[3]
    oa11, oa12, oa21, oa22 = c[4], c[5], c[6], c[7]
    ob1, ob2, oc1, oc2, od = c[8], c[9], c[10], c[11], c[12]
    ia, ib, ic, idd = c[13], c[14], c[15], c[16]
    beta, gain, kD_phi, kD_th, tau_max = c[17], c[18], c[19], c[20], c[21]
    Js, Jp, k, b, Ts, amp = c[22], c[23], c[24], c[25], c[26], c[27]
    h2 = Ts / 2
    h6 = Ts / 6
    xf = xo1 = xo2 = xi = 0.0
    d_phi = d_th = 0.0
    phi_prev = th_prev = 0.0
    th = ph = thd = phd = 0.0
    for i in range(n_steps + 1):
        ref = amp if (i // half) % 2 == 0 else 0.0
        rf = fc * xf + fd * ref
        d_phi = beta * d_phi + gain * (ph - phi_prev)
        d_th = beta * d_th + gain * (th - th_prev)
        e_phi = rf - ph
        theta_r = (oc1 * xo1 + oc2 * xo2 + od * e_phi) - kD_phi * d_phi
        e_th = theta_r - th
        tau = (ic * xi + idd * e_th) - kD_th * d_th
        if tau > tau_max:
            tau = tau_max
        elif tau < -tau_max:
            tau = -tau_max
        out[i] = ph
        if i == n_steps:
            break
        xf = fa * xf + fb * ref
        xo1, xo2 = oa11 * xo1 + oa12 * xo2 + ob1 * e_phi, oa21 * xo1 + oa22 * xo2 + ob2 * e_phi
        xi = ia * xi + ib * e_th
        phi_prev, th_prev = ph, th
        # RK4, tau held: x' = (thd, phd, (tau - cpl)/Js, cpl/Jp), cpl = b (thd - phd) + k (th - ph)
        cpl = b * (thd - phd) + k * (th - ph)
        k1a, k1b, k1c, k1d = thd, phd, (tau - cpl) / Js, cpl / Jp
        a, bb, cc, dd = th + h2 * k1a, ph + h2 * k1b, thd + h2 * k1c, phd + h2 * k1d
        cpl = b * (cc - dd) + k * (a - bb)
        k2a, k2b, k2c, k2d = cc, dd, (tau - cpl) / Js, cpl / Jp
        a, bb, cc, dd = th + h2 * k2a, ph + h2 * k2b, thd + h2 * k2c, phd + h2 * k2d
        cpl = b * (cc - dd) + k * (a - bb)
        k3a, k3b, k3c, k3d = cc, dd, (tau - cpl) / Js, cpl / Jp
        a, bb, cc, dd = th + Ts * k3a, ph + Ts * k3b, thd + Ts * k3c, phd + Ts * k3d
        cpl = b * (cc - dd) + k * (a - bb)
        k4a, k4b, k4c, k4d = cc, dd, (tau - cpl) / Js, cpl / Jp
        th = th + h6 * (k1a + 2 * k2a + 2 * k3a + k4a)
        ph = ph + h6 * (k1b + 2 * k2b + 2 * k3b + k4b)
        thd = thd + h6 * (k1c + 2 * k2c + 2 * k3c + k4c)
        phd = phd + h6 * (k1d + 2 * k2d + 2 * k3d + k4d)
    return out


def run_float_loop(design: dict, n_steps: int) -> np.ndarray:
    """:func:`float_loop` in plain Python (coefficients as a list of floats)."""
    c, half = coefficients(design)
    return np.array(float_loop(c.tolist(), half, n_steps, [0.0] * (n_steps + 1)))


def numba_loop():
    """``numba.njit(float_loop)``, or None when numba is not installed."""
    try:
        from numba import njit
    except ImportError:
        return None
    return njit(cache=False)(float_loop)


def fmu_loop(design: dict, fmu_path, n_steps: int) -> np.ndarray:
    """The flagship's controller in numpy around the Satellite FMU (FMI 2.0 co-simulation) via fmpy.

    Per step: ``setReal`` of tau, ``doStep(t_k, Ts)``, ``getReal`` of the four
    state outputs, the calls the runtime's FMU block makes. Returns phi per step.
    """
    import shutil
    import tempfile

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    Ts = design["Ts"]
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipdir = extract(str(fmu_path), tempfile.mkdtemp(prefix="bench_fmu_"))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="satellite")
    try:
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.setReal([vr[n] for n in ("Js", "Jp", "k", "b")], [design[n] for n in ("Js", "Jp", "k", "b")])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        out_vrs = [vr[n] for n in ("theta", "phi", "thetadot", "phidot")]
        tau_vr = [vr["tau"]]
        bank = FilterBank({name: tustin_ss(*design[name], Ts) for name, _ in FILTERS})
        sigma = design["sigma"]
        beta = (2 * sigma - Ts) / (2 * sigma + Ts)
        half = int(round(design["period"] / 2 / Ts))
        amp, tau_max, kD_phi, kD_th = design["phi_step"], design["tau_max"], design["kD_phi"], design["kD_th"]
        d_phi = d_th = phi_prev = th_prev = 0.0
        theta, phi = fmu.getReal(out_vrs)[:2]
        out = np.empty(n_steps + 1)

        for i in range(n_steps + 1):
            ref = amp if (i // half) % 2 == 0 else 0.0
            rf = bank.out("F", ref)
            d_phi = beta * d_phi + (1 - beta) / Ts * (phi - phi_prev)
            d_th = beta * d_th + (1 - beta) / Ts * (theta - th_prev)
            e_phi = rf - phi
            theta_r = bank.out("Cout", e_phi) - kD_phi * d_phi
            e_th = theta_r - theta
            tau = float(np.clip(bank.out("Cin", e_th) - kD_th * d_th, -tau_max, tau_max))
            out[i] = phi
            if i == n_steps:
                break
            bank.update("F", ref)
            bank.update("Cout", e_phi)
            bank.update("Cin", e_th)
            phi_prev, th_prev = phi, theta
            fmu.setReal(tau_vr, [tau])
            fmu.doStep(currentCommunicationPoint=i * Ts, communicationStepSize=Ts)
            theta, phi = fmu.getReal(out_vrs)[:2]
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    return out
