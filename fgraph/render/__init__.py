"""Factor-graph figures: layout that reads, numbered messages with a direction, two styles.

:func:`to_dot` returns the drawing's DOT text, :func:`to_tikz` its TikZ, and :func:`render`
writes SVG, PDF, PNG, DOT or TikZ (by the file's suffix or ``format``) atomically; SVG, PDF and
PNG need the Graphviz ``dot`` program (Debian package ``graphviz``). :func:`repr_svg` is the
SVG Jupyter shows for a graph, or for any object with ``.graph`` and ``.schedule`` (a compiled
program).

- **Layout** (:mod:`fgraph.render.layout`): the chain of variables an unrolled graph carried
  from slice to slice on one row, time running left to right, each slice's observations above
  and its priors, evidence and controls below; every label sits where the layout reserved room
  for it (nothing is left to Graphviz to place).
- **Messages** (:mod:`fgraph.render.passes`): each scheduled message is a disc with its step's
  number on the edge from the sending factor, the arrowhead at the receiving variable,
  coloured by pass. ``passes`` names the parts of the schedule (a mapping or a list of
  ``(name, Schedule)``); numbers run continuously. With several passes, one panel per pass
  (``panels=False``: all in one). Decisions are written inside the decided variable.
- **Styles** (:mod:`fgraph.render.styles`): ``"bipartite"`` (variables as circles, factors as
  squares) and ``"forney"`` (factors as boxes, variables as edges, equality nodes).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fgraph.graph import FactorGraph
from fgraph.render.outputs import (
    GraphvizNotFound,
    dot_text,
    run_dot,
    tikz_text,
    write_atomic,
)
from fgraph.render.passes import PassesLike, number_passes
from fgraph.render.styles import STYLES, Scene, build
from fgraph.schedule import Schedule

__all__ = ["FORMATS", "STYLES", "GraphvizNotFound", "layout_json", "render", "repr_svg", "scene",
           "to_dot", "to_tikz"]

FORMATS = ("svg", "pdf", "png", "dot", "tex", "json")


def scene(
    graph: FactorGraph,
    schedule: Schedule | None = None,
    *,
    passes: PassesLike | None = None,
    style: str = "bipartite",
    panels: bool = True,
    legend: bool = True,
    chain: Sequence[str] | None = None,
    subscripts: bool = True,
) -> Scene:
    """What would be drawn (nodes with positions in points, edges); see :func:`render`."""
    if not isinstance(graph, FactorGraph):
        raise ValueError(f"render: expected a FactorGraph, got {type(graph).__name__}")
    if schedule is not None and not isinstance(schedule, Schedule):
        raise ValueError(f"render: schedule must be a Schedule, got {type(schedule).__name__}")
    numbered = number_passes(graph, schedule, passes)
    return build(graph, numbered, style=style, panels=panels, legend=legend, chain=chain,
                 subscripts=subscripts)


def to_dot(graph: FactorGraph, schedule: Schedule | None = None, **options: Any) -> str:
    """The drawing in DOT (deterministic; positions pinned). Options as for :func:`render`."""
    return dot_text(scene(graph, schedule, **options))


def to_tikz(graph: FactorGraph, schedule: Schedule | None = None, **options: Any) -> str:
    """The drawing as a TikZ picture. Options as for :func:`render`."""
    return tikz_text(scene(graph, schedule, **options))


def layout_json(graph: FactorGraph, schedule: Schedule | None = None, **options: Any) -> dict:
    """Graphviz's laid-out drawing (``dot -Tjson``): every object's position and size."""
    return json.loads(run_dot(to_dot(graph, schedule, **options), "json"))


def render(
    graph: FactorGraph,
    path: str | os.PathLike[str],
    schedule: Schedule | None = None,
    *,
    passes: PassesLike | None = None,
    style: str = "bipartite",
    panels: bool = True,
    legend: bool = True,
    chain: Sequence[str] | None = None,
    subscripts: bool = True,
    format: str | None = None,
) -> Path:
    """Draw ``graph`` (numbered by ``schedule`` and/or ``passes``) to ``path``, atomically.

    ``format`` (default: the suffix): "svg", "pdf", "png", "dot", "tex" (TikZ) or "json"
    (Graphviz's layout). ``style``: "bipartite" or "forney". ``passes``: the schedule's named
    parts, one panel each unless ``panels=False``; with ``schedule`` too, each pass must be a
    subsequence of it and every step in exactly one pass (numbers follow the schedule). ``chain``:
    the variables to put on the time row (default: what ``unroll`` carried, else the longest
    path). ``subscripts``: trailing digits of names as subscripts. ``legend``: explain the marks.
    """
    path = Path(path)
    fmt = (format or path.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ValueError(f"render: unknown format {fmt!r} for '{path}'; use one of {FORMATS}")
    drawn = scene(graph, schedule, passes=passes, style=style, panels=panels, legend=legend,
                  chain=chain, subscripts=subscripts)
    if fmt == "dot":
        data = dot_text(drawn).encode("utf-8")
    elif fmt == "tex":
        data = tikz_text(drawn).encode("utf-8")
    else:
        data = run_dot(dot_text(drawn), fmt)
    return write_atomic(path, data)


def repr_svg(obj: Any) -> str:
    """The SVG of a :class:`FactorGraph`, or of an object with ``.graph`` and ``.schedule``
    (a compiled program), as Jupyter's ``_repr_svg_`` returns it."""
    if isinstance(obj, FactorGraph):
        graph, schedule = obj, None
    elif hasattr(obj, "graph") and hasattr(obj, "schedule"):
        graph, schedule = obj.graph, obj.schedule
    else:
        raise ValueError(f"render: cannot draw a {type(obj).__name__} (no .graph/.schedule)")
    return run_dot(to_dot(graph, schedule), "svg").decode("utf-8")
