"""SSP (System Structure and Parameterization) to diagram: ``runner ssp import SYSTEM.ssp -o DIAGRAM.json``.

An SSP is a zip of connected FMUs: ``SystemStructure.ssd`` names the components (each an
FMU inside the archive), the connections between their connectors, parameter bindings
and a default experiment. The import maps it onto the diagram format:

- each component becomes an ``FMU`` block of the same name (an id that is not an
  identifier is spelled with ``_``; the FMU's ``instance_name`` keeps the SSP's name),
  its FMU extracted beside the diagram under the path it has in the SSP;
- each connection between two components becomes a wire, the connectors spelled as the
  FMU block spells its ports; a component's ``inputs`` are its connected input
  connectors, so an input left open keeps its start value;
- parameter bindings (inline or in an ``.ssv`` file, on a component or on the system
  with ``component.variable`` names) become the block's ``start_values``;
- the default experiment's stop time is ``t_final`` (its start time must be 0, where a
  diagram starts); SSP 1.0 has no step size, so ``Ts`` is the smallest ``stepSize`` of
  the components' FMU default experiments, unless given.

The SSD is read by fmpy's reader (:func:`fmpy.ssp.ssd.read_ssd`, which validates it
against the SSP schema). That reader skips the ``DefaultExperiment`` element, so its two
attributes are read here from the SSD directly. What the diagram format cannot express
is refused with one line naming the SSP and the element: nested systems, connections to
the system's own connectors, transformations on a connection, parameter mappings.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

from runner.errors import InputError

SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
FMU_TYPE = "application/x-fmu-sharedlibrary"


def import_ssp(ssp: str | Path, out: str | Path, *, Ts: float | None = None, t_final: float | None = None) -> Path:
    """Write the diagram of ``ssp`` to ``out`` (a .json file) and its FMUs beside it; returns ``out``.

    Parameters
    ----------
    ssp : path
        The ``.ssp`` archive.
    out : path
        The diagram to write; the FMUs go under ``out``'s folder at their paths in the SSP.
    Ts, t_final : float, optional
        Override the step (else the components' FMU default experiments) and the stop
        time (else the SSP's default experiment).

    Raises
    ------
    InputError
        One line naming the SSP and what it holds that the diagram format cannot.
    """
    ssp, out = Path(ssp), Path(out)
    system = _read(ssp)
    with zipfile.ZipFile(ssp) as zf:
        doc = _diagram(ssp, system, zf, Ts, t_final)
        out.parent.mkdir(parents=True, exist_ok=True)
        for source in sorted({b["params"]["path"] for b in doc["blocks"].values()}):
            (out.parent / source).parent.mkdir(parents=True, exist_ok=True)
            (out.parent / source).write_bytes(zf.read(source))
    out.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return out


def _diagram(ssp: Path, system, zf: zipfile.ZipFile, Ts: float | None, t_final: float | None) -> dict:
    archive = set(zf.namelist())
    where = f"{ssp}: system '{system.name}'"
    from fmpy.ssp.ssd import Component

    blocks, ids = {}, {}
    for element in system.elements:
        if not isinstance(element, Component):
            raise InputError(f"{where}: element '{element.name}' is a {type(element).__name__}; "
                             "only components (FMUs) can be imported, not nested systems")
        if element.type not in (None, FMU_TYPE):
            raise InputError(f"{where}: component '{element.name}' is of type '{element.type}', not an FMU")
        if Path(element.source).is_absolute() or ".." in Path(element.source).parts:
            raise InputError(f"{where}: component '{element.name}': '{element.source}' is outside the archive")
        if element.source not in archive:
            raise InputError(f"{where}: component '{element.name}': '{element.source}' is not in the archive")
        ids[element.name] = _block_id(element.name, ids.values())
    wires, connected = _wires(system, ids, where)
    values = _system_bindings(system, set(ids), where)
    steps = []
    for element in system.elements:
        params = {"path": element.source}
        if ids[element.name] != element.name:
            params["instance_name"] = element.name
        params["inputs"] = [name for component, name in connected if component == element.name]
        start = {**values.get(element.name, {}),
                 **_bindings(element.parameterBindings, f"{where}: component '{element.name}'")}
        if start:
            params["start_values"] = start
        blocks[ids[element.name]] = {"type": "FMU", "params": params}
        steps.append(_fmu_step(zf, element.source, f"{where}: component '{element.name}'"))
    start_time, stop_time = _default_experiment(zf)
    if start_time not in (None, 0.0):
        raise InputError(f"{ssp}: the default experiment starts at {start_time:g} s; a diagram starts at 0")
    if t_final is None:
        if stop_time is None:
            raise InputError(f"{ssp}: no default experiment stop time; give --t-final")
        t_final = stop_time
    if Ts is None:
        known = [s for s in steps if s]
        if not known:
            raise InputError(f"{ssp}: no step size (SSP 1.0 has none, and no FMU's default experiment gives one); "
                             "give --ts")
        Ts = min(known)
    return {
        "name": _name(system.name or ssp.stem),
        "description": f"Imported from {ssp.name} by `runner ssp import`: system '{system.name}', "
                       f"{len(blocks)} FMU components, {len(wires)} connections.",
        "Ts": Ts, "t_final": t_final,
        "blocks": blocks,
        "connections": wires,
    }


def _read(ssp: Path):
    if not ssp.is_file():
        raise InputError(f"{ssp}: no such file")
    try:
        with zipfile.ZipFile(ssp) as zf:
            names = zf.namelist()
    except zipfile.BadZipFile:
        raise InputError(f"{ssp}: not an SSP (not a zip archive)") from None
    if "SystemStructure.ssd" not in names:
        raise InputError(f"{ssp}: not an SSP (no SystemStructure.ssd in the archive)")
    from fmpy.ssp.ssd import read_ssd

    try:
        ssd = read_ssd(str(ssp))
    except Exception as exc:  # lxml's parse and schema errors, fmpy's own
        # fmpy's schema failure is "Failed to validate ...:" and then one line per problem: keep the first
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()] or [type(exc).__name__]
        problem = lines[1] if len(lines) > 1 and lines[0].startswith("Failed to validate") else lines[0]
        raise InputError(f"{ssp}: SystemStructure.ssd: {problem}") from None
    return ssd.system


def _wires(system, ids: dict[str, str], where: str):
    """The connections as ``[source, destination]`` port references, and the connected inputs."""
    from blocks.fmu_variables import port_name

    wires, connected = [], {}  # (component, input) in connection order
    for c in system.connections:
        text = f"{c.startElement or ''}.{c.startConnector} -> {c.endElement or ''}.{c.endConnector}"
        if c.startElement is None or c.endElement is None:
            raise InputError(f"{where}: connection {text} is to the system's own connector; "
                             "connect the components directly")
        if hasattr(c, "linearTransformation"):
            raise InputError(f"{where}: connection {text} has a transformation, which cannot be imported")
        for element in (c.startElement, c.endElement):
            if element not in ids:
                raise InputError(f"{where}: connection {text} names no component '{element}'")
        wires.append([f"{ids[c.startElement]}.{port_name(c.startConnector)}",
                      f"{ids[c.endElement]}.{port_name(c.endConnector)}"])
        connected[c.endElement, c.endConnector] = True
    return wires, connected


def _system_bindings(system, components: set[str], where: str) -> dict[str, dict]:
    """The system's own bindings, ``component.variable`` names, split by component."""
    split: dict[str, dict] = {}
    for name, value in _bindings(system.parameterBindings, where).items():
        component, _, variable = name.partition(".")
        if component not in components or not variable:
            raise InputError(f"{where}: parameter '{name}' names no component")
        split.setdefault(component, {})[variable] = value
    return split


def _bindings(bindings, where: str) -> dict:
    values = {}
    for binding in bindings:
        if binding.parameterMapping:
            raise InputError(f"{where}: a parameter binding with a mapping cannot be imported")
        prefix = binding.prefix or ""
        for parameter_set in binding.parameterValues:
            for p in parameter_set.parameters:
                values[prefix + p.name] = _value(p, where)
    return values


def _value(parameter, where: str):
    text = parameter.value
    try:
        if parameter.type == "Real":
            return float(text)
        if parameter.type in ("Integer", "Enumeration"):
            return int(text)
        if parameter.type == "Boolean":
            return {"true": True, "false": False, "1": True, "0": False}[text]
    except (TypeError, ValueError, KeyError):
        pass
    else:
        raise InputError(f"{where}: parameter '{parameter.name}' is a {parameter.type}, which cannot be imported")
    raise InputError(f"{where}: parameter '{parameter.name}': '{text}' is not a {parameter.type}")


def _default_experiment(zf: zipfile.ZipFile) -> tuple[float | None, float | None]:
    import xml.etree.ElementTree as ET

    # fmpy's read_ssd skips this element; the file is schema-valid by now, so the attributes are doubles
    found = ET.fromstring(zf.read("SystemStructure.ssd")).find(f"{SSD}DefaultExperiment")
    if found is None:
        return None, None
    return tuple(float(found.get(a)) if found.get(a) is not None else None for a in ("startTime", "stopTime"))


def _fmu_step(zf: zipfile.ZipFile, source: str, where: str) -> float | None:
    """The ``stepSize`` of the FMU's default experiment, if it has one."""
    import io

    from fmpy import read_model_description

    try:
        md = read_model_description(io.BytesIO(zf.read(source)), validate=False)
    except Exception as exc:  # a broken FMU inside the SSP
        raise InputError(f"{where}: '{source}' is not a readable FMU ({type(exc).__name__}: {exc})") from None
    experiment = md.defaultExperiment
    return float(experiment.stepSize) if experiment is not None and experiment.stepSize else None


def _block_id(name: str, taken) -> str:
    base = re.sub(r"\W", "_", name)
    base = base if re.match(r"[A-Za-z_]", base) else f"_{base}"
    block_id, n = base, 2
    while block_id in taken:
        block_id, n = f"{base}_{n}", n + 1
    return block_id


def _name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", text) or "ssp"
