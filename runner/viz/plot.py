"""The book's figures from a run log: ``runner plot LOG.mcap``.

What is drawn, by default, from what the diagram declares:

- per declared response (``"responses"`` in the diagram, stored in the log's ``run``
  metadata): the reference (dashed) and the output on one axis;
- per distinct control effort of those responses: the effort, with its limit drawn as
  dashed lines at ``+limit`` and ``-limit``;
- per observer, found by convention: a block whose type is ``Observer`` or
  ``DisturbanceObserver`` with a logged ``xhat`` port, next to a plant (a design-study
  plant type with a logged ``state`` port): every state component true (solid) against
  estimate (dashed), the estimation error ``x - xhat`` of every component on one axis
  and, for the disturbance observer, its ``dhat`` port. ``xhat`` is taken in the plant's
  own coordinates (not deviations from the equilibrium). When ``xhat`` has fewer
  components than the plant state (an observer of one loop, such as the VTOL's
  altitude), each component is paired with the plant state it tracks best (smallest
  RMS difference, one state per component);
- when the diagram declares none of these: every width-1 logged signal, the first
  :data:`MAX_DEFAULT_SIGNALS` of them, one axis each.

``signals`` replaces all of that with one axis per named signal, ``"block.port"`` (every
component of a wider port on that axis) or ``"block.port[i]"`` (one component).

Up to :data:`MAX_ROWS` panels go in one column, more fill two columns, top to bottom
then left to right, in the order above.
matplotlib is imported only when a figure is drawn and used through its Agg canvas
directly (no pyplot, so no global backend switch in the caller's session).
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

OBSERVER_TYPES = ("Observer", "DisturbanceObserver")
PLANT_TYPES = ("Arm", "Pendulum", "Satellite", "MassSpringDamper", "BallBeam", "VTOL")
MAX_DEFAULT_SIGNALS = 12
MAX_ROWS = 5
FIGURE_FORMATS = ("png", "pdf", "svg", "jpg", "jpeg")

# Where each plant class lives, so its state names are read without loading the library.
_PLANT_MODULES = {"Arm": "arm", "Pendulum": "pendulum", "Satellite": "satellite",
                  "MassSpringDamper": "mass", "BallBeam": "ballbeam", "VTOL": "vtol"}
_INDEXED = re.compile(r"^(?P<name>.+)\[(?P<index>\d+)\]$")


class PlotError(ValueError):
    """A log that cannot give what was asked (missing file, unknown signal, no plant)."""


def open_log(path: str | os.PathLike):
    """Read a run log, raising :class:`PlotError` with a one-line reason if it cannot."""
    from runner.log.reader import read_log

    path = Path(path)
    if not path.is_file():
        raise PlotError(f"{path}: no such file")
    try:
        return read_log(path)
    except Exception as exc:  # the mcap reader raises several types for a file that is not MCAP
        raise PlotError(f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})") from None


def diagram_doc(log) -> dict:
    """The diagram attachment of a log as a JSON object (``{}`` if absent or unreadable)."""
    try:
        doc = json.loads(log.diagram) if log.diagram else {}
    except json.JSONDecodeError:
        return {}
    return doc if isinstance(doc, dict) else {}


def block_types(log) -> dict[str, str]:
    """Block id -> type name, from the ``run`` metadata (or the diagram attachment)."""
    text = log.metadata.get("run", {}).get("block_types")
    if text:
        return json.loads(text)
    blocks = diagram_doc(log).get("blocks", {})
    return {bid: spec.get("type", "") for bid, spec in blocks.items() if isinstance(spec, dict)}


def responses(log) -> list[dict]:
    """The declared responses: dicts with name, reference, output, effort, limit."""
    text = log.metadata.get("run", {}).get("responses")
    return json.loads(text) if text else []


def plant_class(type_name: str):
    """The block class of a design-study plant type (one of :data:`PLANT_TYPES`)."""
    import importlib

    return getattr(importlib.import_module(f"blocks.plants.{_PLANT_MODULES[type_name]}"), type_name)


def plant_states(type_name: str) -> list[str]:
    """State component names of a design-study plant type, in state order."""
    return [name for name, _ in plant_class(type_name).states]


def find_plants(log) -> list[tuple[str, str]]:
    """(block id, type) of every design-study plant whose ``state`` port is logged."""
    return [(bid, typ) for bid, typ in block_types(log).items()
            if typ in PLANT_TYPES and f"{bid}.state" in log.signals]


def signal(log, spec: str, log_path="the log") -> np.ndarray:
    """The signal ``"block.port"`` or ``"block.port[i]"`` as shape ``(n, width)``.

    Raises :class:`PlotError` naming close matches when the log has no such signal.
    """
    match = _INDEXED.match(spec)
    name, index = (match["name"], int(match["index"])) if match else (spec, None)
    if name not in log.signals:
        close = difflib.get_close_matches(name, list(log.signals), n=3, cutoff=0.6)
        hint = (f"did you mean {', '.join(repr(c) for c in close)}?" if close
                else "logged: " + _short_list(list(log.signals)))
        raise PlotError(f"unknown signal '{name}' in {log_path} ({hint})")
    values = log.signals[name]
    values = values.reshape(len(values), -1)
    if index is not None:
        if index >= values.shape[1]:
            raise PlotError(f"signal '{name}' has {values.shape[1]} components, "
                            f"index [{index}] is out of range")
        values = values[:, index : index + 1]
    return values


def _short_list(names: list[str], n: int = 8) -> str:
    return ", ".join(names[:n]) + (f", ... ({len(names)} signals)" if len(names) > n else "")


@dataclass
class Line:
    label: str
    y: np.ndarray
    style: dict = field(default_factory=dict)


@dataclass
class Panel:
    """One axis: its title, its lines and horizontal marker lines (value, label)."""

    title: str
    lines: list[Line]
    hlines: list[tuple[float, str]] = field(default_factory=list)


def _component_lines(name: str, values: np.ndarray, style: dict | None = None,
                     names: list[str] | None = None, role: str = "") -> list[Line]:
    """One line per component, labelled ``name[i] (state name) (role)``.

    The components of a vector take the colour cycle's colours in order (``style``'s
    colour is for a scalar), so component i of a reference and of its output match.
    """
    role = f" ({role})" if role else ""
    if values.shape[1] == 1:
        return [Line(name + role, values[:, 0], dict(style or {}))]
    return [Line(f"{name}[{i}]" + (f" ({names[i]})" if names else "") + role, values[:, i],
                 {**(style or {}), "color": f"C{i % 10}"})
            for i in range(values.shape[1])]


def _state_names(log, name: str) -> list[str] | None:
    """The plant's state names when ``name`` is a design-study plant's ``state`` port."""
    match = _INDEXED.match(name)
    block, _, port = (match["name"] if match else name).partition(".")
    plant_type = block_types(log).get(block)
    if port != "state" or plant_type not in PLANT_TYPES:
        return None
    names = plant_states(plant_type)
    return [names[int(match["index"])]] if match and int(match["index"]) < len(names) else names


def _chosen_panel(log, name: str, log_path) -> Panel:
    values = signal(log, name, log_path)
    names = _state_names(log, name)
    title = f"{name} ({names[0]})" if names and values.shape[1] == 1 else name
    return Panel(title, _component_lines(name, values, {}, names))


def response_panels(log) -> list[Panel]:
    """Reference vs output per response, then each distinct effort with its limit."""
    panels, efforts = [], []
    for r in responses(log):
        lines = []
        if r.get("reference") in log.signals:
            lines += _component_lines(r["reference"], signal(log, r["reference"]),
                                      {"linestyle": "--", "color": "k"}, role="reference")
        if r.get("output") in log.signals:
            lines += _component_lines(r["output"], signal(log, r["output"]), {"color": "C0"}, role="output")
        if lines:
            panels.append(Panel(f"{r.get('name', r.get('output'))}: reference and output", lines))
        effort = r.get("effort")
        if effort and effort in log.signals and effort not in [e for e, _ in efforts]:
            efforts.append((effort, r.get("limit")))
    for effort, limit in efforts:
        hlines = [(limit, f"limit ±{limit:g}"), (-limit, "")] if limit else []
        panels.append(Panel(f"control effort {effort}", _component_lines(effort, signal(log, effort),
                                                                          {"color": "C2"}), hlines))
    return panels


def _pair_components(x: np.ndarray, xhat: np.ndarray) -> list[int]:
    """Plant state index for each estimate component (identity when the widths agree)."""
    if x.shape[1] == xhat.shape[1]:
        return list(range(x.shape[1]))
    from scipy.optimize import linear_sum_assignment

    finite = np.isfinite(x).all(axis=1) & np.isfinite(xhat).all(axis=1)
    if not finite.any():
        return list(range(xhat.shape[1]))
    x, xhat = x[finite], xhat[finite]
    # Relative to the state's own size, so that two small states (an angle, a rate) do not
    # pair up just for being small.
    rms_error = np.sqrt(np.mean((xhat[:, :, None] - x[:, None, :]) ** 2, axis=0))
    rows, cols = linear_sum_assignment(rms_error / np.maximum(np.sqrt(np.mean(x**2, axis=0)), 1e-12))
    return [int(c) for _, c in sorted(zip(rows, cols))]


def observer_panels(log) -> list[Panel]:
    """True vs estimated state, the estimation error and ``dhat``, per observer."""
    types = block_types(log)
    plants = find_plants(log)
    panels = []
    for obs, typ in types.items():
        if typ not in OBSERVER_TYPES or f"{obs}.xhat" not in log.signals or not plants:
            continue
        xhat = signal(log, f"{obs}.xhat")
        states = {bid: signal(log, f"{bid}.state") for bid, _ in plants}
        # The plant whose state has the estimate's width, else the first one that is wide enough.
        fits = [(b, t) for b, t in plants if states[b].shape[1] == xhat.shape[1]] or \
               [(b, t) for b, t in plants if states[b].shape[1] > xhat.shape[1]]
        if not fits:
            continue
        plant, plant_type = fits[0]
        x = states[plant]
        names = plant_states(plant_type)
        errors = []
        for i, j in enumerate(_pair_components(x, xhat)):
            panels.append(Panel(f"{obs}: {names[j]} true and estimated", [
                Line(f"{plant}.state[{j}] ({names[j]})", x[:, j], {"color": "C0"}),
                Line(f"{obs}.xhat[{i}]", xhat[:, i], {"color": "C3", "linestyle": "--"})]))
            errors.append(Line(f"{names[j]} - {names[j]}hat", x[:, j] - xhat[:, i], {}))
        panels.append(Panel(f"{obs}: estimation error x - xhat", errors, [(0.0, "")]))
        if typ == "DisturbanceObserver" and f"{obs}.dhat" in log.signals:
            panels.append(Panel(f"{obs}: disturbance estimate",
                                _component_lines(f"{obs}.dhat", signal(log, f"{obs}.dhat"), {"color": "C4"})))
    return panels


def default_panels(log) -> tuple[list[Panel], str]:
    """The panels drawn when no signals are chosen, and a note for the title."""
    panels = response_panels(log) + observer_panels(log)
    if panels:
        return panels, ""
    scalars = [name for name, values in log.signals.items() if values.ndim == 1]
    note = ""
    if len(scalars) > MAX_DEFAULT_SIGNALS:
        note = (f"first {MAX_DEFAULT_SIGNALS} of {len(scalars)} signals; "
                "choose with --signals, or declare responses in the diagram")
    return [Panel(name, [Line(name, log.signals[name], {"color": "C0"})])
            for name in scalars[:MAX_DEFAULT_SIGNALS]], note


def default_figure_path(log_path: str | os.PathLike, suffix: str) -> Path:
    return Path(log_path).with_suffix(suffix)


def check_output_path(out_path: Path, allowed: tuple[str, ...]) -> None:
    if out_path.is_dir():
        raise PlotError(f"output '{out_path}' is a directory")
    ext = out_path.suffix.lower().lstrip(".")
    if ext not in allowed:
        raise PlotError(f"output '{out_path}': unsupported file type '{out_path.suffix}' "
                        f"(use {', '.join('.' + a for a in allowed)})")


def plot_log(log_path: str | os.PathLike, out_path: str | os.PathLike | None = None,
             signals: list[str] | None = None) -> Path:
    """Draw a run log's figure (see the module docstring) and write it.

    Parameters
    ----------
    log_path : path
        MCAP log written by ``runner run``.
    out_path : path, optional
        Figure file (.png, .pdf, .svg, .jpg); default: ``log_path`` with ``.png``.
    signals : list of str, optional
        Signals to draw instead of the defaults, one axis each (``"block.port"`` or
        ``"block.port[i]"``); entries may themselves be comma-separated lists.

    Returns
    -------
    Path
        The written figure.

    Raises
    ------
    PlotError
        Missing or unreadable log, unknown signal, bad output path, nothing to draw.
    """
    out = Path(out_path) if out_path is not None else default_figure_path(log_path, ".png")
    check_output_path(out, FIGURE_FORMATS)
    log = open_log(log_path)
    wanted = [s.strip() for item in (signals or []) for s in item.split(",") if s.strip()]
    if wanted:
        panels = [_chosen_panel(log, name, log_path) for name in wanted]
        note = ""
    else:
        panels, note = default_panels(log)
    if not panels:
        raise PlotError(f"{log_path}: the log holds no signals to plot")
    name = log.metadata.get("run", {}).get("diagram_name", Path(log_path).stem)
    title = name if log.status == "ok" else f"{name} (run {log.status})"
    fig = _draw(log.t, panels, title, note)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return out


def _draw(t: np.ndarray, panels: list[Panel], title: str, note: str):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n_cols = 1 if len(panels) <= MAX_ROWS else 2
    rows = math.ceil(len(panels) / n_cols)
    fig = Figure(figsize=(6.4 * n_cols, max(3.6, 1.9 * rows + 1.0)), layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(title + (f"\n({note})" if note else ""))
    axes = fig.subplots(rows, n_cols, sharex=True, squeeze=False)
    for j, ax in enumerate(axes.T.flat):  # column by column
        if j >= len(panels):
            ax.set_visible(False)
            continue
        _draw_panel(ax, t, panels[j])
        last_in_column = (j + 1) % rows == 0 or j == len(panels) - 1
        if last_in_column:
            ax.set_xlabel("t [s]")
            ax.tick_params(labelbottom=True)
    return fig


def _draw_panel(ax, t: np.ndarray, panel: Panel) -> None:
    for line in panel.lines:
        ax.plot(t, line.y, label=line.label, linewidth=1.2, **line.style)
    for value, label in panel.hlines:
        ax.axhline(value, color="r", linestyle="--", linewidth=1.0, label=label or None)
    ax.set_title(panel.title, fontsize=10, loc="left")
    ax.grid(True, alpha=0.3)
    if len(t):
        ax.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
    if len(panel.lines) + sum(1 for _, label in panel.hlines if label) > 1:
        ax.legend(fontsize=8, loc="best")
