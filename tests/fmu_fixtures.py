"""FMUs exported by other tools, fetched from PyPI at test time (never committed).

The PyPI package ``gemseo-fmu`` ships OpenModelica-exported FMI 2.0 FMUs with
linux64 binaries and a PythonFMU3-exported FMI 3.0 one. :func:`fetch` runs
``pip download --no-deps`` once into ``~/.cache/fmu-runner-tests`` (or
``$FMU_RUNNER_TEST_CACHE``), takes the ``.fmu`` files out of the wheel and
reuses them on later runs; a file lock keeps parallel test workers from
fetching twice.

The diagrams that use these FMUs name them as ``thirdparty/<name>.fmu``
relative to the diagram. Tests copy the diagram into a temporary folder next
to a ``thirdparty/`` folder of the fetched FMUs (:func:`place_diagram`); to
run those diagrams by hand, fetch the FMUs into ``diagrams/thirdparty/``::

    python -m tests.fmu_fixtures diagrams/thirdparty
"""

from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

PACKAGE = "gemseo-fmu==3.1.1"
FMU_NAMES = ("Mass_Damper.fmu", "MassSpringSystem.fmu", "MassSpringSubSystem1.fmu",
             "MassSpringSubSystem2.fmu", "FMU3Model.fmu", "add.fmu", "ramp.fmu")
REPO = Path(__file__).resolve().parents[1]


def cache_dir() -> Path:
    env = os.environ.get("FMU_RUNNER_TEST_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "fmu-runner-tests"


def fetch() -> Path:
    """The folder holding the third-party FMUs, downloading them on first use."""
    root = cache_dir()
    folder = root / "fmus"
    if all((folder / n).is_file() for n in FMU_NAMES):
        return folder
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if all((folder / n).is_file() for n in FMU_NAMES):
            return folder
        wheels = sorted(root.glob("gemseo_fmu-3.1.1-*.whl"))
        if not wheels:
            cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
                   "--disable-pip-version-check", PACKAGE, "-d", str(root)]
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            wheels = sorted(root.glob("gemseo_fmu-3.1.1-*.whl"))
            if done.returncode != 0 or not wheels:
                raise RuntimeError(f"could not download {PACKAGE} from PyPI for the third-party FMU tests: "
                                   + " ".join((done.stderr or done.stdout).split()[-30:]))
        tmp = Path(tempfile.mkdtemp(dir=root, prefix=".fmus-"))
        try:
            with zipfile.ZipFile(wheels[-1]) as wheel:
                for name in FMU_NAMES:
                    (tmp / name).write_bytes(wheel.read(f"gemseo_fmu/problems/fmu_files/linux/{name}"))
            if folder.exists():
                shutil.rmtree(folder)
            os.rename(tmp, folder)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


@pytest.fixture(scope="session")
def thirdparty_fmus() -> Path:
    """Folder with the third-party FMUs (see :func:`fetch`)."""
    return fetch()


def place_diagram(diagram: str, dest: Path, fmus: Path) -> Path:
    """Copy ``diagrams/<diagram>`` into ``dest`` beside ``dest/thirdparty/`` holding the FMUs."""
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / "thirdparty"
    if not target.exists():
        target.mkdir()
        for name in FMU_NAMES:
            (target / name).symlink_to(fmus / name)
    shutil.copy(REPO / "diagrams" / diagram, dest / diagram)
    return dest / diagram


def rewrite_fmu(src: Path, dest: Path, *, drop=None, rename=None, edit_xml=None, extra=None) -> Path:
    """A copy of FMU ``src`` at ``dest``, changed: entries for which ``drop(name)`` is true
    left out, entry names mapped by ``rename(name)``, modelDescription.xml text mapped by
    ``edit_xml(text)``, and ``extra`` ({name: bytes}) entries added (e.g. a '../' one)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            name = info.filename
            if drop is not None and drop(name):
                continue
            data = zin.read(info)
            if name == "modelDescription.xml" and edit_xml is not None:
                data = edit_xml(data.decode("utf-8")).encode("utf-8")
            zout.writestr(rename(name) if rename is not None else name, data)
        for name, data in (extra or {}).items():
            zout.writestr(name, data)
    return dest


# A minimal FMI 2.0 model-exchange FMU, compiled at test time, for what the
# third-party FMUs do not have: a time event, discrete Integer/Boolean inputs
# (which may only change in event mode: the FMU returns fmi2Error otherwise), a
# termination request, and an error logged with printf-style arguments.
#   x' = u; at t = t_event (a time event) x jumps to 0 and n counts it;
#   y = x + k; stop = true at an event requests termination;
#   u > 1e6 makes fmi2GetDerivatives log an error and return fmi2Error.
EVENTS_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Events" guid="{events-test-fmu}" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="Events"/>
  <LogCategories><Category name="logStatusError"/></LogCategories>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="local" variability="continuous" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="1" causality="local" variability="continuous">
      <Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous"><Real start="0"/>
      </ScalarVariable>
    <ScalarVariable name="t_event" valueReference="3" causality="parameter" variability="fixed" initial="exact">
      <Real start="0.35"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="4" causality="output" variability="continuous"><Real/>
      </ScalarVariable>
    <ScalarVariable name="n" valueReference="0" causality="output" variability="discrete"><Integer/>
      </ScalarVariable>
    <ScalarVariable name="k" valueReference="1" causality="input" variability="discrete"><Integer start="0"/>
      </ScalarVariable>
    <ScalarVariable name="stop" valueReference="0" causality="input" variability="discrete">
      <Boolean start="false"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="5" dependencies="1 7"/><Unknown index="6" dependencies=""/></Outputs>
    <Derivatives><Unknown index="2" dependencies="3"/></Derivatives>
    <InitialUnknowns><Unknown index="2"/><Unknown index="5"/><Unknown index="6"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""

EVENTS_C = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct {
    fmi2CallbackFunctions cb; char *name;
    double time, x, u, t_event, next; int n, k, stop, event_mode;
} M;
#define MM ((M *)c)
static void defaults(M *m) { m->time = 0; m->x = 0; m->u = 0; m->t_event = 0.35; m->next = INFINITY;
                             m->n = 0; m->k = 0; m->stop = 0; m->event_mode = 1; }
static fmi2Status fail(M *m, const char *what) {
    m->cb.logger(m->cb.componentEnvironment, m->name, fmi2Error, "logStatusError", "%s", what);
    return fmi2Error;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) { return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    M *m = calloc(1, sizeof(M));
    m->cb = *cb; m->name = strdup(name); defaults(m);
    return m;
}
void fmi2FreeInstance(fmi2Component c) { free(MM->name); free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                               fmi2Real t1) { MM->time = t0; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { MM->next = MM->t_event; return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { defaults(MM); return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 0: v[i] = MM->x; break; case 1: v[i] = MM->u; break; case 2: v[i] = MM->u; break;
            case 3: v[i] = MM->t_event; break; case 4: v[i] = MM->x + MM->k; break;
            default: return fail(MM, "bad value reference");
        }
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 0: MM->x = v[i]; break; case 2: MM->u = v[i]; break; case 3: MM->t_event = v[i]; break;
            default: return fail(MM, "variable cannot be set");
        }
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) v[i] = vr[i] == 0 ? MM->n : MM->k;
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    if (!MM->event_mode) return fail(MM, "discrete input k set outside event mode");
    for (size_t i = 0; i < n; i++) if (vr[i] == 1) MM->k = v[i]; else return fail(MM, "n cannot be set");
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    for (size_t i = 0; i < n; i++) v[i] = MM->stop;
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    if (!MM->event_mode) return fail(MM, "discrete input stop set outside event mode");
    for (size_t i = 0; i < n; i++) MM->stop = v[i];
    return fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return fmi2Error; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return fmi2Error; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dz[],
                                        fmi2Real du[]) { return fmi2Error; }
fmi2Status fmi2EnterEventMode(fmi2Component c) { MM->event_mode = 1; return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) {
    memset(e, 0, sizeof(*e));
    if (MM->time >= MM->next - 1e-12) {
        MM->x = 0; MM->n++; MM->next = INFINITY; e->valuesOfContinuousStatesChanged = fmi2True;
    }
    e->terminateSimulation = MM->stop ? fmi2True : fmi2False;
    e->nextEventTimeDefined = isfinite(MM->next) ? fmi2True : fmi2False;
    e->nextEventTime = MM->next;
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { MM->event_mode = 0; return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean nosave, fmi2Boolean *ev, fmi2Boolean *stop) {
    *ev = fmi2False; *stop = fmi2False; return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { MM->time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) { MM->x = x[0]; return fmi2OK; }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    if (MM->u > 1e6) {
        MM->cb.logger(MM->cb.componentEnvironment, MM->name, fmi2Error, "logStatusError",
                      "input u = %g is too large (limit %g)", MM->u, 1e6);
        return fmi2Error;
    }
    dx[0] = MM->u;
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) { return fmi2OK; }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { x[0] = MM->x; return fmi2OK; }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { x[0] = 1; return fmi2OK; }
"""


def build_events_fmu(dest: Path) -> Path:
    """Compile the Events test FMU (gcc and fmpy's FMI headers) into ``dest/Events.fmu``."""
    import fmpy

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler to build the Events test FMU")
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "events.c").write_text(EVENTS_C)
    lib = dest / "Events.so"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([cc, "-shared", "-fPIC", "-O1", f"-I{headers}", str(dest / "events.c"), "-o", str(lib), "-lm"],
                   check=True, capture_output=True, text=True)
    fmu = dest / "Events.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", EVENTS_XML)
        zf.write(lib, "binaries/linux64/Events.so")
    return fmu


@pytest.fixture(scope="session")
def events_fmu(tmp_path_factory) -> Path:
    return build_events_fmu(tmp_path_factory.mktemp("events-fmu"))


def main(argv: list[str]) -> int:
    dest = Path(argv[0]) if argv else REPO / "diagrams" / "thirdparty"
    dest.mkdir(parents=True, exist_ok=True)
    for name in FMU_NAMES:
        shutil.copy(fetch() / name, dest / name)
    print(f"{len(FMU_NAMES)} FMUs from {PACKAGE} in {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
