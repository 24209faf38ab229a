"""Graphviz drawings of factor graphs, optionally numbered by a schedule (as the paper's Fig. 3).

Variables are circles (shaded when clamped by evidence, doubled when a schedule decides them),
factors small filled squares labelled beside the square. With a schedule, each edge carries
the circled step numbers ①, ②, … of the messages sent along it, and a decided variable is
labelled with its decision step. The DOT text is deterministic: nodes and edges follow the
graph's declaration order and attributes are written in sorted order, so tests can compare
it exactly.

:func:`to_dot` returns the text; :func:`render` writes DOT, SVG, PNG or PDF (by the file's
suffix or ``format``) atomically, using the Graphviz ``dot`` program for the images.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from fgraph.graph import FactorGraph
from fgraph.schedule import Decide, Message, Schedule

__all__ = ["circled", "render", "to_dot"]

FORMATS = ("dot", "svg", "png", "pdf")
CLAMPED_FILL = "#c8c8c8"


def circled(n: int) -> str:
    """①…⑩ for 1…10 (as the paper's Fig. 3; the glyphs every common font carries),
    "(n)" beyond."""
    if 1 <= n <= 10:
        return chr(0x2460 + n - 1)
    return f"({n})"


def _q(text: str) -> str:
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _attrs(attrs: dict[str, str]) -> str:
    return "[" + ", ".join(f"{k}={_q(v)}" for k, v in sorted(attrs.items())) + "]"


def to_dot(graph: FactorGraph, schedule: Schedule | None = None, rankdir: str = "TB") -> str:
    """The graph in DOT; with ``schedule``, message steps are numbered on the edges."""
    numbers: dict[tuple[str, str], list[int]] = {}
    decided: dict[str, list[int]] = {}
    if schedule is not None:
        for i, step in enumerate(schedule, start=1):
            if isinstance(step, Message):
                graph.factor(step.factor).role_of(step.variable)
                numbers.setdefault((step.factor, step.variable), []).append(i)
            elif isinstance(step, Decide):
                graph.variable(step.variable)
                decided.setdefault(step.variable, []).append(i)
    clamped = graph.clamped
    lines = [f"graph {_q(graph.name)} {{",
             f"  graph {_attrs({'rankdir': rankdir, 'nodesep': '0.3', 'ranksep': '0.4'})};",
             f"  node {_attrs({'fontname': 'Helvetica', 'fontsize': '11'})};",
             f"  edge {_attrs({'fontname': 'Helvetica', 'fontsize': '10'})};"]
    for name, var in graph.variables.items():
        attrs = {"shape": "doublecircle" if name in decided else "circle", "label": name,
                 "tooltip": f"{var.kind} variable, dim {var.dim}"}
        if name in clamped:
            attrs.update(style="filled", fillcolor=CLAMPED_FILL)
        if name in decided:
            attrs["xlabel"] = "decide " + " ".join(circled(i) for i in decided[name])
        lines.append(f"  {_q(name)} {_attrs(attrs)};")
    for name, factor in graph.factors.items():
        attrs = {"shape": "square", "style": "filled", "fillcolor": "black", "label": "",
                 "width": "0.18", "height": "0.18", "fixedsize": "true", "xlabel": name,
                 "tooltip": factor.family}
        lines.append(f"  {_q(name)} {_attrs(attrs)};")
    for name, factor in graph.factors.items():
        for var in factor.edges:
            attrs = {}
            steps = numbers.get((name, var))
            if steps:
                attrs["label"] = " ".join(circled(i) for i in steps)
            tail = f" {_attrs(attrs)}" if attrs else ""
            lines.append(f"  {_q(name)} -- {_q(var)}{tail};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def render(
    graph: FactorGraph,
    path: str | os.PathLike[str],
    schedule: Schedule | None = None,
    format: str | None = None,
    rankdir: str = "TB",
) -> Path:
    """Write the drawing to ``path`` (format from ``format`` or the suffix) atomically."""
    path = Path(path)
    fmt = (format or path.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ValueError(f"render: unknown format {fmt!r} for '{path}'; use one of {FORMATS}")
    dot = to_dot(graph, schedule, rankdir)
    if fmt == "dot":
        data = dot.encode("utf-8")
    else:
        import graphviz

        try:
            data = graphviz.Source(dot).pipe(format=fmt)
        except graphviz.ExecutableNotFound as exc:
            raise ValueError(
                "render: the Graphviz 'dot' program is not installed (apt-get install graphviz)"
            ) from exc
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
