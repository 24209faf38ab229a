"""A scene written out: DOT text (positions pinned), Graphviz's images, TikZ, and files.

The DOT text is deterministic (nodes and edges in drawing order, attributes sorted, numbers
rounded to 0.1 pt), so tests compare it exactly. Graphviz draws it with every node where the
layout put it (``neato`` with pinned positions, straight edges, edges under nodes). TikZ is
written from the same scene, for papers: it needs ``\\usepackage{tikz}`` and
``\\usetikzlibrary{shapes.geometric,arrows.meta}``.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from fgraph.render.styles import Node, Scene, border

__all__ = [
    "IMAGE_FORMATS",
    "GraphvizNotFound",
    "dot_text",
    "run_dot",
    "tikz_text",
    "write_atomic",
]

IMAGE_FORMATS = ("svg", "pdf", "png", "json")
FONT = "Helvetica"


class GraphvizNotFound(ValueError):
    """The Graphviz ``dot`` program is not installed (or not on PATH)."""


class _Html(str):
    """A Graphviz HTML-like label, written between ``<`` and ``>``."""


def _num(v: float) -> str:
    text = f"{v:.1f}"
    return "0.0" if text == "-0.0" else text


class _Left(str):
    """A label whose lines are left-justified in their node (Graphviz's ``\\l`` line end)."""


def _q(value: str) -> str:
    if isinstance(value, _Html):
        return f"<{value}>"
    text = str(value).replace("\\", "\\\\").replace('"', '\\"')
    if isinstance(value, _Left):
        return '"' + text.replace("\n", "\\l") + '\\l"'
    return '"' + text.replace("\n", "\\n") + '"'


def _attrs(attrs: dict[str, str]) -> str:
    return "[" + ", ".join(f"{k}={_q(v)}" for k, v in sorted(attrs.items())) + "]"


def _esc(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _node_attrs(n: Node) -> dict[str, str]:
    inch = 72.0
    a = {"pos": f"{_num(n.x)},{_num(n.y)}!", "width": f"{n.w / inch:.4f}",
         "height": f"{n.h / inch:.4f}", "fixedsize": "true"}
    shape = {"roundbox": "box", "text": "plaintext", "msquare": "Msquare"}.get(n.shape, n.shape)
    a["shape"] = shape
    styles = []
    if n.shape == "roundbox":
        styles.append("rounded")
    if n.fill not in (None, "none"):
        styles.append("filled")
        a["fillcolor"] = n.fill
    if n.dashed:
        styles.append("dashed")
    if styles:
        a["style"] = ",".join(styles)
    if n.line != "black":
        a["color"] = n.line
    if n.double:
        a["peripheries"] = "2"
    if n.shape == "text" and not n.left:
        a.update(fixedsize="false", width="0", height="0", margin="0")
    elif n.shape == "text":  # a box of the estimated width, the text from its left edge
        a["margin"] = "0"
    if n.fontcolor != "black":
        a["fontcolor"] = n.fontcolor
    if n.fontsize != 11.0:
        a["fontsize"] = f"{n.fontsize:g}"
    if n.note is not None:
        note = f'<FONT POINT-SIZE="8" COLOR="{n.note_colour}"><B>{_esc(n.note)}</B></FONT>'
        a["label"] = _Html(f"{_esc(n.text)}<BR/>{note}" if n.text else note)
    else:
        a["label"] = _Left(n.text) if n.left else n.text
    if n.tooltip:
        a["tooltip"] = n.tooltip
    return a


def dot_text(scene: Scene) -> str:
    """The scene in DOT, every node pinned (``neato -n`` semantics, points)."""
    lines = [f"graph {_q(scene.name)} {{",
             "  graph " + _attrs({"layout": "neato", "inputscale": "72", "notranslate": "true",
                                  "splines": "line", "outputorder": "edgesfirst",
                                  "pad": "0.2", "bgcolor": "white"}) + ";",
             "  node " + _attrs({"fontname": FONT, "fontsize": "11"}) + ";",
             "  edge " + _attrs({"arrowsize": "0.6"}) + ";"]
    for n in scene.nodes:
        lines.append(f"  {_q(n.id)} {_attrs(_node_attrs(n))};")
    for e in scene.edges:
        a: dict[str, str] = {}
        if e.arrow:
            a["dir"] = "forward"
        if e.colour != "black":
            a["color"] = e.colour
        if e.dashed:
            a["style"] = "dashed"
        tail = f" {_attrs(a)}" if a else ""
        lines.append(f"  {_q(e.tail)} -- {_q(e.head)}{tail};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def run_dot(dot: str, fmt: str) -> bytes:
    """Graphviz's drawing of ``dot`` in ``fmt`` ("svg", "pdf", "png" or "json")."""
    if fmt not in IMAGE_FORMATS:
        raise ValueError(f"render: unknown Graphviz format {fmt!r}; use one of {IMAGE_FORMATS}")
    exe = shutil.which("dot")
    if exe is None:
        raise GraphvizNotFound("render: the Graphviz program 'dot' is not on PATH; install the "
                               "Debian package graphviz (apt-get install graphviz; in a clone "
                               "of fgraph, bash scripts/setup.sh installs it)")
    proc = subprocess.run([exe, f"-T{fmt}"], input=dot.encode("utf-8"), capture_output=True,
                          check=False)
    if proc.returncode != 0:
        msg = proc.stderr.decode("utf-8", "replace").strip().splitlines()
        raise ValueError(f"render: dot -T{fmt} failed: {msg[0] if msg else proc.returncode}")
    return proc.stdout


_TEX_SPECIAL = {"\\": r"\textbackslash{}", "_": r"\_", "%": r"\%", "&": r"\&", "#": r"\#",
                "$": r"\$", "{": r"\{", "}": r"\}", "^": r"\^{}", "~": r"\~{}"}
_FROM_SUB = {chr(0x2080 + i): str(i) for i in range(10)}


def tex(text: str) -> str:
    """Plain text for TikZ: TeX's specials escaped, subscript digits as ``$_{12}$``."""
    out, subs = [], ""
    for ch in text + "\0":
        if ch in _FROM_SUB:
            subs += _FROM_SUB[ch]
            continue
        if subs:
            out.append(f"$_{{{subs}}}$")
            subs = ""
        if ch == "\0":
            break
        if ch == "→":
            out.append(r"$\rightarrow$")
        elif ch == "\n":
            out.append(r"\\")
        else:
            out.append(_TEX_SPECIAL.get(ch, ch))
    return "".join(out)


def tikz_text(scene: Scene) -> str:
    """The scene as a ``tikzpicture`` (coordinates in points, as drawn by Graphviz)."""
    colours: dict[str, str] = {}

    def col(c: str | None) -> str:
        if c in (None, "none"):
            return "none"
        if c in ("black", "white"):
            return c
        if c not in colours:
            colours[c] = f"fgc{len(colours)}"
        return colours[c]

    by_id = {n.id: n for n in scene.nodes}
    edges = []  # drawn first, between the nodes' borders, so that the nodes cover nothing
    for e in scene.edges:
        a, b = by_id[e.tail], by_id[e.head]
        length = math.hypot(b.x - a.x, b.y - a.y)
        ux, uy = (b.x - a.x) / length, (b.y - a.y) / length
        ta, tb = border(a, ux, uy), length - border(b, ux, uy)
        opts = [f"draw={col(e.colour)}"]
        if e.arrow:
            opts.append("-{Stealth[length=4pt]}")
        if e.dashed:
            opts.append("dashed")
        edges.append(f"  \\draw[{', '.join(opts)}] ({_num(a.x + ux * ta)},{_num(a.y + uy * ta)})"
                     f" -- ({_num(a.x + ux * tb)},{_num(a.y + uy * tb)});")
    body = []
    for n in scene.nodes:
        opts = ["inner sep=0pt"]
        if n.shape != "text":
            opts += [f"draw={col(n.line)}", f"fill={col(n.fill)}"]
        opts.append({"circle": "circle", "point": "circle", "diamond": "diamond",
                     "roundbox": "rectangle, rounded corners=3pt", "square": "rectangle",
                     "msquare": "rectangle", "box": "rectangle", "text": "rectangle"}[n.shape])
        if n.shape in ("circle", "point", "diamond"):
            opts.append(f"minimum size={_num(n.w)}pt")
        elif n.shape != "text":
            opts.append(f"minimum width={_num(n.w)}pt, minimum height={_num(n.h)}pt")
        if n.double:
            opts.append("double, double distance=1.2pt")
        if n.dashed:
            opts.append("dashed")
        if n.fontcolor != "black":
            opts.append(f"text={col(n.fontcolor)}")
        opts.append(f"font=\\fontsize{{{n.fontsize:g}}}{{{n.fontsize * 1.2:g}}}\\selectfont")
        text = tex(n.text)
        if n.note is not None and not n.text:
            text = rf"\textcolor{{{col(n.note_colour)}}}{{\textbf{{{tex(n.note)}}}}}"
        elif n.note is not None:
            text = (rf"\shortstack{{{text}\\\textcolor{{{col(n.note_colour)}}}"
                    rf"{{\textbf{{{tex(n.note)}}}}}}}")
        x = n.x
        if n.left:  # titles and legend text start at the box's left edge
            opts.append("anchor=west")
            x = n.x - n.w / 2
        body.append(f"  \\node[{', '.join(opts)}] at ({_num(x)},{_num(n.y)}) {{{text}}};")
        if n.shape == "msquare":  # the crossed corners of the collapse mark
            h = n.w / 2
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                body.append(f"  \\draw ({_num(n.x + sx * h)},{_num(n.y + sy * h * 0.4)}) -- "
                            f"({_num(n.x + sx * h * 0.4)},{_num(n.y + sy * h)});")
    head = [
        "% fgraph.render: needs \\usepackage{tikz} and "
        "\\usetikzlibrary{shapes.geometric,arrows.meta}",
        *(f"\\definecolor{{{name}}}{{HTML}}{{{c.lstrip('#').upper()}}}"
          for c, name in colours.items()),
        "\\begin{tikzpicture}[x=1pt, y=1pt]",
    ]
    return "\n".join([*head, *edges, *body, "\\end{tikzpicture}"]) + "\n"


def write_atomic(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # as a plain open() would (mkstemp makes it private)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
