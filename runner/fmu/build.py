"""Build the six design-study plants as FMUs: ``runner fmu build``.

The C sources are in ``fmus/src``: one generic FMI 2.0 wrapper (``fmi2.c``),
one FMI 3.0 wrapper (``fmi3.c``), the shared instance logic and RK4 core
(``instance.c``, ``plant.c``) and one file per plant in ``fmus/src/models``
with its equations and its variable table (X-macros expanded by
``model_table.h``). For each plant this module

1. compiles the model file with the FMU's guid (a hash of its sources);
2. links it with ``describe.c`` and runs that: it prints the variable table
   and guid as JSON, so ``modelDescription.xml`` is written from the very
   object the FMU is linked from;
3. links it with the wrapper and the core into a shared library;
4. zips ``modelDescription.xml`` and ``binaries/<platform>/<Model>.so`` into
   ``<Model>_fmi2.fmu`` / ``<Model>_fmi3.fmu``.

The wrappers, the core and the describer are compiled once per build. The C
compiler is ``$CC``, else gcc, cc or clang; it compiles without
floating-point contraction, so that the RK4 arithmetic is the native
block's, bit for bit up to sin/cos.

The FMI headers come with fmpy (``fmpy/c-code``). Only the platform this
runs on gets a binary.

Variables of every plant FMU (value reference 0 is ``time``): the plant's
physical constants (tunable parameters, with units), ``substeps`` (fixed
integer, RK4 steps per ``doStep``, default 1), one fixed parameter
``<state>0`` per state (its initial value, defaulting to the native block's
``x0``), the inputs, and each state component as an output (which covers the
native block's named outputs). Unlike the native blocks, the FMUs have no
``alpha``: set drawn constants through start values.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import os
import re
import shlex
import shutil
import tempfile
from pathlib import Path

# subprocess, uuid, zipfile, xml.etree and concurrent.futures are imported in
# the functions that build: every `runner` command imports this module to
# register `runner fmu build`, and most never build.

PROJECT_ROOT = Path(__file__).resolve().parents[2]
PROJECT_FMUS = PROJECT_ROOT / "fmus"
SOURCE_DIR = PROJECT_FMUS / "src"

#: plant (FMU model name, = native block type) -> its model file in fmus/src/models
MODELS = {
    "Arm": "arm.c",
    "Pendulum": "pendulum.c",
    "Satellite": "satellite.c",
    "MassSpringDamper": "mass_spring_damper.c",
    "BallBeam": "ball_beam.c",
    "VTOL": "vtol.c",
}
FMI_VERSIONS = ("2.0", "3.0")
WRAPPERS = {"2.0": "fmi2.c", "3.0": "fmi3.c"}
CORE_SOURCES = ("instance.c", "plant.c")
HEADERS = ("plant.h", "model_table.h", "instance.h")
# -ffp-contract=off: no fused multiply-add, so the RK4 sums round like numpy's.
# Unused parameters are the norm in FMI functions a plant does not need.
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-ffp-contract=off", "-fvisibility=hidden",
          "-Wall", "-Wextra", "-Wno-unused-parameter")

#: SI base-unit exponents of every unit the model files use
UNITS = {
    "s": {"s": 1},
    "m": {"m": 1},
    "kg": {"kg": 1},
    "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad/s": {"rad": 1, "s": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "kg/s": {"kg": 1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
}

DEFAULT_EXPERIMENT = {"startTime": "0.0", "stopTime": "10.0", "stepSize": "0.01"}
GENERATION_TOOL = "fmu-runner (runner/fmu/build.py)"
LOG_CATEGORY = ("logStatusError", "errors: calls not allowed now, bad values, a non-finite state")


class BuildError(Exception):
    """The C compiler or the build-time describer failed; the message has its output."""


def fmu_filename(model: str, fmi_version: str) -> str:
    """``Satellite_fmi2.fmu`` for ``("Satellite", "2.0")``."""
    return f"{model}_fmi{fmi_version[0]}.fmu"


def build_fmus(out_dir: str | Path = "fmus", models=None, fmi_versions=FMI_VERSIONS) -> list[Path]:
    """Build the plant FMUs and return their paths (models x versions, in that order).

    Parameters
    ----------
    out_dir : path
        Folder for the ``.fmu`` files, created if needed. A relative path is
        taken relative to the project root, so the default is the project's
        ``fmus/`` wherever this is called from.
    models : list of str, optional
        Plant names (case-insensitive), default all of :data:`MODELS`.
    fmi_versions : sequence of str
        ``"2.0"`` and/or ``"3.0"`` (``"2"``, ``"3"`` also accepted).

    Raises
    ------
    ValueError
        An unknown model or FMI version, or ``out_dir`` is not a folder.
    BuildError
        No C compiler, or compiling or describing a model failed.
    """
    names = _check_models(models)
    versions = _check_versions(fmi_versions)
    out = Path(out_dir)
    if not out.is_absolute():
        out = PROJECT_ROOT / out
    if out.exists() and not out.is_dir():
        raise ValueError(f"output '{out}' is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    cc = _compiler()
    headers = _fmi_headers()
    shared = ["describe.c", *CORE_SOURCES, *(WRAPPERS[v] for v in versions)]
    jobs = [(name, version) for name in names for version in versions]
    from concurrent.futures import ThreadPoolExecutor

    with tempfile.TemporaryDirectory(prefix="fmu_build_") as tmp, \
            ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        work = Path(tmp)
        compiled = pool.map(lambda source: _compile(cc, headers, source, work / Path(source).with_suffix(".o").name,
                                                    f"compiling {source}"), shared)
        objects = dict(zip(shared, compiled))
        return list(pool.map(lambda job: _build_one(cc, headers, objects, *job, work, out), jobs))


def _check_models(models) -> list[str]:
    if models is None or len(models) == 0:
        return list(MODELS)
    by_lower = {name.lower(): name for name in MODELS}
    names = []
    for requested in models:
        name = by_lower.get(str(requested).lower())
        if name is None:
            close = difflib.get_close_matches(str(requested).lower(), list(by_lower), n=1)
            hint = f"did you mean '{by_lower[close[0]]}'? " if close else ""
            raise ValueError(f"unknown model '{requested}' ({hint}the models are {', '.join(MODELS)})")
        if name not in names:
            names.append(name)
    return names


def _check_versions(fmi_versions) -> list[str]:
    versions = []
    for requested in fmi_versions:
        version = {"2": "2.0", "3": "3.0"}.get(str(requested), str(requested))
        if version not in FMI_VERSIONS:
            raise ValueError(f"unknown FMI version '{requested}' (use {' or '.join(FMI_VERSIONS)})")
        if version not in versions:
            versions.append(version)
    if not versions:
        raise ValueError("no FMI version given")
    return versions


def _compiler() -> list[str]:
    if os.environ.get("CC"):
        return shlex.split(os.environ["CC"])
    for name in ("gcc", "cc", "clang"):
        found = shutil.which(name)
        if found:
            return [found]
    raise BuildError("no C compiler found: install gcc (or set CC)")


def _fmi_headers() -> Path:
    import fmpy

    folder = Path(fmpy.__file__).parent / "c-code"
    if not (folder / "fmi2Functions.h").is_file() or not (folder / "fmi3Functions.h").is_file():
        raise BuildError(f"the FMI headers are missing from fmpy ({folder})")
    return folder


def _run(cmd: list[str], what: str) -> str:
    import subprocess

    try:
        done = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise BuildError(f"{what} failed: cannot run {cmd[0]}: {exc.strerror}") from None
    if done.returncode != 0:
        output = (done.stderr + done.stdout).strip()
        raise BuildError(f"{what} failed (exit code {done.returncode}):\n{shlex.join(cmd)}\n{output}")
    return done.stdout


def _compile(cc: list[str], headers: Path, source: str, obj: Path, what: str, defines=()) -> Path:
    _run([*cc, *CFLAGS, f"-I{SOURCE_DIR}", f"-I{headers}", *defines, "-c", str(SOURCE_DIR / source), "-o", str(obj)],
         what)
    return obj


def _guid(name: str, version: str) -> str:
    """A guid that changes whenever a source of the FMU does."""
    import uuid

    digest = hashlib.sha256(f"{name} {version}".encode())
    for source in (WRAPPERS[version], *CORE_SOURCES, *HEADERS, f"models/{MODELS[name]}"):
        digest.update((SOURCE_DIR / source).read_bytes())
    return "{" + str(uuid.UUID(bytes=digest.digest()[:16], version=5)) + "}"


def _build_one(cc, headers: Path, objects: dict, name: str, version: str, work: Path, out: Path) -> Path:
    import zipfile

    import fmpy

    what = f"{name} (FMI {version})"
    folder = work / f"{name}_fmi{version[0]}"
    folder.mkdir()
    model = _compile(cc, headers, f"models/{MODELS[name]}", folder / "model.o", f"compiling {what}",
                     [f'-DMODEL_GUID="{_guid(name, version)}"'])
    describer = folder / "describe"
    _run([*cc, str(objects["describe.c"]), str(model), "-o", str(describer), "-lm"], f"linking the describer of {what}")
    table = json.loads(_run([str(describer)], f"describing {what}"))
    for var in table["variables"]:
        if var["unit"] and var["unit"] not in UNITS:
            raise BuildError(f"{name}: unit '{var['unit']}' of '{var['name']}' has no SI definition in "
                             "runner/fmu/build.py UNITS")
    library = folder / f"{name}{fmpy.sharedLibraryExtension}"
    linked = [objects[WRAPPERS[version]], *(objects[s] for s in CORE_SOURCES), model]
    _run([*cc, "-shared", *map(str, linked), "-o", str(library), "-lm"], f"linking {what}")
    platform = fmpy.platform if version == "2.0" else fmpy.platform_tuple
    target = out / fmu_filename(name, version)
    partial = folder / target.name
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", model_description(table, version))
        zf.write(library, f"binaries/{platform}/{library.name}")
    # a reader never sees a half-written FMU
    shutil.move(str(partial), str(target))
    return target


EVENT_SOURCES = ("events/core.c",)
EVENT_WRAPPERS = {"2.0": "events/fmi2_events.c", "3.0": "events/fmi3_events.c"}


def build_event_fmu(model_file: str, description: str, out: str | Path, token: str) -> Path:
    """Build an FMU from an event model of ``fmus/src/events`` and its ``modelDescription.xml`` text.

    ``model_file`` is relative to ``fmus/src/events/models``; the FMI version,
    model identifier and the interfaces come from ``description`` (the
    wrappers implement model exchange and co-simulation), ``token`` is its
    guid / instantiation token. Writes ``out`` (a ``.fmu`` path) and returns
    it. These are the test models with state events, time events and
    termination requests (``tests/fmu/event_fmus.py``).
    """
    import zipfile

    import fmpy

    version = re.search(r'fmiVersion="([23]\.0)"', description)
    identifier = re.search(r'modelIdentifier="(\w+)"', description)
    if version is None or identifier is None:
        raise ValueError("the model description names no FMI version 2.0/3.0 or no modelIdentifier")
    version, identifier = version[1], identifier[1]
    cc = _compiler()
    headers = _fmi_headers()
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="fmu_build_") as tmp:
        library = Path(tmp) / f"{identifier}{fmpy.sharedLibraryExtension}"
        sources = [SOURCE_DIR / s for s in (EVENT_WRAPPERS[version], *EVENT_SOURCES)]
        sources.append(SOURCE_DIR / "events" / "models" / model_file)
        _run([*cc, *CFLAGS, f"-I{SOURCE_DIR / 'events'}", f"-I{headers}", f'-DMODEL_TOKEN="{token}"', "-shared",
              *map(str, sources), "-o", str(library), "-lm"], f"building {out.name}")
        platform = fmpy.platform if version == "2.0" else fmpy.platform_tuple
        partial = Path(tmp) / out.name
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", description)
            zf.write(library, f"binaries/{platform}/{library.name}")
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(partial), str(out))
    return out


def model_description(table: dict, version: str) -> bytes:
    """``modelDescription.xml`` of a plant FMU from the describer's table (name, guid, variables)."""
    import xml.etree.ElementTree as ET

    fmi3 = version == "3.0"
    name = table["name"]
    variables = table["variables"]
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": version,
        "modelName": name,
        ("instantiationToken" if fmi3 else "guid"): table["guid"],
        "description": table["description"],
        "generationTool": GENERATION_TOOL,
        "variableNamingConvention": "flat",
    })
    if not fmi3:
        root.set("numberOfEventIndicators", "0")
    cs = ET.SubElement(root, "CoSimulation", modelIdentifier=name, canHandleVariableCommunicationStepSize="true")
    if fmi3:
        cs.attrib.update(canGetAndSetFMUState="true", canSerializeFMUState="true", hasEventMode="false",
                         providesIntermediateUpdate="false", canReturnEarlyAfterIntermediateUpdate="false")
    else:
        cs.attrib.update(canGetAndSetFMUstate="true", canSerializeFMUstate="true",
                         canNotUseMemoryManagementFunctions="true")

    units = ET.SubElement(root, "UnitDefinitions")
    for unit in sorted({"s"} | {v["unit"] for v in variables if v["unit"]}):
        ET.SubElement(ET.SubElement(units, "Unit", name=unit), "BaseUnit",
                      {k: str(e) for k, e in UNITS[unit].items()})
    categories = ET.SubElement(root, "LogCategories")
    ET.SubElement(categories, "Category", name=LOG_CATEGORY[0], description=LOG_CATEGORY[1])
    ET.SubElement(root, "DefaultExperiment", DEFAULT_EXPERIMENT)

    model_variables = ET.SubElement(root, "ModelVariables")
    _add_variable(model_variables, fmi3, "time", 0, "real", {"causality": "independent", "variability": "continuous"},
                  "simulation time", {"unit": "s"})
    for index, var in enumerate(variables):
        attrs, values = {}, {}
        if var["unit"]:
            values["unit"] = var["unit"]
        if var["kind"] in ("parameter", "initial_state"):
            attrs.update(causality="parameter", variability=var["variability"])
            values["start"] = _format(var["start"], var["type"])
            if var["check"] == "nonnegative" or (var["check"] == "positive" and var["type"] == "integer"):
                values["min"] = "1" if var["type"] == "integer" else "0.0"
        elif var["kind"] == "input":
            attrs.update(causality="input", variability="continuous")
            values["start"] = _format(var["start"], var["type"])
        else:
            attrs.update(causality="output", variability="continuous", initial="calculated")
        _add_variable(model_variables, fmi3, var["name"], index + 1, var["type"], attrs, var["description"], values)

    # outputs are the states: no input reaches them within a step; initially each is its "<state>0"
    structure = ET.SubElement(root, "ModelStructure")
    pairs = [(table["first_output"] + i, table["first_initial_state"] + i) for i in range(table["n_states"])]
    if fmi3:  # by value reference
        for output, _ in pairs:
            ET.SubElement(structure, "Output", valueReference=str(output + 1), dependencies="")
        for output, initial in pairs:
            ET.SubElement(structure, "InitialUnknown", valueReference=str(output + 1), dependencies=str(initial + 1))
    else:  # by 1-based position in ModelVariables, where time is 1
        outputs = ET.SubElement(structure, "Outputs")
        for output, _ in pairs:
            ET.SubElement(outputs, "Unknown", index=str(output + 2), dependencies="")
        initials = ET.SubElement(structure, "InitialUnknowns")
        for output, initial in pairs:
            ET.SubElement(initials, "Unknown", index=str(output + 2), dependencies=str(initial + 2))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def _add_variable(parent, fmi3: bool, name: str, vr: int, vtype: str, attrs: dict, description: str,
                  values: dict) -> None:
    """FMI 3.0: one typed element; FMI 2.0: a ScalarVariable holding the typed element with the values."""
    import xml.etree.ElementTree as ET

    base = {"name": name, "valueReference": str(vr), **attrs, "description": description}
    if fmi3:
        tag = {"real": "Float64", "integer": "Int32", "boolean": "Boolean"}[vtype]
        ET.SubElement(parent, tag, {**base, **values})
    else:
        tag = {"real": "Real", "integer": "Integer", "boolean": "Boolean"}[vtype]
        ET.SubElement(ET.SubElement(parent, "ScalarVariable", base), tag, values)


def _format(value: float, vtype: str) -> str:
    if vtype == "boolean":
        return "true" if value else "false"
    if vtype == "integer":
        return str(int(value))
    return repr(float(value))


def project_fmu_hint(path) -> str | None:
    """How to build ``path`` if it names a plant FMU of this project that is not built.

    ``fmus/Satellite_fmi2.fmu`` (missing) gives ``"run `runner fmu build` to
    build fmus/Satellite_fmi2.fmu"``; the same name in another folder called
    ``fmus`` gives the command with ``--out``. Anything else gives None.
    """
    p = Path(path)
    match = re.fullmatch(r"(\w+)_fmi([23])\.fmu", p.name)
    if not match or match[1] not in MODELS or p.exists():
        return None
    folder = p.resolve().parent
    if folder == PROJECT_FMUS.resolve():
        return f"run `runner fmu build` to build fmus/{p.name}"
    if folder.name == "fmus":
        return f"run `runner fmu build --out {shlex.quote(str(folder))} {match[1]}` to build {folder / p.name}"
    return None
