"""Where each variable and factor goes: a chain on one row, branches above and below it.

The **chain** is the row that time runs along: for an unrolled graph the variables its
slices carried (:attr:`fgraph.FactorGraph.slice_carries`), joined through the factors between
them, in slice order (so slices read as columns, left to right); a caller may name the chain's
variables instead; otherwise the longest path of the graph. A one-edge factor declared before
or after the slices (an initial belief, a terminal one) at either end of the chain extends it.

Everything else hangs off a chain node as a **branch** grown away from the chain, one row per
step: *above* when the branch is an effect of the chain node (the chain variable is an input
of the branch's first factor, or the branch's first variable is the output of a chain factor:
observations), *below* when it is a cause (priors, evidence, controls into a chain factor).
A factor's first edge is its output (``p(first | rest)``), as every fgraph family declares it.

Branches are packed so that no two nodes' horizontal extents (each node's own drawing and the
label beside it, given by the caller) overlap in the same column band, and chain neighbours are
spaced so that their branches never meet. Graphs with cycles are laid out on a spanning tree;
each remaining edge runs up from its factor, across above the component and down into its
variable (its vertical legs may cross branches above those two); components are stacked.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import pairwise

import networkx as nx

from fgraph.graph import FactorGraph

__all__ = ["LOOP_CLEAR", "LOOP_GAP", "Component", "place", "structure"]

LOOP_CLEAR, LOOP_GAP = 48.0, 26.0  # an edge closing a cycle runs above the component


@dataclass
class Component:
    """One connected component: its chain, and every other node's parent, side and children."""

    chain: list[str]
    parent: dict[str, str] = field(default_factory=dict)
    side: dict[str, str] = field(default_factory=dict)  # "chain", "above" or "below"
    kids: dict[str, list[str]] = field(default_factory=dict)
    loops: list[tuple[str, str]] = field(default_factory=list)  # (factor, variable) off the tree
    loop_y: list[float] = field(default_factory=list)  # the height each loop edge runs at

    def branch_sides(self, node: str) -> set[str]:
        """The sides on which branches hang off chain node ``node``."""
        return {self.side[k] for k in self.kids.get(node, [])}


def _path(tree: nx.Graph, a: str, b: str) -> list[str]:
    return nx.shortest_path(tree, a, b)


def _farthest(tree: nx.Graph, start: str, order: dict[str, int]) -> str:
    dist = nx.single_source_shortest_path_length(tree, start)
    best = max(dist.values())
    return min((n for n, d in dist.items() if d == best), key=order.__getitem__)


def _chain(graph: FactorGraph, tree: nx.Graph, nodes: set[str], order: dict[str, int],
           hint: Sequence[str] | None) -> list[str]:
    if hint is not None:
        carried = [v for v in hint if v in nodes]
    else:
        carried = []
        if graph.slice_carries:
            carried = list(graph.slice_carries[0][0][:1])
            for _, out in graph.slice_carries:
                carried += list(out[:1])
        carried = [v for v in carried if v in nodes]
    carried = [v for i, v in enumerate(carried) if i == 0 or v != carried[i - 1]]
    if len(carried) >= 2:
        path = [carried[0]]
        for a, b in pairwise(carried):
            path += _path(tree, a, b)[1:]
        in_slices = graph.slice_of
        for end in (0, -1):  # a one-edge factor declared outside the slices extends the chain
            ends = [f for f in graph.neighbors(path[end]) if f in nodes and f not in path
                    and len(graph.factors[f].edges) == 1 and tree.has_edge(f, path[end])
                    and f not in in_slices]
            if ends:
                path = [ends[0], *path] if end == 0 else [*path, ends[0]]
        return path
    start = min(nodes, key=order.__getitem__)
    a = _farthest(tree, start, order)
    b = _farthest(tree, a, order)
    path = _path(tree, a, b)
    return path if order[path[0]] <= order[path[-1]] else path[::-1]


def _side(graph: FactorGraph, anchor: str, root: str) -> str:
    if anchor in graph.variables:  # root is a factor on the chain variable
        return "below" if graph.factors[root].edges[0] == anchor else "above"
    return "above" if graph.factors[anchor].edges[0] == root else "below"


def structure(graph: FactorGraph, chain: Sequence[str] | None = None) -> list[Component]:
    """The chain and branches of every connected component, in declaration order."""
    if chain is not None:
        for v in chain:
            graph.variable(v)
    G = graph.to_networkx()
    order = {n: i for i, n in enumerate([*graph.variables, *graph.factors])}
    comps = sorted((sorted(c, key=order.__getitem__) for c in nx.connected_components(G)),
                   key=lambda c: order[c[0]])
    out = []
    for members in comps:
        nodes = set(members)
        sub = G.subgraph(members)
        tree = sub if nx.is_tree(sub) else nx.bfs_tree(sub, members[0]).to_undirected()
        path = _chain(graph, tree, nodes, order, chain)
        comp = Component(chain=path)
        comp.loops = [(f, v) for f in members if f in graph.factors
                      for v in graph.factors[f].edges if not tree.has_edge(f, v)]
        on_chain = set(path)
        for n in path:
            comp.side[n] = "chain"
        for anchor in path:
            roots = sorted((r for r in tree[anchor] if r not in on_chain), key=order.__getitem__)
            comp.kids[anchor] = roots
            stack = [(r, anchor, _side(graph, anchor, r)) for r in reversed(roots)]
            while stack:
                node, parent, side = stack.pop()
                comp.parent[node], comp.side[node] = parent, side
                kids = sorted((k for k in tree[node] if k != parent), key=order.__getitem__)
                if node in graph.factors:  # a factor's kids in its edges' order (output first)
                    edges = graph.factors[node].edges
                    kids.sort(key=lambda k: edges.index(k))
                comp.kids[node] = kids
                stack += [(k, node, side) for k in reversed(kids)]
        out.append(comp)
    return out


def _subtree(comp: Component, node: str, extents: Callable[[str], tuple[float, float]],
             gap: float) -> tuple[dict[str, tuple[float, int]], float, float]:
    """Offsets ``{name: (dx, depth)}`` of ``node``'s subtree (node at 0) and its extents."""
    left, right = extents(node)
    kids = comp.kids.get(node, [])
    if not kids:
        return {node: (0.0, 0)}, left, right
    placed, cursor, first = [], 0.0, True
    for kid in kids:
        offs, kl, kr = _subtree(comp, kid, extents, gap)
        shift = 0.0 if first else cursor + gap + kl
        first = False
        placed.append((shift, offs))
        cursor = shift + kr
    centre = (placed[0][0] + placed[-1][0]) / 2
    out = {node: (0.0, 0)}
    lo, hi = -left, right
    for shift, offs in placed:
        for name, (dx, depth) in offs.items():
            x = shift - centre + dx
            out[name] = (x, depth + 1)
            lo, hi = min(lo, x - extents(name)[0]), max(hi, x + extents(name)[1])
    return out, -lo, hi


def place(
    components: list[Component],
    extents: Callable[[str], tuple[float, float]],
    row: float = 80.0,
    gap: float = 14.0,
    min_step: float = 96.0,
) -> tuple[dict[str, tuple[float, float]], list[tuple[float, float]]]:
    """Centres of every node (points, y up) and each component's (top, bottom) rows' extent."""
    pos: dict[str, tuple[float, float]] = {}
    spans: list[tuple[float, float]] = []
    y0 = 0.0
    for comp in components:
        sides = []
        local: dict[str, tuple[float, int, str]] = {}
        for anchor in comp.chain:
            own = extents(anchor)
            ext = {"above": list(own), "below": list(own)}
            for side in ("above", "below"):
                kids = [k for k in comp.kids.get(anchor, []) if comp.side[k] == side]
                if not kids:
                    continue
                view = Component(comp.chain, comp.parent, comp.side,
                                 {**comp.kids, anchor: kids})
                offs, lo, hi = _subtree(view, anchor, extents, gap)
                ext[side] = [max(lo, own[0]), max(hi, own[1])]
                for name, (dx, depth) in offs.items():
                    if name != anchor:
                        local[name] = (dx, depth, side)
            sides.append((anchor, own, ext))
        xs, x = [], 0.0
        for i, (_, own, ext) in enumerate(sides):
            if i:
                _, pown, pext = sides[i - 1]
                x += max(min_step, pown[1] + own[0] + gap,
                         pext["above"][1] + ext["above"][0] + gap,
                         pext["below"][1] + ext["below"][0] + gap)
            xs.append(x)
        up = max((d for _, d, s in local.values() if s == "above"), default=0)
        down = max((d for _, d, s in local.values() if s == "below"), default=0)
        top = y0
        loops = len(comp.loops)
        ychain = top - up * row - (LOOP_CLEAR + (loops - 1) * LOOP_GAP if loops else 0.0)
        comp.loop_y = [ychain + up * row + LOOP_CLEAR + i * LOOP_GAP for i in range(loops)]
        for anchor, xa in zip(comp.chain, xs, strict=True):
            pos[anchor] = (xa, ychain)
        for name, (dx, depth, side) in local.items():
            anchor = name
            while comp.side[anchor] != "chain":
                anchor = comp.parent[anchor]
            xa = pos[anchor][0]
            pos[name] = (xa + dx, ychain + (depth if side == "above" else -depth) * row)
        bottom = ychain - down * row
        spans.append((top, bottom))
        y0 = bottom - row
    return pos, spans
