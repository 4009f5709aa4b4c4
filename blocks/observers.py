"""State observers as the book implements them: the Luenberger observer (chapter 13) and
the disturbance observer (chapter 14), both around an equilibrium ``(x_e, u_e)``.

In the book's controllers the observer step at sample ``k`` uses the control of the
previous sample (the persistent ``tau``/``F``, "delayed input (for observer)") and the
measurement of this sample, and the new control is then computed from the new
estimate. The blocks keep ``u`` from the last step themselves, so their estimate
depends on ``y`` within the step but not on ``u``, and a loop ``controller.u ->
observer.u`` is not algebraic. The discretization (the book's N Euler substeps per
``Ts``, or RK4) is documented on :class:`Observer`.
"""

from __future__ import annotations

import numpy as np

from blocks.base import REQUIRED, BlockError, DiscreteBlock, Param, as_batch, rk4
from blocks.discretize import check_state_matrices, shape_text
from blocks.feedback import check_input_widths, deviation, elements

__all__ = ["Observer", "DisturbanceObserver"]

_METHODS = ("euler", "rk4")


class _LinearObserver(DiscreteBlock):
    """Shared checks, state and stepping of the two observers.

    Subclasses define the state dimension, the right-hand side and the book's
    Euler substep on the internal state ``z`` (deviations from equilibrium),
    both on rows ``z`` of shape ``(rows, nz)`` and ``w = [u - u_e, y - C x_e]``.
    """

    parameters = {
        "A": Param(REQUIRED, "", "system matrix of the linear(ized) model (n x n)", kind="matrix"),
        "B": Param(REQUIRED, "", "input matrix (n x m)", kind="matrix"),
        "C": Param(REQUIRED, "", "measured-output matrix (p x n)", kind="matrix"),
        "L": Param(REQUIRED, "", "observer gain (n x p)", kind="matrix"),
        "x_e": Param(0.0, "", "equilibrium state (units of the state)", kind="vector"),
        "u_e": Param(0.0, "", "equilibrium input (unit of u)", kind="vector"),
        "x0": Param(None, "", "estimate before the first sample, xhat[-1] (default x_e)", kind="vector"),
        "u0": Param(0.0, "", "input before the first sample, u[-1] (the book's 0)", kind="vector"),
        "substeps": Param(10, "", "integration substeps per sample period (the book's N = 10)", kind="int"),
        "method": Param("euler", "", "substep rule: euler (the book) or rk4", kind="str", choices=_METHODS),
    }

    def setup(self) -> None:
        p = self.p
        A, B, C, L = (p[k] for k in ("A", "B", "C", "L"))
        n, m, q = check_state_matrices(p, ("A", "B", "C", "L"))
        if L.shape != (n, q):
            hint = " (write a column as [[l1], [l2], ...])" if L.shape == (q, n) else ""
            raise BlockError(f"parameter 'L' must be {n}x{q} (rows of A x rows of C), got {shape_text(L)}{hint}",
                             param="L")
        if p["substeps"] < 1:
            raise BlockError(f"parameter 'substeps' must be at least 1, got {p['substeps']}", param="substeps")
        self.A, self.B, self.C, self.L = A, B, C, L
        self.n, self.m, self.q = n, m, q
        self.x_e = elements("x_e", p["x_e"], n, f"A is {n}x{n}")
        self.u_e = elements("u_e", p["u_e"], m, f"B has {m} columns")
        self.y_e = self.x_e @ C.T
        x0 = self.x_e if p["x0"] is None else elements("x0", p["x0"], n, f"A is {n}x{n}")
        self.z0 = np.concatenate([x0 - self.x_e, self._extra_initial_state()])
        self.u0 = elements("u0", p["u0"], m, f"B has {m} columns")
        self._phi_T, self._gamma_T = self._step_map()

        self.declare_input("u", m, "", "plant input (used from the previous sample)")
        self.declare_input("y", q, "", "measured output")
        self._declare_outputs()

    def _extra_initial_state(self) -> np.ndarray:
        """Check the subclass's own parameters; initial value of the states after ``x~hat``."""
        return np.zeros(0)

    def _declare_outputs(self) -> None:
        self.declare_output("xhat", self.n, "", "state estimate")
        self.declare_feedthrough("y", "xhat")

    def _step_map(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi^T, Gamma^T)`` with ``z[k] = z[k-1] Phi^T + w Gamma^T`` for rows, from the substeps."""
        nz, nw = self.z0.size, self.m + self.q
        phi_T = self._propagate(np.eye(nz), np.zeros((nz, nw)))
        gamma_T = self._propagate(np.zeros((nw, nz)), np.eye(nw))
        return phi_T, gamma_T

    def _propagate(self, z: np.ndarray, w: np.ndarray) -> np.ndarray:
        """One sample period: ``substeps`` substeps of ``method`` with ``w`` held."""
        N = self.p["substeps"]
        h = self.Ts / N
        if self.p["method"] == "rk4":
            return rk4(lambda t, z, w: self._rhs(z, w[0]), 0.0, z, [w], h, N)
        for _ in range(N):
            z = self._euler_substep(z, w, h)
        return z

    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return w[:, :self.m], w[:, self.m:]

    def infer_widths(self, in_widths: dict[str, int | None]) -> dict[str, int | None]:
        check_input_widths(self, in_widths, {"u": f"B has {self.m} columns", "y": f"C has {self.q} rows"})
        return {port.name: port.width for port in self.output_ports}

    state_attributes = ("_z", "_u_prev")

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        self._z = as_batch(self.z0, batch, self.z0.size)
        self._u_prev = as_batch(self.u0, batch, self.m)

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        w = np.concatenate([self._u_prev - self.u_e, u[1] - self.y_e], axis=1)
        self._z_new = self._z @ self._phi_T + w @ self._gamma_T
        return self._outputs(self._z_new)

    def _outputs(self, z: np.ndarray) -> tuple:
        return (self.x_e + z[:, :self.n],)

    def update(self, t: float, u: list[np.ndarray]) -> None:
        self._z = self._z_new
        self._u_prev = u[0].copy()

    def emit(self, g) -> None:
        z = [g.state(self._z[:, j]) for j in range(self.z0.size)]
        u_prev = [g.state(self._u_prev[:, i]) for i in range(self.m)]
        # z[k] between output and update (as self._z_new)
        z_new = [g.state(self._z[:, j]) for j in range(self.z0.size)]
        w = [deviation(g, n, offset) for n, offset in zip(u_prev + g.u[1], [*self.u_e, *self.y_e])]
        for j, zj in enumerate(z_new):
            g.output(f"{zj} = ({g.dot(self._phi_T[:, j], z)}) + ({g.dot(self._gamma_T[:, j], w)})")
        for name, zi, xe in zip(g.y[0], z_new, self.x_e):
            g.output(f"{name} = {g.const(xe)} + {zi}")
        for name, zi in zip(g.y[1] if len(g.y) > 1 else [], z_new[self.n:]):
            g.output(f"{name} = {zi}")
        for zj, zn in zip(z, z_new):
            g.update(f"{zj} = {zn}")
        for up, ui in zip(u_prev, g.u[0]):
            g.update(f"{up} = {ui}")


class Observer(_LinearObserver):
    r"""Luenberger observer around an equilibrium, integrated as the book's chapter 13.

    With the deviations ``x~ = x - x_e``, ``u~ = u - u_e`` and
    ``y~ = y - C x_e`` (the measured output at the equilibrium is ``C x_e``),
    the observer of the linearized model ``x~' = A x~ + B u~``, ``y~ = C x~``
    (eq. 13.3) is::

        x~hat' = A x~hat + B u~ + L (y~ - C x~hat)
        xhat   = x_e + x~hat                          (the output)

    which, written in ``xhat``, is the book's chapter-14 line
    ``xhat' = A (xhat - x_e) + B (u - u_e) + L (y - C xhat)``. The estimation
    error obeys ``e' = (A - L C) e``; ``L = place(A', C', poles)'``.

    One sample ``k``, in the order of the book's listing (``h = Ts/N``, N =
    ``substeps``, ``u[k-1]`` and ``y[k]`` held over the period)::

        output(k):  z = xhat[k-1] - x_e,  v = u[k-1] - u_e,  w = y[k] - C x_e
                    repeat N times:  z = z + h (A z + B v + L (w - C z))    # euler
                    xhat[k] = x_e + z                                      # returned
        update(k):  keep xhat[k] and u[k] for sample k+1

    ``method: euler`` (default) is the book's ``for i=1:N, xhat = xhat +
    Ts/N*(...)``; ``method: rk4`` takes N classical Runge-Kutta substeps of
    the same equation instead. The N substeps are linear in ``(z, v, w)``, so
    they are composed once, when the block is built, into one affine map: a
    sample costs two matrix products and equals the substep loop up to
    rounding. Feedthrough: ``y -> xhat`` only. ``xhat[-1] = x0`` (default
    ``x_e``; the book's 0), ``u[-1] = u0`` (default 0, the book's initial
    ``tau = 0``; with ``u_e != 0`` that kicks the first estimate by
    ``B (0 - u_e)`` over one period as in the book; ``u0 = u_e`` starts at rest).

    State-dependent equilibrium inputs (the arm's ``tau_e = m g l/2 cos(thetahat)``
    in the book's chapter 13) belong outside: feed ``u = tau - tau_e(xhat)``
    (a Function and a Sum) with ``u_e = 0``; the block stores it for the next
    sample as the book's code evaluates ``tau_e`` at the previous estimate
    (its initial ``tau = 0`` is then ``u0 = -tau_e(x0)``).

    Ports
    -----
    u : input, width m = columns of B, unit of u
        Plant input (the saturated control); used at the next sample.
    y : input, width p = rows of C, units of the outputs
        Measured output.
    xhat : output, width n, units of the state
        State estimate ``xhat[k]``.

    Parameters
    ----------
    A : matrix
        n x n system matrix of the linearized model.
    B : matrix
        n x m input matrix.
    C : matrix
        p x n measured-output matrix.
    L : matrix
        n x p observer gain.
    x_e : vector
        Equilibrium state (n elements or a scalar); default 0.
    u_e : vector
        Equilibrium input (m elements or a scalar); default 0.
    x0 : vector
        Estimate before the first sample, ``xhat[-1]`` (default ``x_e``; the
        book starts at 0).
    u0 : vector
        Input before the first sample, ``u[-1]`` (m elements or a scalar;
        default 0, the book's).
    substeps : int
        Substeps per sample period (the book's N = 10).
    method : str
        ``euler`` (the book's loop) or ``rk4``.
    """

    def _rhs(self, z: np.ndarray, w: np.ndarray) -> np.ndarray:
        v, y = self._split(w)
        return z @ self.A.T + v @ self.B.T + (y - z @ self.C.T) @ self.L.T

    def _euler_substep(self, z: np.ndarray, w: np.ndarray, h: float) -> np.ndarray:
        return z + h * self._rhs(z, w)


class DisturbanceObserver(_LinearObserver):
    r"""Observer of the state and a constant input disturbance, as the book's chapter 14.

    The model with an input disturbance ``d`` (``x~' = A x~ + B (u~ + d)``,
    ``d' = 0``) augmented to ``z = [x~; d]``::

        A2 = [[A, B], [0, 0]],  B2 = [B; 0],  C2 = [C, 0],  L2 = [L; Ld]
        z'  = A2 z + B2 u~ + L2 (y~ - C2 z)

    i.e. ``x~hat' = A x~hat + B (u~ + dhat) + L (y~ - C x~hat)``,
    ``dhat' = Ld (y~ - C x~hat)`` (deviations as in :class:`Observer`;
    ``L2 = place(A2', C2', poles)'``, ``L = L2[:n]``, ``Ld = L2[n:]``). The
    error of ``[xhat; dhat]`` obeys ``(A2 - L2 C2)``, so a constant input
    disturbance is estimated with zero steady error and the controller
    cancels it by subtracting ``dhat`` (``StateFeedback`` with
    ``disturbance_input: true``, the book's ``... - dhat``).

    Same sample order, feedthrough (``y`` only) and initial values as
    :class:`Observer`; ``dhat[-1] = d0``. The ``euler`` substep is the book's
    listing line by line: first ``xhat`` with the old ``dhat``, then
    ``dhat += Ts/N Ld (y - C xhat)`` with the ``xhat`` just updated. ``rk4``
    integrates the augmented equation above.

    Ports
    -----
    u : input, width m = columns of B, unit of u
        Plant input (the saturated control, without the disturbance); used at
        the next sample.
    y : input, width p = rows of C, units of the outputs
        Measured output.
    xhat : output, width n, units of the state
        State estimate.
    dhat : output, width m, unit of u
        Estimate of the input disturbance ``d``.

    Parameters
    ----------
    A, B, C : matrix
        Linearized model (n x n, n x m, p x n).
    L : matrix
        n x p state-estimate gain (the book's ``P.L``).
    Ld : matrix
        m x p disturbance-estimate gain (the book's ``P.Ld``).
    x_e, u_e, x0, u0, substeps, method
        As :class:`Observer`.
    d0 : vector
        Disturbance estimate before the first sample (m elements or a
        scalar; default 0, the book's).
    """

    parameters = {
        **_LinearObserver.parameters,
        "Ld": Param(REQUIRED, "", "disturbance-estimate gain (m x p)", kind="matrix"),
        "d0": Param(0.0, "", "disturbance estimate before the first sample (unit of u)", kind="vector"),
    }

    def _extra_initial_state(self) -> np.ndarray:
        Ld = self.p["Ld"]
        if not np.all(np.isfinite(Ld)):
            raise BlockError("parameter 'Ld' must be finite", param="Ld")
        if Ld.shape != (self.m, self.q):
            hint = " (write a column as [[l1], [l2], ...])" if Ld.shape == (self.q, self.m) else ""
            raise BlockError(f"parameter 'Ld' must be {self.m}x{self.q} (columns of B x rows of C), "
                             f"got {shape_text(Ld)}{hint}", param="Ld")
        self.Ld = Ld
        return elements("d0", self.p["d0"], self.m, f"B has {self.m} columns")

    def _declare_outputs(self) -> None:
        self.declare_output("xhat", self.n, "", "state estimate")
        self.declare_output("dhat", self.m, "", "input-disturbance estimate")
        self.declare_feedthrough("y", "xhat")
        self.declare_feedthrough("y", "dhat")

    def _rhs(self, z: np.ndarray, w: np.ndarray) -> np.ndarray:
        x, d = z[:, :self.n], z[:, self.n:]
        v, y = self._split(w)
        innovation = y - x @ self.C.T
        return np.concatenate([x @ self.A.T + (v + d) @ self.B.T + innovation @ self.L.T,
                               innovation @ self.Ld.T], axis=1)

    def _euler_substep(self, z: np.ndarray, w: np.ndarray, h: float) -> np.ndarray:
        x, d = z[:, :self.n], z[:, self.n:]
        v, y = self._split(w)
        x = x + h * (x @ self.A.T + (v + d) @ self.B.T + (y - x @ self.C.T) @ self.L.T)
        d = d + h * ((y - x @ self.C.T) @ self.Ld.T)
        return np.concatenate([x, d], axis=1)

    def _outputs(self, z: np.ndarray) -> tuple:
        return (self.x_e + z[:, :self.n], z[:, self.n:])
