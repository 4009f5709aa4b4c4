"""The layering rule, over the import graph of blocks/ and runner/.

Data walks one way, JSON -> Diagram -> Plan -> step -> log -> analysis, and imports go
the other way only: a module imports its own layer or a lower one, never a higher one,
and the import graph has no cycle. Every import counts, also one inside a function
(a lazy import is still a dependency). The layers, lowest first, are :data:`LAYERS`;
CONTRIBUTING.md states the same rule.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Lowest first. A name is a package (its modules belong to it) or one module.
LAYERS = (
    "blocks",             # the block library: never imports runner
    "runner.errors",      # problems and error types every layer raises
    "runner.signals",     # Ctrl-C and SIGTERM: the handler, held at step boundaries
    "runner.diagram",     # JSON -> Diagram: load, schema, parameters, registry, schedule
    "runner.engine",      # Diagram -> Plan -> step: plan, loops, compiled step, numba
    "runner.log",         # step -> MCAP: writer, writer process, reader
    "runner.simulation",  # a run: the engine's steps into the log
    "runner.live",        # a run served live to Foxglove (a tap of the simulation)
    "runner.analysis",    # runs -> numbers: metrics, sweeps
    "runner.viz",         # logs -> pictures: plot, animate
    "runner.fmu",         # FMU tools: build the plants' FMUs, describe an FMU
    "runner",             # the package itself: the Python API (runner.read_log)
    "runner.cli",         # the `runner` command: one module per command
)
MAX_LINES = 800


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str) -> int | None:
    """Index in :data:`LAYERS` of the most specific layer holding ``module``."""
    best = None
    for i, name in enumerate(LAYERS):
        exact_only = name == "runner"  # the package's __init__, not every runner.* module
        if module == name or (not exact_only and module.startswith(name + ".")):
            if best is None or len(name) > len(LAYERS[best]):
                best = i
    return best


def imports_of(source: str, module: str, is_package: bool) -> set[str]:
    """Project modules (blocks.*, runner.*) that ``source`` imports, anywhere in it."""
    found = set()
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # `from ..x import y`: level 1 is the module's own package
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            # `from runner.engine import plan` imports the module runner.engine.plan
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        found.update(n for n in names if n.split(".")[0] in ("blocks", "runner"))
    return found


def project_graph(files: dict[str, tuple[str, bool]]) -> nx.DiGraph:
    """module -> imported module, over the modules in ``files`` (name -> (source, is_package))."""
    graph = nx.DiGraph()
    graph.add_nodes_from(files)
    for name, (source, is_package) in files.items():
        for target in imports_of(source, name, is_package):
            # an imported name that is not a module (a class, a function) names its module
            while target not in files and "." in target:
                target = target.rpartition(".")[0]
            if target in files and target != name:
                graph.add_edge(name, target)
    return graph


def layering_problems(files: dict[str, tuple[str, bool]]) -> list[str]:
    """Every module outside the layers, every upward import, every import cycle."""
    graph = project_graph(files)
    problems = [f"{m} is in no layer: add it to LAYERS in tests/test_layers.py"
                for m in sorted(graph) if layer_of(m) is None]
    for a, b in sorted(graph.edges):
        la, lb = layer_of(a), layer_of(b)
        if la is not None and lb is not None and lb > la:
            problems.append(f"{a} ({LAYERS[la]}) imports {b} ({LAYERS[lb]}), a higher layer")
    # a package's __init__ is imported before its modules, so it takes no part in a cycle
    # through them; a cycle is between modules
    for cycle in nx.simple_cycles(graph):
        i = cycle.index(min(cycle))  # the same text whichever module networkx starts from
        cycle = cycle[i:] + cycle[:i]
        problems.append("import cycle: " + " -> ".join(cycle + cycle[:1]))
    return problems


def project_files() -> dict[str, tuple[str, bool]]:
    files = {}
    for top in ("blocks", "runner"):
        for path in sorted((ROOT / top).rglob("*.py")):
            files[module_name(path)] = (path.read_text(encoding="utf-8"), path.name == "__init__.py")
    return files


def test_imports_only_go_down_the_layers_and_never_in_a_circle():
    assert layering_problems(project_files()) == []


def test_no_module_is_longer_than_the_limit():
    long = {name: src.count("\n") for name, (src, _) in project_files().items() if src.count("\n") > MAX_LINES}
    assert long == {}, f"split these by concept (limit {MAX_LINES} lines)"


@pytest.mark.parametrize("files, problem", [
    ({"runner.engine.plan": ("from runner.cli.main import main\n", False),
      "runner.cli.main": ("", False)},
     "runner.engine.plan (runner.engine) imports runner.cli.main (runner.cli), a higher layer"),
    ({"blocks.gain": ("def f():\n    import runner.log.writer\n", False),
      "runner.log.writer": ("", False)},
     "blocks.gain (blocks) imports runner.log.writer (runner.log), a higher layer"),
    ({"runner.engine.plan": ("from runner.engine.loops import step_loop\n", False),
      "runner.engine.loops": ("from . import plan\n", False),
      "runner.engine": ("", True)},
     "import cycle: runner.engine.loops -> runner.engine.plan -> runner.engine.loops"),
    ({"runner.newthing": ("", False)},
     "runner.newthing is in no layer: add it to LAYERS in tests/test_layers.py"),
])
def test_the_check_finds_what_breaks_the_rule(files, problem):
    assert problem in layering_problems(files)


def test_the_check_sees_the_real_tree():
    """The graph of the project has the edges a reader sees in the files."""
    graph = project_graph(project_files())
    assert graph.has_edge("runner.simulation", "runner.engine.plan")
    assert graph.has_edge("runner.simulation", "runner.log.writer")  # a lazy import counts
    assert graph.has_edge("runner.cli.main", "runner.cli.run")
    assert graph.number_of_nodes() > 40
