"""What an FMU is and whether this machine can run it (``runner fmu info FMU``).

:func:`check_platform` is the check a diagram's FMU block runs during
validation: it names the binary this platform needs and the platforms the FMU
has binaries for. :func:`fmu_info_text` is the text of ``runner fmu info``.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path, PurePosixPath

from runner.fmu_cache import read_description

_CAUSALITY_ORDER = ("input", "output", "parameter", "calculatedParameter", "structuralParameter",
                    "independent", "local")
_LIB_EXTENSIONS = (".so", ".dll", ".dylib")


def _entries(where: str | os.PathLike) -> list[str]:
    """Archive entry names of an FMU file, or relative file names of an extracted FMU folder."""
    if os.path.isdir(where):
        names = []
        for dirpath, _, files in os.walk(where):
            for f in files:
                names.append(Path(os.path.relpath(os.path.join(dirpath, f), where)).as_posix())
        return names
    with zipfile.ZipFile(where) as zf:
        return zf.namelist()


def binary_platforms(where: str | os.PathLike) -> list[str]:
    """Folders under ``binaries/`` that hold a shared library, e.g. ``['linux64', 'win64']``."""
    found = []
    for name in _entries(where):
        parts = PurePosixPath(name).parts
        if len(parts) == 3 and parts[0] == "binaries" and parts[2].endswith(_LIB_EXTENSIONS):
            if parts[1] not in found:
                found.append(parts[1])
    return sorted(found)


def has_sources(where: str | os.PathLike) -> bool:
    return any(n.startswith("sources/") and n.endswith((".c", ".cpp")) for n in _entries(where))


def this_platform(model_description) -> str:
    """The ``binaries/`` folder name this machine loads: FMI 1/2 ``linux64``, FMI 3 ``x86_64-linux``."""
    import fmpy

    return fmpy.platform_tuple if model_description.fmiMajorVersion >= 3 else fmpy.platform


def check_platform(model_description, unzipdir_or_path: str | os.PathLike, label: str | None = None,
                   interface: str | None = None) -> str | None:
    """Why this machine cannot load the FMU's binary, or None if it can.

    ``interface`` (``"cosimulation"`` / ``"model_exchange"``) names the
    interface whose model identifier must have a binary; None accepts either.
    The message reads ``FMU 'x.fmu' has no binary for linux64 (it has: win64)``.
    """
    import fmpy

    label = label or Path(unzipdir_or_path).name
    platform = this_platform(model_description)
    md = model_description
    wanted = {"cosimulation": [md.coSimulation], "model_exchange": [md.modelExchange],
              None: [md.coSimulation, md.modelExchange]}[interface]
    identifiers = [i.modelIdentifier for i in wanted if i is not None]
    names = set(_entries(unzipdir_or_path))
    for ident in identifiers:
        if f"binaries/{platform}/{ident}{fmpy.sharedLibraryExtension}" in names:
            return None
    have = binary_platforms(unzipdir_or_path)
    if platform in have:
        libs = ", ".join(sorted(f"{ident}{fmpy.sharedLibraryExtension}" for ident in identifiers))
        return (f"FMU '{label}' has binaries/{platform}/ but not the library it needs ({libs})")
    listed = ", ".join(have) if have else "none"
    if has_sources(unzipdir_or_path):
        listed += "; C sources, not compiled"
    return f"FMU '{label}' has no binary for {platform} (it has: {listed})"


def fmu_info_text(path: str | os.PathLike) -> str:
    """The report of ``runner fmu info``; raises FMUFileError for an unusable file."""
    from blocks.fmu import is_port_type, port_name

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
    problem = check_platform(md, path, label=path.name)
    if problem:
        lines.append(f"runs here     no: {problem}")
    elif md.fmiMajorVersion not in (2, 3):
        lines.append(f"runs here     no: the FMU block runs FMI 2.0 and 3.0, this is {md.fmiVersion}")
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
