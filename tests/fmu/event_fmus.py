"""The event test FMUs: model descriptions of the models in ``fmus/src/events/models``.

Each model is built for FMI 2.0 and 3.0, each FMU with both model exchange and
co-simulation (``runner.fmu.build.build_event_fmu``):

* ``BouncingBall``: states h, v (outputs), event indicator h, g and e parameters;
* ``Stair``: integer output n counting time events every ``period``, state x with
  x' = n, a termination request at the ``n_stop``-th event;
* ``Feedthrough``: one input per type, each output equal to its input (FMI 3.0:
  every numeric type, Boolean, Enumeration and a 2x3 Float64 array);
* ``VanDerPol``: two states, both outputs (``bench/fmu.py``).

A variable is ``(name, vr, type, causality, variability, initial, start, extra)``
with the FMI 3.0 type name; ``extra`` holds ``derivative`` (the state's vr),
``shape`` and ``depends`` (the vrs an output depends on).
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

ENUM_ITEMS = (("off", 1), ("on", 2), ("boost", 3))
SCALAR_TYPES = ("Float64", "Float32", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
                "Boolean", "Enumeration")
FMI2_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "Enumeration": "Enumeration"}


def _ball():
    return [
        ("h", 0, "Float64", "output", "continuous", "exact", 1.0, {}),
        ("v", 1, "Float64", "output", "continuous", "exact", 0.0, {}),
        ("der(h)", 2, "Float64", "local", "continuous", None, None, {"derivative": 0}),
        ("der(v)", 3, "Float64", "local", "continuous", None, None, {"derivative": 1}),
        ("g", 4, "Float64", "parameter", "fixed", "exact", 9.81, {}),
        ("e", 5, "Float64", "parameter", "tunable", "exact", 0.7, {}),
    ]


def _stair():
    return [
        ("x", 0, "Float64", "output", "continuous", "exact", 0.0, {}),
        ("der(x)", 1, "Float64", "local", "continuous", None, None, {"derivative": 0}),
        ("n", 2, "Int32", "output", "discrete", "exact", 0, {}),
        ("period", 3, "Float64", "parameter", "fixed", "exact", 0.25, {}),
        ("n_stop", 4, "Int32", "parameter", "fixed", "exact", 5, {}),
    ]


def _feedthrough(fmi3: bool):
    variables = []
    types = SCALAR_TYPES if fmi3 else tuple(FMI2_TYPES)
    for vr, vtype in enumerate(SCALAR_TYPES):
        if vtype not in types:
            continue
        tag = vtype.lower()
        variability = "continuous" if vtype in ("Float64", "Float32") else "discrete"
        start = 1 if vtype == "Enumeration" else (False if vtype == "Boolean" else 0)
        variables.append((f"u_{tag}", vr, vtype, "input", variability, None, start, {}))
        variables.append((f"y_{tag}", 100 + vr, vtype, "output", variability, None, None, {"depends": [vr]}))
    if fmi3:
        variables.append(("u_array", 12, "Float64", "input", "continuous", None, [1, 2, 3, 4, 5, 6],
                          {"shape": (2, 3)}))
        variables.append(("y_array", 112, "Float64", "output", "continuous", None, None,
                          {"shape": (2, 3), "depends": [12]}))
    return variables


def _vanderpol():
    return [
        ("x0", 0, "Float64", "output", "continuous", None, None, {}),
        ("x1", 1, "Float64", "output", "continuous", None, None, {}),
        ("der(x0)", 2, "Float64", "local", "continuous", None, None, {"derivative": 0}),
        ("der(x1)", 3, "Float64", "local", "continuous", None, None, {"derivative": 1}),
        ("mu", 4, "Float64", "parameter", "fixed", "exact", 1.0, {}),
    ]


MODELS = {
    "BouncingBall": ("ball.c", _ball, 1),
    "Stair": ("stair.c", _stair, 0),
    "Feedthrough": ("feedthrough.c", _feedthrough, 0),
    "VanDerPol": ("vanderpol.c", _vanderpol, 0),
}


def _start_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return " ".join(repr(float(v)) for v in value)
    return repr(value)


def description(model: str, version: str, token: str) -> str:
    """``modelDescription.xml`` of ``model`` for FMI ``version`` ("2.0" or "3.0")."""
    _, spec, n_indicators = MODELS[model]
    fmi3 = version == "3.0"
    variables = spec(fmi3) if model == "Feedthrough" else spec()
    enum = any(v[2] == "Enumeration" for v in variables)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>']
    if fmi3:
        lines.append(f'<fmiModelDescription fmiVersion="3.0" modelName="{model}" instantiationToken="{token}">')
        lines.append(f'  <ModelExchange modelIdentifier="{model}"/>')
        lines.append(f'  <CoSimulation modelIdentifier="{model}" canHandleVariableCommunicationStepSize="true" '
                     'hasEventMode="false"/>')
    else:
        lines.append(f'<fmiModelDescription fmiVersion="2.0" modelName="{model}" guid="{token}" '
                     f'numberOfEventIndicators="{n_indicators}">')
        lines.append(f'  <ModelExchange modelIdentifier="{model}"/>')
        lines.append(f'  <CoSimulation modelIdentifier="{model}" canHandleVariableCommunicationStepSize="true"/>')
    if enum:
        items = "".join(f'<Item name="{n}" value="{v}"/>' for n, v in ENUM_ITEMS)
        lines.append("  <TypeDefinitions>" + (f'<EnumerationType name="Mode">{items}</EnumerationType>' if fmi3 else
                                             f'<SimpleType name="Mode"><Enumeration>{items}</Enumeration>'
                                             '</SimpleType>') + "</TypeDefinitions>")
    lines.append('  <LogCategories><Category name="logStatusError"/></LogCategories>')
    lines.append("  <ModelVariables>")
    index = {}
    if fmi3:
        lines.append('    <Float64 name="time" valueReference="999" causality="independent" variability="continuous"/>')
    for position, (name, vr, vtype, causality, variability, initial, start, extra) in enumerate(variables):
        index[vr] = position + 1
        attrs = f'name={quoteattr(name)} valueReference="{vr}" causality="{causality}" variability="{variability}"'
        if initial:
            attrs += f' initial="{initial}"'
        values = ""
        if start is not None:
            values += f' start="{_start_text(start)}"'
        if vtype == "Enumeration":
            values += ' declaredType="Mode"'
        if "derivative" in extra:
            values += f' derivative="{extra["derivative"] if fmi3 else extra["derivative"] + 1}"'
        if fmi3:
            dims = "".join(f'<Dimension start="{d}"/>' for d in extra.get("shape", ()))
            lines.append(f"    <{vtype} {attrs}{values}>{dims}</{vtype}>" if dims else
                         f"    <{vtype} {attrs}{values}/>")
        else:
            lines.append(f"    <ScalarVariable {attrs}><{FMI2_TYPES[vtype]}{values}/></ScalarVariable>")
    lines.append("  </ModelVariables>")
    outputs = [v for v in variables if v[3] == "output"]
    derivatives = [v for v in variables if "derivative" in v[7]]
    calculated = [v for v in variables if v[3] in ("output", "local") and v[5] is None]

    def deps(var) -> str:
        if "depends" not in var[7]:
            return ""
        refs = var[7]["depends"] if fmi3 else [index[d] for d in var[7]["depends"]]
        return f' dependencies="{" ".join(map(str, refs))}"'

    lines.append("  <ModelStructure>")
    if fmi3:
        lines += [f'    <Output valueReference="{v[1]}"{deps(v)}/>' for v in outputs]
        lines += [f'    <ContinuousStateDerivative valueReference="{v[1]}"/>' for v in derivatives]
        lines += [f'    <InitialUnknown valueReference="{v[1]}"/>' for v in calculated]
        if n_indicators:
            lines.append('    <EventIndicator valueReference="0"/>')
    else:
        lines.append("    <Outputs>" + "".join(f'<Unknown index="{index[v[1]]}"{deps(v)}/>' for v in outputs)
                     + "</Outputs>")
        if derivatives:
            lines.append("    <Derivatives>" + "".join(f'<Unknown index="{index[v[1]]}"/>' for v in derivatives)
                         + "</Derivatives>")
        if calculated:
            lines.append("    <InitialUnknowns>" + "".join(f'<Unknown index="{index[v[1]]}"/>' for v in calculated)
                         + "</InitialUnknowns>")
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def build(model: str, version: str, dest: Path) -> Path:
    """Build ``dest/<model>_fmi<2|3>.fmu`` (model exchange and co-simulation in one FMU)."""
    from runner.fmu.build import build_event_fmu

    token = f"{{event-test-{model}-{version}}}"
    return build_event_fmu(MODELS[model][0], description(model, version, token),
                           dest / f"{model}_fmi{version[0]}.fmu", token)
