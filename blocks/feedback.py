"""State-space controllers: the book's state feedback with integrator (chapters 11-12, 14)
and the VTOL rotor mixer.

Feedforward terms the designs need (the arm's gravity torque ``m g l/2 cos(theta)``,
the ball-beam force ``m1 g z/l + m2 g/2``, the VTOL hover thrust ``(mc + 2 mr) g``) are
expressions of signals: a :class:`~blocks.function.Function` block computes them and
feeds :class:`StateFeedback`'s ``ff`` input. Limits on intermediate references (the
pendulum's ``theta_r`` within +-30 deg) are a :class:`~blocks.math.Saturation`.
"""

from __future__ import annotations

import numpy as np

from blocks.base import REQUIRED, BlockError, DiscreteBlock, FunctionBlock, Param

__all__ = ["StateFeedback", "Mixer", "deviation"]


def elements(name: str, value, size: int, why: str, finite: bool = True) -> np.ndarray:
    """Parameter ``name`` as ``(size,)``: a scalar is repeated; else it must have ``size`` elements."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size not in (1, size):
        raise BlockError(f"parameter '{name}' must have {size} elements ({why}), got {arr.size}", param=name)
    if finite and not np.all(np.isfinite(arr)):
        raise BlockError(f"parameter '{name}' must be finite", param=name)
    if np.any(np.isnan(arr)):
        raise BlockError(f"parameter '{name}' must not be NaN", param=name)
    return np.broadcast_to(arr, (size,)).copy()


def check_input_widths(block, in_widths: dict[str, int | None], why: dict[str, str]) -> None:
    """Raise BlockError naming the port when a known input width differs from the declared one."""
    for port in block.input_ports:
        w = in_widths.get(port.name)
        if w is not None and port.width is not None and w != port.width:
            raise BlockError(f"input '{port.name}' has width {w}, but {why[port.name]}", port=port.name)


class StateFeedback(DiscreteBlock):
    r"""State feedback with reference gain and optional integrator, as the book's chapters 11-14.

    One sample ``k``, in the order of the book's chapter-12/13/14 listings::

        e[k]    = r[k] - y[k]                                   # integrator only
        I[k]    = I[k-1] + Ts/2 (e[k] + e[k-1])                 # trapezoid (gated, below)
        u_unsat = u_e + ff[k] - K (x[k] - x_e) + kr (r[k] - r_e) - ki I[k] - dhat[k]
        u[k]    = clip(u_unsat, lower, upper)
        I[k]   -= Ts ki^+ (u[k] - u_unsat)                      # back-calculation

    ``I[-1] = e[-1] = 0`` (the book's ``integrator = error_d1 = 0``), so the
    first sample adds ``Ts/2 e[0]``. ``ff`` (``feedforward: true``) and ``dhat``
    (``disturbance_input: true``) are 0 unless their inputs exist; both act
    before the saturation, as in the book (``tau_e`` and ``dhat`` inside
    ``sat(...)``), so the anti-windup sees the total effort.

    Sign conventions are the book's: the integrator state integrates
    ``r - y`` (the augmented ``A1 = [[A, 0], [-C, 0]]``) and enters as
    ``-ki I``, so ``[K, ki] = place(A1, B1, poles)`` is used as is (``ki`` comes
    out negative for the arm). ``kr = -1/(C (A - B K)^-1 B)`` (eq. 11.35) is for
    deviations from the equilibrium: ``r_e`` is the reference output at the
    equilibrium (``C_r x_e``; 0 when ``x_e = 0``). The input ``x`` is the true
    state or an observer's estimate; ``y`` is the output being integrated
    (measured or estimated, e.g. ``C xhat`` as the book's chapter 13).

    Anti-windup (``anti_windup``; ``ki^+`` is the Moore-Penrose pseudo-inverse,
    ``1/ki`` for a scalar, 0 where ``ki = 0`` as the book's ``if ki ~= 0``):

    ``back_calculation`` (default)
        ``I -= Ts ki^+ (u - u_unsat)``: the integral term ``-ki I`` moves by
        ``Ts (u - u_unsat)``, back towards the limit, as the book's PID
        back-calculation ``I += Ts/ki (u - u_unsat)`` does for its ``+ki I``.
    ``back_calculation_book``
        ``I += Ts ki^+ (u - u_unsat)``, the line of the book's chapter 12-14
        listings literally. With the ``-ki I`` sign it moves the unsaturated
        effort a further ``Ts (u_unsat - u)`` beyond the limit each sample
        (it winds up); for reproducing the book's runs.
    ``none``
        No correction.

    Independently, ``threshold`` gates the trapezoid step, the book's "integrate
    only while the error (or the velocity) is small": channel ``j`` integrates
    only while ``|e_j| < threshold_j``, or, with ``threshold_on``, while
    ``|x_i - x_e,i| < threshold_j`` for the state index ``i = threshold_on_j``
    (e.g. 1 for the arm's ``thetadot``).

    :meth:`output` evaluates the whole sample from the stored ``I[k-1]``,
    ``e[k-1]`` and the current inputs (every input feeds ``u``), :meth:`update`
    stores ``I[k]`` (after back-calculation) and ``e[k]``. Every row of the
    batch is independent.

    Ports
    -----
    r : input, width m_r, unit of y
        Reference (m_r = columns of ``ki``, or of ``kr`` without integrator;
        a regulator with the default ``kr = 0`` still has it, of width m).
    x : input, width n = columns of K, units of the state
        State or state estimate.
    y : input, width m_r, unit of y (only with ``integrator: true``)
        Output whose tracking error ``r - y`` is integrated.
    ff : input, width m, unit of u (only with ``feedforward: true``)
        Feedforward / feedback-linearizing effort, added before the saturation.
    dhat : input, width m, unit of u (only with ``disturbance_input: true``)
        Input-disturbance estimate, subtracted before the saturation.
    u : output, width m = rows of K, unit of u
        Saturated control effort.

    Parameters
    ----------
    K : matrix
        Feedback gain, m x n (unit of u per unit of state).
    kr : matrix
        Reference gain, m x m_r (a scalar means ``kr`` times the identity;
        default 0: no reference feedforward, as the book's integrator designs).
    integrator : bool
        Integrate the tracking error (adds the ``y`` input).
    ki : matrix
        Integral gain, m x m_r (a scalar means ``ki`` times the identity);
        required with ``integrator``. Unit of u per unit of y s.
    x_e : vector
        Equilibrium state (n elements or a scalar); units of the state.
    u_e : vector
        Equilibrium effort (m elements or a scalar), unit of u.
    r_e : vector
        Reference output at the equilibrium (m_r elements or a scalar), unit of y.
    limit : vector
        Symmetric saturation ``|u| <= limit`` (unit of u; not with lower/upper).
    lower, upper : vector
        Saturation bounds (unit of u; default unlimited).
    anti_windup : str
        ``back_calculation`` (default), ``back_calculation_book`` or ``none``.
    threshold : vector
        Integrate channel j only while its gating signal is below
        ``threshold_j`` in magnitude (unit of e, or of the state component);
        default: always integrate.
    threshold_on : vector of int
        State indices (one per integrator channel, or one for all) whose
        deviation gates the integrator instead of the error.
    feedforward : bool
        Add the ``ff`` input.
    disturbance_input : bool
        Add the ``dhat`` input.
    """

    parameters = {
        "K": Param(REQUIRED, "", "feedback gain (m x n)", kind="matrix"),
        "kr": Param(0.0, "", "reference gain (m x m_r; a scalar is kr times the identity)", kind="matrix"),
        "integrator": Param(False, "", "integrate the tracking error r - y (adds input y)", kind="bool"),
        "ki": Param(None, "", "integral gain (m x m_r; a scalar is ki times the identity)", kind="matrix"),
        "x_e": Param(0.0, "", "equilibrium state (units of the state)", kind="vector"),
        "u_e": Param(0.0, "", "equilibrium effort (unit of u)", kind="vector"),
        "r_e": Param(0.0, "", "reference output at the equilibrium (unit of y)", kind="vector"),
        "limit": Param(None, "", "symmetric saturation |u| <= limit (unit of u)", kind="vector"),
        "lower": Param(None, "", "lower saturation bound (unit of u)", kind="vector"),
        "upper": Param(None, "", "upper saturation bound (unit of u)", kind="vector"),
        "anti_windup": Param("back_calculation", "", "integrator anti-windup scheme", kind="str",
                             choices=("back_calculation", "back_calculation_book", "none")),
        "threshold": Param(None, "", "integrate only while |gating signal| < threshold", kind="vector"),
        "threshold_on": Param(None, "", "state indices gating the integrator (default: the error)",
                              kind="vector"),
        "feedforward": Param(False, "", "add the ff input before the saturation", kind="bool"),
        "disturbance_input": Param(False, "", "add the dhat input, subtracted before the saturation",
                                   kind="bool"),
    }

    def setup(self) -> None:
        p = self.p
        K = p["K"]
        if K.size == 0:
            raise BlockError("parameter 'K' must not be empty", param="K")
        if not np.all(np.isfinite(K)):
            raise BlockError("parameter 'K' must be finite", param="K")
        m, n = K.shape
        self.K = K
        if p["integrator"]:
            if p["ki"] is None:
                raise BlockError("parameter 'ki' is required when 'integrator' is true", param="ki")
            self.ki = self._gain("ki", p["ki"], m, None)
            m_r = self.ki.shape[1]
            self.kr = self._gain("kr", p["kr"], m, m_r)
        else:
            if p["ki"] is not None:
                raise BlockError("parameter 'ki' is only used when 'integrator' is true", param="ki")
            for name in ("threshold", "threshold_on"):
                if p[name] is not None:
                    raise BlockError(f"parameter '{name}' is only used when 'integrator' is true", param=name)
            self.kr = self._gain("kr", p["kr"], m, None)
            m_r = self.kr.shape[1]
        self.x_e = elements("x_e", p["x_e"], n, f"K has {n} columns")
        self.u_e = elements("u_e", p["u_e"], m, f"K has {m} rows")
        self.r_e = elements("r_e", p["r_e"], m_r, f"the reference width is {m_r}")
        self.lower, self.upper = self._limits(m)
        if p["integrator"]:
            self._setup_gate(n, m_r)
            ki_pinv = np.linalg.pinv(self.ki)
            sign = {"back_calculation": -1.0, "back_calculation_book": 1.0, "none": 0.0}[p["anti_windup"]]
            # I += (u - u_unsat) @ aw^T, the back-calculation for a batch of rows.
            self._aw = sign * self.Ts * ki_pinv
        self.m, self.n, self.m_r = m, n, m_r

        self._why = {
            "r": f"the reference width is {m_r} (columns of {'ki' if p['integrator'] else 'kr'})",
            "x": f"K has {n} columns",
            "y": f"the reference width is {m_r} (columns of ki)",
            "ff": f"K has {m} rows",
            "dhat": f"K has {m} rows",
        }
        self.declare_input("r", m_r, "", "reference")
        self.declare_input("x", n, "", "state or state estimate")
        if p["integrator"]:
            self.declare_input("y", m_r, "", "output whose tracking error is integrated")
        if p["feedforward"]:
            self.declare_input("ff", m, "", "feedforward effort added before the saturation")
        if p["disturbance_input"]:
            self.declare_input("dhat", m, "", "input-disturbance estimate subtracted before the saturation")
        self.declare_output("u", m, "", "saturated control effort")

    @staticmethod
    def _gain(name: str, G: np.ndarray, m: int, m_r: int | None) -> np.ndarray:
        """Gain ``name`` as an m x m_r matrix; a scalar is that multiple of the identity (0: zeros)."""
        G = np.atleast_2d(np.asarray(G, dtype=float))
        if not np.all(np.isfinite(G)):
            raise BlockError(f"parameter '{name}' must be finite", param=name)
        if G.shape == (1, 1) and (m > 1 or m_r not in (None, 1)):
            if G[0, 0] == 0:
                return np.zeros((m, m if m_r is None else m_r))
            if m_r not in (None, m):
                raise BlockError(f"parameter '{name}' must be a {m}x{m_r} matrix (a nonzero scalar "
                                 f"means {name} times the {m}x{m} identity), got a scalar", param=name)
            return G[0, 0] * np.eye(m)
        if G.shape[0] != m:
            raise BlockError(f"parameter '{name}' must have {m} rows (K has {m} rows), got {G.shape[0]}",
                             param=name)
        if m_r is not None and G.shape[1] != m_r:
            raise BlockError(f"parameter '{name}' must have {m_r} columns (ki is {m}x{m_r}), "
                             f"got {G.shape[1]}", param=name)
        return G

    def _limits(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        p = self.p
        if p["limit"] is not None:
            for name in ("lower", "upper"):
                if p[name] is not None:
                    raise BlockError(f"parameter '{name}' cannot be combined with 'limit'", param=name)
            upper = elements("limit", p["limit"], m, f"K has {m} rows", finite=False)
            if np.any(upper < 0):
                raise BlockError("parameter 'limit' must be nonnegative", param="limit")
            return -upper, upper
        lower, upper = (elements(name, default if p[name] is None else p[name], m, f"K has {m} rows",
                                 finite=False)
                        for name, default in (("lower", -np.inf), ("upper", np.inf)))
        if np.any(lower > upper):
            raise BlockError("parameter 'lower' must not exceed 'upper'", param="lower")
        return lower, upper

    def _setup_gate(self, n: int, m_r: int) -> None:
        p = self.p
        self._threshold = None
        if p["threshold"] is None:
            if p["threshold_on"] is not None:
                raise BlockError("parameter 'threshold_on' needs 'threshold'", param="threshold_on")
            return
        threshold = np.asarray(p["threshold"], dtype=float).reshape(-1)
        if threshold.size not in (1, m_r):
            raise BlockError(f"parameter 'threshold' must have {m_r} elements (the reference width is "
                             f"{m_r}), got {threshold.size}", param="threshold")
        if np.any(~(threshold > 0)):
            raise BlockError("parameter 'threshold' must be positive", param="threshold")
        self._threshold = np.broadcast_to(threshold, (m_r,)).copy()
        self._gate_index = None
        if p["threshold_on"] is not None:
            idx = np.asarray(p["threshold_on"], dtype=float).reshape(-1)
            if idx.size not in (1, m_r):
                raise BlockError(f"parameter 'threshold_on' must have {m_r} elements (the reference width "
                                 f"is {m_r}), got {idx.size}", param="threshold_on")
            if np.any(idx != np.round(idx)) or np.any((idx < 0) | (idx >= n)):
                raise BlockError(f"parameter 'threshold_on' must hold state indices 0 to {n - 1}, "
                                 f"got {idx.tolist()}", param="threshold_on")
            self._gate_index = np.broadcast_to(idx.astype(int), (m_r,)).copy()

    def infer_widths(self, in_widths: dict[str, int | None]) -> dict[str, int | None]:
        check_input_widths(self, in_widths, self._why)
        return {"u": self.m}

    state_attributes = ("_integrator", "_error_d1")

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        if self.p["integrator"]:
            self._integrator = np.zeros((batch, self.m_r))
            self._error_d1 = np.zeros((batch, self.m_r))

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        p = self.p
        r, x = u[0], u[1]
        inputs = iter(u[2:])
        y = next(inputs) if p["integrator"] else None
        u_unsat = self.u_e - (x - self.x_e) @ self.K.T + (r - self.r_e) @ self.kr.T
        if p["feedforward"]:
            u_unsat = u_unsat + next(inputs)
        if p["disturbance_input"]:
            u_unsat = u_unsat - next(inputs)
        if not p["integrator"]:
            return (np.clip(u_unsat, self.lower, self.upper),)
        error = r - y
        increment = (self.Ts / 2) * (error + self._error_d1)
        if self._threshold is not None:
            gate = error if self._gate_index is None else (x - self.x_e)[:, self._gate_index]
            increment = np.where(np.abs(gate) < self._threshold, increment, 0.0)
        integrator = self._integrator + increment
        u_unsat = u_unsat - integrator @ self.ki.T
        u_sat = np.clip(u_unsat, self.lower, self.upper)
        self._next = (integrator + (u_sat - u_unsat) @ self._aw.T, error)
        return (u_sat,)

    def update(self, t: float, u: list[np.ndarray]) -> None:
        if self.p["integrator"]:
            self._integrator, self._error_d1 = self._next

    def emit(self, g) -> None:
        p = self.p
        inputs = iter(g.u)
        r, x = next(inputs), next(inputs)
        y = next(inputs) if p["integrator"] else None
        ff = next(inputs) if p["feedforward"] else None
        dhat = next(inputs) if p["disturbance_input"] else None
        dx = [deviation(g, xi, xe) for xi, xe in zip(x, self.x_e)]
        dr = [deviation(g, ri, re) for ri, re in zip(r, self.r_e)]
        u_unsat = []
        for i in range(self.m):
            terms = f"{g.const(self.u_e[i])} - ({g.dot(self.K[i], dx)}) + ({g.dot(self.kr[i], dr)})"
            if ff is not None:
                terms += f" + {ff[i]}"
            if dhat is not None:
                terms += f" - {dhat[i]}"
            u_unsat.append(_assign(g, terms))
        if not p["integrator"]:
            for ui, uu, lo, hi in zip(g.y[0], u_unsat, self.lower, self.upper):
                g.output(f"{ui} = {_clip(g, uu, lo, hi)}")
            return
        half = g.const(self.Ts / 2)
        integrator, error_d1 = self._integrator, self._error_d1
        I = [g.state(integrator[:, j]) for j in range(self.m_r)]
        e_d1 = [g.state(error_d1[:, j]) for j in range(self.m_r)]
        # I[k] between output and update (as self._next)
        I_next = [g.state(integrator[:, j]) for j in range(self.m_r)]
        for j in range(self.m_r):
            e = _assign(g, f"{r[j]} - {y[j]}")
            increment = f"{half}*({e} + {e_d1[j]})"
            if self._threshold is not None:
                gate = e if self._gate_index is None else dx[self._gate_index[j]]
                increment = f"{increment} if abs({gate}) < {g.const(self._threshold[j])} else 0.0"
            g.output(f"{I_next[j]} = {I[j]} + ({increment})")
        excess = []
        for i, (ui, uu, lo, hi) in enumerate(zip(g.y[0], u_unsat, self.lower, self.upper)):
            g.output(f"{uu} = {uu} - ({g.dot(self.ki[i], I_next)})")
            g.output(f"{ui} = {_clip(g, uu, lo, hi)}")
            excess.append(_assign(g, f"{ui} - {uu}"))
        for j in range(self.m_r):
            g.output(f"{I_next[j]} = {I_next[j]} + ({g.dot(self._aw[j], excess)})")
            g.update(f"{I[j]} = {I_next[j]}")
            g.update(f"{e_d1[j]} = {r[j]} - {y[j]}")


class Mixer(FunctionBlock):
    r"""The VTOL's rotor mixing: total force and torque to the two rotor forces.

    Inverts ``F = fr + fl``, ``tau = d (fr - fl)`` and saturates each rotor::

        fr = clip((F + tau/d) / 2, 0, f_max)
        fl = clip((F - tau/d) / 2, 0, f_max)

    (the rotors only push; the book's ``0 <= fr, fl <= fmax = 10 N``). While no
    rotor saturates, the plant receives exactly ``F`` and ``tau``.

    Ports
    -----
    F : input, width 1, N
        Total thrust (longitudinal controller, including the hover thrust).
    tau : input, width 1, N m
        Torque (lateral controller).
    fr : output, width 1, N
        Right rotor force.
    fl : output, width 1, N
        Left rotor force.

    Parameters
    ----------
    d : float
        Distance from the centre to each rotor, m (the book's 0.3); > 0.
    f_max : float
        Largest force of one rotor, N (the book's 10); > 0.
    """

    parameters = {
        "d": Param(0.3, "m", "distance from the centre to each rotor"),
        "f_max": Param(10.0, "N", "largest force of one rotor"),
    }

    def setup(self) -> None:
        for name in ("d", "f_max"):
            if not self.p[name] > 0:
                raise BlockError(f"parameter '{name}' must be positive, got {self.p[name]:g}", param=name)
        self.declare_input("F", 1, "N", "total thrust")
        self.declare_input("tau", 1, "N m", "torque")
        self.declare_output("fr", 1, "N", "right rotor force")
        self.declare_output("fl", 1, "N", "left rotor force")

    def infer_widths(self, in_widths: dict[str, int | None]) -> dict[str, int | None]:
        check_input_widths(self, in_widths, {"F": "the mixer is scalar", "tau": "the mixer is scalar"})
        return {"fr": 1, "fl": 1}

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        F, tau = u
        difference = tau / self.p["d"]  # fr - fl
        f_max = self.p["f_max"]
        return (np.clip((F + difference) / 2, 0.0, f_max), np.clip((F - difference) / 2, 0.0, f_max))

    def emit(self, g) -> None:
        (F,), (tau,) = g.u
        (fr,), (fl,) = g.y
        difference = _assign(g, f"{tau} / {g.const(self.p['d'])}")
        f_max = g.const(self.p["f_max"])
        g.output(f"{fr} = min(max(({F} + {difference}) / 2.0, 0.0), {f_max})")
        g.output(f"{fl} = min(max(({F} - {difference}) / 2.0, 0.0), {f_max})")


def _assign(g, expression: str) -> str:
    """A new temporary of the compiled step holding ``expression``."""
    name = g.temp()
    g.output(f"{name} = {expression}")
    return name


def deviation(g, name: str, offset: float) -> str:
    """``name - offset`` in the compiled step (``x - 0.0`` is ``x``, bit for bit)."""
    return name if offset == 0 else _assign(g, f"{name} - {g.const(offset)}")


def _clip(g, name: str, lower: float, upper: float) -> str:
    """``np.clip(name, lower, upper)`` in the compiled step (no-op bounds left out)."""
    code = name
    if lower > -np.inf:
        code = f"max({code}, {g.const(lower)})"
    if upper < np.inf:
        code = f"min({code}, {g.const(upper)})"
    return code
