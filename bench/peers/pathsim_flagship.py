"""The flagship loop as a PathSim user builds it: PathSim blocks, connections and its RK4 solver.

Blocks: ``SquareWaveSource`` plus a ``Constant`` offset (``Adder``) for the
reference, ``DiscreteTransferFunction`` (sampling period Ts) for the
prefilter F, the controllers Cout and Cin (their Tustin discretizations,
computed with scipy, as the block takes z-domain coefficients) and the two
dirty derivatives (``(1-beta)/Ts (z - 1)/(z - beta)``), ``Amplifier``,
``Adder``, ``Clip`` for the torque limit, the satellite as a continuous
``StateSpace`` block with outputs ``[theta, phi]``, and a ``Scope`` on phi.
The simulation steps at ``dt = Ts`` with PathSim's ``RK4`` solver, so the
plant is integrated with the runtime's method and step.

PathSim resolves the discrete blocks' sample events of one instant one after
the other, re-evaluating the algebraic blocks in between; the blocks are
listed in signal-flow order (F, the dirty derivatives, Cout, Cin) so that
each sees its inputs of the same instant, as in the runtime. The torque is
then held between samples (the discrete blocks' outputs only change at their
events), and the trajectory equals the runtime's up to rounding.

:func:`build` makes the ``Simulation``, :func:`run` runs it and returns phi
at ``t = k Ts``, k = 0..n_steps.
"""

from __future__ import annotations

import numpy as np


def _tustin_tf(num, den, Ts):
    from scipy.signal import cont2discrete

    numd, dend, _ = cont2discrete((num, den), Ts, method="bilinear")
    return np.ravel(numd), np.ravel(dend)


def build(design: dict):
    """The flagship as a PathSim ``Simulation``; returns ``(sim, scope)``."""
    from pathsim import Connection, Simulation
    from pathsim.blocks import (Adder, Amplifier, Clip, Constant, DiscreteTransferFunction, Scope,
                                SquareWaveSource, StateSpace)
    from pathsim.solvers import RK4

    Ts = design["Ts"]
    Js, Jp, k, b = (design[n] for n in ("Js", "Jp", "k", "b"))
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1],
                  [-k / Js, k / Js, -b / Js, b / Js], [k / Jp, -k / Jp, b / Jp, -b / Jp]])
    B = np.array([[0], [0], [1 / Js], [0]])
    C = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    sigma = design["sigma"]
    beta = (2 * sigma - Ts) / (2 * sigma + Ts)
    g = (1 - beta) / Ts
    amp = design["phi_step"] / 2

    wave = SquareWaveSource(amplitude=amp, frequency=1 / design["period"])
    offset = Constant(amp)
    ref = Adder()
    F = DiscreteTransferFunction(*_tustin_tf(*design["F"], Ts), T=Ts)
    phidot = DiscreteTransferFunction([g, -g], [1, -beta], T=Ts)
    thetadot = DiscreteTransferFunction([g, -g], [1, -beta], T=Ts)
    Cout = DiscreteTransferFunction(*_tustin_tf(*design["Cout"], Ts), T=Ts)
    Cin = DiscreteTransferFunction(*_tustin_tf(*design["Cin"], Ts), T=Ts)
    kD_phi = Amplifier(design["kD_phi"])
    kD_th = Amplifier(design["kD_th"])
    e_phi = Adder("+-")
    theta_r = Adder("+-")
    e_th = Adder("+-")
    tau_unsat = Adder("+-")
    tau = Clip(-design["tau_max"], design["tau_max"])
    plant = StateSpace(A=A, B=B, C=C, D=np.zeros((2, 1)))
    scope = Scope()

    blocks = [wave, offset, ref, F, phidot, thetadot, Cout, Cin, kD_phi, kD_th,
              e_phi, theta_r, e_th, tau_unsat, tau, plant, scope]
    connections = [
        Connection(wave, ref[0]),
        Connection(offset, ref[1]),
        Connection(ref, F),
        Connection(F, e_phi[0]),
        Connection(plant[1], e_phi[1], phidot, scope),
        Connection(e_phi, Cout),
        Connection(phidot, kD_phi),
        Connection(Cout, theta_r[0]),
        Connection(kD_phi, theta_r[1]),
        Connection(theta_r, e_th[0]),
        Connection(plant[0], e_th[1], thetadot),
        Connection(e_th, Cin),
        Connection(thetadot, kD_th),
        Connection(Cin, tau_unsat[0]),
        Connection(kD_th, tau_unsat[1]),
        Connection(tau_unsat, tau),
        Connection(tau, plant),
    ]
    sim = Simulation(blocks, connections, dt=Ts, Solver=RK4, log=False)
    return sim, scope


def run(model, t_final: float, Ts: float) -> np.ndarray:
    """Run ``model`` (from :func:`build`) to ``t_final``; phi at k*Ts, k = 0..round(t_final/Ts)."""
    sim, scope = model
    n = int(round(t_final / Ts))
    sim.run(duration=n * Ts, adaptive=False)
    t, data = scope.read()
    t = np.asarray(t, dtype=float)
    y = np.asarray(data, dtype=float).reshape(-1)
    grid = np.arange(n + 1) * Ts
    idx = np.searchsorted(t, grid + Ts * 1e-6, side="right") - 1
    return y[np.clip(idx, 0, len(y) - 1)]
