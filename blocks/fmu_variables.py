"""FMI model variables as FMU-block ports: names, types, value references, start values.

What :class:`blocks.fmu.FMU` needs to know about a model variable apart from
running the instance:

* the port spelling of a variable name and its inverse (:func:`port_name`,
  :func:`variable_name`; the rules are in the docstring of :mod:`blocks.fmu`)
  and which variable types become ports (:func:`is_port_type`);
* per FMI version, the get/set call and ctypes element type of each variable
  type, and :class:`_Group`, the value references and value buffer of one such
  call;
* a variable's width and unit as a port;
* the checks of a ``start_values`` entry: whether the variable may be set and
  its value as the type fmpy's setter expects.

Only the standard library and numpy: fmpy is not imported here.
"""

from __future__ import annotations

import ctypes
import difflib
import re

import numpy as np

from blocks.base import BlockError

# -- port spelling ------------------------------------------------------------------

_IDENT = r"[A-Za-z](?:[A-Za-z0-9]|_(?=[A-Za-z0-9]))*"
_SUBSCRIPT = r"\[[0-9]+(?:,[0-9]+)*\]"
_STRUCTURED = re.compile(rf"{_IDENT}(?:{_SUBSCRIPT})?(?:\.{_IDENT}(?:{_SUBSCRIPT})?)*")
_PORT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def is_port_type(fmi_major: int, variable_type: str) -> bool:
    """Whether an input/output of this FMI type becomes a port (String, Binary, Clock do not)."""
    return variable_type in (_FMI3_GROUPS if fmi_major >= 3 else _FMI2_GROUPS)


def port_name(variable: str) -> str:
    """The port spelling of FMI variable name ``variable`` (rules: see :mod:`blocks.fmu`)."""
    if _STRUCTURED.fullmatch(variable):
        parts = []
        for part in variable.split("."):
            ident, _, sub = part.partition("[")
            parts.append(ident)
            if sub:
                parts.append(sub[:-1].replace(",", "_"))
        return "__".join(parts)
    return "_" + variable.encode("utf-8").hex()


def variable_name(port: str) -> str:
    """The FMI variable name whose port spelling is ``port`` (inverse of :func:`port_name`)."""
    if not _PORT.fullmatch(port):
        raise ValueError(f"'{port}' is not a port name")
    if port.startswith("_"):
        return bytes.fromhex(port[1:]).decode("utf-8")
    name = ""
    for part in port.split("__"):
        if part[:1].isdigit():
            name += "[" + part.replace("_", ",") + "]"
        else:
            name += ("." if name else "") + part
    return name


# -- FMI type groups ----------------------------------------------------------------

# variable type -> (group name, ctypes element type); one get/set call per group
_FMI2_GROUPS = {
    "Real": ("Real", ctypes.c_double),
    "Integer": ("Integer", ctypes.c_int),
    "Enumeration": ("Integer", ctypes.c_int),
    "Boolean": ("Boolean", ctypes.c_int),
}
_FMI3_GROUPS = {
    "Float64": ("Float64", ctypes.c_double),
    "Float32": ("Float32", ctypes.c_float),
    "Int8": ("Int8", ctypes.c_int8),
    "UInt8": ("UInt8", ctypes.c_uint8),
    "Int16": ("Int16", ctypes.c_int16),
    "UInt16": ("UInt16", ctypes.c_uint16),
    "Int32": ("Int32", ctypes.c_int32),
    "UInt32": ("UInt32", ctypes.c_uint32),
    "Int64": ("Int64", ctypes.c_int64),
    "UInt64": ("UInt64", ctypes.c_uint64),
    "Enumeration": ("Int64", ctypes.c_int64),
    "Boolean": ("Boolean", ctypes.c_bool),
}
_REAL_TYPES = {"Real", "Float64", "Float32"}


class _Group:
    """Value references and a value buffer for one FMI type, for one get or set call."""

    def __init__(self, name: str, ctype, variables: list, widths: list[int]):
        self.name = name
        self.ctype = ctype
        # an FMI 3.0 array is one value reference carrying `width` values
        vrs = [var.valueReference for var in variables]
        self.nvr = len(vrs)
        self.n = sum(widths)
        self.vr = (ctypes.c_uint * self.nvr)(*vrs)
        self.values = (ctype * max(self.n, 1))()
        self.view = np.ctypeslib.as_array(self.values)[: self.n]
        bounds = np.cumsum([0] + widths)
        self.slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        self.discrete = False
        self.get = self.set = None

    def bind(self, fmu, fmi3: bool) -> None:
        """Bind the get/set calls to a live instance (after each instantiate).

        They call the library's functions directly (fmpy set their argument
        types) and return the FMI status, which :meth:`blocks.fmu.FMU._call` checks.
        """
        prefix = "fmi3" if fmi3 else "fmi2"
        self.get_name, self.set_name = f"{prefix}Get{self.name}", f"{prefix}Set{self.name}"
        getter = getattr(fmu.dll, self.get_name)
        setter = getattr(fmu.dll, self.set_name)
        comp, vr, nvr, values, n = fmu.component, self.vr, self.nvr, self.values, self.n
        if fmi3:
            self.get = lambda: getter(comp, vr, nvr, values, n)
            self.set = lambda: setter(comp, vr, nvr, values, n)
        else:
            self.get = lambda: getter(comp, vr, nvr, values)
            self.set = lambda: setter(comp, vr, nvr, values)


def _make_groups(table: dict, variables: list, split_discrete: bool):
    """One :class:`_Group` per FMI type (model exchange: discrete inputs apart).

    ``table`` is the FMI version's :data:`_FMI2_GROUPS` or :data:`_FMI3_GROUPS`.
    Returns the groups and, per variable in order, ``(group, slice, variable)``.
    """
    members: dict[tuple, list] = {}
    keys = []
    for var in variables:
        gname, _ = table[var.type]
        discrete = split_discrete and (var.type not in _REAL_TYPES or var.variability == "discrete")
        keys.append((gname, discrete))
        members.setdefault((gname, discrete), []).append(var)
    groups = {}
    for (gname, discrete), vs in members.items():
        group = _Group(gname, table[vs[0].type][1], vs, [_width(v) for v in vs])
        group.discrete = discrete
        groups[(gname, discrete)] = group
    mapping = []
    for var, key in zip(variables, keys):
        index = next(j for j, v in enumerate(members[key]) if v is var)
        mapping.append((groups[key], groups[key].slices[index], var))
    return list(groups.values()), mapping


# -- port widths and units, start values -----------------------------------------

def _width(var) -> int:
    return int(np.prod(var.shape)) if var.shape else 1


def _unit(var) -> str:
    if var.unit:
        return var.unit
    if var.declaredType is not None and var.declaredType.unit:
        return var.declaredType.unit
    return ""


def _suggest(name: str, names: list[str]) -> str:
    close = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
    if close:
        return f" (did you mean {', '.join(repr(c) for c in close)}?)"
    return " (`runner fmu info FMU` lists its variables)"


def _check_start_values(values, by_name: dict, label: str) -> list[tuple]:
    """The ``start_values`` parameter checked: ``(variable, value)`` pairs ready to set.

    ``by_name`` maps the FMU's variable names to its variables; ``label`` names
    the FMU in the errors.
    """
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise BlockError("parameter 'start_values' must be an object {variable: value}", param="start_values")
    checked = []
    for name, value in values.items():
        var = by_name.get(name)
        if var is None:
            raise BlockError(f"unknown variable '{name}' in start_values of FMU '{label}'"
                             + _suggest(name, list(by_name)), param="start_values")
        _check_settable(var)
        checked.append((var, _coerce_start(var, value)))
    return checked


def _check_settable(var) -> None:
    c, v, i = var.causality, var.variability, var.initial
    if v == "constant":
        raise BlockError(f"start value for '{var.name}': it is a constant (variability=\"constant\") "
                         "and cannot be set", param="start_values")
    if c == "structuralParameter":
        raise BlockError(f"start value for '{var.name}': structural parameters cannot be set "
                         "by the FMU block", param="start_values")
    if c == "independent":
        raise BlockError(f"start value for '{var.name}': it is the independent variable (time)",
                         param="start_values")
    if c == "input" or i in ("exact", "approx"):
        if var.type in ("Binary", "Clock"):
            raise BlockError(f"start value for '{var.name}': {var.type} variables cannot be set "
                             "by the FMU block", param="start_values")
        return
    raise BlockError(
        f"start value for '{var.name}': the FMU computes it (causality=\"{c}\", variability=\"{v}\", "
        f"initial=\"{i}\"); only parameters, inputs and variables with initial=\"exact\" or \"approx\" "
        "can be set", param="start_values")


def _coerce_start(var, value):
    """The start value as the Python type fmpy's setter for ``var`` expects.

    An FMI 3.0 array takes its values flat (row-major) or nested in its shape.
    """
    width = _width(var)
    if isinstance(value, list) and any(isinstance(item, list) for item in value):
        shape = tuple(int(d) for d in var.shape) if var.shape else (width,)
        got = _nested_shape(value)
        if got != shape:
            raise BlockError(f"start value for '{var.name}' must have shape {_shape_text(shape)} "
                             f"(or {width} values flat), got shape {_shape_text(got) if got else 'ragged'}",
                             param="start_values")
        value = [item for item in np.asarray(value, dtype=object).reshape(-1).tolist()]
    items = value if isinstance(value, list) else [value]
    if isinstance(value, list) and len(items) != width or not isinstance(value, list) and width != 1:
        raise BlockError(f"start value for '{var.name}' must have {width} element(s), got {len(items)}",
                         param="start_values")
    out = [_coerce_one(var, item) for item in items]
    return out if isinstance(value, list) else out[0]


def _nested_shape(value) -> tuple | None:
    """The shape of a nested list with rows of equal length, or None if it is ragged."""
    if not isinstance(value, list):
        return ()
    shapes = {_nested_shape(item) for item in value}
    if len(shapes) != 1 or None in shapes:
        return None if value else (0,)
    return (len(value), *shapes.pop())


def _shape_text(shape: tuple) -> str:
    return "x".join(map(str, shape))


def _coerce_one(var, value):
    t = var.type

    def bad(expected):
        return BlockError(f"start value for '{var.name}' ({t}) must be {expected}, got {value!r}",
                          param="start_values")

    if t == "String":
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if t == "Boolean":
        if isinstance(value, (bool, np.bool_)) or value in (0, 1):
            return bool(value)
        raise bad("true or false")
    if t == "Enumeration" and isinstance(value, str):
        items = var.declaredType.items if var.declaredType is not None else []
        for item in items:
            if item.name == value:
                return int(item.value)
        raise bad("an item of " + (", ".join(item.name for item in items) or "its enumeration"))
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise bad("a number")
    if t in _REAL_TYPES:
        return float(value)
    if not float(value).is_integer():
        raise bad("an integer")
    return int(value)
