"""The plan: a scheduled diagram laid out in one signal buffer, every block initialized.

:func:`compile_plan` does all the work that needs the graph, once: it lays every
output port out in one signal buffer ``S`` of shape ``(batch, width)``, hands
each block views of that buffer for its inputs and outputs, and lists the
blocks in schedule order with their rate factors. The loops
(:mod:`runner.engine.loops`) then only step.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from blocks.base import Block, BlockError, StepError
from runner.diagram.load import Diagram, Port
from runner.errors import DiagramError, Problem, SimulationError


@dataclass
class Plan:
    """Everything the step loop needs, with no graph left in it."""

    diagram: Diagram
    batch: int
    S: np.ndarray
    offsets: dict[Port, tuple[int, int]]
    outputs: list[tuple[Block, int, list[np.ndarray], list[np.ndarray]]]
    updates: list[tuple[Block, int, list[np.ndarray]]]
    blocks: list[Block] = field(default_factory=list)

    @property
    def Ts(self) -> float:
        return self.diagram.Ts

    @property
    def n_steps(self) -> int:
        return self.diagram.n_steps

    def columns(self, ports: list[Port]) -> np.ndarray:
        """Buffer column indices of ``ports``, concatenated."""
        cols = [np.arange(a, a + w) for a, w in (self.offsets[p] for p in ports)]
        return np.concatenate(cols) if cols else np.zeros(0, dtype=int)

    def finalize(self) -> None:
        for blk in self.blocks:
            blk.finalize()


def block_rng(seed: int, block_id: str) -> np.random.Generator:
    """The generator of one block: a function of the run seed and the block id only."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(block_id.encode())]))


def compile_plan(diagram: Diagram, batch: int = 1) -> Plan:
    """Lay out the signal buffer, wire views and initialize every block."""
    offsets: dict[Port, tuple[int, int]] = {}
    width = 0
    for block_id in diagram.order:
        blk = diagram.blocks[block_id]
        for p in blk.output_ports:
            w = blk.out_width[p.name]
            offsets[(block_id, p.name)] = (width, w)
            width += w
    S = np.zeros((batch, width))

    def view(port: Port) -> np.ndarray:
        a, w = offsets[port]
        return S[:, a:a + w]

    outputs, updates, blocks = [], [], []
    for block_id in diagram.order:
        blk = diagram.blocks[block_id]
        u = [view(diagram.wiring[(block_id, p.name)]) for p in blk.input_ports]
        y = [view((block_id, p.name)) for p in blk.output_ports]
        m = diagram.rate[block_id]
        outputs.append((blk, m, u, y))
        if blk.has_update:
            updates.append((blk, m, u))
        blocks.append(blk)
    plan = Plan(diagram, batch, S, offsets, outputs, updates, blocks)
    initialized = []
    try:
        for blk in blocks:
            blk.initialize(batch, block_rng(diagram.seed, blk.name))
            initialized.append(blk)
    except BaseException as exc:
        for done in initialized:
            done.finalize()
        where = f"block '{blk.name}' ({diagram.types[blk.name]})"
        if isinstance(exc, BlockError):
            sub = f".params.{exc.param}" if exc.param else ""
            raise DiagramError([Problem(str(diagram.file), f"$.blocks.{blk.name}{sub}", f"{where}: {exc}")]) from None
        if isinstance(exc, StepError):
            raise SimulationError(f"{where} failed to initialize: {exc}", block=blk.name, t=0.0, step=0) from None
        raise
    return plan
