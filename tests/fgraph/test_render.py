"""Rendering: exact DOT text for a small graph; SVG, PNG and PDF files actually produced."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from fgraph import (
    Decide,
    Evidence,
    FactorGraph,
    GaussianPrior,
    GaussianVariable,
    LinearGaussian,
    Message,
    Schedule,
    tree_schedule,
)
from fgraph.render import circled, render, to_dot

EXPECTED = """\
graph "tiny" {
  graph [nodesep="0.3", rankdir="TB", ranksep="0.4"];
  node [fontname="Helvetica", fontsize="11"];
  edge [fontname="Helvetica", fontsize="10"];
  "x" [label="x", shape="circle", tooltip="gaussian variable, dim 1"];
  "y" [fillcolor="#c8c8c8", label="y", shape="circle", style="filled", \
tooltip="gaussian variable, dim 1"];
  "prior" [fillcolor="black", fixedsize="true", height="0.18", label="", shape="square", \
style="filled", tooltip="GaussianPrior", width="0.18", xlabel="prior"];
  "obs" [fillcolor="black", fixedsize="true", height="0.18", label="", shape="square", \
style="filled", tooltip="LinearGaussian", width="0.18", xlabel="obs"];
  "y=" [fillcolor="black", fixedsize="true", height="0.18", label="", shape="square", \
style="filled", tooltip="Evidence", width="0.18", xlabel="y="];
  "prior" -- "x" [label="①"];
  "obs" -- "y" [label="③"];
  "obs" -- "x" [label="②"];
  "y=" -- "y";
}
"""


def tiny():
    x, y = GaussianVariable("x", 1), GaussianVariable("y", 1)
    g = FactorGraph("tiny")
    g.add(GaussianPrior("prior", x, [0.0], [[1.0]]),
          LinearGaussian("obs", y, [x], [np.eye(1)], np.eye(1)), Evidence("y=", y, [1.0]))
    return g


def test_exact_dot_text_with_schedule_numbers():
    g = tiny()
    assert to_dot(g, tree_schedule(g)) == EXPECTED
    assert to_dot(g, tree_schedule(g)) == to_dot(tiny(), tree_schedule(tiny()))  # stable


def test_decided_variables_are_marked_and_repeated_messages_list_all_steps():
    g = tiny()
    sched = Schedule((Message("prior", "x"), Message("obs", "x"), Decide("x"),
                      Message("obs", "x")))
    dot = to_dot(g, sched)
    assert '"x" [label="x", shape="doublecircle", tooltip="gaussian variable, dim 1", ' \
           'xlabel="decide ③"];' in dot
    assert '"obs" -- "x" [label="② ④"];' in dot
    with pytest.raises(ValueError, match="no factor 'nope'"):
        to_dot(g, Schedule((Message("nope", "x"),)))


def test_circled_numbers():
    assert [circled(i) for i in (1, 5, 10)] == ["①", "⑤", "⑩"]
    assert circled(11) == "(11)"


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz 'dot' not installed")
def test_svg_png_pdf_files_are_produced(tmp_path):
    g = tiny()
    svg = render(g, tmp_path / "tiny.svg", tree_schedule(g))
    text = svg.read_text(encoding="utf-8")
    assert text.lstrip().startswith("<?xml") and "<svg" in text and "①" in text
    assert render(g, tmp_path / "tiny.png").read_bytes()[:4] == b"\x89PNG"
    assert render(g, tmp_path / "tiny.pdf").read_bytes()[:4] == b"%PDF"
    assert render(g, tmp_path / "tiny.dot").read_text(encoding="utf-8") == to_dot(g)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "tiny.dot", "tiny.pdf", "tiny.png", "tiny.svg"]  # no temporary files left behind


def test_unknown_format_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"render: unknown format 'gif'"):
        render(tiny(), tmp_path / "x.gif")
