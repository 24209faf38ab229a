"""Rendering, read back from Graphviz's own layout (``dot -Tjson``): no label overlaps another
label, a node or an edge; no two nodes overlap; every scheduled step is drawn exactly once, a
message as a numbered disc on the edge from its factor with the arrowhead at its variable.

Drawn: the ISAC planning graph at horizons 1, 3 and 10 (three panels, both styles), the ISAC
inference graph, and a T-maze planning graph declared in ``render_graphs``.
"""

from __future__ import annotations

import json
import math
import shutil

import pytest

from fgraph.render import layout_json, scene
from fgraph.render.outputs import dot_text, run_dot
from fgraph.render.passes import number_passes
from fgraph.render.styles import Edge
from fgraph.schedule import Decide, Message
from tests.fgraph.render_graphs import tmaze, tmaze_passes

pytestmark = pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz 'dot' missing")

isac_graph = pytest.importorskip("fgraph_models.isac.model.graph")
IsacConfig = pytest.importorskip("fgraph_models.isac.model.config").IsacConfig

TOL = 0.5  # points: touching is allowed, overlapping by more is not


def _pt(text: str) -> tuple[float, float]:
    x, y = text.split(",")[-2:]
    return float(x), float(y)


class Drawn:
    """Shapes, texts and straight edges of a ``dot -Tjson`` drawing, in points."""

    def __init__(self, data: dict) -> None:
        self.objects = data["objects"]
        self.by_name = {o["name"]: i for i, o in enumerate(self.objects)}
        self.shapes = []  # (index, kind, cx, cy, half-w, half-h)
        self.texts = []  # (owner index, text, x0, y0, x1, y1)
        for i, o in enumerate(self.objects):
            cx, cy = _pt(o["pos"])
            hw, hh = float(o["width"]) * 36, float(o["height"]) * 36
            kind = "circle" if o["shape"] in ("circle", "doublecircle", "point") else "box"
            if o["shape"] != "plaintext":
                self.shapes.append((i, kind, cx, cy, hw, hh))
            size = 14.0
            for op in o.get("_ldraw_", []):
                if op["op"] == "F":
                    size = float(op["size"])
                elif op["op"] == "T":
                    x, y = op["pt"]
                    w = float(op["width"])
                    x0 = {"l": x, "c": x - w / 2, "r": x - w}[op["align"]]
                    self.texts.append((i, op["text"], x0, y - 0.22 * size, x0 + w, y + 0.75 * size))
        self.edges = []  # (tail index, head index, (x0, y0), (x1, y1), has arrowhead)
        for e in data["edges"]:
            pts = [_pt(p) for p in e["pos"].split() if not p.startswith("e,")]
            end = _pt(e["pos"].split()[0]) if e["pos"].startswith("e,") else pts[-1]
            self.edges.append((e["tail"], e["head"], pts[0], end, "_hdraw_" in e))

    def name(self, i: int) -> str:
        return self.objects[i]["name"]


def _box_overlap(a, b) -> bool:
    return (a[0] < b[2] - TOL and b[0] < a[2] - TOL and a[1] < b[3] - TOL and b[1] < a[3] - TOL)


def _shape_hits_box(shape, box) -> bool:
    _, kind, cx, cy, hw, hh = shape
    if kind == "box":
        return _box_overlap((cx - hw, cy - hh, cx + hw, cy + hh), box)
    nx, ny = min(max(cx, box[0]), box[2]), min(max(cy, box[1]), box[3])
    return math.hypot(nx - cx, ny - cy) < hw - TOL


def _shapes_overlap(a, b) -> bool:
    if a[1] == b[1] == "circle":
        return math.hypot(a[2] - b[2], a[3] - b[3]) < a[4] + b[4] - TOL
    if a[1] == "circle":
        a, b = b, a
    if b[1] == "circle":
        return _shape_hits_box(b, (a[2] - a[4], a[3] - a[5], a[2] + a[4], a[3] + a[5]))
    return _box_overlap((a[2] - a[4], a[3] - a[5], a[2] + a[4], a[3] + a[5]),
                        (b[2] - b[4], b[3] - b[5], b[2] + b[4], b[3] + b[5]))


def _segment_hits_box(p, q, box) -> bool:
    """Liang–Barsky: does the segment p–q pass through the box shrunk by TOL?"""
    x0, y0, x1, y1 = box[0] + TOL, box[1] + TOL, box[2] - TOL, box[3] - TOL
    t0, t1 = 0.0, 1.0
    dx, dy = q[0] - p[0], q[1] - p[1]
    for d, lo, hi, v in ((dx, x0, x1, p[0]), (dy, y0, y1, p[1])):
        if abs(d) < 1e-12:
            if v < lo or v > hi:
                return False
            continue
        a, b = (lo - v) / d, (hi - v) / d
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if t0 > t1:
            return False
    return True


def check_geometry(drawn: Drawn) -> int:
    """Assert the drawing's labels and nodes are clear of each other; returns #texts checked."""
    texts, shapes = drawn.texts, drawn.shapes
    for i, a in enumerate(texts):
        for b in texts[i + 1:]:
            assert not _box_overlap(a[2:], b[2:]), f"labels {a[1]!r} and {b[1]!r} overlap"
        for s in shapes:
            if s[0] != a[0]:
                assert not _shape_hits_box(s, a[2:]), \
                    f"label {a[1]!r} ({drawn.name(a[0])}) covers node {drawn.name(s[0])}"
        for tail, head, p, q, _ in drawn.edges:
            assert not _segment_hits_box(p, q, a[2:]), \
                f"label {a[1]!r} ({drawn.name(a[0])}) lies on the edge " \
                f"{drawn.name(tail)} -- {drawn.name(head)}"
    for i, a in enumerate(shapes):
        for b in shapes[i + 1:]:
            assert not _shapes_overlap(a, b), \
                f"nodes {drawn.name(a[0])} and {drawn.name(b[0])} overlap"
    return len(texts)


def check_steps(drawn: Drawn, graph, passes, schedule=None, panels=True) -> None:
    """Every step once: a message as a disc from its factor to its variable (arrowhead at the
    variable), a decision written inside its variable; nothing else carries a number."""
    numbered = number_passes(graph, schedule, passes)
    out_edges, in_edges = {}, {}
    for tail, head, _, _, arrow in drawn.edges:
        out_edges.setdefault(tail, []).append((head, arrow))
        in_edges.setdefault(head, []).append((tail, arrow))
    seen = set()
    for p, npass in enumerate(numbered):
        pid = f"{p + 1}/" if panels and len(numbered) > 1 else ""
        for n, step in npass.steps:
            assert n not in seen
            seen.add(n)
            texts = [t for t in drawn.texts if t[1] == str(n)
                     and not drawn.name(t[0]).startswith("@legend")]
            assert len(texts) == 1, f"step {n} ({step}) drawn {len(texts)} times"
            owner = drawn.name(texts[0][0])
            if isinstance(step, Decide):
                assert owner == pid + step.variable
                continue
            assert isinstance(step, Message)
            assert owner == f"{pid}#{n}"
            m = drawn.by_name[owner]
            (tail, arrow_in), = in_edges[m]
            (head, arrow_out), = out_edges[m]
            while drawn.name(tail).startswith(f"{pid}#") or "@via@" in drawn.name(tail):
                assert not arrow_in  # earlier discs on the same edge, or bends of a loop edge
                (tail, arrow_in), = in_edges[tail]
            while drawn.name(head).startswith(f"{pid}#"):  # later discs on the same edge
                assert not arrow_out
                (head, arrow_out), = out_edges[head]
            assert drawn.name(tail) == pid + step.factor and not arrow_in
            assert drawn.name(head) == pid + step.variable and arrow_out, step
            # and the arrowhead's tip touches the receiving variable
            tip = next(q for t, h, _, q, a in drawn.edges if h == head and a)
            shape = next(s for s in drawn.shapes if s[0] == head)
            assert math.hypot(tip[0] - shape[2], tip[1] - shape[3]) <= \
                max(shape[4], shape[5]) * 1.5 + 1.0
    markers = [o["name"] for o in drawn.objects if "#" in o["name"]
               and not o["name"].startswith("@legend")]
    assert len(markers) == sum(isinstance(s, Message) for p in numbered for _, s in p.steps)


@pytest.mark.parametrize("style", ["bipartite", "forney"])
@pytest.mark.parametrize("T", [1, 3, 10])
def test_isac_planning_figure_reads(T, style):
    g = isac_graph.planning_graph(IsacConfig(), T)
    sched, passes = isac_graph.planning_schedule(T), isac_graph.planning_passes(T)
    drawn = Drawn(layout_json(g, sched, passes=passes, style=style))
    assert check_geometry(drawn) > len(sched)
    check_steps(drawn, g, passes, sched)
    titles = sorted(t[1] for t in drawn.texts if drawn.name(t[0]).endswith("@title"))
    assert titles == ["(a) backward", "(b) forward for u", "(c) forward for k"]


@pytest.mark.parametrize("style", ["bipartite", "forney"])
def test_isac_planning_in_one_panel_and_inference_read(style):
    g = isac_graph.planning_graph(IsacConfig(), 3)
    sched, passes = isac_graph.planning_schedule(3), isac_graph.planning_passes(3)
    drawn = Drawn(layout_json(g, sched, passes=passes, style=style, panels=False))
    check_geometry(drawn)
    check_steps(drawn, g, passes, sched, panels=False)
    g = isac_graph.inference_graph(IsacConfig())
    sched = isac_graph.inference_schedule()
    drawn = Drawn(layout_json(g, sched, style=style, chain=("s_prev", "s")))
    check_geometry(drawn)
    check_steps(drawn, g, None, sched)


@pytest.mark.parametrize("style", ["bipartite", "forney"])
@pytest.mark.parametrize("T", [3, 10])
def test_tmaze_planning_figure_reads(T, style):
    g, passes = tmaze(T), tmaze_passes(T)
    drawn = Drawn(layout_json(g, passes=passes, style=style))
    check_geometry(drawn)
    check_steps(drawn, g, passes)
    # the decided actions: the number sits inside the decided variable, nowhere between two
    for t in range(T):
        owner = [drawn.name(x[0]) for x in drawn.texts
                 if drawn.name(x[0]).endswith(f"/a{t}") and x[1].isdigit()]
        assert owner == [f"2/a{t}"]


def test_slices_run_left_to_right_with_observations_above_and_controls_below():
    T = 3
    g = isac_graph.planning_graph(IsacConfig(), T)
    drawn = Drawn(layout_json(g, legend=False))
    pos = {o["name"]: _pt(o["pos"]) for o in drawn.objects}
    xs = [pos[f"s{j}"][0] for j in range(T + 1)]
    assert xs == sorted(xs) and len(set(xs)) == T + 1
    assert {pos[f"s{j}"][1] for j in range(T + 1)} == {pos["s0"][1]}  # one row
    for j in range(T):
        assert xs[j] < pos[f"transition{j}"][0] < xs[j + 1]
        assert pos[f"transition{j}"][1] == pos["s0"][1]
        assert pos[f"u{j}"][1] < pos["s0"][1] and pos[f"u{j}"][0] == pos[f"transition{j}"][0]
        j1 = j + 1
        assert pos[f"observation{j1}"][1] > pos["s0"][1]
        assert pos[f"observation{j1}"][0] == pos[f"s{j1}"][0]
        assert pos[f"y{j1}"][1] > pos[f"observation{j1}"][1] < pos[f"k{j1}"][1]
        assert pos[f"prior_y{j1}"][1] > pos[f"y{j1}"][1]
    assert pos["belief"][0] < xs[0] and pos["terminal"][0] > xs[-1]


def _moved(scene, name, dx, dy):
    node = next(n for n in scene.nodes if n.id == name)
    node.x, node.y = node.x + dx, node.y + dy
    return Drawn(json.loads(run_dot(dot_text(scene), "json")))


def test_the_checks_catch_overlaps_and_wrong_directions():
    g = isac_graph.planning_graph(IsacConfig(), 1)
    sched, passes = isac_graph.planning_schedule(1), isac_graph.planning_passes(1)
    sc = scene(g, sched, passes=passes)
    check_geometry(_moved(sc, "1/transition0@label", 0, 0))  # as laid out: clear
    transition = next(n for n in sc.nodes if n.id == "1/transition0")
    label = next(n for n in sc.nodes if n.id == "1/transition0@label")
    with pytest.raises(AssertionError, match="covers node 1/transition0"):  # onto its square
        check_geometry(_moved(sc, "1/transition0@label", 0, transition.y - label.y))
    sc = scene(g)  # no messages: the edge observation1 -- s1 is bare
    s1 = next(n for n in sc.nodes if n.id == "s1")
    obs = next(n for n in sc.nodes if n.id == "observation1")
    label = next(n for n in sc.nodes if n.id == "observation1@label")
    with pytest.raises(AssertionError, match="lies on the edge observation1 -- s1"):
        check_geometry(_moved(sc, "observation1@label", s1.x - label.x,
                              (s1.y + obs.y) / 2 - label.y))
    sc = scene(g, sched, passes=passes)
    sc.edges = [Edge(e.head, e.tail, e.arrow, e.colour, e.dashed) if e.tail == "1/#6" else e
                for e in sc.edges]  # message 6 (prior_u0 -> u0) pointing back at its factor
    drawn = Drawn(json.loads(run_dot(dot_text(sc), "json")))
    with pytest.raises((AssertionError, ValueError)):
        check_steps(drawn, g, passes, sched)


def test_a_loopy_graph_and_separate_components_are_drawn_whole():
    import numpy as np

    from fgraph import (
        DiscreteTransition,
        DiscreteVariable,
        FactorGraph,
        GaussianPrior,
        GaussianVariable,
        flooding_schedule,
    )

    a, b, c = (DiscreteVariable(n, (0, 1)) for n in "abc")
    t = np.log(np.array([[0.9, 0.1], [0.2, 0.8]]))
    g = FactorGraph("loop")
    g.add(DiscreteTransition("ab", b, a, t), DiscreteTransition("bc", c, b, t),
          DiscreteTransition("ca", a, c, t), GaussianPrior("px", GaussianVariable("x", 1),
                                                           [0.0], [[1.0]]))
    sched = flooding_schedule(g, max_iter=3)
    drawn = Drawn(layout_json(g, sched))
    names = {o["name"] for o in drawn.objects}
    assert {"a", "b", "c", "x", "ab", "bc", "ca", "px"} <= names
    loops = 1  # the edge ca -- c closes the cycle: two bends, two more edges
    assert len([e for e in drawn.edges if not drawn.name(e[0]).startswith("@")]) == \
        len(sched) + sum(len(f.edges) for f in g.factors.values()) + 2 * loops
    assert len([o for o in drawn.objects if "@via@" in o["name"]]) == 2 * loops
    check_steps(drawn, g, None, sched)
    check_geometry(drawn)
    check_geometry(Drawn(layout_json(g, sched, style="forney")))
    pos = {o["name"]: _pt(o["pos"]) for o in drawn.objects}
    assert pos["x"][1] < min(pos[v][1] for v in "abc")  # the second component below the first
