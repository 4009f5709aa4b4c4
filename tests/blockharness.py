"""Drive one block the way the engine does, for block-level tests."""

from __future__ import annotations

import numpy as np

from blocks.base import Block


def prepare(block: Block, in_widths: dict[str, int], batch: int = 1, seed: int = 0) -> Block:
    """Resolve widths from ``in_widths`` and initialize, as the loader and engine do."""
    declared = {p.name: p.width for p in block.input_ports}
    widths = {name: in_widths.get(name, declared[name]) for name in declared}
    out = block.infer_widths(widths)
    block.in_width = dict(widths)
    block.out_width = {name: int(w) for name, w in out.items()}
    block.initialize(batch, np.random.default_rng(seed))
    return block


def simulate(block: Block, inputs, n_steps: int, Ts: float | None = None, batch: int = 1):
    """Run ``n_steps`` steps; ``inputs(k, t)`` returns the list of input arrays.

    Returns a list (per output port) of arrays shaped ``(n_steps, batch, width)``.
    Time is ``k * Ts`` with Ts the block's sample period by default.
    """
    Ts = block.Ts if Ts is None else Ts
    outs = [np.empty((n_steps, batch, block.out_width[p.name])) for p in block.output_ports]
    for k in range(n_steps):
        t = k * Ts
        u = [np.broadcast_to(np.asarray(v, float), (batch, block.in_width[p.name])).copy()
             for v, p in zip(inputs(k, t), block.input_ports)]
        ys = block.output(t, u)
        for store, y in zip(outs, ys):
            store[k] = np.broadcast_to(y, store.shape[1:])
        if block.has_update:
            block.update(t, u)
    return outs
