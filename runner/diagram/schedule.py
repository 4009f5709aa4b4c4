"""Execution order from the port graph, once, before the first step.

The graph has a node per port. A connection is an edge from an output port to
the input it drives; a block's direct feedthrough is an edge from each input to
each output that depends on it within the same step. Blocks without
feedthrough (integrators with forward Euler, delays, plants whose outputs
depend only on their state) therefore cut every cycle through them; a cycle
that remains is an algebraic loop and is reported as its port path.
"""

from __future__ import annotations

import networkx as nx

from blocks.base import Block

Port = tuple[str, str]


class AlgebraicLoop(ValueError):
    """A cycle of direct-feedthrough dependencies; ``path`` lists its ports."""

    def __init__(self, path: list[str], blocks: dict[str, Block] | None = None):
        self.path = path
        # a parameter that removes a block's feedthrough keeps the dynamics; a UnitDelay changes them
        blocks = blocks or {}
        hints = [f"'{b}': {blocks[b].loop_hint()}" for b in dict.fromkeys(p.split(".")[0] for p in path)
                 if b in blocks and blocks[b].loop_hint()]
        super().__init__("algebraic loop: " + " -> ".join(path)
                         + (f" (break it: {'; '.join(hints)})" if hints
                            else " (break it with a block without direct feedthrough, e.g. UnitDelay)"))


def port_graph(blocks: dict[str, Block], wiring: dict[Port, Port]) -> nx.DiGraph:
    """Directed graph over ``("out"|"in", block, port)`` nodes."""
    graph = nx.DiGraph()
    for block_id, blk in blocks.items():
        for p in blk.output_ports:
            graph.add_node(("out", block_id, p.name))
        for p in blk.input_ports:
            graph.add_node(("in", block_id, p.name))
        for i, o in blk.feedthrough:
            graph.add_edge(("in", block_id, i), ("out", block_id, o))
    for (dst_block, dst_port), (src_block, src_port) in wiring.items():
        graph.add_edge(("out", src_block, src_port), ("in", dst_block, dst_port))
    return graph


def schedule(blocks: dict[str, Block], wiring: dict[Port, Port]) -> list[str]:
    """Block ids in an order where each block's output runs after everything it reads within a step.

    Ties keep the diagram's block order, so the order is deterministic.
    Raises AlgebraicLoop with the port path of a cycle.
    """
    graph = port_graph(blocks, wiring)
    cycle = _first_cycle(graph, list(blocks))
    if cycle:
        raise AlgebraicLoop(cycle, blocks)
    position = {b: i for i, b in enumerate(blocks)}
    # Block level: a block's outputs come from one call, so it waits for every
    # input that feeds any of its outputs.
    block_graph = nx.DiGraph()
    block_graph.add_nodes_from(blocks)
    for dst_block, blk in blocks.items():
        for i, _ in blk.feedthrough:
            src_block = wiring[(dst_block, i)][0]
            if src_block != dst_block:
                block_graph.add_edge(src_block, dst_block)
    try:
        return list(nx.lexicographical_topological_sort(block_graph, key=position.__getitem__))
    except nx.NetworkXUnfeasible:
        # No port cycle but a block cycle: a block computes all its outputs in
        # one call, so an output without feedthrough fed back to an input that
        # feeds another of its outputs still loops at block level.
        cycle = [a for a, _ in nx.find_cycle(block_graph)]
        raise AlgebraicLoop(cycle + [cycle[0]], blocks) from None


def _first_cycle(graph: nx.DiGraph, block_order: list[str]) -> list[str] | None:
    """The port path of a cycle, starting at an output of the earliest block in it."""
    try:
        edges = nx.find_cycle(graph)
    except nx.NetworkXNoCycle:
        return None
    nodes = [a for a, _ in edges]
    rank = {b: i for i, b in enumerate(block_order)}
    start = min(range(len(nodes)), key=lambda i: (nodes[i][0] != "out", rank[nodes[i][1]], nodes[i][2]))
    ordered = nodes[start:] + nodes[:start]
    return [f"{b}.{p}" for _, b, p in ordered]
