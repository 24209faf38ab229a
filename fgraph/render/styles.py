"""What a drawing shows: nodes (with positions and sizes in points) and edges, in two styles.

**bipartite**: variables are circles (Gaussian) or rounded squares (discrete), shaded when an
Evidence factor clamps them, doubled when a schedule decides them (the decision's number is
written inside, in its pass's colour); factors are small black squares with their name beside,
drawn as a white square with crossed corners when the schedule collapses a mixture there.

**forney** (Forney-style, as in RxInfer/ForneyLab): factors are boxes with their name inside,
variables are edges: a variable with two factors is the edge between them (a small junction
point carries its name), one with a single factor a half-edge ending in a dot, one with more
than two factors an equality node "=". Discrete variables' edges are dashed, Evidence boxes
shaded, a collapsing factor's box doubled, a decided variable a diamond carrying its number.

Each scheduled message is a small disc with its number, in its pass's colour, on the edge
from the sending factor, with the arrowhead at the receiving variable (several messages on one
edge sit one after another). Both styles share the layout of :mod:`fgraph.render.layout`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise

from fgraph.factors.evidence import Evidence
from fgraph.graph import FactorGraph
from fgraph.render.layout import Component, place, structure
from fgraph.render.passes import NumberedPass
from fgraph.schedule import Decide, Message

__all__ = ["STYLES", "Edge", "Node", "Scene", "border", "build", "display_name", "marker_node",
           "text_width"]

STYLES = ("bipartite", "forney")
CLAMPED_FILL = "#c8c8c8"
LIGHT = {"#E69F00", "#56B4E9"}
_SUB = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
VAR_FONT, FACTOR_FONT, MARK_FONT, TITLE_FONT = 11.0, 9.0, 8.0, 12.0


@dataclass
class Node:
    """One drawn node; ``x``, ``y``, ``w``, ``h`` in points (y up), ``role`` says what it is:
    "variable", "factor", "marker" (a message), "label", "title", "legend" or "via" (a bend
    of an edge closing a cycle)."""

    id: str
    role: str
    shape: str  # circle, roundbox, square, msquare, box, point, diamond, text
    text: str
    x: float
    y: float
    w: float
    h: float
    fill: str | None = None
    line: str = "black"
    fontcolor: str = "black"
    fontsize: float = VAR_FONT
    double: bool = False
    dashed: bool = False
    note: str | None = None  # a second, coloured line (the decision's number)
    note_colour: str | None = None
    tooltip: str | None = None
    name: str | None = None  # the graph's name for variables and factors
    left: bool = False  # text: starts at the box's left edge (titles, legend) instead of centred


@dataclass
class Edge:
    """A straight edge; ``arrow``: an arrowhead at ``head`` (a message's receiver)."""

    tail: str
    head: str
    arrow: bool = False
    colour: str = "black"
    dashed: bool = False


@dataclass
class Scene:
    """Nodes and edges of a whole drawing (every panel and the legend)."""

    name: str
    nodes: list[Node] = field(default_factory=list)
    edges: list[Edge] = field(default_factory=list)

    def bbox(self) -> tuple[float, float, float, float]:
        xs0 = [n.x - n.w / 2 for n in self.nodes]
        xs1 = [n.x + n.w / 2 for n in self.nodes]
        ys0 = [n.y - n.h / 2 for n in self.nodes]
        ys1 = [n.y + n.h / 2 for n in self.nodes]
        return min(xs0), min(ys0), max(xs1), max(ys1)


def text_width(text: str, size: float) -> float:
    """A generous estimate of a Helvetica line's width in points (graphviz measures less)."""
    return max((len(line) for line in text.split("\n")), default=0) * 0.62 * size


def text_height(text: str, size: float) -> float:
    return (text.count("\n") + 1) * 1.25 * size


def display_name(name: str, subscripts: bool = True) -> str:
    """``name`` with its trailing digits as subscripts (``s12`` → ``s₁₂``) if asked."""
    if not subscripts:
        return name
    stem = name.rstrip("0123456789")
    return stem + name[len(stem):].translate(_SUB) if stem else name


@dataclass
class _Marks:
    """What the schedule puts on the drawing of one panel."""

    messages: dict[tuple[str, str], list[tuple[int, str]]] = field(default_factory=dict)
    decided: dict[str, list[tuple[int, str]]] = field(default_factory=dict)


def _marks(passes: Sequence[NumberedPass]) -> _Marks:
    out = _Marks()
    for p in passes:
        for n, step in p.steps:
            if isinstance(step, Message):
                out.messages.setdefault((step.factor, step.variable), []).append((n, p.colour))
            elif isinstance(step, Decide):
                out.decided.setdefault(step.variable, []).append((n, p.colour))
    return out


def collapsing(graph: FactorGraph, passes: Sequence[NumberedPass]) -> set[str]:
    """Factors where a scheduled message collapses a mixture (a rule declared
    ``collapses=True``, scheduled with ``collapse=True``)."""
    out = set()
    for p in passes:
        for _, step in p.steps:
            if isinstance(step, Message) and step.collapse:
                if graph.factors[step.factor].rule(step.variable).collapses:
                    out.add(step.factor)
    return out


class _Style:
    """Sizes and labels of one style, shared by the layout (extents) and the drawing."""

    def __init__(self, graph: FactorGraph, style: str, decided: set[str], collapse: set[str],
                 comps: list[Component], subscripts: bool) -> None:
        self.g, self.style, self.decided, self.collapse = graph, style, decided, collapse
        self.subscripts = subscripts
        self.comps = comps
        self.comp = {n: c for c in comps for n in c.side}
        self.clamped = graph.clamped

    def show(self, name: str) -> str:
        return display_name(name, self.subscripts)

    def degree(self, v: str) -> int:
        return len(self.g.neighbors(v))

    def size(self, name: str) -> tuple[float, float]:
        if name in self.g.variables:
            if self.style == "bipartite":
                d = max(34.0, text_width(self.show(name), VAR_FONT) + 10)
                if name in self.decided:
                    d = max(d, 40.0)
                return d, d
            if name in self.decided:
                return 30.0, 30.0
            return (18.0, 18.0) if self.degree(name) > 2 else \
                (1.0, 1.0) if self.degree(name) == 2 else (5.0, 5.0)
        if self.style == "bipartite":
            return (14.0, 14.0) if name in self.collapse else (10.0, 10.0)
        return text_width(self.show(name), FACTOR_FONT) + 12, 20.0

    def label(self, name: str) -> tuple[str, float, float, float, float] | None:
        """(text, dx, dy, w, h) of the name written beside the node, or None if inside."""
        bip = self.style == "bipartite"
        if (name in self.g.variables) == bip:
            return None  # bipartite variables and Forney factors carry their name inside
        text = self.show(name)
        font = FACTOR_FONT if bip else VAR_FONT - 1
        w, h = text_width(text, font), text_height(text, font)
        nw, nh = self.size(name)
        comp = self.comp[name]
        if comp.side[name] != "chain":
            pad = 8 if name in self.decided and not bip else 4  # a diamond's corner
            return text, nw / 2 + pad + w / 2, 0.0, w, h
        sides = comp.branch_sides(name)
        if any(name in edge for edge in comp.loops):
            sides = sides | {"above"}  # a loop edge leaves upwards
        if bip:
            first, second = "above", "below"
        else:
            first, second = "below", "above"
        where = first if first not in sides else second if second not in sides else None
        if where is None:
            return text, nw / 2 + 4 + w / 2, nh / 2 + 4 + h / 2, w, h
        dy = nh / 2 + 4 + h / 2
        return text, 0.0, dy if where == "above" else -dy, w, h

    def extents(self, name: str) -> tuple[float, float]:
        w, _ = self.size(name)
        left, right = w / 2 + 2, w / 2 + 2
        lab = self.label(name)
        if lab is not None:
            _, dx, _, lw, _ = lab
            left, right = max(left, lw / 2 - dx + 2), max(right, dx + lw / 2 + 2)
        return left, right


def _variable_node(st: _Style, v: str, pid: str, x: float, y: float,
                   decided: list[tuple[int, str]] | None) -> Node:
    var = st.g.variables[v]
    w, h = st.size(v)
    tip = f"{var.kind} variable {v}, dim {var.dim}" if var.kind == "gaussian" else \
        f"discrete variable {v}, {var.dim} values"
    note = " ".join(str(n) for n, _ in decided) if decided else None
    colour = decided[0][1] if decided else None
    fill = CLAMPED_FILL if v in st.clamped else "white"
    if st.style == "bipartite":
        shape = "circle" if var.kind == "gaussian" else "roundbox"
        return Node(pid + v, "variable", shape, st.show(v), x, y, w, h, fill=fill,
                    double=v in st.decided, note=note, note_colour=colour, tooltip=tip, name=v)
    if v in st.decided:
        text = ("=" if st.degree(v) > 2 else "")
        return Node(pid + v, "variable", "diamond", text, x, y, w, h, fill="white",
                    double=True, note=note, note_colour=colour, tooltip=tip, name=v)
    if st.degree(v) > 2:
        return Node(pid + v, "variable", "box", "=", x, y, w, h, fill="white", tooltip=tip,
                    name=v)
    return Node(pid + v, "variable", "point", "", x, y, w, h, fill="black", tooltip=tip,
                name=v)  # a half-edge's end dot, or (1 pt) the junction of a two-factor edge


def _factor_node(st: _Style, f: str, pid: str, x: float, y: float) -> Node:
    fac = st.g.factors[f]
    w, h = st.size(f)
    tip = f"{fac.family} {f}" + (" (collapses a mixture)" if f in st.collapse else "")
    if st.style == "bipartite":
        if f in st.collapse:
            return Node(pid + f, "factor", "msquare", "", x, y, w, h, fill="white",
                        tooltip=tip, name=f)
        return Node(pid + f, "factor", "square", "", x, y, w, h, fill="black", tooltip=tip,
                    name=f)
    fill = CLAMPED_FILL if isinstance(fac, Evidence) else "white"
    return Node(pid + f, "factor", "box", st.show(f), x, y, w, h, fill=fill,
                fontsize=FACTOR_FONT, double=f in st.collapse, tooltip=tip, name=f)


def border(node: Node, ux: float, uy: float) -> float:
    """Distance from a node's centre to its border along the unit direction (ux, uy)."""
    if node.shape in ("circle", "point", "diamond"):
        r = node.w / 2
        return r * (1.0 if node.shape != "diamond" else 1 / (abs(ux) + abs(uy)))
    tx = node.w / 2 / abs(ux) if abs(ux) > 1e-9 else math.inf
    ty = node.h / 2 / abs(uy) if abs(uy) > 1e-9 else math.inf
    return min(tx, ty)


def marker_node(pid: str, n: int, colour: str, x: float, y: float) -> Node:
    d = max(16.0, text_width(str(n), MARK_FONT) + 7)
    return Node(f"{pid}#{n}", "marker", "circle", str(n), x, y, d, d, fill=colour,
                line=colour, fontcolor="black" if colour in LIGHT else "white",
                fontsize=MARK_FONT, tooltip=f"message {n}")


def _panel(scene: Scene, st: _Style, pos: dict[str, tuple[float, float]], pid: str, dy: float,
           passes: Sequence[NumberedPass]) -> None:
    marks = _marks(passes)
    nodes: dict[str, Node] = {}
    for v in st.g.variables:
        x, y = pos[v]
        nodes[v] = _variable_node(st, v, pid, x, y + dy, marks.decided.get(v))
    for f in st.g.factors:
        x, y = pos[f]
        nodes[f] = _factor_node(st, f, pid, x, y + dy)
    scene.nodes += [nodes[v] for v in st.g.variables] + [nodes[f] for f in st.g.factors]
    for name, node in nodes.items():
        lab = st.label(name)
        if lab is not None:
            text, lx, ly, w, h = lab
            font = FACTOR_FONT if st.style == "bipartite" else VAR_FONT - 1
            scene.nodes.append(Node(f"{node.id}@label", "label", "text", text, node.x + lx,
                                    node.y + ly, w, h, fontsize=font, name=name))
    loops = {edge: comp.loop_y[i] for comp in st.comps for i, edge in enumerate(comp.loops)}
    for f, fac in st.g.factors.items():
        for v in fac.edges:
            dashed = st.style == "forney" and st.g.variables[v].kind == "discrete"
            steps = sorted(marks.messages.get((f, v), []))
            a, b = nodes[f], nodes[v]
            route = [a]
            if (f, v) in loops:  # closes a cycle: up, across above the component, down
                for end, x in (("a", a.x), ("b", b.x)):
                    via = Node(f"{pid}{f}@via@{v}@{end}", "via", "point", "", x,
                               loops[(f, v)] + dy, 0.5, 0.5, fill="black")
                    scene.nodes.append(via)
                    route.append(via)
            last = route[-1]
            dx, dy_ = b.x - last.x, b.y - last.y
            length = math.hypot(dx, dy_)
            ux, uy = dx / length, dy_ / length
            start, end = border(last, ux, uy), length - border(b, ux, uy) - 6  # the arrowhead
            for i, (n, colour) in enumerate(steps):
                t = start + (i + 1) * (end - start) / (len(steps) + 1)
                m = marker_node(pid, n, colour, last.x + ux * t, last.y + uy * t)
                scene.nodes.append(m)
                route.append(m)
            route.append(b)
            for i, (t_node, h_node) in enumerate(pairwise(route)):
                arrow = bool(steps) and i == len(route) - 2
                scene.edges.append(Edge(t_node.id, h_node.id, arrow=arrow,
                                        colour=steps[-1][1] if arrow else "black",
                                        dashed=dashed))


def _legend(scene: Scene, st: _Style, passes: Sequence[NumberedPass], x0: float, y: float,
            width: float) -> None:
    g, items = st.g, []
    kinds = {v.kind for v in g.variables.values()}
    bip = st.style == "bipartite"
    if bip:
        if "gaussian" in kinds:
            items.append((Node("", "legend", "circle", "", 0, 0, 18, 18, fill="white"),
                          "Gaussian variable"))
        if "discrete" in kinds:
            items.append((Node("", "legend", "roundbox", "", 0, 0, 18, 18, fill="white"),
                          "discrete variable"))
        if st.clamped:
            items.append((Node("", "legend", "circle", "", 0, 0, 18, 18, fill=CLAMPED_FILL),
                          "observed (clamped)"))
        if st.decided:
            items.append((Node("", "legend", "circle", "", 0, 0, 18, 18, fill="white",
                               double=True), "decided (number: the decision)"))
        items.append((Node("", "legend", "square", "", 0, 0, 10, 10, fill="black"), "factor"))
        if st.collapse:
            items.append((Node("", "legend", "msquare", "", 0, 0, 14, 14, fill="white"),
                          "factor collapsing a mixture (moment matching)"))
    else:
        items.append((Node("", "legend", "box", "f", 0, 0, 20, 18, fill="white",
                           fontsize=FACTOR_FONT), "factor"))
        if any(st.degree(v) > 2 for v in g.variables):
            items.append((Node("", "legend", "box", "=", 0, 0, 18, 18, fill="white"),
                          "equality node (variable on 3+ factors)"))
        if "discrete" in kinds:
            items.append((None, "discrete variable (dashed edge)"))
        if st.clamped:
            items.append((Node("", "legend", "box", "", 0, 0, 20, 18, fill=CLAMPED_FILL),
                          "evidence (observed variable)"))
        if st.decided:
            items.append((Node("", "legend", "diamond", "", 0, 0, 22, 22, fill="white",
                               double=True), "decided variable (number: the decision)"))
        if st.collapse:
            items.append((Node("", "legend", "box", "f", 0, 0, 20, 18, fill="white",
                               fontsize=FACTOR_FONT, double=True),
                          "factor collapsing a mixture (moment matching)"))
    for p in passes:
        if p.steps:
            first = p.steps[0][0]
            items.append((marker_node("", first, p.colour, 0, 0),
                          f"message of '{p.name}', factor → variable"))
    x, i = x0, 0
    for sample, text in items:
        tw, th = text_width(text, FACTOR_FONT), text_height(text, FACTOR_FONT)
        sw = sample.w if sample is not None else 24.0
        if x > x0 and x + sw + 10 + tw > x0 + width:
            x, y = x0, y - 28
        if sample is not None:
            sample.id, sample.x, sample.y = f"@legend{i}", x + sw / 2, y
            scene.nodes.append(sample)
        else:  # a dashed stretch of edge
            ends = [Node(f"@legend{i}{e}", "legend", "point", "", x + dx, y, 1.0, 1.0,
                         fill="black") for e, dx in (("a", 0.0), ("b", sw))]
            scene.nodes += ends
            scene.edges.append(Edge(ends[0].id, ends[1].id, dashed=True))
        scene.nodes.append(Node(f"@legend{i}@label", "legend", "text", text,
                                x + sw + 10 + tw / 2, y, tw, th, fontsize=FACTOR_FONT, left=True))
        x += sw + 10 + tw + 22
        i += 1


def build(
    graph: FactorGraph,
    passes: Sequence[NumberedPass],
    style: str = "bipartite",
    panels: bool = True,
    legend: bool = True,
    chain: Sequence[str] | None = None,
    subscripts: bool = True,
) -> Scene:
    """The drawing of ``graph``: one panel, or one per pass when ``panels`` and there are
    several passes; a legend of what is drawn below them."""
    if style not in STYLES:
        raise ValueError(f"render: unknown style {style!r}; use one of {STYLES}")
    if not graph.factors:
        raise ValueError(f"render: graph '{graph.name}' has no factors to draw")
    comps = structure(graph, chain)
    decided = {s.variable for p in passes for _, s in p.steps if isinstance(s, Decide)}
    st = _Style(graph, style, decided, collapsing(graph, passes), comps, subscripts)
    pos, spans = place(comps, st.extents)
    scene = Scene(graph.name)
    groups = [[p] for p in passes] if panels and len(passes) > 1 else [list(passes)]
    height = spans[0][0] - spans[-1][1] + 110
    x0 = min(pos[n][0] - st.extents(n)[0] for n in pos)
    x1 = max(pos[n][0] + st.extents(n)[1] for n in pos)
    for i, group in enumerate(groups):
        pid = f"{i + 1}/" if len(groups) > 1 else ""
        dy = -i * (height + 30)
        if len(groups) > 1:
            title = f"({chr(ord('a') + i)}) {group[0].name}"
            w, h = text_width(title, TITLE_FONT), text_height(title, TITLE_FONT)
            scene.nodes.append(Node(f"{pid}@title", "title", "text", title, x0 + w / 2,
                                    dy + spans[0][0] + 60, w, h, fontsize=TITLE_FONT,
                                    left=True))
        _panel(scene, st, pos, pid, dy, group)
    if legend:
        bottom = min(n.y - n.h / 2 for n in scene.nodes)
        _legend(scene, st, passes, x0, bottom - 40, max(x1 - x0, 400.0))
    ids = [n.id for n in scene.nodes]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})[:3]
        raise ValueError(f"render: graph '{graph.name}': names collide with the drawing's own "
                         f"node ids {dup}; rename them")
    return scene
