"""A picture of a diagram: ``runner draw DIAGRAM -o FILE.svg|png``.

The layout is a layered one (Sugiyama's scheme, small enough to do by hand):

1. **Feedback edges.** A depth-first search over the block graph (a wire is an edge
   from its source block to its destination block), started from the diagram's
   sources in block order, marks every edge that returns to a block on the search's
   current path: those edges close the cycles, and they are drawn returning below.
2. **Layers.** What remains is acyclic; each block's layer (its column) is its longest
   path from a source, and a source sits just left of the first block it feeds (a
   disturbance enters where it acts, not at the far left).
3. **Rows.** A forward wire that spans several layers gets a placeholder in each layer
   it crosses, so it passes between blocks, never through one; the rows within a layer
   follow a few barycentre sweeps (each node near the mean row of its neighbours).
4. **Wires.** Horizontal within rows, vertical only in the gaps between columns (each
   vertical on its own track), feedback along its own lane under every block, the
   shortest loops nearest. Each wire is one arrow, a separate SVG group
   ``wire:SRC.PORT->DST.PORT``; each block is the group ``block:ID``.

Matplotlib is used through its Agg/SVG canvases directly (no pyplot); text stays text in
the SVG, so a reader (or a test) finds every block id in it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx

from runner.diagram.load import Diagram
from runner.errors import InputError

FORMATS = (".svg", ".png")
BLOCK_W = 1.45      # inches: the figure is drawn at one data unit per inch
GAP = 0.8           # between columns, where the vertical tracks run
TRACK = 0.11        # between two vertical tracks in a gap
LANE = 0.22         # between two feedback lanes
ROW_GAP = 0.45
PASS = 0.14       # below a placeholder's slot
MARGIN = 0.5
PARAM_CHARS = 22


@dataclass
class _Node:
    """A block, or a placeholder of a long forward wire, in its layer and row."""

    key: str
    layer: int
    height: float
    row: int = 0
    y: float = 0.0  # the node's top edge
    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    carries: str = ""  # a placeholder's source port

    def port_y(self, port: str, side: str) -> float:
        names = self.inputs if side == "in" else self.outputs
        if not names:  # a placeholder: the wire passes at its middle
            return self.y - self.height / 2
        return self.y - self.height * (names.index(port) + 1) / (len(names) + 1)


def draw_diagram(diagram: Diagram, out: str | Path) -> Path:
    """Draw ``diagram`` into ``out`` (.svg or .png); returns the path written.

    Raises
    ------
    InputError
        When ``out`` has another suffix.
    """
    out = check_format(out)
    wires = [(src, dst) for dst, src in diagram.wiring.items()]
    wires.sort(key=lambda w: (list(diagram.blocks).index(w[0][0]), w[0][1], w[1]))
    feedback = feedback_edges(diagram)
    nodes, chains = _layout(diagram, wires, feedback)
    fig = _figure(diagram, nodes, chains, wires, feedback)
    out.parent.mkdir(parents=True, exist_ok=True)
    import matplotlib

    # a fixed salt and no date: the same diagram gives the same SVG, so docs/ diffs stay small
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "fmu-runner"}):
        fig.savefig(out, dpi=110, metadata={"Date": None} if out.suffix.lower() == ".svg" else None)
    return out


def check_format(out: str | Path) -> Path:
    """``out`` as a path, when its suffix is one :func:`draw_diagram` writes; else InputError."""
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise InputError(f"{out}: cannot draw a '{out.suffix or '(no suffix)'}' file (use .svg or .png)")
    return out


def feedback_edges(diagram: Diagram) -> set[tuple[str, str]]:
    """Block-graph edges ``(src, dst)`` that close a cycle, found from the sources in block order."""
    graph = _block_graph(diagram)
    order = list(diagram.blocks)
    starts = [b for b in order if graph.in_degree(b) == 0] + order
    state: dict[str, str] = {}
    back: set[tuple[str, str]] = set()
    for start in starts:
        if start in state:
            continue
        # iterative DFS: "open" while on the current path, "done" after
        stack = [(start, iter(sorted(graph.successors(start), key=order.index)))]
        state[start] = "open"
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                state[node] = "done"
                stack.pop()
            elif state.get(child) == "open":
                back.add((node, child))
            elif child not in state:
                state[child] = "open"
                stack.append((child, iter(sorted(graph.successors(child), key=order.index))))
    return back


def _block_graph(diagram: Diagram) -> nx.DiGraph:
    graph = nx.DiGraph()
    graph.add_nodes_from(diagram.blocks)
    graph.add_edges_from((src[0], dst[0]) for dst, src in diagram.wiring.items())
    return graph


def _layout(diagram: Diagram, wires, feedback):
    graph = _block_graph(diagram)
    dag = nx.DiGraph(graph)
    dag.remove_edges_from(feedback)
    dag.remove_edges_from(list(nx.selfloop_edges(dag)))
    layer: dict[str, int] = {}
    for b in nx.topological_sort(dag):
        layer[b] = max((layer[p] + 1 for p in dag.predecessors(b)), default=0)
    for b in diagram.blocks:
        if dag.in_degree(b) == 0 and dag.out_degree(b) > 0:
            layer[b] = min(layer[s] for s in dag.successors(b)) - 1
    nodes = {}
    for b, blk in diagram.blocks.items():
        n_ports = max(len(blk.input_ports), len(blk.output_ports), 1)
        nodes[b] = _Node(b, layer[b], max(0.78, 0.26 * (n_ports + 1)),
                         inputs=[p.name for p in blk.input_ports], outputs=[p.name for p in blk.output_ports])
    # each forward wire as its chain of nodes, with a placeholder per layer it crosses
    chains: dict[tuple, list[str]] = {}
    for src, dst in wires:
        a, b = src[0], dst[0]
        chain = [a]
        if (a, b) not in feedback and a != b:
            for k in range(layer[a] + 1, layer[b]):
                key = f"~{a}.{src[1]}~{k}"  # one placeholder per source port and layer: a fan-out shares it
                nodes.setdefault(key, _Node(key, k, 0.12, carries=src[1]))
                chain.append(key)
        chains[(src, dst)] = chain + [b]
    _order_rows(diagram, nodes, chains, feedback)
    return nodes, chains


def _order_rows(diagram: Diagram, nodes: dict[str, _Node], chains, feedback) -> None:
    links = nx.Graph()
    links.add_nodes_from(nodes)
    for (src, dst), chain in chains.items():
        if (src[0], dst[0]) not in feedback:
            links.add_edges_from(zip(chain, chain[1:]))
    layers: dict[int, list[str]] = {}
    first_seen = {b: i for i, b in enumerate(diagram.blocks)}
    for key in sorted(nodes, key=lambda k: first_seen.get(k, len(first_seen))):
        layers.setdefault(nodes[key].layer, []).append(key)
    columns = [layers[k] for k in sorted(layers)]
    for sweep in range(8):
        for column in (columns if sweep % 2 == 0 else columns[::-1]):
            rank = {}
            for i, key in enumerate(column):
                near = [nodes[n].row for n in links.neighbors(key) if nodes[n].layer != nodes[key].layer]
                rank[key] = (sum(near) / len(near) if near else i, i)
            column.sort(key=rank.__getitem__)
            for i, key in enumerate(column):
                nodes[key].row = i
    before = {}  # placeholder -> the node left of it on its wire
    for chain in chains.values():
        before.update((b, a) for a, b in zip(chain, chain[1:]) if b not in diagram.blocks)
    for column in columns:
        # stacked, a placeholder in a thin slot, and as level as it can be with the wire it carries
        y = 0.0
        for key in column:
            if key in before:
                left = nodes[before[key]]
                level = left.port_y(nodes[key].carries, "out")
                y = min(y, level + nodes[key].height / 2)
            nodes[key].y = y
            y -= nodes[key].height + (ROW_GAP if key in diagram.blocks else PASS)


def _x(layer: int, min_layer: int) -> float:
    return MARGIN + GAP + (layer - min_layer) * (BLOCK_W + GAP)


def _figure(diagram: Diagram, nodes, chains, wires, feedback):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch
    from matplotlib.path import Path as MPath

    lo = min(n.layer for n in nodes.values())
    n_layers = max(n.layer for n in nodes.values()) - lo + 1
    bottom = min(n.y - n.height for n in nodes.values())
    back = sorted((w for w in wires if (w[0][0], w[1][0]) in feedback or w[0][0] == w[1][0]),
                  key=lambda w: (nodes[w[0][0]].layer - nodes[w[1][0]].layer, w))
    lane = {w: bottom - (i + 1) * LANE - 0.1 for i, w in enumerate(back)}
    width = 2 * MARGIN + GAP + n_layers * (BLOCK_W + GAP)
    low = (min(lane.values()) if lane else bottom) - MARGIN
    top = MARGIN + 0.35
    fig = Figure(figsize=(width, top - low))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, width)
    ax.set_ylim(low, top)
    ax.axis("off")
    ax.text(MARGIN, top - 0.12, f"{diagram.name}   (Ts = {diagram.Ts:g} s, t_final = {diagram.t_final:g} s)",
            fontsize=10, va="top")
    raw = json.loads(diagram.text)["blocks"]
    for b, blk in diagram.blocks.items():
        _draw_block(ax, nodes[b], _x(nodes[b].layer, lo), diagram.types[b], raw[b].get("params", {}), FancyBboxPatch)
    tracks: dict[int, list] = {}  # gap (the layer left of it) -> wires with a vertical there

    def track(gap: int, wire) -> float:
        used = tracks.setdefault(gap, [])
        if wire not in used:
            used.append(wire)
        i = used.index(wire)
        # alternate around the gap's middle, so few wires stay centred
        offset = (i + 1) // 2 * (1 if i % 2 else -1) * TRACK
        return _x(gap, lo) + BLOCK_W + GAP / 2 + offset

    for src, dst in wires:
        a, b = nodes[src[0]], nodes[dst[0]]
        y0, y1 = a.port_y(src[1], "out"), b.port_y(dst[1], "in")
        x0, x1 = _x(a.layer, lo) + BLOCK_W, _x(b.layer, lo)
        if (src, dst) in lane:
            # by source port: wires fanning out of one port leave it on one vertical
            xs, xd = track(a.layer, src), track(b.layer - 1, ("into", dst))
            points = [(x0, y0), (xs, y0), (xs, lane[(src, dst)]), (xd, lane[(src, dst)]), (xd, y1), (x1, y1)]
        else:
            points = [(x0, y0)]
            chain = chains[(src, dst)]
            for here, there in zip(chain, chain[1:]):
                h, t = nodes[here], nodes[there]
                y_next = t.port_y(dst[1], "in") if there == dst[0] else t.port_y("", "in")
                if abs(points[-1][1] - y_next) > 1e-9:
                    # out of the source port, one vertical for all its wires (a branching tree)
                    xt = track(h.layer, src if here == src[0] else (src, there))
                    points += [(xt, points[-1][1]), (xt, y_next)]
                if there != dst[0]:
                    points.append((_x(t.layer, lo) + BLOCK_W, y_next))
            points.append((x1, y1))
        arrow = FancyArrowPatch(path=MPath(points), arrowstyle="-|>", mutation_scale=9, lw=0.9,
                                color="#c0392b" if (src, dst) in lane else "#222222", shrinkA=0, shrinkB=0,
                                joinstyle="miter")
        arrow.set_gid(f"wire:{src[0]}.{src[1]}->{dst[0]}.{dst[1]}")
        ax.add_patch(arrow)
    return fig


def _draw_block(ax, node: _Node, x: float, type_name: str, params: dict, box) -> None:
    patch = box((x, node.y - node.height), BLOCK_W, node.height, boxstyle="round,pad=0,rounding_size=0.06",
                fc="#eef3fb", ec="#2c4f7c", lw=1.1)
    patch.set_gid(f"block:{node.key}")
    ax.add_patch(patch)
    cx, cy = x + BLOCK_W / 2, node.y - node.height / 2
    lines = [(node.key, 9, "bold", "#111111"), (type_name, 7.5, "normal", "#2c4f7c")]
    key = _key_parameter(params)
    if key:
        lines.append((key, 6.5, "normal", "#555555"))
    step = 0.17
    for i, (text, size, weight, colour) in enumerate(lines):
        ax.text(cx, cy + step * ((len(lines) - 1) / 2 - i), text, ha="center", va="center", fontsize=size,
                fontweight=weight, color=colour)
    for side, names, px, ha in (("in", node.inputs, x + 0.04, "left"), ("out", node.outputs, x + BLOCK_W - 0.04, "right")):
        for name in names:
            ax.text(px, node.port_y(name, side), name, ha=ha, va="center", fontsize=5.5, color="#444444")


def _key_parameter(params: dict) -> str:
    """The block's first parameter as the diagram writes it, ``name = value``, shortened to fit."""
    if not params:
        return ""
    name, value = next(iter(params.items()))
    text = f"{name} = {value if isinstance(value, str) else json.dumps(value)}"
    return text if len(text) <= PARAM_CHARS else text[:PARAM_CHARS - 1] + "\u2026"
