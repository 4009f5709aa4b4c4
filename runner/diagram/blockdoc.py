"""Text reference of the block library, for `runner blocks` and docs/blocks.md.

Parameters come from each class's declarations; ports from an instance built
with default parameters where every parameter has a default (ports that depend
on parameters are described in the class docstring, printed too).
"""

from __future__ import annotations

import inspect

from blocks.base import BlockError
from runner.diagram.registry import UnknownBlockType, library, resolve


def _ports(cls) -> str:
    params = cls.all_parameters()
    if any(spec.required for spec in params.values()):
        return "ports depend on the parameters (see the description)"
    try:
        blk = cls("example", {}, 0.01)
    except (BlockError, ValueError, TypeError):
        return "ports depend on the parameters (see the description)"
    ins = ", ".join(f"{p.name}[{p.width or '*'}]" for p in blk.input_ports) or "none"
    outs = ", ".join(f"{p.name}[{p.width or '*'}]" for p in blk.output_ports) or "none"
    return f"inputs: {ins}; outputs: {outs} (with default parameters; * = width of the input)"


def describe_block(cls, markdown: bool = False) -> str:
    doc = inspect.cleandoc(cls.__doc__ or "").strip()
    if markdown:
        doc = f"```text\n{doc}\n```"
    lines = [f"## {cls.type_name()}  ({cls.kind})", "", doc, "", _ports(cls), "", "Parameters:", ""]
    params = cls.all_parameters()
    if not params:
        lines.append("- (none)")
    for name, spec in params.items():
        default = "required" if spec.required else f"default {spec.default!r}"
        unit = f" [{spec.unit}]" if spec.unit else ""
        choices = f" one of {', '.join(map(repr, spec.choices))}" if spec.choices else ""
        lines.append(f"- {name}{unit}: {spec.kind}, {default}{choices}. {spec.description}")
    return "\n".join(lines)


def describe_blocks(names: list[str] | None = None, markdown: bool = False) -> str:
    types = library()
    chosen = []
    for name in names or sorted(types):
        try:
            chosen.append(resolve(name))
        except UnknownBlockType as exc:
            raise ValueError(str(exc)) from None
    return "\n\n".join(describe_block(cls, markdown) for cls in chosen)


def reference_page() -> str:
    """The text of docs/blocks.md."""
    return ("# Block library\n\nGenerated from the block classes by `python -m runner.diagram.blockdoc > docs/blocks.md`"
            " (`runner blocks` prints the same); `tests/diagram/test_blockdoc.py` checks it is current.\n\n"
            + describe_blocks(markdown=True) + "\n")


if __name__ == "__main__":
    print(reference_page(), end="")
