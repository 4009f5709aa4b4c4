"""Model exchange for :class:`blocks.fmu.FMU`: RK4 with state and time events inside the step.

The instance is FMI 2.0 or 3.0 model exchange; the calls differ only in name
(:data:`_CALLS`). Per substep ``[a, b]`` of ``h = Ts/substeps``:

1. a time event due at ``a`` (``nextEventTime``) is handled first; a substep
   ends exactly at a time event inside it;
2. one RK4 step from ``a`` to the substep end, the inputs held;
3. if an event indicator changed sign (``z > 0`` before and not after, or the
   reverse), the crossing is located on re-integration from ``a``: one RK4 step
   of length ``t - a`` gives the state at any ``t`` in the substep, and the
   Illinois method (regula falsi that halves the kept end's value when the
   same end is kept twice) on the indicator that changes first brackets the
   crossing to ``1e-10 * Ts`` (bisection takes over when the secant stalls);
   the step then ends at the bracket's end after the crossing;
4. ``completedIntegratorStep`` where the FMU needs it; an event (state, time,
   or asked for by ``completedIntegratorStep``) is handled at the step end:
   ``enterEventMode``, ``newDiscreteStates``/``updateDiscreteStates`` until no
   new discrete states are needed, ``enterContinuousTimeMode``, and the states
   read again when ``valuesOfContinuousStatesChanged`` says so;
5. the substep continues from there to ``b``.

A termination request (from the event iteration or
``completedIntegratorStep``) ends the run normally (:class:`blocks.base.RunTerminated`).
"""

from __future__ import annotations

import ctypes
import math

import numpy as np

from blocks.base import rk4

#: FMI version -> the library functions model exchange calls, by role
_CALLS = {
    False: {"set_time": "fmi2SetTime", "set_x": "fmi2SetContinuousStates", "get_dx": "fmi2GetDerivatives",
            "get_z": "fmi2GetEventIndicators", "get_x": "fmi2GetContinuousStates"},
    True: {"set_time": "fmi3SetTime", "set_x": "fmi3SetContinuousStates",
           "get_dx": "fmi3GetContinuousStateDerivatives", "get_z": "fmi3GetEventIndicators",
           "get_x": "fmi3GetContinuousStates"},
}
#: relative to Ts: how closely a state event is located
EVENT_TOLERANCE = 1e-10
_MAX_LOCATE_ITERATIONS = 200


class ModelExchange:
    """The model-exchange half of the FMU block (mixed into :class:`blocks.fmu.FMU`)."""

    def _start_me(self) -> None:
        """After exitInitializationMode (the instance is in event mode): settle, then continuous time."""
        md = self._md
        self._nx = md.numberOfContinuousStates
        self._nz = md.numberOfEventIndicators
        self._x_c = (ctypes.c_double * max(self._nx, 1))()
        self._dx_c = (ctypes.c_double * max(self._nx, 1))()
        self._z_c = (ctypes.c_double * max(self._nz, 1))()
        self._x_view = np.ctypeslib.as_array(self._x_c)[: self._nx]
        self._dx_view = np.ctypeslib.as_array(self._dx_c)[: self._nx]
        self._z_view = np.ctypeslib.as_array(self._z_c)[: self._nz]
        self._needs_completed = md.modelExchange.needsCompletedIntegratorStep
        self._state_names = [d.variable.derivative.name if d.variable.derivative is not None else f"x[{j}]"
                             for j, d in enumerate(md.derivatives)] or ["x"]
        dll, comp = self._fmu.dll, self._fmu.component
        self._me_calls = {role: (name, getattr(dll, name), comp) for role, name in _CALLS[self._fmi3].items()}
        self._next_event = math.inf
        self._event_iteration(0.0, initial=True)
        self._call(self._fmu.enterContinuousTimeMode, "enterContinuousTimeMode", 0.0)
        self._read_states(0.0)
        self._z_old = self._indicators(0.0)

    def _me_call(self, role: str, t: float, *args):
        name, func, comp = self._me_calls[role]
        return self._call(func, name, t, comp, *args)

    def _read_states(self, t: float) -> None:
        if self._nx:
            self._me_call("get_x", t, self._x_c, self._nx)
        self.x = self._x_view.copy().reshape(1, max(self._nx, 0))

    def _event_iteration(self, t: float, initial: bool = False) -> bool:
        """New discrete states until the FMU settles (in event mode); True if the states changed."""
        fmu = self._fmu
        update = fmu.updateDiscreteStates if self._fmi3 else fmu.newDiscreteStates
        name = "fmi3UpdateDiscreteStates" if self._fmi3 else "fmi2NewDiscreteStates"
        changed = False
        for _ in range(1000):
            needed, terminate, _, values_changed, next_defined, next_time = self._call(update, name, t)
            changed = changed or bool(values_changed)
            if terminate:
                if initial:
                    self._fail("FMU asked to terminate the simulation during initialization", t)
                self._terminate(t)
            self._next_event = next_time if next_defined else math.inf
            if not needed:
                return changed
        self._fail(f"event iteration did not converge in 1000 rounds of {name}", t)

    def _handle_event(self, t: float) -> None:
        fmu = self._fmu
        self._call(fmu.enterEventMode, "enterEventMode", t)
        changed = self._event_iteration(t)
        self._call(fmu.enterContinuousTimeMode, "enterContinuousTimeMode", t)
        if changed:
            self._read_states(t)

    def _indicators(self, t: float) -> np.ndarray:
        if self._nz == 0:
            return self._z_view
        self._me_call("get_z", t, self._z_c, self._nz)
        return self._z_view.copy()

    def _set_state(self, t: float, x: np.ndarray) -> None:
        self._me_call("set_time", t, t)
        if self._nx:
            self._x_view[:] = x[0]
            self._me_call("set_x", t, self._x_c, self._nx)

    def _derivative(self, t: float, x: np.ndarray, u) -> np.ndarray:
        self._set_state(t, x)
        self._me_call("get_dx", t, self._dx_c, self._nx)
        return self._dx_view.copy().reshape(1, self._nx)

    def _advance(self, a: float, x_a: np.ndarray, t: float) -> np.ndarray:
        """The state at ``t``: one RK4 step from ``(a, x_a)``, left set in the FMU with the time."""
        x = rk4(self._derivative, a, x_a, None, t - a, 1) if self._nx else x_a
        self._set_state(t, x)
        return x

    def _step_me(self, t: float) -> None:
        """Integrate over ``[t, t + Ts]`` with the inputs held, handling every event on the way."""
        n = self.p["substeps"]
        h = self.Ts / n
        tiny = 1e-12 * self.Ts
        a = t
        for i in range(n):
            b = t + (i + 1) * h
            while a < b - tiny:
                if self._next_event <= a + tiny:
                    self._handle_event(a)
                    if self._next_event <= a + tiny:
                        self._fail(f"FMU asks for a time event at t={self._next_event:.6g} s, which is not "
                                   "after the current time", a)
                    self._z_old = self._indicators(a)
                stop = self._next_event if self._next_event < b - tiny else b
                x_a = self.x
                x = self._advance(a, x_a, stop)
                z = self._indicators(stop)
                state_event = self._nz and bool(np.any((z > 0) != (self._z_old > 0)))
                if state_event:
                    stop, x, z = self._locate(a, x_a, stop, z)
                self.x = x
                if self._nx:
                    self._check_values("state", self._state_names, x[0], stop)
                step_event = False
                if self._needs_completed:
                    step_event, terminate = self._call(self._fmu.completedIntegratorStep,
                                                       "completedIntegratorStep", stop)
                    if terminate:
                        self._terminate(stop)
                if step_event or state_event or self._next_event <= stop + tiny:
                    self._handle_event(stop)
                    z = self._indicators(stop)
                self._z_old = z
                a = stop

    def _locate(self, a: float, x_a: np.ndarray, b: float, z_b: np.ndarray):
        """The first sign change of an indicator in ``(a, b]``: ``(t, x, z)`` just after it.

        Illinois on the indicator whose secant root comes first; the bracket
        ``[lo, hi]`` keeps no change at ``lo`` and a change at ``hi``.
        """
        z_a = self._z_old
        side_a = z_a > 0
        lo, z_lo = a, z_a
        hi, x_hi, z_hi = b, None, z_b
        tol = EVENT_TOLERANCE * self.Ts
        scale = {"lo": 1.0, "hi": 1.0}  # Illinois: the kept end's value, halved while it is kept
        last, streak = None, 0
        for _ in range(_MAX_LOCATE_ITERATIONS):
            if hi - lo <= tol:
                break
            changed = np.flatnonzero((z_hi > 0) != side_a)
            za, zb = z_lo[changed] * scale["lo"], z_hi[changed] * scale["hi"]
            with np.errstate(divide="ignore", invalid="ignore"):
                roots = lo + (hi - lo) * za / (za - zb)
            roots = roots[np.isfinite(roots)]
            tc = float(roots.min()) if roots.size else math.nan
            if not lo < tc < hi or streak >= 3:
                # the secant stalls on one end (or has no root): bisect
                tc, streak = 0.5 * (lo + hi), 0
            tc = min(max(tc, lo + 0.25 * tol), hi - 0.25 * tol)
            x_c = self._advance(a, x_a, tc)
            z_c = self._indicators(tc)
            moved = "hi" if np.any((z_c > 0) != side_a) else "lo"
            if moved == "hi":
                hi, x_hi, z_hi = tc, x_c, z_c
            else:
                lo, z_lo = tc, z_c
            kept = "lo" if moved == "hi" else "hi"
            scale[moved] = 1.0
            scale[kept] = scale[kept] * 0.5 if last == moved else 1.0
            streak = streak + 1 if last == moved else 1
            last = moved
        if x_hi is None:
            x_hi = self._advance(a, x_a, hi)
            z_hi = self._indicators(hi)
        else:
            self._set_state(hi, x_hi)
        return hi, x_hi, z_hi
