"""What an FMU is and whether this machine can run it (``runner fmu info FMU``).

:func:`fmu_info_text` is the text of ``runner fmu info``; the platform check it
reports is :func:`blocks.fmu_archive.check_platform`, the one a diagram's FMU
block runs during validation.
"""

from __future__ import annotations

import os
from pathlib import Path

from blocks.fmu_archive import binary_platforms, check_platform, has_sources, read_description, this_platform

_CAUSALITY_ORDER = ("input", "output", "parameter", "calculatedParameter", "structuralParameter",
                    "independent", "local")
def fmu_info_text(path: str | os.PathLike) -> str:
    """The report of ``runner fmu info``; raises FMUFileError for an unusable file."""
    from blocks.fmu_variables import is_port_type, port_name

    path = Path(path)
    md = read_description(path)
    lines = [f"FMU           {path.name}",
             f"model         {md.modelName}" + (f" ({md.generationTool})" if md.generationTool else ""),
             f"FMI version   {md.fmiVersion}"]
    interfaces = []
    if md.coSimulation is not None:
        cs = md.coSimulation
        extra = ["variable step" if cs.canHandleVariableCommunicationStepSize else "fixed communication step"]
        if cs.fixedInternalStepSize:
            extra.append(f"fixed internal step {float(cs.fixedInternalStepSize):g} s")
        if cs.canGetAndSetFMUstate:
            extra.append("get/set state")
        interfaces.append(f"co-simulation ({cs.modelIdentifier}: {', '.join(extra)})")
    if md.modelExchange is not None:
        me = md.modelExchange
        interfaces.append(f"model exchange ({me.modelIdentifier}: {md.numberOfContinuousStates} states, "
                          f"{md.numberOfEventIndicators} event indicators)")
    se = getattr(md, "scheduledExecution", None)
    if se is not None:
        interfaces.append(f"scheduled execution ({se.modelIdentifier})")
    lines.append("interfaces    " + ("; ".join(interfaces) if interfaces else "none"))
    platforms = binary_platforms(path)
    text = ", ".join(platforms) if platforms else "none"
    if has_sources(path):
        text += " (and C sources)"
    lines.append(f"binaries      {text}")
    de = md.defaultExperiment
    if de is not None:
        parts = [f"{k} {getattr(de, k)}" for k in ("startTime", "stopTime", "stepSize", "tolerance")
                 if getattr(de, k) is not None]
        lines.append("default exp.  " + (", ".join(parts) if parts else "(empty)"))
    else:
        lines.append("default exp.  none")
    if md.fmiMajorVersion not in (2, 3):
        problem = f"the FMU block runs FMI 2.0 and 3.0, this is {md.fmiVersion}"
    elif md.coSimulation is None and md.modelExchange is None:
        problem = ("it has scheduled execution only, which the FMU block does not run"
                   if getattr(md, "scheduledExecution", None) is not None else "it has no interface")
    else:
        problem = check_platform(md, path, label=path.name)
    if problem:
        lines.append(f"runs here     no: {problem}")
    else:
        lines.append(f"runs here     yes ({this_platform(md)} binary)")

    order = {c: i for i, c in enumerate(_CAUSALITY_ORDER)}
    variables = sorted(md.modelVariables, key=lambda v: order.get(v.causality, len(order)))
    header = ("name", "port", "causality", "variability", "type", "start", "unit", "description")
    rows = []
    for v in variables:
        vtype = v.type + (f"[{','.join(map(str, v.shape))}]" if v.shape else "")
        port = ""
        if v.causality in ("input", "output"):
            port = port_name(v.name) if is_port_type(md.fmiMajorVersion, v.type) else "(none)"
        description = " ".join((v.description or "").split())
        if len(description) > 60:
            description = description[:57] + "..."
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None and v.declaredType.unit else "")
        rows.append((v.name, "" if port == v.name else port, v.causality or "", v.variability or "", vtype,
                     "" if v.start is None else str(v.start), unit or "", description))
    lines.append("")
    lines.append(f"variables ({len(rows)}; port: the block's port name where it differs from the variable's)")
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    for row in [header] + rows:
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    return "\n".join(lines)
