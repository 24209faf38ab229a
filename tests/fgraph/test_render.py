"""Rendering: exact DOT text for a small graph in both styles, the marks each kind gets, the
passes' numbering, TikZ, the files, Jupyter's SVG and the missing-``dot`` error.

The geometric tests (Graphviz's laid-out coordinates) are in ``test_render_layout.py``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from fgraph import (
    Decide,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    tree_schedule,
)
from fgraph.render import GraphvizNotFound, render, repr_svg, scene, to_dot, to_tikz
from fgraph.render.passes import number_passes
from fgraph.render.styles import display_name
from tests.fgraph.render_graphs import tiny, tmaze, tmaze_passes

needs_dot = pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz 'dot' missing")

SCHEDULE = Schedule((Message("prior", "x"), Message("obs", "x"), Decide("x"),
                     Message("obs", "y")))

HEAD = """\
graph "tiny" {
  graph [bgcolor="white", inputscale="72", layout="neato", notranslate="true", \
outputorder="edgesfirst", pad="0.2", splines="line"];
  node [fontname="Helvetica", fontsize="11"];
  edge [arrowsize="0.6"];
"""
EDGES = """\
  "#1" [color="#0072B2", fillcolor="#0072B2", fixedsize="true", fontcolor="white", \
fontsize="8", height="0.2222", label="1", pos="{m1},0.0!", shape="circle", style="filled", \
tooltip="message 1", width="0.2222"];
  "#4" [color="#0072B2", fillcolor="#0072B2", fixedsize="true", fontcolor="white", \
fontsize="8", height="0.2222", label="4", pos="{m4},0.0!", shape="circle", style="filled", \
tooltip="message 4", width="0.2222"];
  "#2" [color="#0072B2", fillcolor="#0072B2", fixedsize="true", fontcolor="white", \
fontsize="8", height="0.2222", label="2", pos="{m2},0.0!", shape="circle", style="filled", \
tooltip="message 2", width="0.2222"];
  "prior" -- "#1";
  "#1" -- "x" [color="#0072B2", dir="forward"];
  "obs" -- "#4";
  "#4" -- "y" [color="#0072B2", dir="forward"];
  "obs" -- "#2";
  "#2" -- "x" [color="#0072B2", dir="forward"];
  "y=" -- "y";
}
"""



def _edges(m1: str, m4: str, m2: str) -> str:
    return EDGES.replace("{m1}", m1).replace("{m4}", m4).replace("{m2}", m2)


BIPARTITE = HEAD + """\
  "x" [fillcolor="white", fixedsize="true", height="0.5556", label=<x<BR/><FONT \
POINT-SIZE="8" COLOR="#0072B2"><B>3</B></FONT>>, peripheries="2", pos="96.0,0.0!", \
shape="circle", style="filled", tooltip="gaussian variable x, dim 1", width="0.5556"];
  "y" [fillcolor="#c8c8c8", fixedsize="true", height="0.4722", label="y", pos="288.0,0.0!", \
shape="circle", style="filled", tooltip="gaussian variable y, dim 1", width="0.4722"];
  "prior" [fillcolor="black", fixedsize="true", height="0.1389", label="", pos="0.0,0.0!", \
shape="square", style="filled", tooltip="GaussianPrior prior", width="0.1389"];
  "obs" [fillcolor="black", fixedsize="true", height="0.1389", label="", pos="192.0,0.0!", \
shape="square", style="filled", tooltip="LinearGaussian obs", width="0.1389"];
  "y=" [fillcolor="black", fixedsize="true", height="0.1389", label="", pos="384.0,0.0!", \
shape="square", style="filled", tooltip="Evidence y=", width="0.1389"];
  "prior@label" [fixedsize="false", fontsize="9", height="0", label="prior", margin="0", \
pos="0.0,14.6!", shape="plaintext", width="0"];
  "obs@label" [fixedsize="false", fontsize="9", height="0", label="obs", margin="0", \
pos="192.0,14.6!", shape="plaintext", width="0"];
  "y=@label" [fixedsize="false", fontsize="9", height="0", label="y=", margin="0", \
pos="384.0,14.6!", shape="plaintext", width="0"];
""" + _edges("37.5", "231.0", "154.5")

FORNEY = HEAD + """\
  "x" [fillcolor="white", fixedsize="true", height="0.4167", label=<<FONT POINT-SIZE="8" \
COLOR="#0072B2"><B>3</B></FONT>>, peripheries="2", pos="96.0,0.0!", shape="diamond", \
style="filled", tooltip="gaussian variable x, dim 1", width="0.4167"];
  "y" [fillcolor="black", fixedsize="true", height="0.0139", label="", pos="288.0,0.0!", \
shape="point", style="filled", tooltip="gaussian variable y, dim 1", width="0.0139"];
  "prior" [fillcolor="white", fixedsize="true", fontsize="9", height="0.2778", label="prior", \
pos="0.0,0.0!", shape="box", style="filled", tooltip="GaussianPrior prior", width="0.5542"];
  "obs" [fillcolor="white", fixedsize="true", fontsize="9", height="0.2778", label="obs", \
pos="192.0,0.0!", shape="box", style="filled", tooltip="LinearGaussian obs", width="0.3992"];
  "y=" [fillcolor="#c8c8c8", fixedsize="true", fontsize="9", height="0.2778", label="y=", \
pos="384.0,0.0!", shape="box", style="filled", tooltip="Evidence y=", width="0.3217"];
  "x@label" [fixedsize="false", fontsize="10", height="0", label="x", margin="0", \
pos="96.0,-25.2!", shape="plaintext", width="0"];
  "y@label" [fixedsize="false", fontsize="10", height="0", label="y", margin="0", \
pos="288.0,-10.8!", shape="plaintext", width="0"];
""" + _edges("47.5", "243.9", "147.3")


def test_exact_dot_text_bipartite():
    assert to_dot(tiny(), SCHEDULE, legend=False) == BIPARTITE
    assert to_dot(tiny(), SCHEDULE, legend=False) == to_dot(tiny(), SCHEDULE, legend=False)


def test_exact_dot_text_forney():
    assert to_dot(tiny(), SCHEDULE, legend=False, style="forney") == FORNEY


def test_without_a_schedule_edges_are_bare_factor_variable_lines():
    dot = to_dot(tiny(), legend=False)
    assert '  "prior" -- "x";\n  "obs" -- "y";\n  "obs" -- "x";\n  "y=" -- "y";\n}' in dot
    assert "message" not in dot and "peripheries" not in dot  # no discs, nothing decided


def test_kinds_are_marked_and_the_legend_explains_only_what_is_drawn():
    g, passes = tmaze(2), tmaze_passes(2)
    sc = scene(g, passes=passes)
    node = {n.id: n for n in sc.nodes}
    assert node["1/o0"].fill == "#c8c8c8" and node["1/o1"].fill == "white"  # observed
    assert node["1/s0"].shape == "roundbox"  # discrete
    assert node["2/a0"].double and node["2/a0"].note == "13"  # decided, its number inside
    assert node["1/a0"].double and node["1/a0"].note is None  # decided later, not here
    legend = [n.text for n in sc.nodes if n.id.startswith("@legend") and n.shape == "text"]
    assert legend == ["discrete variable", "observed (clamped)",
                      "decided (number: the decision)", "factor",
                      "message of 'backward', factor → variable",
                      "message of 'forward', factor → variable"]
    gauss = scene(tiny(), SCHEDULE)
    legend = [n.text for n in gauss.nodes if n.id.startswith("@legend") and n.shape == "text"]
    assert legend[0] == "Gaussian variable"
    assert {n.shape for n in gauss.nodes if n.id in ("x", "y")} == {"circle"}
    assert not [n for n in scene(tiny(), legend=False).nodes if n.id.startswith("@legend")]


def test_mixture_collapse_is_marked_on_the_collapsing_factor_only():
    pytest.importorskip("fgraph_models.isac.model.graph")
    from fgraph_models.isac.model.config import IsacConfig
    from fgraph_models.isac.model.graph import planning_graph

    g = planning_graph(IsacConfig(), 1)
    collapsed = Schedule((Message("prior_y1", "y1"), Message("prior_k1", "k1"),
                          Message("observation1", "s1", collapse=True)))
    kept = Schedule((Message("prior_y1", "y1"), Message("prior_k1", "k1"),
                     Message("observation1", "s1", collapse=False)))
    for style, shape in (("bipartite", "msquare"), ("forney", "box")):
        obs = {n.id: n for n in scene(g, collapsed, style=style).nodes}["observation1"]
        assert obs.shape == shape and (style == "bipartite" or obs.double)
        assert "collapses a mixture" in obs.tooltip
        obs = {n.id: n for n in scene(g, kept, style=style).nodes}["observation1"]
        assert not obs.double and obs.shape != "msquare"
        # a LinearGaussian message has no mixture to collapse, whatever its flag says
        tr = {n.id: n for n in scene(g, Schedule((Message("transition0", "s1"),)),
                                     style=style).nodes}["transition0"]
        assert tr.shape != "msquare" and not tr.double


def test_forney_nodes_follow_the_variables_degree():
    pytest.importorskip("fgraph_models.isac.model.graph")
    from fgraph_models.isac.model.config import IsacConfig
    from fgraph_models.isac.model.graph import planning_graph

    g = planning_graph(IsacConfig(), 2)
    node = {n.id: n for n in scene(g, style="forney").nodes}
    assert node["s1"].shape == "box" and node["s1"].text == "="  # 3 factors: equality node
    assert node["y1"].shape == "point" and node["y1"].w == 1.0  # 2 factors: the edge itself
    assert node["s1@label"].text == "s₁" and node["transition0"].text == "transition₀"
    single = FactorGraph("single")
    x = GaussianVariable("x", 1)
    single.add(GaussianPrior("p", x, [0.0], [[1.0]]))
    assert {n.id: n for n in scene(single, style="forney").nodes}["x"].w == 5.0  # half-edge


def test_passes_are_numbered_continuously_and_must_split_the_schedule():
    g = tiny()
    a = Schedule((Message("prior", "x"), Message("obs", "x")))
    b = Schedule((Decide("x"), Message("obs", "y")))
    numbered = number_passes(g, None, [("a", a), ("b", b)])
    assert [n for p in numbered for n, _ in p.steps] == [1, 2, 3, 4]
    assert [p.colour for p in numbered] == ["#0072B2", "#D55E00"]
    assert number_passes(g, None, {"a": a, "b": b}) == numbered
    # with the schedule: numbers follow the schedule, passes interleave
    full = Schedule((Message("prior", "x"), Decide("x"), Message("obs", "x"),
                     Message("obs", "y")))
    numbered = number_passes(g, full, [("a", a), ("b", b)])
    assert [[n for n, _ in p.steps] for p in numbered] == [[1, 3], [2, 4]]
    with pytest.raises(ValueError, match=r"schedule steps 4 \(obs -> y\) belong to no pass"):
        number_passes(g, full, [("a", a), ("b", Schedule((Decide("x"),)))])
    with pytest.raises(ValueError, match=r"pass 'b' step 0 \(decide x\) is not in the schedule"):
        number_passes(g, Schedule(a.steps), [("a", a), ("b", b)])
    with pytest.raises(ValueError, match=r"pass 'a' step 1 \(obs -> z\).*no edge to variable"):
        number_passes(g, None, [("a", Schedule((Message("prior", "x"), Message("obs", "z"))))])
    with pytest.raises(ValueError, match=r"pass 'schedule' step 0 \(nope -> x\).*no factor"):
        to_dot(g, Schedule((Message("nope", "x"),)))
    with pytest.raises(ValueError, match="used twice"):
        number_passes(g, None, [("a", a), ("a", b)])
    with pytest.raises(ValueError, match=r"passes\[0\] must be a \(name, Schedule\) pair"):
        number_passes(g, None, [a])


def test_one_panel_per_pass_or_all_in_one():
    g, passes = tmaze(2), tmaze_passes(2)
    ids = [n.id for n in scene(g, passes=passes).nodes]
    assert "1/@title" in ids and "2/@title" in ids and "1/s0" in ids and "2/s0" in ids
    one = [n for n in scene(g, passes=passes, panels=False).nodes]
    assert "s0" in [n.id for n in one] and not [n for n in one if n.role == "title"]
    assert {n.fill for n in one if n.role == "marker"} == {"#0072B2", "#D55E00"}


def test_bad_options_are_refused_before_drawing(tmp_path):
    with pytest.raises(ValueError, match="unknown style 'ffg'"):
        to_dot(tiny(), style="ffg")
    with pytest.raises(ValueError, match=r"render: unknown format 'gif'"):
        render(tiny(), tmp_path / "x.gif")
    with pytest.raises(ValueError, match="no variable 'nope'"):
        to_dot(tiny(), chain=["nope"])
    with pytest.raises(ValueError, match="expected a FactorGraph"):
        to_dot("tiny")
    clash = FactorGraph("clash")
    clash.add(GaussianPrior("x@label", GaussianVariable("x", 1), [0.0], [[1.0]]),
              GaussianPrior("p", GaussianVariable("y", 1), [0.0], [[1.0]]))
    with pytest.raises(ValueError, match=r"collide with the drawing's own node ids \['x@label'\]"):
        to_dot(clash, style="forney")
    assert not list(tmp_path.iterdir())


def test_display_names_subscript_trailing_digits():
    assert display_name("s12") == "s₁₂" and display_name("prior_u0") == "prior_u₀"
    assert display_name("s_prev") == "s_prev" and display_name("42") == "42"
    assert display_name("s12", subscripts=False) == "s12"
    assert "label=\"s1\"" in to_dot(tmaze(1), subscripts=False)


def test_tikz_has_every_node_and_edge_and_defines_its_colours():
    sc = scene(tmaze(2), passes=tmaze_passes(2))
    tex = to_tikz(tmaze(2), passes=tmaze_passes(2))
    lines = tex.splitlines()
    assert lines[0].startswith("% fgraph.render: needs \\usepackage{tikz}")
    assert "\\begin{tikzpicture}[x=1pt, y=1pt]" in lines and lines[-1] == "\\end{tikzpicture}"
    assert sum(line.startswith("  \\node[") for line in lines) == len(sc.nodes)
    assert sum(line.startswith("  \\draw[") for line in lines) == len(sc.edges)
    assert sum("-{Stealth" in line for line in lines) == sum(e.arrow for e in sc.edges)
    assert "\\definecolor{fgc0}{HTML}{0072B2}" in lines
    assert "\\definecolor{fgc1}{HTML}{D55E00}" in lines
    assert "s$_{1}$" in tex and "a$_{0}$" in tex and "o0=" in tex
    assert tex.count("{") == tex.count("}")
    assert "anchor=west] at" in tex and "{(a) backward}" in tex  # titles start at their left
    assert "_" not in tex.replace("$_{", "").replace("\\_", "")  # every underscore escaped
    for line in lines:
        if line.startswith("  \\draw[") and "dashed" not in line:
            assert line.count(" -- ") == 1


@needs_dot
def test_svg_pdf_png_dot_tex_json_files_are_produced(tmp_path):
    g = tiny()
    svg = render(g, tmp_path / "tiny.svg", tree_schedule(g))
    text = svg.read_text(encoding="utf-8")
    assert text.lstrip().startswith("<?xml") and "<svg" in text and ">1</text>" in text
    assert render(g, tmp_path / "tiny.png").read_bytes()[:4] == b"\x89PNG"
    assert render(g, tmp_path / "tiny.pdf").read_bytes()[:4] == b"%PDF"
    assert render(g, tmp_path / "tiny.dot").read_text(encoding="utf-8") == to_dot(g)
    assert render(g, tmp_path / "tiny.tex").read_text(encoding="utf-8") == to_tikz(g)
    assert render(g, tmp_path / "out.json", format="json").read_text().lstrip()[0] == "{"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "out.json", "tiny.dot", "tiny.pdf", "tiny.png", "tiny.svg", "tiny.tex"]
    umask = os.umask(0)
    os.umask(umask)
    assert {p.stat().st_mode & 0o777 for p in tmp_path.iterdir()} == {0o666 & ~umask}


@needs_dot
def test_jupyter_shows_a_graph_and_a_compiled_program():
    g = tiny()
    svg = g._repr_svg_()
    assert "<svg" in svg and "prior" in svg and ">1</text>" not in svg

    class Compiled:  # any object with .graph and .schedule, as a compiled program
        graph, schedule = g, tree_schedule(g)

    assert ">1</text>" in repr_svg(Compiled()) and ">3</text>" in repr_svg(Compiled())
    with pytest.raises(ValueError, match="cannot draw a int"):
        repr_svg(3)


def test_a_missing_dot_program_is_one_line_naming_the_debian_package(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # no dot here
    with pytest.raises(GraphvizNotFound) as err:
        render(tiny(), tmp_path / "x.svg")
    msg = str(err.value)
    assert "\n" not in msg and "Debian package graphviz" in msg
    assert "apt-get install graphviz" in msg
    assert isinstance(err.value, ValueError)  # a command line reports it as one line
    assert render(tiny(), tmp_path / "x.dot").exists()  # DOT and TikZ need no dot
    assert not (tmp_path / "x.svg").exists()


def test_a_missing_dot_program_in_the_isac_command(tmp_path):
    pytest.importorskip("fgraph_models.isac.cli.main")
    env = {"PATH": str(tmp_path), "PYTHONPATH": ":".join(sys.path)}
    proc = subprocess.run([sys.executable, "-m", "fgraph_models.isac.cli.main", "render",
                           "--out", str(tmp_path / "p.svg")], capture_output=True, text=True,
                          env=env, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "isac render: error: render: the Graphviz program 'dot' is not on PATH; install the "
        "Debian package graphviz (apt-get install graphviz; in a clone of fgraph, "
        "bash scripts/setup.sh installs it)"]


def test_unroll_records_its_slices_for_drawings():
    g = tmaze(2)
    assert g.slice_carries == [(("s0",), ("s1",)), (("s1",), ("s2",))]
    assert [n for n, (t, _) in g.slice_of.items() if t == 1] == [
        "a1", "s2", "o2", "allowed1", "habit1", "move1", "see2", "C2"]
    assert "s0" not in g.slice_of and "D" not in g.slice_of
    assert FactorGraph("plain").slice_carries == [] and FactorGraph("plain").slice_of == {}
    pair = FactorGraph("pair")

    def two(tag):
        def build(g, t, carry):
            a, b = GaussianVariable(f"{tag}a{t}", 1), GaussianVariable(f"{tag}b{t}", 1)
            g.add(LinearGaussian(f"{tag}f{t}", a, [b], [np.eye(1)], np.eye(1)))
            return a, b
        return build

    carry = pair.unroll(two("p"), 1, None)
    pair.unroll(two("q"), 1, carry)  # a second unroll continues the slice numbering
    assert pair.slice_carries == [((), ("pa0", "pb0")), (("pa0", "pb0"), ("qa0", "qb0"))]
    assert pair.slice_of["pf0"][0] == 0 and pair.slice_of["qf0"][0] == 1


def test_only_factors_declared_outside_the_slices_end_the_chain_row():
    hmm = pytest.importorskip("fgraph_models.hmm")
    g = hmm.build_graph(3, S=2)  # pi is declared in slice 0: it hangs below z0, as lik0 does
    node = {n.id: n for n in scene(g).nodes}
    assert node["pi"].y < node["z0"].y and node["lik0"].y < node["z0"].y
    assert node["lik2"].y < node["z2"].y
    assert node["z0"].y == node["trans0"].y == node["z2"].y
    t = tmaze(2)  # D is declared before the slices: it starts the row
    node = {n.id: n for n in scene(t).nodes}
    assert node["D"].y == node["s0"].y and node["D"].x < node["s0"].x
