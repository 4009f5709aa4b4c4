"""An FMU (Functional Mock-up Unit) from any tool as a block.

The block runs an FMI 2.0 or 3.0 co-simulation or model-exchange FMU through
fmpy's low-level API. An FMU is native code: its shared library runs inside
the process with the user's rights when the run starts. Its ports come from the
model description: every ``causality="input"`` variable is an input port,
every ``causality="output"`` variable an output port, each as wide as the
variable (1 for a scalar, the element count of an FMI 3.0 array). Real /
Float variables pass through; Integer, Enumeration and Boolean ones are
converted (an input is rounded to the nearest integer; a Boolean input is
true when the signal is non-zero; outputs become 0.0/1.0 or the integer's
value). String, Binary and Clock variables are not ports.

Port spelling
-------------
A port name must match ``[A-Za-z_][A-Za-z0-9_]*``; FMI names may contain dots,
array subscripts and anything else. The spelling is a bijection, so a port
name always gives back its variable (:func:`blocks.fmu_variables.variable_name`
inverts :func:`blocks.fmu_variables.port_name`):

* A *structured* name, identifiers joined by ``.``, each optionally
  subscripted with integers (``[1]``, ``[2,3]``), where an identifier starts
  with a letter, has no ``__`` and does not end in ``_``: a dot becomes
  ``__`` and a subscript becomes ``__`` followed by its integers joined by
  ``_``. Plain names are unchanged: ``f`` -> ``f``, ``mass_v`` -> ``mass_v``,
  ``a.b`` -> ``a__b``, ``x[2]`` -> ``x__2``, ``body.r[1,3]`` -> ``body__r__1_3``.
  (A part after ``__`` that starts with a digit is a subscript, since an
  identifier cannot.)
* Any other name (``der(x)``, quoted names, leading or double underscores):
  ``_`` followed by the UTF-8 bytes of the name in lowercase hex, e.g.
  ``der(x)`` -> ``_646572287829``. Only these start with ``_``.

``runner fmu info FMU`` prints each port's name next to its variable.

Co-simulation
-------------
At every sample hit ``t = k*Ts`` the block sets the inputs (one set call per
type, preallocated value-reference arrays), calls ``doStep(t + i*h, h)`` for
``i = 0..substeps-1`` with ``h = Ts/substeps``, and reads the outputs (one get
call per type). ``output()`` returns the outputs read after the last
``doStep`` (after initialization at ``k = 0``), so a co-simulation FMU has
**no direct feedthrough**: an input reaches the outputs one sample later, and
a co-simulation FMU breaks algebraic loops like a native plant does.
``substeps`` subdivides the communication step for FMUs whose internal solver
is a one-step method at the communication step (OpenModelica's explicit
Euler): the same Ts then runs stably. A fixed internal step
(``fixedInternalStepSize`` in FMI 3.0; the default experiment's ``stepSize``
for an FMU that cannot handle a variable communication step) that does not
divide ``Ts/substeps`` fails setup, naming Ts values that would work, when
the FMU cannot vary its communication step; otherwise it is a
:class:`FMUWarning` and the FMU steps as it does under fmpy.

Model exchange
--------------
FMI 2.0 and 3.0. The block integrates the FMU's continuous states itself with
RK4, ``substeps`` steps per sample with the inputs held (like the native
plants), calling ``setTime``/``setContinuousStates``/``getDerivatives`` at
every stage and ``completedIntegratorStep`` after every step where the FMU
asks for it. A substep ends exactly at a time event (``nextEventTime``); a
state event (an event indicator changing sign) is located inside the substep
to ``1e-10 * Ts`` by re-integration from the substep start and handled there
with the full event iteration (:mod:`blocks.fmu_me`). Outputs are still
logged at ``k*Ts``. Discrete inputs (Integer, Boolean, discrete Real) that
change at a sample hit are an event at that hit, since they may change only in
event mode. Outputs are computed from the state and the inputs at ``t``: an
output has feedthrough from the inputs the model structure says it depends on
(all inputs if it says nothing); without feedthrough the inputs are set in
``update()``, as the engine may ask for the outputs before this sample's
inputs exist.

Start
-----
Initialization mode ends at the first sample: the inputs u(0) are set before
``exitInitializationMode`` when an output depends on them (for co-simulation,
a dependency the model structure declares), so the first outputs reflect u(0)
as fmpy's do. Co-simulation outputs after that are those of the last doStep.

Termination
-----------
An FMU that asks to terminate (FMI 2.0 ``fmi2Discard`` with ``fmi2Terminated``,
FMI 3.0 ``terminateSimulation``, or the event iteration's request) ends the run
normally with :class:`blocks.base.RunTerminated`: when the request comes at
the end of a step, that sample is still logged; inside a step, the run ends
with the sample before it. The run's status is "terminated".

Failures
--------
A call returning Discard, Error or Fatal, an FMU that returns early, a non-finite output or state, or an output beyond
``divergence_limit`` stops the run with :class:`blocks.base.StepError`: one
line naming the FMU file, the time and the FMU's own last log messages
(warnings and worse, from the FMI logger callback; OpenModelica prints its
asserts to stdout instead, where they still show). The instance is terminated and freed in :meth:`FMU.finalize` (and at once when
initialization fails). A batch larger than 1 is refused: an FMU instance holds
one state; run sweeps sequentially and call :meth:`FMU.reset` between runs to
reuse the instance.
"""

from __future__ import annotations

import ctypes
import math
import warnings
from pathlib import Path

import numpy as np

from blocks.base import BlockError, DiscreteBlock, Param, RunTerminated, StepError
from blocks.fmu_logging import _debug_logging, _drop_sink, _fmi2_callbacks, _fmi3_logger, _log_text, _new_sink, status_text
from blocks.fmu_me import ModelExchange
from blocks.fmu_variables import (_FMI2_GROUPS, _FMI3_GROUPS, _REAL_TYPES, _check_start_values, _make_groups,
                                  _suggest, _unit, _width, port_name)


class FMUWarning(UserWarning):
    """An FMU setting that runs but deserves a look (a fixed internal step that does not divide Ts)."""


class _Stop(Exception):
    """The FMU asked to terminate at time ``t`` (unwinds to :meth:`FMU.update`)."""

    def __init__(self, t: float):
        super().__init__(t)
        self.t = t


class FMU(ModelExchange, DiscreteBlock):
    """An FMU exported by any tool, run by co-simulation or model exchange.

    Co-simulation: ``y[k] = outputs after doStep`` up to ``t_k``, the inputs
    ``u[k]`` enter ``doStep(t_k, Ts)`` (no direct feedthrough). Model
    exchange: ``x' = f(t, x, u)`` of the FMU integrated by RK4,
    ``y = g(t, x, u)``. See the module docstring for the step, event and
    error semantics and the port spelling.

    Ports
    -----
    <input variables> : width 1 (or an FMI 3.0 array's size), unit from the FMU
        One port per ``causality="input"`` variable (or those in ``inputs``).
    <output variables> : width 1 (or an FMI 3.0 array's size), unit from the FMU
        One port per ``causality="output"`` variable.

    Parameters
    ----------
    path : path
        The ``.fmu`` file, relative to the diagram file.
    instance_name : str
        Name of the FMU instance (in the FMU's log); default the block id.
    start_values : mapping
        ``{"variable": value}`` set before initialization (a string whose
        names are all diagram parameters is evaluated as an expression): parameters, inputs
        and variables with ``initial="exact"``/``"approx"``. Numbers (an
        Enumeration also takes an item name, a String a string; an array a
        list). On an input port it is the value initialization uses, before
        the first sample's input arrives.
    interface : str
        ``"auto"`` (co-simulation if the FMU has it, else model exchange),
        ``"cosimulation"`` or ``"model_exchange"``.
    substeps : int
        Co-simulation: doStep calls of Ts/substeps per sample; model
        exchange: RK4 steps per sample.
    tolerance : scalar
        Relative tolerance handed to the FMU's own solver (co-simulation);
        default: not set, the FMU chooses.
    inputs : any
        List of the input variables that become ports; default all. The
        others keep their start values.
    divergence_limit : scalar
        An output (or a model-exchange state) with a larger magnitude stops
        the run as diverged (unit of the output; ``inf`` disables the check).
    """

    parameters = {
        "path": Param(unit="", description="the .fmu file, relative to the diagram", kind="path"),
        "instance_name": Param("", unit="", description="FMU instance name (default: the block id)", kind="str"),
        "start_values": Param({}, unit="", description="start values {variable: value or expression}", kind="mapping"),
        "interface": Param("auto", unit="", description="FMI interface to use", kind="str",
                           choices=("auto", "cosimulation", "model_exchange")),
        "substeps": Param(1, unit="", description="doStep calls (CS) or RK4 steps (ME) per sample", kind="int"),
        "tolerance": Param(None, unit="", description="relative tolerance of the FMU's own solver (CS)"),
        "inputs": Param(None, unit="", description="input variables that become ports (default all)", kind="any"),
        "divergence_limit": Param(1e10, unit="", description="|output| beyond this stops the run as diverged"),
    }

    # -- setup: read the model description, declare ports ------------------------
    def setup(self) -> None:
        from blocks.fmu_archive import FMUFileError, check_platform, read_description

        self._path = Path(self.p["path"])
        self._label = self._path.name
        self._fmu = None
        self._state = "none"
        try:
            md = read_description(self._path)
        except FMUFileError as exc:
            raise BlockError(str(exc) + _build_hint(self._path), param="path") from None
        self._md = md
        major = md.fmiMajorVersion
        if major not in (2, 3):
            raise BlockError(f"FMU '{self._label}' is FMI {md.fmiVersion}; the FMU block runs FMI 2.0 and 3.0",
                             param="path")
        self._fmi3 = major == 3
        self._me = self._choose_interface(md)
        iface = md.modelExchange if self._me else md.coSimulation
        self._model_identifier = iface.modelIdentifier
        problem = check_platform(md, self._path, label=self._label,
                                 interface="model_exchange" if self._me else "cosimulation")
        if problem:
            raise BlockError(problem, param="path")
        if self.p["substeps"] < 1:
            raise BlockError(f"parameter 'substeps' must be at least 1, got {self.p['substeps']}", param="substeps")
        if self.p["tolerance"] is not None and not self.p["tolerance"] > 0:
            raise BlockError(f"parameter 'tolerance' must be positive, got {self.p['tolerance']}", param="tolerance")
        if not self.p["divergence_limit"] > 0:
            raise BlockError("parameter 'divergence_limit' must be positive", param="divergence_limit")
        self._by_name = {v.name: v for v in md.modelVariables}
        self._declare_ports(md)
        self._start = _check_start_values(self.p["start_values"], self._by_name, self._label)
        if not self._me:
            self._check_step_size(md)
        self._declare_feedthrough(md)

    def native_code(self) -> str:
        """One line naming the shared library this block will load and its SHA-256."""
        from blocks.fmu_archive import binary_sha256

        entry, sha = binary_sha256(self._path, self._md, self._model_identifier)
        return f"block '{self.name}' loads native code {entry} from {self._path} (sha256 {sha})"

    def _choose_interface(self, md) -> bool:
        """True for model exchange."""
        choice = self.p["interface"]
        have = [n for n, i in (("cosimulation", md.coSimulation), ("model_exchange", md.modelExchange)) if i]
        if choice == "auto":
            if not have:
                only = " (it has scheduled execution only, which the FMU block does not run)" \
                    if getattr(md, "scheduledExecution", None) is not None else ""
                raise BlockError(f"FMU '{self._label}' offers neither co-simulation nor model exchange{only}",
                                 param="path")
            return have[0] == "model_exchange"
        if choice not in have:
            offered = " or ".join(repr(h) for h in have) or "no interface this block runs"
            raise BlockError(f"FMU '{self._label}' has no {choice} interface (it offers {offered})",
                             param="interface")
        return choice == "model_exchange"

    def _groups_table(self) -> dict:
        return _FMI3_GROUPS if self._fmi3 else _FMI2_GROUPS

    def _declare_ports(self, md) -> None:
        table = self._groups_table()
        inputs = [v for v in md.modelVariables if v.causality == "input" and v.type in table]
        outputs = [v for v in md.modelVariables if v.causality == "output" and v.type in table]
        chosen = self.p["inputs"]
        if chosen is not None:
            if isinstance(chosen, str) or not isinstance(chosen, (list, tuple)):
                raise BlockError("parameter 'inputs' must be a list of input variable names", param="inputs")
            by_name = {v.name: v for v in inputs}
            by_port = {port_name(v.name): v for v in inputs}
            picked = []
            for name in chosen:
                var = by_name.get(name) or by_port.get(name) if isinstance(name, str) else None
                if var is None:
                    raise BlockError(f"'{name}' in parameter 'inputs' is not an input of FMU '{self._label}'"
                                     + _suggest(str(name), list(by_name)), param="inputs")
                if var not in picked:
                    picked.append(var)
            inputs = [v for v in inputs if v in picked]
        self._in_vars = inputs
        self._out_vars = outputs
        for var in inputs:
            self.declare_input(port_name(var.name), _width(var), _unit(var), var.description or "")
        for var in outputs:
            self.declare_output(port_name(var.name), _width(var), _unit(var), var.description or "")

    def _check_step_size(self, md) -> None:
        """A fixed internal step that does not divide ``Ts/substeps``: refused where the FMU cannot
        take such a communication step (it cannot vary its step), else a warning."""
        cs = md.coSimulation
        n = self.p["substeps"]
        h = self.Ts / n
        fixed, what = None, ""
        if self._fmi3 and cs.fixedInternalStepSize:
            fixed, what = float(cs.fixedInternalStepSize), "integrates with a fixed internal step"
        elif not cs.canHandleVariableCommunicationStepSize and md.defaultExperiment is not None \
                and md.defaultExperiment.stepSize:
            fixed = float(md.defaultExperiment.stepSize)
            what = "cannot handle a variable communication step and its default step is"
        if fixed is None or fixed <= 0:
            return
        m = h / fixed
        if round(m) >= 1 and abs(m - round(m)) <= 1e-9 * max(1.0, m):
            return
        k = max(1, round(m))
        options = sorted({max(1, k - 1), k, k + 1})
        ts = ", ".join(f"{j * n * fixed:g}" for j in options)
        text = (f"FMU '{self._label}' {what} {fixed:g} s, which does not divide the communication step "
                f"Ts/substeps = {self.Ts:g}/{n} = {h:g} s")
        hint = f"Ts values that work with substeps={n}: {ts} s (any multiple of {n * fixed:g} s)"
        if not cs.canHandleVariableCommunicationStepSize:
            raise BlockError(f"{text}; {hint}", param="substeps")
        warnings.warn(f"block '{self.name}': {text}: each doStep ends where the FMU's own steps put it "
                      f"(it says it can handle a variable communication step); {hint}", FMUWarning, stacklevel=2)

    def _declare_feedthrough(self, md) -> None:
        """Outputs depend on the inputs the model structure names for them.

        Model exchange: an output without a dependency list depends on every
        input (the standard's default). Co-simulation: only a declared
        dependency counts, and it matters at the start alone (the first
        outputs reflect u(0)); later outputs are those of the last doStep.
        """
        self.declare_no_feedthrough()
        in_ports = {id(v): port_name(v.name) for v in self._in_vars}
        deps_of = {id(u.variable): u.dependencies for u in md.outputs}
        for var in self._out_vars:
            deps = deps_of.get(id(var))
            if deps is None:
                sources = self._in_vars if self._me else []
            else:
                sources = [d for d in deps if id(d) in in_ports]
            for src in sources:
                self.declare_feedthrough(in_ports[id(src)], port_name(var.name))

    # -- run ----------------------------------------------------------------------
    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        if batch != 1:
            raise BlockError(f"an FMU instance cannot run a batch of {batch}: it holds a single state "
                             "(run the sweep sequentially with batch 1)")
        if self._fmu is not None:
            self.reset()
            return
        from blocks.fmu_archive import FMUFileError, extract

        try:
            self._unzipdir = extract(self._path)
        except FMUFileError as exc:
            raise BlockError(str(exc), param="path") from None
        self._build_groups()
        self._env_id, self._log = _new_sink()
        self._instantiate()
        self._start_run()

    def _build_groups(self) -> None:
        self._in_groups, self._in_map = _make_groups(self._groups_table(), self._in_vars, split_discrete=self._me)
        self._out_groups, self._out_map = _make_groups(self._groups_table(), self._out_vars, split_discrete=False)
        self._discrete_in = [g for g in self._in_groups if g.discrete]
        self._continuous_in = [g for g in self._in_groups if not g.discrete]
        self._has_feedthrough = bool(self.feedthrough)
        # Outputs as float arrays read once per call: a Float64/Real group's own buffer (its
        # ports are views into it), else a float copy of the group's buffer.
        self._float_of = {id(g): g.view if g.ctype is ctypes.c_double else np.zeros(g.n) for g in self._out_groups}
        self._converted = [(g.view, self._float_of[id(g)]) for g in self._out_groups if g.ctype is not ctypes.c_double]
        self._y = tuple(self._float_of[id(g)][sl].reshape(1, -1) for g, sl, _ in self._out_map)
        real = [(g, sl, var) for g, sl, var in self._out_map if var.type in _REAL_TYPES]
        self._real_values = [self._float_of[id(g)][sl] for g, sl, _ in real]
        self._real_output_names = [port_name(var.name) for _, sl, var in real for _ in range(sl.stop - sl.start)]
        self._real_small = sum(len(v) for v in self._real_values) <= 16
        self._limit = self.p["divergence_limit"]

    def _instantiate(self) -> None:
        kwargs = dict(guid=self._md.guid, unzipDirectory=str(self._unzipdir),
                      modelIdentifier=self._model_identifier,
                      instanceName=self.p["instance_name"] or self.name)
        logging_on, categories = _debug_logging(self._md, self._fmi3)
        try:
            if self._fmi3:
                from fmpy.fmi3 import FMU3Model, FMU3Slave

                fmu = (FMU3Model if self._me else FMU3Slave)(**kwargs)
                fmu.instantiate(loggingOn=logging_on, logMessage=_fmi3_logger(self._log))
            else:
                from fmpy.fmi2 import FMU2Model, FMU2Slave

                fmu = (FMU2Model if self._me else FMU2Slave)(**kwargs)
                fmu.instantiate(callbacks=_fmi2_callbacks(self._env_id), loggingOn=logging_on)
        except Exception as exc:  # fmpy raises plain Exception for load/instantiate failures
            raise StepError(self._message(f"cannot instantiate ({' '.join(str(exc).split())})", None)) from None
        self._fmu = fmu
        self._state = "instantiated"
        if logging_on:
            self._call(fmu.setDebugLogging, "setDebugLogging", None, True, categories)
        for group in self._in_groups + self._out_groups:
            group.bind(fmu, self._fmi3)
        self._getters = [(g.get, g.get_name) for g in self._out_groups]
        self._fmi2_do_step = None if self._fmi3 or self._me else fmu.dll.fmi2DoStep
        self._component = fmu.component

    def _start_run(self) -> None:
        """Start values, then initialization mode; it ends at step 0 (:meth:`_end_initialization`)."""
        fmu = self._fmu
        tol = self.p["tolerance"]
        self._stop_at = None
        try:
            if not self._fmi3:
                self._call(fmu.setupExperiment, "fmi2SetupExperiment", 0.0, tol, 0.0)
            self._apply_start_values()
            if self._fmi3:
                self._call(fmu.enterInitializationMode, "fmi3EnterInitializationMode", 0.0, tol, 0.0)
            else:
                self._call(fmu.enterInitializationMode, "fmi2EnterInitializationMode", 0.0)
            self._state = "initializing"
        except BaseException:
            self._release()
            raise

    def _end_initialization(self, u: list[np.ndarray] | None) -> None:
        """Set the inputs u(0) (when known), leave initialization mode, read the first outputs.

        The inputs are known at step 0 when an output depends on them (the
        engine computes them first); an FMU whose outputs depend on no input
        leaves initialization with the inputs' start values, and u(0) enters
        its first step.
        """
        try:
            if u is not None:
                self._write_inputs(0.0, u)
                for g in self._in_groups:
                    self._call(g.set, g.set_name, 0.0)
            self._last_discrete = [g.view.copy() for g in self._discrete_in] if u is not None else None
            self._call(self._fmu.exitInitializationMode, "exitInitializationMode", 0.0)
            self._state = "running"
            if self._me:
                self._start_me()
            else:
                self._read_outputs(0.0)
        except BaseException:
            self._release()
            raise

    def _apply_start_values(self) -> None:
        fmu = self._fmu
        by_type: dict[str, list] = {}
        for var, value in self._start:
            by_type.setdefault(var.type, []).append((var, value))
        table = self._groups_table()
        for vtype, items in by_type.items():
            vrs = [v.valueReference for v, _ in items]
            if vtype == "String":
                func = fmu.setString
            else:
                gname, _ = table[vtype]
                func = getattr(fmu, f"set{gname}")
            flat = []
            for _, value in items:
                flat.extend(value if isinstance(value, list) else [value])
            self._call(func, f"set{vtype} (start values)", 0.0, vrs, flat)

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        try:
            return self._output(t, u)
        except _Stop as stop:
            raise RunTerminated(self._terminated_text(stop.t)) from None

    def _output(self, t: float, u: list[np.ndarray]) -> tuple:
        if self._state == "initializing":
            self._end_initialization(u if self._has_feedthrough else None)
            if not self._me:
                return self._y
        if self._me:
            if self._stop_at is None:
                # without feedthrough the engine may call output() before the
                # inputs of this sample exist: they are set in update() then
                if self._has_feedthrough:
                    self._set_inputs(t, u)
                self._me_call("set_time", t, t)
            self._read_outputs(t)
        return self._y

    def update(self, t: float, u: list[np.ndarray]) -> None:
        if self._stop_at is not None:
            raise RunTerminated(self._terminated_text(self._stop_at))
        try:
            if self._in_map:
                self._set_inputs(t, u)
            if self._me:
                self._step_me(t)
                return
            n = self.p["substeps"]
            h = self.Ts / n
            for i in range(n):
                self._do_step(t + i * h, h)
            self._read_outputs(t + self.Ts)
        except _Stop as stop:
            # a request at the end of this step still gives its outputs (the next row); one
            # inside the step ends the run at the row already logged
            self._stop_at = stop.t
            if stop.t < t + self.Ts - 1e-9 * self.Ts:
                raise RunTerminated(self._terminated_text(stop.t)) from None
            if not self._me:
                self._read_outputs(stop.t)

    def _terminate(self, t: float) -> None:
        raise _Stop(t)

    def _terminated_text(self, t: float) -> str:
        return f"terminated by FMU '{self._label}' (block '{self.name}') at t = {t:.6g} s"

    def finalize(self) -> None:
        self._release()

    def reset(self, start_values: dict | None = None) -> None:
        """Make the instance ready for another run from t = 0, as after :meth:`initialize`.

        Uses ``fmi2Reset``/``fmi3Reset`` (re-instantiates when the FMU refuses),
        then applies the start values again: this block's ``start_values``,
        updated for this run with ``start_values`` when given (checked like
        the parameter). A sweep calls it between runs instead of finalize +
        initialize.
        """
        self._start = _check_start_values({**(self.p["start_values"] or {}), **(start_values or {})},
                                          self._by_name, self._label)
        if self._fmu is None:
            raise StepError(self._message("reset() before initialize() or after finalize()", None))
        self._log.clear()
        try:
            if self._state == "running":
                self._fmu.terminate()
            self._fmu.reset()
            self._state = "instantiated"
        except Exception:
            self._release()
            self._env_id, self._log = _new_sink()
            self._instantiate()
        self._start_run()

    # -- co-simulation ------------------------------------------------------------
    def _do_step(self, t: float, h: float) -> None:
        fmu = self._fmu
        if self._fmi3:
            event, terminate, early, last = self._call(fmu.doStep, "fmi3DoStep", t, t, h)
            if terminate:
                # lastSuccessfulTime, where the FMU sets it sensibly
                raise _Stop(last if t < last <= t + h else t + h)
            if early:
                self._fail(f"fmi3DoStep({t:.6g}, {h:.6g}) returned early at t={last:.6g} s", t)
            return
        status = self._fmi2_do_step(self._component, t, h, 1)
        if status > 1:
            if status == 2:
                if self._fmi2_status(fmu.getBooleanStatus, 3, False):  # fmi2Terminated
                    raise _Stop(self._fmi2_status(fmu.getRealStatus, 2, t))  # fmi2LastSuccessfulTime
                self._fail(f"FMU discarded the step in fmi2DoStep({t:.6g}, {h:.6g})", t)
            self._record_status(status)
            self._fail(f"fmi2DoStep({t:.6g}, {h:.6g}) returned {status_text(status)}", t)

    @staticmethod
    def _fmi2_status(query, kind: int, default):
        """An FMI 2.0 co-simulation status value, or ``default`` (the status queries are optional)."""
        try:
            return query(kind)
        except Exception:  # an FMU without the query: fmpy raises on its error status
            return default

    # -- inputs and outputs ---------------------------------------------------------
    def _write_inputs(self, t: float, u: list[np.ndarray]) -> None:
        """The input signals into the groups' buffers (converted to each variable's type)."""
        for (group, sl, var), value in zip(self._in_map, u):
            v = value[0]
            if var.type in _REAL_TYPES:
                group.view[sl] = v
                continue
            if not np.all(np.isfinite(v)):
                self._fail(f"input '{port_name(var.name)}' ({var.type}) is not finite", t)
            group.view[sl] = (v != 0) if var.type == "Boolean" else np.rint(v)

    def _set_inputs(self, t: float, u: list[np.ndarray]) -> None:
        self._write_inputs(t, u)
        if self._discrete_in and self._me:
            snapshot = [g.view.copy() for g in self._discrete_in]
            if self._last_discrete is None or any(
                    not np.array_equal(a, b) for a, b in zip(snapshot, self._last_discrete)):
                # discrete inputs may only change in event mode (model exchange)
                self._call(self._fmu.enterEventMode, "enterEventMode", t)
                for g in self._discrete_in:
                    self._call(g.set, g.set_name, t)
                changed = self._event_iteration(t)
                self._call(self._fmu.enterContinuousTimeMode, "enterContinuousTimeMode", t)
                if changed:
                    self._read_states(t)
                self._z_old = self._indicators(t)
                self._last_discrete = snapshot
        for g in self._continuous_in:
            self._call(g.set, g.set_name, t)

    def _read_outputs(self, t: float) -> None:
        for get, name in self._getters:
            status = get()
            if status > 1:
                self._call(lambda: status, name, t)
        for src, dst in self._converted:
            dst[:] = src
        if self._real_values:
            # one cheap sum of magnitudes in the common case (NaN and inf fail the comparison,
            # even with an infinite limit); only then the full check, which names the output
            if self._real_small:
                total = sum(sum(map(abs, v.tolist())) for v in self._real_values)
            else:
                total = sum(float(np.abs(v).sum()) for v in self._real_values)
            if not total < self._limit:
                self._check_values("output", self._real_output_names, np.concatenate(self._real_values), t)

    def _check_values(self, what: str, names: list[str], values: np.ndarray, t: float) -> None:
        """Stop the run as diverged if a value is non-finite or beyond ``divergence_limit``."""
        limit = self.p["divergence_limit"]
        bad = ~np.isfinite(values) | (np.abs(values) > limit)
        if not np.any(bad):
            return
        j = int(np.argmax(bad))
        v = float(values[j])
        how = "is not finite" if not math.isfinite(v) else f"exceeds divergence_limit={limit:g}"
        solver = "the RK4 integration of its states" if self._me else "its internal solver"
        self._fail(f"{what} '{names[j]}' = {v:.6g} {how}: {solver} diverged at a step of "
                   f"Ts/substeps = {self.Ts / self.p['substeps']:g} s (raise 'substeps' or lower Ts)",
                   t, log=False)

    # -- calls, errors, cleanup -----------------------------------------------------
    def _call(self, func, what: str, t, *args):
        """``func(*args)``; a status worse than Warning stops the run with the FMU's log.

        ``func`` is an fmpy method (which raises on such a status) or a raw
        library function (which returns the status as an int).
        """
        from fmpy.fmi1 import FMICallException

        try:
            result = func(*args)
        except FMICallException as exc:
            status, what = exc.status, what if what.startswith("fmi") else exc.function
        else:
            if type(result) is not int or result <= 1:
                return result
            status = result
        self._record_status(status)
        self._fail(f"{what} returned {status_text(status)}", t)

    def _record_status(self, status: int) -> None:
        if status >= 4:
            self._state = "fatal"
        elif status >= 3:
            self._state = "error"

    def _fail(self, what: str, t, log: bool = True) -> None:
        raise StepError(self._message(what, t, log))

    def _message(self, what: str, t, log: bool = True) -> str:
        when = f" at t={t:.6g} s" if t is not None else ""
        text = f"FMU '{self._label}'{when}: {what}"
        if log:
            text += _log_text(getattr(self, "_log", ()))
        return text

    def _release(self) -> None:
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            state, self._state = self._state, "none"
            if state != "fatal":
                # after an Error only freeInstance is allowed; after Fatal nothing is
                for step in ((fmu.terminate,) if state == "running" else ()) + (fmu.freeInstance,):
                    try:
                        step()
                    except Exception:  # cleanup of a failed instance: nothing left to report
                        pass
        if getattr(self, "_env_id", None) is not None:
            _drop_sink(self._env_id)
            self._env_id = None


def _build_hint(path: Path) -> str:
    """How to make a missing project FMU: the project's own FMUs live in fmus/."""
    project_fmus = Path(__file__).resolve().parents[1] / "fmus"
    try:
        missing_project_fmu = not path.exists() and path.resolve().parent == project_fmus
    except OSError:
        return ""
    return " (build the project's FMUs with `runner fmu build`)" if missing_project_fmu else ""
