"""Write the pictures of docs/rendering.md into this folder (SVG) and print what it wrote.

Run from the repository root: ``python docs/img/rendering/make.py``. It calls ``isac render``
for the ISAC figures and :func:`fgraph.render.render` for the others (the T-maze planner is
the one the rendering tests declare, ``tests/fgraph/render_graphs.py``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from fgraph import Decide, Message, Schedule
from fgraph.render import render
from fgraph_models.isac.cli.main import main as isac

ROOT = Path(__file__).resolve().parents[3]
OUT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))

from tests.fgraph.render_graphs import tiny, tmaze, tmaze_passes  # noqa: E402


def run() -> None:
    for argv in (["--horizon", "3", "--out", "planning_T3.svg"],
                 ["--horizon", "3", "--style", "forney", "--out", "planning_T3_forney.svg"],
                 ["--horizon", "3", "--one-panel", "--out", "planning_T3_one_panel.svg"],
                 ["--horizon", "10", "--out", "planning_T10.svg"],
                 ["--stage", "inference", "--out", "inference.svg"],
                 ["--stage", "inference", "--style", "forney", "--out", "inference_forney.svg"]):
        *opts, flag, name = argv
        assert isac(["render", *opts, flag, str(OUT / name)]) == 0
    schedule = Schedule((Message("prior", "x"), Message("obs", "x"), Decide("x"),
                         Message("obs", "y")))
    for path in (render(tiny(), OUT / "tiny.svg", legend=False),
                 render(tiny(), OUT / "tiny_schedule.svg", schedule),
                 render(tiny(), OUT / "tiny_forney.svg", schedule, style="forney"),
                 render(tmaze(3), OUT / "tmaze.svg", passes=tmaze_passes(3)),
                 render(tmaze(3), OUT / "tmaze_forney.svg", passes=tmaze_passes(3),
                        style="forney", panels=False)):
        print(f"wrote {path}")


if __name__ == "__main__":
    run()
