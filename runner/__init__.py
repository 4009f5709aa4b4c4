"""The runtime: diagram loading and validation, scheduling, the step engine, logging, CLI.

The Python API for notebooks: :func:`run` (a run, read back as :func:`read_log` reads a
log), :func:`read_log`, :func:`linearize` and :func:`margins`. A diagram is a path to
its JSON file or the JSON document as a dict; ``set`` overrides diagram parameters
(``{"tr_th": 0.8}``, as ``--set``), ``set_block`` one block's parameters
(``{"satellite.Js": 4.5}``, as ``--set-block``).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def read_log(path):
    """Read an MCAP log written by ``runner run``; see :func:`runner.log.reader.read_log`."""
    from runner.log.reader import read_log as _read_log

    return _read_log(path)


def run(diagram, set=None, t_final=None, log=None, *, seed=None, set_block=None, engine="auto"):
    """Simulate a diagram as ``runner run`` does and return its log as :func:`read_log` reads it.

    Parameters
    ----------
    diagram : path or dict
        The diagram file, or its JSON document (relative file paths in a dict, such as
        an FMU's, resolve from a temporary folder: give them absolute).
    set, set_block : dict, optional
        Parameter overrides (see the module docstring).
    t_final : float, optional
        Simulated time, s, instead of the diagram's.
    log : path, optional
        Where the MCAP log is written; by default a temporary file, read back and removed.
    seed : int, optional
        Seed of noise and parameter draws instead of the diagram's.
    engine : str
        ``auto``, ``compiled``, ``numba`` or ``interpreted`` (as ``runner run --engine``).

    Returns
    -------
    runner.log.reader.RunLog
        ``log.t``, ``log["block.port"]``, ``log.metadata``, ``log.diagram``.

    Raises
    ------
    runner.errors.DiagramError
        An invalid diagram or override, with every problem.
    runner.errors.SimulationError
        A run that stopped (a non-finite signal, a failing block); a given ``log`` is
        finalized up to the failing step.
    """
    from runner.log.reader import read_log as _read_log
    from runner.simulation import simulate

    with tempfile.TemporaryDirectory() as folder:
        loaded = _load(diagram, folder, set, set_block, t_final=t_final, seed=seed)
        path = Path(log) if log is not None else Path(folder) / f"{loaded.name}.mcap"
        result = simulate(loaded, log_path=path, engine=engine,
                          metadata={"overrides": ";".join(f"{k}={v}" for k, v in (set or {}).items()),
                                    "block_overrides": ";".join(f"{k}={v}" for k, v in (set_block or {}).items())})
        if result.error is not None:
            raise result.error
        return _read_log(path)


def linearize(diagram, inputs, outputs, at=0.0, *, set=None, set_block=None):
    """The diagram's discrete-time linearization at ``at`` seconds as a ``control.StateSpace``.

    ``inputs`` and ``outputs`` are ``"block.port"`` signals (a str or a list); see
    :func:`runner.analysis.linearize.linearize` (``runner linearize``).
    """
    from runner.analysis.linearize import linearize as _linearize

    with tempfile.TemporaryDirectory() as folder:
        loaded = _load(diagram, folder, set, set_block)
        return _linearize(loaded, _names(inputs), _names(outputs), at)


def margins(diagram, at, time=0.0, *, set=None, set_block=None, plot=None):
    """Gain and phase margins of the loop opened at the signal ``at`` (``runner margins``).

    Returns :class:`runner.analysis.margins.Margins` (``gain_margin_db``,
    ``phase_margin_deg``, ``gain_crossover_rad_s``, ``phase_crossover_rad_s``, ...), the
    loop linearized at ``time`` seconds; ``plot`` is a figure file for its Bode plot.
    """
    from runner.analysis.linearize import loop_transfer
    from runner.analysis.margins import margins as _margins

    with tempfile.TemporaryDirectory() as folder:
        loaded = _load(diagram, folder, set, set_block)
        L = loop_transfer(loaded, at, time)
    result = _margins(L)
    if plot is not None:
        from runner.viz.bode import plot_bode

        plot_bode(L, result, plot, f"{loaded.name}: loop at {at}, t = {time:g} s")
    return result


def _names(signals) -> list[str]:
    return [signals] if isinstance(signals, str) else list(signals)


def _load(diagram, folder, overrides, block_overrides, **options):
    """Load a diagram path or dict (a dict is written into ``folder`` first)."""
    from runner.diagram.load import load

    if isinstance(diagram, dict):
        path = Path(folder) / f"{diagram.get('name', 'diagram')}.json"
        path.write_text(json.dumps(diagram), encoding="utf-8")
    else:
        path = Path(os.fspath(diagram))
    blocks = {tuple(name.split(".", 1)): value for name, value in (block_overrides or {}).items()}
    return load(path, overrides=overrides or {}, block_overrides=blocks, **options)


__all__ = ["linearize", "margins", "read_log", "run"]
