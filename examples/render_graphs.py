"""Render the example models' graphs (with their schedules numbered) into docs/img/.

Run: ``python examples/render_graphs.py [--out docs/img]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fgraph import forward_backward_schedule
from fgraph.render import render
from fgraph_models import hmm, lgssm, point_mass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs/img")
    args = ap.parse_args()
    g = lgssm.build_graph(3, d=4, dy=2, du=2)
    chain = [f"x{t}" for t in range(3)]
    written = [render(g, args.out / "lgssm.svg", forward_backward_schedule(g, chain))]
    g = hmm.build_graph(4, S=3)
    chain = [f"z{t}" for t in range(4)]
    written.append(render(g, args.out / "hmm.svg", forward_backward_schedule(g, chain)))
    g = point_mass.build_graph(3)
    written.append(render(g, args.out / "point_mass.svg", point_mass.planning_schedule(g, 3)))
    for path in written:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
