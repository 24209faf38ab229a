"""Benchmark: loopy belief propagation on a 32×32 binary grid MRF, fgraph.core against numpy.

A binary (Ising) grid, couplings ``J`` on the 1,984 edges as a :class:`fgraph.DiscreteFactor`
each, unary fields as a :class:`fgraph.CategoricalPrior` series, batched over 64 random
fields; 200 parallel sweeps (``flooding_schedule(..., parallel=True, tol=0)``, damping 0.5)
in one jitted call, beside an independent numpy loopy BP vectorised over directed edges and
over the 64 fields (the same update: normalised messages, damping in probabilities), in the
same run. Both must agree to 1e-8. Compile time (first call minus steady state) printed
separately.

Run: ``nice python3 benchmarks/bench_grid.py [--n 32] [--fields 64] [--sweeps 200] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from machine import cpu_model  # benchmarks/machine.py (run as a script)
from scipy.special import logsumexp

from fgraph import (
    CategoricalPrior,
    DiscreteFactor,
    DiscreteVariable,
    FactorGraph,
    flooding_schedule,
)
from fgraph.core import compile


def grid_graph(n: int, J: float) -> tuple[FactorGraph, list[tuple[int, int]]]:
    """The n×n grid: variables ``x{i}`` (row-major), fields ``h{i}`` (series ``h``),
    couplings ``J{a}_{b}`` (tied as ``J``)."""
    g = FactorGraph("grid")
    xs = [DiscreteVariable(f"x{i}", (0, 1)) for i in range(n * n)]
    for i, x in enumerate(xs):
        g.add(CategoricalPrior(f"h{i}", x, np.zeros(2), check=False).in_series("h", i))
    edges = [(r * n + c, r * n + c + 1) for r in range(n) for c in range(n - 1)]
    edges += [(r * n + c, (r + 1) * n + c) for r in range(n - 1) for c in range(n)]
    T = np.array([[J, -J], [-J, J]])
    for a, b in edges:
        g.add(DiscreteFactor(f"J{a}_{b}", [xs[a], xs[b]], T).tied("J"))
    return g, edges


def numpy_bp(h: np.ndarray, edges: list[tuple[int, int]], J: float, sweeps: int,
             damping: float) -> np.ndarray:
    """Parallel loopy BP on the pairwise MRF, vectorised over directed edges and fields:
    ``h (F, V, 2)`` log unary potentials; returns the beliefs ``(F, V, 2)``."""
    F, V, _ = h.shape
    src = np.array([a for a, b in edges] + [b for a, b in edges])
    dst = np.array([b for a, b in edges] + [a for a, b in edges])
    E = len(edges)
    rev = np.concatenate([np.arange(E, 2 * E), np.arange(E)])
    psi = np.array([[J, -J], [-J, J]])
    # the directed edges into each variable, padded with a row of zeros (index 2E)
    deg = np.bincount(dst, minlength=V)
    into_idx = np.full((V, deg.max()), 2 * E)
    for v in range(V):
        into_idx[v, :deg[v]] = np.flatnonzero(dst == v)
    msg = np.full((F, 2 * E, 2), -np.log(2.0))  # log m_{src -> dst}(x_dst)

    def incoming(msg: np.ndarray) -> np.ndarray:
        padded = np.concatenate([msg, np.zeros((F, 1, 2))], axis=1)
        return padded[:, into_idx].sum(axis=2)  # (F, V, 2)

    for _ in range(sweeps):
        into = incoming(msg)
        cavity = h[:, src] + into[:, src] - msg[:, rev]  # (F, 2E, 2) over x_src
        new = logsumexp(cavity[..., :, None] + psi, axis=-2)
        new -= logsumexp(new, axis=-1, keepdims=True)
        if damping:
            new = np.logaddexp(np.log1p(-damping) + new, np.log(damping) + msg)
        msg = new
    b = h + incoming(msg)
    return np.exp(b - logsumexp(b, axis=-1, keepdims=True))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--fields", type=int, default=64)
    ap.add_argument("--sweeps", type=int, default=200)
    ap.add_argument("--coupling", type=float, default=0.3)
    ap.add_argument("--damping", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    n, F = args.n, args.fields
    rng = np.random.default_rng(0)
    field = rng.normal(0.0, 0.5, (F, n * n))
    h = np.stack([-field, field], axis=-1)  # (F, V, 2)
    g, edges = grid_graph(n, args.coupling)
    t0 = time.perf_counter()
    prog = compile(g, flooding_schedule(g, max_iter=args.sweeps, tol=0.0,
                                        damping=args.damping, parallel=True))
    t_prog = time.perf_counter() - t0
    names = [f"x{i}" for i in range(n * n)]

    def ours() -> np.ndarray:
        res = prog.run({"h": {"log_p": h}})
        return res.stacked_beliefs(names).probs()

    t0 = time.perf_counter()
    b_ours = ours()
    first = time.perf_counter() - t0
    t_ours, t_np = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        b_ours = ours()
        t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        b_np = numpy_bp(h, edges, args.coupling, args.sweeps, args.damping)
        t_np.append(time.perf_counter() - t0)
    err = float(np.max(np.abs(b_ours - b_np)))
    mo, mn = float(np.median(t_ours)), float(np.median(t_np))
    print(f"machine: {cpu_model()} ({os.cpu_count()} cores), python {platform.python_version()}")
    print(f"grid {n}x{n}, {len(edges)} couplings J={args.coupling}, {F} fields, "
          f"{args.sweeps} sweeps, damping {args.damping}")
    print(f"compile(): {t_prog:.2f} s; first call (trace + XLA compile): {first - mo:.2f} s")
    print(f"fgraph.core: {mo * 1e3:.1f} ms   numpy (vectorised): {mn * 1e3:.1f} ms   "
          f"ratio {mo / mn:.3f}   max |belief difference| {err:.2e}")
    if err > 1e-8:
        raise SystemExit(f"beliefs disagree by {err:.3g} > 1e-8")


if __name__ == "__main__":
    main()
