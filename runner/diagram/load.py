"""Load a diagram JSON file into checked, connected, scheduled block instances.

Validation collects every problem it can find before failing: JSON syntax
(line:column), the JSON Schema (``schema.json`` beside this module), parameters, block
types and their parameters, ports and connections, port widths, sample times,
and algebraic loops. Each problem names its JSON path and the block, port or
parameter. The format is documented in docs/diagram-format.md.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import warnings
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from blocks.base import Block, BlockError, coerce_param
from blocks.limits import LimitExceeded, check_json_elements, read_regular_file
from runner.errors import DiagramError, Problem
from runner.diagram.registry import UnknownBlockType, resolve

Port = tuple[str, str]  # (block id, port name)

#: Bytes of a diagram file.
MAX_DIAGRAM_BYTES = 8 * 2**20
#: Nesting of arrays and objects in a diagram's JSON (the design studies use 5).
MAX_JSON_DEPTH = 64
#: Steps of one run, ``round(t_final / Ts)``.
MAX_STEPS = 10**9
#: Smallest base sample period [s]: the log's timestamps count nanoseconds, and a
#: thousand of them per step keep every sample time exact to a part in a thousand.
MIN_TS = 1e-6


@dataclass
class Response:
    """A reference/output pair the run summary reports on."""

    name: str
    reference: Port
    output: Port
    effort: Port | None = None
    limit: float | None = None
    tr: float | None = None
    tolerance: float | None = None


@dataclass
class Diagram:
    """A loaded, valid diagram: block instances with resolved widths, wiring and order."""

    file: Path
    text: str
    name: str
    description: str
    Ts: float
    t_final: float
    seed: int
    parameters: dict[str, Any]
    blocks: dict[str, Block]
    types: dict[str, str]
    rate: dict[str, int]
    wiring: dict[Port, Port]
    log: list[Port]
    responses: list[Response]
    order: list[str] = field(default_factory=list)

    @property
    def n_steps(self) -> int:
        """Number of steps: samples are taken at k*Ts for k = 0..n_steps."""
        return int(round(self.t_final / self.Ts))


@cache
def schema() -> dict:
    """The diagram JSON Schema shipped with the package."""
    return json.loads(Path(__file__).with_name("schema.json").read_text(encoding="utf-8"))


def parse_override(text: str) -> tuple[str, Any]:
    """``NAME=VALUE`` from ``--set``: VALUE is JSON if it parses, else an expression."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise DiagramError([Problem("--set", "", f"expected NAME=VALUE, got {text!r}")])
    if _too_deep(value) is not None:
        raise DiagramError([Problem("--set", "", f"{name}: the value is nested deeper than {MAX_JSON_DEPTH} levels")])
    try:
        return name, json.loads(value)
    except (ValueError, RecursionError):  # not JSON, or JSON past what Python reads: an expression then
        return name, value.strip()


def parse_block_override(text: str) -> tuple[tuple[str, str], Any]:
    """``BLOCK.PARAM=VALUE`` from ``--set-block``: ``((block, param), value)``, VALUE as in ``--set``."""
    name, value = parse_override(text)
    block_id, dot, param = name.partition(".")
    if not dot or not block_id or not param:
        raise DiagramError([Problem("--set-block", "", f"expected BLOCK.PARAM=VALUE, got {text!r}")])
    return (block_id, param), value


def load(path: str | Path, *, overrides: dict[str, Any] | None = None, t_final: float | None = None,
         seed: int | None = None, allow_user_blocks: bool = False,
         block_overrides: dict[tuple[str, str], Any] | None = None, allow_outside_data: bool = False) -> Diagram:
    """Read, validate and schedule the diagram at ``path``; raise DiagramError with every problem.

    ``overrides`` replace diagram parameters (``--set``); ``block_overrides``
    replace one block's parameter, ``{(block, param): value}`` (``--set-block``),
    a value written as in the file's ``params`` (a number, or an expression
    over the diagram parameters). A data file a block reads (a ``Table``'s ``path``)
    must be inside the diagram's folder or below it unless ``allow_outside_data``.
    """
    path = Path(path)
    file = str(path)
    try:
        text = read_regular_file(path, MAX_DIAGRAM_BYTES).decode("utf-8")
    except OSError as exc:
        raise DiagramError([Problem(file, "", f"cannot read diagram: {exc.strerror or exc}")]) from None
    except LimitExceeded as exc:
        raise DiagramError([Problem(file, "", f"cannot read diagram: {exc}")]) from None
    except UnicodeDecodeError as exc:
        raise DiagramError([Problem(file, "", f"diagram is not UTF-8 text: {exc.reason}")]) from None
    return _Loader(file, path, text, parse_json(file, text), overrides or {}, allow_user_blocks,
                   block_overrides or {}, allow_outside_data).build(t_final, seed)


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


#: The brackets of a JSON text outside its strings (a string is matched whole, then skipped).
_BRACKETS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


def _too_deep(text: str) -> int | None:
    """The offset in ``text`` where its arrays and objects nest deeper than :data:`MAX_JSON_DEPTH`, if they do."""
    depth = 0
    for match in _BRACKETS.finditer(text):
        bracket = match.group()
        if bracket in "[{":
            depth += 1
            if depth > MAX_JSON_DEPTH:
                return match.start()
        elif bracket in "]}":
            depth -= 1
    return None


def parse_json(file: str, text: str) -> Any:
    """The JSON document in ``text``; DiagramError for a syntax error, nesting deeper than
    :data:`MAX_JSON_DEPTH` (checked before parsing: Python's parser recurses) or a key
    given twice in one object (which JSON parsers silently collapse to the last)."""
    offset = _too_deep(text)
    if offset is not None:
        line = text.count("\n", 0, offset) + 1
        col = offset - text.rfind("\n", 0, offset)
        raise DiagramError([Problem(file, "", f"invalid JSON at line {line}:{col}: nested deeper than "
                                              f"{MAX_JSON_DEPTH} levels")])
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise DiagramError([Problem(file, "", f"invalid JSON at line {exc.lineno}:{exc.colno}: {exc.msg}")]) from None
    except _DuplicateKey as exc:
        raise DiagramError([Problem(file, "", f"invalid JSON: key {exc.args[0]!r} appears twice in one object "
                                              "(only one can count)")]) from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise DiagramError([Problem(file, "", f"invalid JSON: {str(exc).partition(';')[0]}")]) from None


#: Diagram texts that passed the schema check in this process.
_SCHEMA_VALID: set[str] = set()


class _Loader:
    def __init__(self, file: str, path: Path, text: str, doc: Any, overrides: dict[str, Any], allow_user: bool,
                 block_overrides: dict[tuple[str, str], Any], allow_outside_data: bool):
        self.file = file
        self.allow_outside_data = allow_outside_data
        self.path = path
        self.text = text
        self.doc = doc
        self.overrides = overrides
        self.block_overrides = block_overrides
        self.allow_user = allow_user
        self.problems: list[Problem] = []
        # Diagram parameters that failed (and those using them): block parameters
        # naming them are not evaluated, so one bad parameter is reported once.
        self.failed_parameters: set[str] = set()
        # The connection driving each input, the JSON path of width problems there.
        self.input_paths: dict[Port, str] = {}

    def problem(self, json_path: str, message: str) -> None:
        # One line per problem, even when a message quotes a multi-line repr or a path
        # holds a key with a newline.
        path = "".join(c if c.isprintable() else repr(c)[1:-1] for c in json_path)
        self.problems.append(Problem(self.file, path, " ".join(message.split())))

    def fail_if_problems(self) -> None:
        if self.problems:
            raise DiagramError(self.problems)

    # -- the stages ------------------------------------------------------------------
    def build(self, t_final: float | None, seed: int | None) -> Diagram:
        self.check_schema()
        self.fail_if_problems()
        doc = self.doc
        Ts = float(doc["Ts"])
        if not (math.isfinite(Ts) and Ts >= MIN_TS):
            self.problem("$.Ts", f"Ts must be a finite number >= {MIN_TS:g} s, got {Ts:g}")
        self.fail_if_problems()
        values = self.resolve_parameters()
        blocks, types, rate = self.make_blocks(values, Ts)
        wiring = self.connect(blocks)
        log = self.log_ports(blocks)
        responses = self.response_specs(blocks)
        if blocks and not self.problems:
            self.resolve_widths(blocks, wiring)
        self.fail_if_problems()
        from runner.diagram.schedule import AlgebraicLoop, schedule

        try:
            order = schedule(blocks, wiring)
        except AlgebraicLoop as loop:
            self.problem("$.connections", str(loop))
        self.fail_if_problems()
        t_end = float(doc["t_final"]) if t_final is None else float(t_final)
        if t_end < 0 or not math.isfinite(t_end):
            raise DiagramError([Problem(self.file, "$.t_final", f"t_final must be a finite number >= 0, got {t_end}")])
        if t_end / Ts > MAX_STEPS:
            raise DiagramError([Problem(self.file, "$.t_final", f"t_final = {t_end:g} s is {t_end / Ts:.3g} steps of "
                                                                f"Ts = {Ts:g} s, over the limit of {MAX_STEPS:.0e} steps")])
        return Diagram(
            file=self.path, text=self.text, name=doc["name"], description=doc.get("description", ""),
            Ts=Ts, t_final=t_end, seed=int(doc.get("seed", 0) if seed is None else seed),
            parameters=values, blocks=blocks, types=types, rate=rate, wiring=wiring, log=log,
            responses=responses, order=order,
        )

    def check_schema(self) -> None:
        # The check depends on the text only; a sweep loads one text once per sample.
        if self.text in _SCHEMA_VALID:
            return
        validator = _validator_class()(schema())
        errors = sorted(validator.iter_errors(self.doc), key=lambda e: list(map(str, e.absolute_path)))
        for err in errors:
            self.problem(err.json_path, _schema_message(err))
        if not errors:
            _SCHEMA_VALID.add(self.text)

    def resolve_parameters(self) -> dict[str, Any]:
        from runner.diagram.parameters import ParameterError, resolve_parameters

        declared = dict(self.doc.get("parameters", {}))
        for name, value in self.overrides.items():
            if name not in declared:
                close = difflib.get_close_matches(name, declared, n=3)
                hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
                self.problem("$.parameters", f"--set {name}: the diagram has no parameter '{name}'{hint}")
            declared[name] = value
        # A failing parameter is dropped with everything that uses it and the rest
        # is resolved again, so every independent bad parameter is reported.
        pending = declared
        while True:
            try:
                return resolve_parameters(pending)
            except ParameterError as exc:
                origin = f"--set {exc.name}: " if exc.name in self.overrides else ""
                self.problem(f"$.parameters.{exc.name}" if exc.name else "$.parameters", f"{origin}{exc}")
                if exc.name not in pending:
                    self.failed_parameters |= set(pending)
                    return {}
                dropped = _users_of(exc.name, pending)
                self.failed_parameters |= dropped
                pending = {n: v for n, v in pending.items() if n not in dropped}

    def make_blocks(self, values: dict[str, Any], Ts: float):
        blocks: dict[str, Block] = {}
        types: dict[str, str] = {}
        rate: dict[str, int] = {}
        for block_id, param in self.block_overrides:
            if block_id not in self.doc["blocks"]:
                close = difflib.get_close_matches(block_id, self.doc["blocks"], n=3)
                hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
                self.problem("$.blocks", f"--set-block {block_id}.{param}: the diagram has no block '{block_id}'{hint}")
        for block_id, spec in self.doc["blocks"].items():
            where = f"$.blocks.{block_id}"
            try:
                cls = resolve(spec["type"], allow_user_blocks=self.allow_user, search_dir=self.path.parent)
            except UnknownBlockType as exc:
                self.problem(f"{where}.type", f"block '{block_id}': {exc}")
                continue
            factor = self.sample_factor(block_id, spec, Ts)
            raw = {**spec.get("params", {}),
                   **{param: v for (b, param), v in self.block_overrides.items() if b == block_id}}
            params = self.block_params(block_id, cls, raw, values)
            if params is None or factor is None:
                continue
            try:
                with warnings.catch_warnings(record=True) as caught:  # the filters in force still apply
                    blocks[block_id] = cls(block_id, params, Ts * factor)
                for w in caught:  # said again with the block it is about
                    warnings.warn(f"block '{block_id}' ({spec['type']}): {w.message}", w.category, stacklevel=2)
            except BlockError as exc:
                sub = f".params.{exc.param}" if exc.param else ""
                self.problem(f"{where}{sub}", f"block '{block_id}' ({spec['type']}): {exc}")
                continue
            types[block_id] = spec["type"]
            rate[block_id] = factor
        return blocks, types, rate

    def sample_factor(self, block_id: str, spec: dict, Ts: float) -> int | None:
        if "sample_time" not in spec:
            return 1
        st = float(spec["sample_time"])
        if not math.isfinite(st) or st / Ts > MAX_STEPS:
            self.problem(f"$.blocks.{block_id}.sample_time",
                         f"block '{block_id}': sample_time must be a finite number of at most {MAX_STEPS:.0e} "
                         f"periods Ts, got {st:g}")
            return None
        factor = round(st / Ts)
        if factor < 1 or abs(factor * Ts - st) > 1e-9 * max(st, Ts):
            self.problem(f"$.blocks.{block_id}.sample_time",
                         f"block '{block_id}': sample_time {st:g} s is not an integer multiple of Ts = {Ts:g} s")
            return None
        return factor

    def block_params(self, block_id: str, cls: type[Block], raw: dict, values: dict[str, Any]) -> dict | None:
        from runner.diagram.parameters import evaluate_parameter

        where = f"$.blocks.{block_id}.params"
        declared = cls.all_parameters()
        ok = True
        for name in raw:
            if name not in declared:
                close = difflib.get_close_matches(name, declared, n=3)
                hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else \
                    f" ({cls.type_name()} takes: {', '.join(declared) or 'no parameters'})"
                self.problem(f"{where}.{name}", f"block '{block_id}' ({cls.type_name()}): unknown parameter '{name}'{hint}")
                ok = False
        for name, spec in declared.items():
            if spec.required and name not in raw:
                self.problem(where, f"block '{block_id}' ({cls.type_name()}): missing parameter '{name}'"
                                    + (f" ({spec.description})" if spec.description else ""))
                ok = False
        params = {}
        for name, value in raw.items():
            if name not in declared:
                continue
            spec = declared[name]
            try:
                check_json_elements(value)  # before walking it
            except LimitExceeded as exc:
                self.problem(f"{where}.{name}", f"block '{block_id}' ({cls.type_name()}): parameter '{name}': {exc}")
                ok = False
                continue
            if spec.kind not in _LITERAL_KINDS and _names_used(value) & self.failed_parameters:
                ok = False
                continue
            if spec.kind not in _LITERAL_KINDS and _has_null(value):
                # numpy would read null as NaN and the run would fail later, far from the cause.
                hint = "" if spec.required else " (omit the parameter to use its default)"
                self.problem(f"{where}.{name}", f"block '{block_id}' ({cls.type_name()}): parameter '{name}': "
                                                f"null is not a number{hint}")
                ok = False
                continue
            try:
                value = _evaluate(value, spec.kind, values, evaluate_parameter)
                if spec.kind == "path" and isinstance(value, str):
                    value = self.resolve_path(value, data=name in getattr(cls, "data_files", ()))
                params[name] = coerce_param(name, spec, value)
            except (BlockError, ValueError, TypeError, ArithmeticError) as exc:
                self.problem(f"{where}.{name}", f"block '{block_id}' ({cls.type_name()}): parameter '{name}': "
                                                f"{_strip_param_prefix(str(exc), name)}")
                ok = False
        return params if ok else None

    def resolve_path(self, value: str, data: bool) -> str:
        """``value`` resolved against the diagram's folder; a data file must stay inside it
        (symbolic links followed) unless ``--allow-outside-data``: a diagram from someone else
        must not read, and quote in its errors, any file the user can read."""
        folder = self.path.parent.resolve()
        resolved = (folder / value).resolve()
        if data and not self.allow_outside_data and not resolved.is_relative_to(folder):
            raise ValueError(f"data file {value!r} is outside the diagram's folder {str(folder)!r} "
                             "(pass --allow-outside-data to read it)")
        return str(resolved)

    def port_ref(self, ref: str, blocks: dict[str, Block], direction: str, json_path: str) -> Port | None:
        block_id, _, port = ref.partition(".")
        if block_id not in blocks:
            if block_id in self.doc["blocks"]:
                return None  # the block itself is invalid, already reported
            close = difflib.get_close_matches(block_id, self.doc["blocks"], n=3)
            hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
            self.problem(json_path, f"'{ref}': no block '{block_id}'{hint}")
            return None
        blk = blocks[block_id]
        ports = [p.name for p in (blk.output_ports if direction == "output" else blk.input_ports)]
        other = [p.name for p in (blk.input_ports if direction == "output" else blk.output_ports)]
        if not port:
            if len(ports) == 1:
                return block_id, ports[0]
            self.problem(json_path, f"'{ref}': block '{block_id}' has {len(ports)} {direction}s "
                                    f"({', '.join(ports) or 'none'}); name one as '{block_id}.<port>'")
            return None
        if port not in ports:
            if port in other:
                self.problem(json_path, f"'{ref}': '{port}' is an {'input' if direction == 'output' else 'output'} "
                                        f"of block '{block_id}', expected an {direction}")
            else:
                close = difflib.get_close_matches(port, ports, n=3)
                hint = f"did you mean {', '.join(map(repr, close))}?" if close else \
                    f"its {direction}s: {', '.join(ports) or 'none'}"
                self.problem(json_path, f"'{ref}': block '{block_id}' ({type(blk).type_name()}) has no "
                                        f"{direction} port '{port}' ({hint})")
            return None
        return block_id, port

    def connect(self, blocks: dict[str, Block]) -> dict[Port, Port]:
        wiring: dict[Port, Port] = {}
        first_seen = self.input_paths
        # Inputs named by a connection whose source is already reported as wrong.
        sourceless: set[Port] = set()
        for i, conn in enumerate(self.doc.get("connections", [])):
            where = f"$.connections[{i}]"
            if isinstance(conn, list):
                src_ref, dst_refs = conn[0], [conn[1]]
            else:
                src_ref, dst_refs = conn["from"], conn["to"] if isinstance(conn["to"], list) else [conn["to"]]
            src = self.port_ref(src_ref, blocks, "output", where)
            for dst_ref in dst_refs:
                dst = self.port_ref(dst_ref, blocks, "input", where)
                if dst is not None and src is None:
                    sourceless.add(dst)
                if dst is None or src is None:
                    continue
                if dst in wiring:
                    self.problem(where, f"input '{dst[0]}.{dst[1]}' is driven twice: by "
                                        f"'{'.'.join(wiring[dst])}' ({first_seen[dst]}) and by '{src[0]}.{src[1]}'")
                    continue
                wiring[dst] = src
                first_seen[dst] = where
        for block_id, blk in blocks.items():
            for port in blk.input_ports:
                if (block_id, port.name) not in wiring and (block_id, port.name) not in sourceless:
                    self.problem("$.connections", f"input '{block_id}.{port.name}' is not connected")
        return wiring

    def log_ports(self, blocks: dict[str, Block]) -> list[Port]:
        spec = self.doc.get("log", "all")
        if spec == "all":
            return [(b, p.name) for b, blk in blocks.items() for p in blk.output_ports]
        if spec == "none":
            return []
        ports: list[Port] = []
        for i, ref in enumerate(spec):
            where = f"$.log[{i}]"
            block_id, _, port = ref.partition(".")
            if not port and block_id in blocks:
                ports.extend((block_id, p.name) for p in blocks[block_id].output_ports)
                continue
            found = self.port_ref(ref, blocks, "output", where)
            if found:
                ports.append(found)
        return list(dict.fromkeys(ports))

    def response_specs(self, blocks: dict[str, Block]) -> list[Response]:
        out = []
        for i, spec in enumerate(self.doc.get("responses", [])):
            where = f"$.responses[{i}]"
            refs = {key: self.port_ref(spec[key], blocks, "output", f"{where}.{key}")
                    for key in ("reference", "output", "effort") if key in spec}
            if any(v is None for v in refs.values()):
                continue
            out.append(Response(
                name=spec.get("name", f"{refs['output'][0]}.{refs['output'][1]}"),
                reference=refs["reference"], output=refs["output"], effort=refs.get("effort"),
                limit=spec.get("limit"), tr=spec.get("tr"), tolerance=spec.get("tolerance"),
            ))
        return out

    def resolve_widths(self, blocks: dict[str, Block], wiring: dict[Port, Port]) -> None:
        width: dict[Port, int | None] = {
            (b, p.name): p.width for b, blk in blocks.items() for p in blk.output_ports}
        failed: set[str] = set()
        # First only from known inputs; when that stalls (a feedback loop whose
        # widths all wait on each other), assume an unknown input has the
        # width of the known ones, as an elementwise block would need.
        guess = False
        for _ in range(2 * len(blocks) + 4):
            changed = False
            for block_id, blk in blocks.items():
                if block_id in failed:
                    continue
                in_w = {p.name: width.get(wiring.get((block_id, p.name))) for p in blk.input_ports}
                known = [w for w in in_w.values() if w is not None]
                if guess and known and all(width[(block_id, o.name)] is None for o in blk.output_ports):
                    in_w = {name: (max(known) if w is None else w) for name, w in in_w.items()}
                try:
                    result = blk.infer_widths(in_w)
                except BlockError as exc:
                    where = self.input_paths.get((block_id, exc.port), f"$.blocks.{block_id}")
                    self.problem(where, f"block '{block_id}' ({type(blk).type_name()}): {exc}")
                    failed.add(block_id)
                    continue
                for name, w in result.items():
                    if w is not None and width[(block_id, name)] != w:
                        width[(block_id, name)] = int(w)
                        changed = True
            if not changed:
                if guess:
                    break
                guess = True
        if failed:
            return
        for block_id, blk in blocks.items():
            for p in blk.input_ports:
                src = wiring[(block_id, p.name)]
                w = width[src]
                if p.width is not None and w is not None and w != p.width:
                    self.problem(self.input_paths[(block_id, p.name)],
                                 f"width mismatch: '{src[0]}.{src[1]}' (width {w}) drives "
                                                  f"'{block_id}.{p.name}' (width {p.width})")
                blk.in_width[p.name] = w if w is not None else p.width
            for p in blk.output_ports:
                w = width[(block_id, p.name)]
                if w is None or w < 1:
                    self.problem(f"$.blocks.{block_id}", f"cannot infer the width of output '{block_id}.{p.name}'")
                else:
                    blk.out_width[p.name] = w


_LITERAL_KINDS = ("str", "path", "bool", "any")
"""Parameter kinds whose JSON strings are taken literally, not evaluated."""


def _names_used(value: Any) -> set[str]:
    """The names the expression strings in a JSON value use (none for refused syntax)."""
    from blocks.expression import ExpressionError, names_in

    if isinstance(value, (list, dict)):
        # a mapping parameter (a Function's params, an FMU's start values) uses its values' names
        values = list(value.values()) if isinstance(value, dict) else value
        return set().union(*map(_names_used, values)) if values else set()
    if not isinstance(value, str):
        return set()
    try:
        return names_in(value)
    except ExpressionError:
        return set()


def _has_null(value: Any) -> bool:
    return value is None or isinstance(value, list) and any(map(_has_null, value))


def _users_of(name: str, params: dict[str, Any]) -> set[str]:
    """``name`` and every parameter in ``params`` that uses it, directly or through others."""
    uses = {n: _names_used(v) for n, v in params.items() if n != name}
    found = {name}
    while True:
        more = {n for n, used in uses.items() if n not in found and used & found}
        if not more:
            return found
        found |= more


def _evaluate(value: Any, kind: str, values: dict[str, Any], evaluate_parameter) -> Any:
    """A block parameter's JSON value with expression strings evaluated (numeric kinds only)."""
    if kind in _LITERAL_KINDS:
        return value
    if kind == "mapping":
        if not isinstance(value, dict):
            return value
        return {key: _mapping_value(v, values, evaluate_parameter) for key, v in value.items()}
    if isinstance(value, str):
        return evaluate_parameter(value, values)
    if isinstance(value, list):
        items = [_evaluate(v, kind, values, evaluate_parameter) for v in value]
        return np.array(items, dtype=float) if items and all(np.ndim(v) == np.ndim(items[0]) for v in items) else items
    return value


def _mapping_value(value: Any, values: dict[str, Any], evaluate_parameter) -> Any:
    """A string in a mapping is an expression when all its names are known, else a literal.

    So ``{"Js": "Js*1.1"}`` follows the diagram parameter while an FMU
    Enumeration item name or String value (``{"mode": "fast"}``) passes as text.
    """
    if not isinstance(value, str):
        return value
    from blocks.expression import ExpressionError, names_in
    from runner.diagram.parameters import PARAMETER_NAMESPACE

    try:
        names = names_in(value)
    except ExpressionError:
        return value
    if all(n in values or n in PARAMETER_NAMESPACE for n in names):
        return evaluate_parameter(value, values)
    return value


def _strip_param_prefix(message: str, name: str) -> str:
    prefix = f"parameter '{name}' "
    return message[len(prefix):] if message.startswith(prefix) else message


@cache
def _validator_class():
    from jsonschema import Draft202012Validator, ValidationError, validators

    def pattern(validator, regex, instance, schema):
        # JSON Schema patterns are ECMA-262, where '$' ends the text; Python's '$' also
        # matches before a final newline, so "x\n" passed a name pattern.
        python_regex = regex[:-1] + r"\Z" if regex.endswith("$") else regex
        if validator.is_type(instance, "string") and not re.search(python_regex, instance):
            yield ValidationError(f"{instance!r} does not match {regex!r}")

    return validators.extend(Draft202012Validator, {"pattern": pattern})


def _schema_message(err) -> str:
    if err.validator == "additionalProperties":
        extra = sorted(set(err.instance) - set(err.schema.get("properties", {})))
        allowed = sorted(err.schema.get("properties", {}))
        names = ", ".join(repr(e) for e in extra)
        close = [c for e in extra for c in difflib.get_close_matches(e, allowed, n=1)]
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else f" (allowed: {', '.join(allowed)})"
        return f"unknown key {names}{hint}"
    if err.validator == "pattern" and err.json_path == "$.name":
        return f"name {err.instance!r} is not a safe file name (the log is runs/<name>.mcap): use letters, " \
               "digits, '_', '.' and '-'"
    if err.validator == "required":
        return err.message.replace("is a required property", "is missing (required)")
    if err.validator == "pattern" and err.json_path.startswith("$.connections") or err.validator == "oneOf" \
            and err.json_path.startswith("$.connections"):
        return f"{json.dumps(err.instance)} is not a connection: use [\"block.port\", \"block.port\"] or " \
               "{\"from\": \"block.port\", \"to\": [\"block.port\", ...]}"
    if err.validator == "oneOf" and err.json_path.startswith("$.log"):
        return f"{json.dumps(err.instance)} is not a log choice: use \"all\", \"none\" or a list of \"block.port\""
    return err.message
