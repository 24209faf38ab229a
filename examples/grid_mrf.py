"""Loopy belief propagation on a binary grid MRF (an Ising model), beside exact enumeration.

A 4×4 grid of binary variables with random fields and one coupling J on every edge, each
coupling a :class:`fgraph.DiscreteFactor` with an unnormalised table; beliefs by parallel,
damped loopy BP (``flooding_schedule(..., parallel=True)``) compiled by fgraph.core, the
MAP labelling by max-product, and the Bethe free energy against the exact −log Z from all
2^16 configurations.

Run: ``python examples/grid_mrf.py [--n 4] [--coupling 0.4] [--damping 0.3] [--seed 0]``
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
from scipy.special import logsumexp

from fgraph import (
    CategoricalPrior,
    DiscreteFactor,
    DiscreteVariable,
    FactorGraph,
    flooding_schedule,
)
from fgraph.core import compile


def grid(n: int, field: np.ndarray, J: float) -> tuple[FactorGraph, list[tuple[int, int]]]:
    """The n×n grid: variables ``x{i}`` (row-major), fields ``h{i}``, couplings ``J{i}_{j}``."""
    g = FactorGraph("grid")
    xs = [DiscreteVariable(f"x{i}", (-1, 1)) for i in range(n * n)]
    for i, x in enumerate(xs):
        g.add(CategoricalPrior(f"h{i}", x, np.array([-field[i], field[i]])))
    edges = [(r * n + c, r * n + c + 1) for r in range(n) for c in range(n - 1)]
    edges += [(r * n + c, (r + 1) * n + c) for r in range(n - 1) for c in range(n)]
    for a, b in edges:
        g.add(DiscreteFactor(f"J{a}_{b}", [xs[a], xs[b]], np.array([[J, -J], [-J, J]])))
    return g, edges


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--coupling", type=float, default=0.4)
    ap.add_argument("--damping", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    n, J = args.n, args.coupling
    field = np.random.default_rng(args.seed).normal(0.0, 0.5, n * n)
    g, edges = grid(n, field, J)
    names = [f"x{i}" for i in range(n * n)]
    sched = flooding_schedule(g, max_iter=1000, tol=1e-10, damping=args.damping, parallel=True)
    res = compile(g, sched).run()
    bp = res.stacked_beliefs(names).probs()[:, 1]
    print(f"loopy BP: converged={res.converged} after {res.iterations} sweeps")
    # exact, by enumeration (2^(n*n) configurations)
    s = np.array(list(itertools.product((-1, 1), repeat=n * n)), dtype=float)
    logw = s @ field + J * sum(s[:, a] * s[:, b] for a, b in edges)
    p = np.exp(logw - logsumexp(logw))
    exact = p @ (s > 0)
    print(f"P(x = +1), BP vs exact: largest difference {np.abs(bp - exact).max():.4f}")
    print(f"Bethe free energy {float(res.free_energy()):.5f}, exact -log Z "
          f"{-logsumexp(logw):.5f}")
    sched_map = flooding_schedule(g, max_iter=1000, tol=1e-10, damping=args.damping,
                                  parallel=True, max_product=True)
    mm = compile(g, sched_map).run().stacked_beliefs(names).probs()
    bp_map = np.where(mm[:, 1] > mm[:, 0], 1, -1)
    exact_map = s[np.argmax(logw)].astype(int)
    print("MAP by max-product:", "".join("+" if v > 0 else "-" for v in bp_map),
          "(exact:", "".join("+" if v > 0 else "-" for v in exact_map) + ")")


if __name__ == "__main__":
    main()
