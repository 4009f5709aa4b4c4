"""The flagship loop as a python-control user builds it: a discrete-time interconnection.

The controllers F, Cout and Cin are ``control.tf`` objects sampled with
``control.sample_system(..., method="tustin")``, the dirty derivatives are
discrete ``tf([g, -g], [1, -beta], Ts)`` with ``g = (1-beta)/Ts``, the
satellite is its 4-state ``control.ss`` sampled with ZOH (exact for the held
torque), the torque limit is a static discrete ``control.nlsys`` (``np.clip``
in its output function), and ``control.summing_junction`` blocks form the
errors. ``control.interconnect`` joins them by signal name into one
nonlinear discrete-time system, simulated with
``control.input_output_response`` on the square-wave reference sampled at
``t = k Ts``.

It differs from the runtime's one RK4 step per Ts only by RK4's truncation
error and the rounding of another realization of the same transfer
functions: about 1e-12 rad here.

:func:`build` makes the interconnected system, :func:`run` simulates it and
returns phi at ``t = k Ts``, k = 0..n_steps.
"""

from __future__ import annotations

import numpy as np


def build(design: dict):
    """The flagship as one discrete-time ``control`` interconnected system (input phi_r, output phi)."""
    import control as ct

    Ts = design["Ts"]
    Js, Jp, k, b = (design[n] for n in ("Js", "Jp", "k", "b"))
    A = [[0, 0, 1, 0], [0, 0, 0, 1], [-k / Js, k / Js, -b / Js, b / Js], [k / Jp, -k / Jp, b / Jp, -b / Jp]]
    B = [[0], [0], [1 / Js], [0]]
    C = [[1, 0, 0, 0], [0, 1, 0, 0]]
    plant = ct.sample_system(ct.ss(A, B, C, [[0], [0]]), Ts, method="zoh", name="satellite",
                             inputs="tau", outputs=["theta", "phi"])

    def tustin(name, inp, out):
        return ct.sample_system(ct.tf(*design[name]), Ts, method="tustin", name=name, inputs=inp, outputs=out)

    F = tustin("F", "phi_r", "phi_rf")
    Cout = tustin("Cout", "e_phi", "theta_c")
    Cin = tustin("Cin", "e_th", "tau_c")
    sigma = design["sigma"]
    beta = (2 * sigma - Ts) / (2 * sigma + Ts)
    g = (1 - beta) / Ts
    phidot = ct.tf([g, -g], [1, -beta], Ts, name="phidot", inputs="phi", outputs="phidot")
    thetadot = ct.tf([g, -g], [1, -beta], Ts, name="thetadot", inputs="theta", outputs="thetadot")
    e_phi = ct.summing_junction(["phi_rf", "-phi"], "e_phi", dt=Ts)
    theta_r = ct.summing_junction(["theta_c", "-kphidot"], "theta_r", dt=Ts)
    kD_phi = ct.tf([design["kD_phi"]], [1], Ts, name="kD_phi", inputs="phidot", outputs="kphidot")
    e_th = ct.summing_junction(["theta_r", "-theta"], "e_th", dt=Ts)
    kD_th = ct.tf([design["kD_th"]], [1], Ts, name="kD_th", inputs="thetadot", outputs="kthetadot")
    tau_unsat = ct.summing_junction(["tau_c", "-kthetadot"], "tau_u", dt=Ts)
    tau_max = design["tau_max"]
    sat = ct.nlsys(None, lambda t, x, u, params: np.clip(u, -tau_max, tau_max),
                   inputs="tau_u", outputs="tau", dt=Ts, name="sat")
    return ct.interconnect([F, e_phi, Cout, phidot, kD_phi, theta_r, e_th, Cin, thetadot, kD_th,
                            tau_unsat, sat, plant], inplist="phi_r", outlist="phi", dt=Ts)


def run(model, t_final: float, Ts: float, design: dict) -> np.ndarray:
    """Simulate ``model`` (from :func:`build`) to ``t_final``; phi at k*Ts, k = 0..round(t_final/Ts)."""
    import control as ct

    n = int(round(t_final / Ts))
    T = np.arange(n + 1) * Ts
    half = int(round(design["period"] / 2 / Ts))
    r = np.where((np.arange(n + 1) // half) % 2 == 0, design["phi_step"], 0.0)
    resp = ct.input_output_response(model, T, r)
    return np.asarray(resp.outputs, dtype=float).reshape(-1)
