"""Controllers: the book's digital PID (chapter 10)."""

from __future__ import annotations

import numpy as np

from blocks.base import REQUIRED, BlockError, DiscreteBlock, Param, component

_THRESHOLD_MODES = ("derivative_threshold", "both")
_BACK_CALCULATION_MODES = ("back_calculation", "both")


class PID(DiscreteBlock):
    r"""Digital PID controller exactly as the book's chapter 10 listing.

    With ``e = r - y`` and sample period ``Ts`` (the block's own), one sample
    ``k`` computes, in the book's order::

        beta      = (2 sigma - Ts) / (2 sigma + Ts)
        D[k]      = beta D[k-1] + (1 - beta)/Ts (v[k] - v[k-1])   # dirty derivative
        I[k]      = I[k-1] + Ts/2 (e[k] + e[k-1])                 # trapezoid
        u_unsat   = ff[k] + kp e[k] + ki c[k] I[k] + s kd D[k]
        u[k]      = clip(u_unsat, lower, upper)
        I[k]     += Ts/ki (u[k] - u_unsat)                        # back-calculation

    where ``v = y`` and ``s = -1`` when ``derivative_on`` is ``"measurement"``
    (the book's listing, no derivative kick on reference steps), ``v = e`` and
    ``s = +1`` when it is ``"error"``. ``D`` is the Tustin discretization of
    ``s/(sigma s + 1)``. The anti-windup modes select the book's two schemes:
    ``"derivative_threshold"`` adds the trapezoid step only while
    ``|D[k]| < threshold`` (the book's ``if abs(thetadot) < 0.05``),
    ``"back_calculation"`` applies the last line (only where ``ki != 0``, as
    the book), ``"both"`` does both (the book's arm listing), ``"none"``
    neither. The back-calculation is the ``Ts/ki`` form of the book's arm
    listing: each sample removes the fraction ``Ts`` of the excess
    ``u_unsat - u`` from ``ki I`` (a decay rate of 1/s), where the chapter's
    derivation (``1/ki``) would remove all of it. ``ff`` is 0 unless
    ``feedforward`` is true; it is added before the saturation, so the
    saturation and the back-calculation act on the total effort. ``c`` is 1
    unless ``integral_scale`` is true; then it is the ``scale`` input, which
    schedules the integral term: with ``c = cos(theta)`` on the arm, ``ki I``
    integrates the error of the gravity coefficient ``m g l/2`` fed forward as
    ``(m g l/2) cos(theta)``, so the integral keeps up with the angle instead of
    acting as a fixed torque (the back-calculation keeps its ``Ts/ki``).

    Initial values are the book's: ``I[-1] = D[-1] = e[-1] = 0`` and
    ``y[-1] = y0 = 0``, so a nonzero first sample ``y[0]`` gives the same
    first-sample derivative kick and half trapezoid ``Ts/2 e[0]`` as the
    book's code; setting ``y0`` to the plant's initial output removes the
    kick of derivative-on-measurement loops that start away from zero.

    :meth:`output` evaluates the whole sample from the stored state and the
    current inputs (``r``, ``y`` and ``ff`` reach ``u`` in the same step) and
    :meth:`update` stores ``I[k]`` (after back-calculation), ``D[k]``,
    ``e[k]`` and ``y[k]``, so the sequence of ``u`` equals the book's
    single-call function. Signals of width n are n independent controllers
    (elementwise); every row of the batch is independent.

    Ports
    -----
    r : input, width n (inherited), unit of y
        Reference.
    y : input, width n, unit of y
        Measurement.
    ff : input, width n, unit of u (only when ``feedforward`` is true)
        Feedforward / equilibrium effort added before the saturation.
    scale : input, width n, dimensionless (only when ``integral_scale`` is true)
        Factor ``c`` on the integral term.
    u : output, width n, unit of u
        Saturated control effort.

    Parameters
    ----------
    kp, ki, kd : float or vector (scalar or one per element)
        Proportional, integral and derivative gains; units of u per unit of
        e, per unit of e s, per unit of e/s.
    sigma : float
        Dirty-derivative time constant, s (bandwidth 1/sigma); > 0.
    derivative_on : str
        ``"measurement"`` (default, the book) or ``"error"``.
    limit : float or vector
        Symmetric saturation ``|u| <= limit``, unit of u (not with lower/upper).
    lower, upper : float or vector
        Saturation bounds, unit of u (defaults -inf, inf).
    anti_windup : str
        ``"none"``, ``"derivative_threshold"``, ``"back_calculation"``
        (default) or ``"both"``.
    threshold : float or vector
        Largest ``|D|`` (unit of y per s) at which the integrator runs;
        required by ``"derivative_threshold"`` and ``"both"``.
    feedforward : bool
        Add the ``ff`` input.
    integral_scale : bool
        Multiply the integral term by the ``scale`` input.
    y0 : float or vector
        ``y[-1]``, the measurement before the first sample (unit of y;
        default 0 as the book).
    """

    parameters = {
        "kp": Param(REQUIRED, "", "proportional gain (unit of u per unit of e)", kind="vector"),
        "ki": Param(0.0, "", "integral gain (unit of u per unit of e s)", kind="vector"),
        "kd": Param(0.0, "", "derivative gain (unit of u per unit of e/s)", kind="vector"),
        "sigma": Param(0.05, "s", "dirty-derivative time constant"),
        "derivative_on": Param("measurement", "", "signal the derivative acts on",
                               kind="str", choices=("measurement", "error")),
        "limit": Param(None, "", "symmetric saturation |u| <= limit (unit of u)", kind="vector"),
        "lower": Param(None, "", "lower saturation bound (unit of u)", kind="vector"),
        "upper": Param(None, "", "upper saturation bound (unit of u)", kind="vector"),
        "anti_windup": Param("back_calculation", "", "integrator anti-windup scheme", kind="str",
                             choices=("none", "derivative_threshold", "back_calculation", "both")),
        "threshold": Param(None, "", "integrate only while |D| < threshold (unit of y per s)",
                           kind="vector"),
        "feedforward": Param(False, "", "add the ff input before the saturation", kind="bool"),
        "integral_scale": Param(False, "", "multiply the integral term ki I by the scale input", kind="bool"),
        "y0": Param(0.0, "", "measurement before the first sample, y[-1] (unit of y)", kind="vector"),
    }

    def setup(self) -> None:
        p = self.p
        if not p["sigma"] > 0:
            raise BlockError(f"parameter 'sigma' must be positive, got {p['sigma']:g}", param="sigma")
        if p["limit"] is not None:
            for name in ("lower", "upper"):
                if p[name] is not None:
                    raise BlockError(f"parameter '{name}' cannot be combined with 'limit'", param=name)
            if np.any(np.asarray(p["limit"]) < 0):
                raise BlockError("parameter 'limit' must be nonnegative", param="limit")
        threshold = p["threshold"]
        if p["anti_windup"] in _THRESHOLD_MODES:
            if threshold is None:
                raise BlockError(f"parameter 'threshold' is required when anti_windup is "
                                 f"{p['anti_windup']!r}", param="threshold")
            if np.any(~(np.asarray(threshold) > 0)):
                raise BlockError("parameter 'threshold' must be positive", param="threshold")
        elif threshold is not None:
            raise BlockError(f"parameter 'threshold' is only used when anti_windup is "
                             f"'derivative_threshold' or 'both', got {p['anti_windup']!r}",
                             param="threshold")
        self.declare_input("r", None, "", "reference")
        self.declare_input("y", None, "", "measurement")
        if p["feedforward"]:
            self.declare_input("ff", None, "", "feedforward effort added before the saturation")
        if p["integral_scale"]:
            self.declare_input("scale", None, "", "factor on the integral term ki I")
        self.declare_output("u", None, "", "saturated control effort")

    def _per_element(self, name: str, value, n: int, default: float) -> np.ndarray:
        if value is None:
            return np.full(n, default)
        value = np.asarray(value, dtype=float).reshape(-1)
        if value.size not in (1, n):
            raise BlockError(f"parameter '{name}' has {value.size} elements but the signal "
                             f"width is {n}", param=name)
        return np.broadcast_to(value, (n,)).copy()

    state_attributes = ("_integrator", "_derivative", "_error_d1", "_y_d1")

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        p = self.p
        n = self.out_width["u"]
        self._kp = self._per_element("kp", p["kp"], n, 0.0)
        self._ki = self._per_element("ki", p["ki"], n, 0.0)
        self._kd = self._per_element("kd", p["kd"], n, 0.0)
        if p["limit"] is not None:
            upper = self._per_element("limit", p["limit"], n, np.inf)
            lower = -upper
        else:
            lower = self._per_element("lower", p["lower"], n, -np.inf)
            upper = self._per_element("upper", p["upper"], n, np.inf)
            if np.any(lower > upper):
                raise BlockError("parameter 'lower' must not exceed 'upper'", param="lower")
        self._lower, self._upper = lower, upper
        self._threshold = (self._per_element("threshold", p["threshold"], n, np.inf)
                           if p["anti_windup"] in _THRESHOLD_MODES else None)
        self._back_calculation = p["anti_windup"] in _BACK_CALCULATION_MODES
        nonzero = self._ki != 0
        # Ts/ki only where the integrator is on (the book's `if ki ~= 0`).
        self._aw_gain = np.divide(self.Ts, self._ki, out=np.zeros(n), where=nonzero)
        sigma, Ts = p["sigma"], self.Ts
        self._beta = (2 * sigma - Ts) / (2 * sigma + Ts)
        self._on_error = p["derivative_on"] == "error"
        self._integrator = np.zeros((batch, n))
        self._derivative = np.zeros((batch, n))
        self._error_d1 = np.zeros((batch, n))
        self._y_d1 = np.broadcast_to(self._per_element("y0", p["y0"], n, 0.0), (batch, n)).copy()

    def _sample(self, u: list[np.ndarray]):
        r, y = u[0], u[1]
        Ts, beta = self.Ts, self._beta
        error = r - y
        if self._on_error:
            derivative = beta * self._derivative + (1 - beta) * ((error - self._error_d1) / Ts)
        else:
            derivative = beta * self._derivative + (1 - beta) * ((y - self._y_d1) / Ts)
        increment = (Ts / 2) * (error + self._error_d1)
        if self._threshold is not None:
            increment = np.where(np.abs(derivative) < self._threshold, increment, 0.0)
        integrator = self._integrator + increment
        ki = self._ki * u[-1] if self.p["integral_scale"] else self._ki
        if self._on_error:
            pid = self._kp * error + ki * integrator + self._kd * derivative
        else:
            pid = self._kp * error + ki * integrator - self._kd * derivative
        u_unsat = u[2] + pid if self.p["feedforward"] else pid
        u_sat = np.clip(u_unsat, self._lower, self._upper)
        if self._back_calculation:
            integrator = integrator + self._aw_gain * (u_sat - u_unsat)
        return u_sat, integrator, derivative, error, y

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        return (self._sample(u)[0],)

    def update(self, t: float, u: list[np.ndarray]) -> None:
        _, integrator, derivative, error, y = self._sample(u)
        self._integrator = integrator
        self._derivative = derivative
        self._error_d1 = error
        self._y_d1 = np.broadcast_to(y, error.shape).copy()

    def emit(self, g) -> None:
        c = g.const
        r, y = g.u[0], g.u[1]
        ff = g.u[2] if self.p["feedforward"] else None
        scale = g.u[-1] if self.p["integral_scale"] else None
        beta, gain = c(self._beta), c(1 - self._beta)
        Ts, half = c(self.Ts), c(self.Ts / 2)
        for j, uj in enumerate(g.y[0]):
            rj, yj = component(r, j), component(y, j)
            I, D = g.state(self._integrator[:, j]), g.state(self._derivative[:, j])
            e_d1, y_d1 = g.state(self._error_d1[:, j]), g.state(self._y_d1[:, j])
            # I[k] and D[k] between output and update
            I_next, D_next = g.state(self._integrator[:, j]), g.state(self._derivative[:, j])
            e = g.temp()
            g.output(f"{e} = {rj} - {yj}")
            change = f"{e} - {e_d1}" if self._on_error else f"{yj} - {y_d1}"
            g.output(f"{D_next} = {beta} * {D} + {gain} * (({change}) / {Ts})")
            increment = f"{half} * ({e} + {e_d1})"
            if self._threshold is not None:
                increment = f"{increment} if abs({D_next}) < {c(self._threshold[j])} else 0.0"
            g.output(f"{I_next} = {I} + ({increment})")
            sign = "+" if self._on_error else "-"
            ki = c(self._ki[j]) if scale is None else f"{c(self._ki[j])} * {component(scale, j)}"
            pid = f"{c(self._kp[j])} * {e} + {ki} * {I_next} {sign} {c(self._kd[j])} * {D_next}"
            u_unsat = g.temp()
            g.output(f"{u_unsat} = {component(ff, j)} + ({pid})" if ff is not None else f"{u_unsat} = {pid}")
            saturated = u_unsat
            if self._lower[j] > -np.inf:
                saturated = f"max({saturated}, {c(self._lower[j])})"
            if self._upper[j] < np.inf:
                saturated = f"min({saturated}, {c(self._upper[j])})"
            g.output(f"{uj} = {saturated}")
            if self._back_calculation:
                g.output(f"{I_next} = {I_next} + {c(self._aw_gain[j])} * ({uj} - {u_unsat})")
            g.update(f"{I} = {I_next}")
            g.update(f"{D} = {D_next}")
            g.update(f"{e_d1} = {rj} - {yj}")
            g.update(f"{y_d1} = {yj}")
